//! Logging through tracing: env-filter (`RUST_LOG`, default `info`), JSON when
//! `RAILNAV_LOG_FORMAT=json` or `--log-json` is given. Logs go to stderr.

use tracing_subscriber::{fmt, prelude::*, EnvFilter};

/// Install the global subscriber once. Safe to call more than once.
pub fn init(json: bool) {
    let json = json
        || std::env::var("RAILNAV_LOG_FORMAT")
            .map(|v| v == "json")
            .unwrap_or(false);
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let registry = tracing_subscriber::registry().with(filter);
    let _ = if json {
        registry
            .with(fmt::layer().json().with_writer(std::io::stderr))
            .try_init()
    } else {
        registry
            .with(fmt::layer().with_writer(std::io::stderr).with_target(false))
            .try_init()
    };
}
