//! The message of a stage's deterministic failure, from the stage process to
//! the supervisor: `<run dir>/<stage>.error`, written once by the failing
//! stage (exit [`super::STAGE_EXIT_DETERMINISTIC`]) and read by the
//! supervisor when it reaps that exit. Opened without following symlinks,
//! created with mode 0600.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::PathBuf;

use crate::transport::shm;

fn path(pipeline: &str, stage: &str) -> PathBuf {
    shm::run_dir(pipeline).join(format!("{stage}.error"))
}

/// Write `message` for stage `stage`; a failure to write is logged (the
/// supervisor then reports the exit code alone).
pub(super) fn write(pipeline: &str, stage: &str, message: &str) {
    let p = path(pipeline, stage);
    let res = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW)
        .open(&p)
        .and_then(|mut f| f.write_all(message.as_bytes()));
    if let Err(e) = res {
        tracing::warn!(path = %p.display(), error = %e, "cannot write the stage's error message");
    }
}

/// The message stage `stage` wrote, removed once read.
pub(super) fn take(pipeline: &str, stage: &str) -> Option<String> {
    let p = path(pipeline, stage);
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(&p)
        .ok()?;
    let mut s = String::new();
    std::io::Read::read_to_string(&mut f, &mut s).ok()?;
    let _ = std::fs::remove_file(&p);
    Some(s.trim().to_string()).filter(|s| !s.is_empty())
}
