//! Decoder options: the one place where the user's text for them is read
//! and checked, for `railnav decode` and the `receiver_source` stage alike.

use super::{nmea, novatel, ubx, Decoder, Format};

/// Options of the decoders; each applies to one format.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DecoderOptions {
    /// UBX: seconds per tick of ESF time tags (`esf_tick_s`).
    pub ubx: ubx::UbxOptions,
    /// NovAtel: the IMU type of RAWIMU/RAWIMUS logs (`imu_type`).
    pub novatel: novatel::NovatelOptions,
}

/// An option value that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct OptionError {
    /// The option's name (`imu_type`, `esf_tick_s`).
    pub key: &'static str,
    pub message: String,
}

impl DecoderOptions {
    /// The options of a `format` decoder from the user's values: `imu_type`
    /// a NovAtel IMU type code (`58`) or name (`HG4930_AN01`), `esf_tick_s`
    /// seconds per ESF tick. An option of another format is refused.
    pub fn parse(
        format: Format,
        imu_type: Option<&str>,
        esf_tick_s: Option<f64>,
    ) -> Result<Self, OptionError> {
        let mut o = DecoderOptions::default();
        if let Some(t) = esf_tick_s {
            if format != Format::Ubx {
                return Err(OptionError {
                    key: "esf_tick_s",
                    message: format!("applies to the ubx format only, not {format}"),
                });
            }
            if !(t.is_finite() && t > 0.0) {
                return Err(OptionError {
                    key: "esf_tick_s",
                    message: format!("{t}: expected a positive number of seconds"),
                });
            }
            o.ubx.esf_tick_s = t;
        }
        if let Some(s) = imu_type {
            if format != Format::Novatel {
                return Err(OptionError {
                    key: "imu_type",
                    message: format!("applies to the novatel format only, not {format}"),
                });
            }
            let scale = match s.trim().parse::<u8>() {
                Ok(c) => novatel::logs::imu_scale(c),
                Err(_) => novatel::logs::imu_scale_by_name(s.trim()),
            };
            let Some(scale) = scale else {
                let names: Vec<_> = novatel::logs::IMU_SCALES
                    .iter()
                    .map(|s| format!("{} ({})", s.name, s.code))
                    .collect();
                return Err(OptionError {
                    key: "imu_type",
                    message: format!(
                        "`{}`: expected one of {}",
                        crate::io::kfgins::echo(s),
                        names.join(", ")
                    ),
                });
            };
            o.novatel.imu_type = Some(scale.code);
        }
        Ok(o)
    }
}

impl Format {
    /// A decoder for this format with `options` (those of other formats are
    /// not used).
    pub fn decoder_with(self, options: &DecoderOptions) -> Box<dyn Decoder + Send> {
        match self {
            Format::Ubx => Box::new(ubx::UbxDecoder::new(options.ubx)),
            Format::Nmea => Box::new(nmea::NmeaDecoder::new()),
            Format::Novatel => Box::new(novatel::NovatelDecoder::new(options.novatel)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imu_type_is_read_by_code_or_name_and_an_unknown_one_lists_the_known() {
        let by_code = DecoderOptions::parse(Format::Novatel, Some("58"), None).unwrap();
        let by_name = DecoderOptions::parse(Format::Novatel, Some("HG4930_AN01"), None).unwrap();
        assert_eq!(by_code.novatel.imu_type, Some(58));
        assert_eq!(by_code, by_name);
        let e = DecoderOptions::parse(Format::Novatel, Some("HG9999"), None).unwrap_err();
        assert_eq!(e.key, "imu_type");
        assert!(e.message.contains("`HG9999`") && e.message.contains("HG4930_AN01 (58)"));
    }

    #[test]
    fn esf_tick_must_be_positive_and_options_of_another_format_are_refused() {
        let o = DecoderOptions::parse(Format::Ubx, None, Some(2.5e-4)).unwrap();
        assert_eq!(o.ubx.esf_tick_s, 2.5e-4);
        for bad in [0.0, -1e-3, f64::NAN] {
            let e = DecoderOptions::parse(Format::Ubx, None, Some(bad)).unwrap_err();
            assert_eq!(e.key, "esf_tick_s");
        }
        let e = DecoderOptions::parse(Format::Nmea, Some("58"), None).unwrap_err();
        assert_eq!(
            (e.key, e.message.contains("novatel format only")),
            ("imu_type", true)
        );
        let e = DecoderOptions::parse(Format::Novatel, None, Some(1e-3)).unwrap_err();
        assert_eq!(e.key, "esf_tick_s");
        assert_eq!(
            DecoderOptions::parse(Format::Ubx, None, None).unwrap(),
            DecoderOptions::default()
        );
    }
}
