//! Logging through tracing: env-filter (`RUST_LOG`, default `info`), JSON when
//! `RAILNAV_LOG_FORMAT=json` or `--log-json` is given. Logs go to stderr, with
//! ANSI colours only when stderr is a terminal (never into a pipe or a file).

use std::io::IsTerminal;

use tracing_subscriber::{fmt, prelude::*, EnvFilter};

/// Install the global subscriber once. Safe to call more than once.
pub fn init(json: bool) {
    let json = json || json_requested(std::env::var("RAILNAV_LOG_FORMAT").ok().as_deref());
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let registry = tracing_subscriber::registry().with(filter);
    let _ = if json {
        registry
            .with(fmt::layer().json().with_writer(std::io::stderr))
            .try_init()
    } else {
        registry
            .with(
                fmt::layer()
                    .with_writer(std::io::stderr)
                    .with_ansi(std::io::stderr().is_terminal())
                    .with_target(false),
            )
            .try_init()
    };
}

/// `RAILNAV_LOG_FORMAT`'s value asks for JSON.
fn json_requested(format: Option<&str>) -> bool {
    format == Some("json")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_value_json_selects_json_logs() {
        assert!(json_requested(Some("json")));
        assert!(!json_requested(Some("text")));
        assert!(!json_requested(None));
    }
}
