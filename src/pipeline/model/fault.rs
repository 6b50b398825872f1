//! Injected start-up faults of one stage: the declared stage setting
//! `[stages.NAME] fault = { start_delay_ms = 3000, skip_ready_handshake = true }`.
//!
//! The runtime's failure handling (a consumer that is not scheduled for
//! seconds, an END_OF_STREAM lost in a half-open connection) is tested by
//! reproducing those conditions on purpose. The fault is part of the pipeline
//! (validated with it, file:line errors), not a switch in the environment, so
//! what a pipeline does is visible in its file. A stage without `fault` runs
//! the normal start.

use std::time::Duration;

/// The start-up faults of one stage (`Default`: none).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StartFault {
    /// Sleep this long after reporting READY, before touching the ports
    /// again (a subscriber that is not scheduled, as under heavy load).
    pub start_delay: Duration,
    /// Publish without the ready handshake: wait only until every pipeline
    /// consumer is counted as a subscriber, not until each confirmed that its
    /// side of the connection is attached (`transport::shm`, "Ready
    /// handshake"). Honoured by the shm transport.
    pub skip_ready_handshake: bool,
}

impl StartFault {
    /// The stage setting that declares it.
    pub const KEY: &'static str = "fault";
    /// Its keys.
    pub const KEYS: [&'static str; 2] = ["start_delay_ms", "skip_ready_handshake"];

    /// Parse the value of [`Self::KEY`]: an inline table of [`Self::KEYS`].
    /// The error names the offending key.
    pub fn from_toml(v: &toml::Value) -> Result<Self, String> {
        let t = v
            .as_table()
            .ok_or_else(|| format!("expected a table of {}", Self::KEYS.join(", ")))?;
        let mut f = StartFault::default();
        for (k, v) in t {
            match k.as_str() {
                "start_delay_ms" => {
                    let ms = v
                        .as_integer()
                        .filter(|&ms| ms >= 0)
                        .ok_or_else(|| "`start_delay_ms`: expected an integer >= 0".to_string())?;
                    f.start_delay = Duration::from_millis(ms as u64);
                }
                "skip_ready_handshake" => {
                    f.skip_ready_handshake = v.as_bool().ok_or_else(|| {
                        "`skip_ready_handshake`: expected true or false".to_string()
                    })?;
                }
                other => {
                    return Err(format!(
                        "unknown key `{other}` (expected one of: {})",
                        Self::KEYS.join(", ")
                    ))
                }
            }
        }
        Ok(f)
    }

    /// The value of [`Self::KEY`] that [`Self::from_toml`] reads back.
    pub fn to_toml(&self) -> toml::Value {
        let mut t = toml::Table::new();
        if !self.start_delay.is_zero() {
            t.insert(
                "start_delay_ms".into(),
                toml::Value::Integer(self.start_delay.as_millis() as i64),
            );
        }
        if self.skip_ready_handshake {
            t.insert("skip_ready_handshake".into(), toml::Value::Boolean(true));
        }
        toml::Value::Table(t)
    }

    /// Nothing injected.
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// The start delay, if any (logged as a WARN: a pipeline that injects a
    /// fault says so).
    pub fn delay_start(&self, stage: &str) {
        if !self.start_delay.is_zero() {
            tracing::warn!(
                stage,
                delay_ms = self.start_delay.as_millis() as u64,
                "injected fault: delaying the stage start"
            );
            std::thread::sleep(self.start_delay);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<StartFault, String> {
        let t: toml::Table = toml::from_str(&format!("fault = {s}")).unwrap();
        StartFault::from_toml(&t["fault"])
    }

    #[test]
    fn both_keys_parse_and_an_empty_table_injects_nothing() {
        let f = parse("{ start_delay_ms = 3000, skip_ready_handshake = true }").unwrap();
        assert_eq!(f.start_delay, Duration::from_millis(3000));
        assert!(f.skip_ready_handshake);
        assert!(!f.is_none());
        assert_eq!(StartFault::from_toml(&f.to_toml()).unwrap(), f);
        let f = parse("{}").unwrap();
        assert!(f.is_none());
        assert!(StartFault::default().is_none());
    }

    #[test]
    fn wrong_types_and_unknown_keys_are_rejected_by_name() {
        let e = parse("{ start_delay_ms = -1 }").unwrap_err();
        assert!(e.contains("start_delay_ms"), "{e}");
        let e = parse("{ skip_ready_handshake = 1 }").unwrap_err();
        assert!(e.contains("skip_ready_handshake"), "{e}");
        let e = parse("{ start_delay = 5 }").unwrap_err();
        assert!(e.contains("unknown key `start_delay`"), "{e}");
        let e = parse("3").unwrap_err();
        assert!(e.contains("expected a table"), "{e}");
    }
}
