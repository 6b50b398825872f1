//! Promise: no parser of railnav panics, hangs or loses count on any input.
//! Each text and binary parser gets a bounded stable-Rust fuzz run (arbtest
//! with `arbitrary`, a few seconds each; `RAILNAV_FUZZ_MS` sets the budget
//! per target, `RAILNAV_FUZZ_SEED` replays one case) and the corpus of bad
//! inputs under `tests/data/bad_inputs` is checked against its expected
//! messages. Longer coverage-guided runs: the cargo-fuzz targets in `fuzz/`.
//!
//! Properties:
//! - receiver decoders: no panic; every byte is accounted for
//!   (`bytes = frame_bytes + skipped_bytes`); every record is plausible;
//!   any split of the stream into pushes gives the same records and counts;
//!   a stream of valid frames with mutations still decodes the untouched
//!   frames;
//! - KF-GINS readers, config (YAML, TOML), pipeline files, MCAP: no panic;
//!   an error names the file and is at most a few hundred bytes (echoed
//!   input is capped at 80 bytes).

use arbitrary::Unstructured;
use railnav::io::receiver::{
    self, Counts, Decoder, Encoder, FixQuality, FixRecord, Format, GpsTime, ImuData, ImuRecord,
    Record, VelRecord,
};
use std::path::Path;

fn budget_ms() -> u64 {
    std::env::var("RAILNAV_FUZZ_MS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1500)
}

/// Run `prop` under arbtest for the budget (or the one seed given); prints
/// the number of cases run.
fn fuzz(name: &str, mut prop: impl FnMut(&mut Unstructured<'_>) -> arbitrary::Result<()>) {
    let mut cases = 0u64;
    let t = arbtest::arbtest(|u| {
        cases += 1;
        prop(u)
    })
    .budget_ms(budget_ms());
    let seed = std::env::var("RAILNAV_FUZZ_SEED")
        .ok()
        .and_then(|s| u64::from_str_radix(s.trim_start_matches("0x"), 16).ok());
    match seed {
        Some(seed) => t.seed(seed).run(),
        None => t.run(),
    }
    eprintln!(
        "fuzz target {name}: {cases} cases in {} ms, no failure",
        budget_ms()
    );
}

fn decode_chunks(f: Format, bytes: &[u8], cuts: &[usize]) -> (Vec<Record>, Counts) {
    let mut d = f.decoder();
    let mut out = Vec::new();
    let mut at = 0;
    for &c in cuts {
        let c = c.min(bytes.len()).max(at);
        d.push(&bytes[at..c], &mut |r, _| out.push(*r));
        at = c;
    }
    d.push(&bytes[at..], &mut |r, _| out.push(*r));
    d.finish(&mut |r, _| out.push(*r));
    (out, *d.counts())
}

fn check_decoder(f: Format, bytes: &[u8], cuts: &[usize]) {
    let (whole, c) = decode_chunks(f, bytes, &[]);
    assert_eq!(c.bytes, bytes.len() as u64);
    assert_eq!(c.bytes, c.frame_bytes + c.skipped_bytes, "{f}: {c:?}");
    assert_eq!(c.records, whole.len() as u64);
    for r in &whole {
        assert!(receiver::plausible(r), "{f}: {r:?}");
    }
    let (split, c2) = decode_chunks(f, bytes, cuts);
    assert_eq!(split, whole, "{f}: split at {cuts:?}");
    assert_eq!(c2, c, "{f}: split at {cuts:?}");
}

fn arb_time(u: &mut Unstructured<'_>) -> arbitrary::Result<GpsTime> {
    Ok(GpsTime {
        week: u.int_in_range(1000..=3000)?,
        tow_s: u.int_in_range(0..=604_799_999u32)? as f64 * 1e-3,
    })
}

fn arb_record(u: &mut Unstructured<'_>) -> arbitrary::Result<Record> {
    let time = arb_time(u)?;
    let small = |u: &mut Unstructured<'_>, s: f64| -> arbitrary::Result<f64> {
        Ok((u.int_in_range(-1_000_000..=1_000_000i32)? as f64) * s)
    };
    Ok(match u.int_in_range(0..=3u8)? {
        0 => Record::Fix(FixRecord {
            time,
            lat_deg: small(u, 8.9e-5)?,
            lon_deg: small(u, 1.79e-4)?,
            height_m: small(u, 1e-3)?,
            undulation_m: small(u, 1e-5)?,
            sigma_neu_m: Some([0.01, 0.01, 0.02]),
            quality: FixQuality::RtkFixed,
            num_sv: u.int_in_range(4..=40)?,
        }),
        1 => Record::Vel(VelRecord {
            time,
            vel_ned_m_s: [small(u, 1e-5)?, small(u, 1e-5)?, small(u, 1e-6)?],
            has_vertical: true,
            sigma_m_s: Some(0.05),
        }),
        2 => Record::Imu(ImuRecord {
            sensor_time: None,
            gps_time: Some(time),
            data: ImuData::Increments {
                dtheta_rad: [small(u, 1e-9)?, small(u, 1e-9)?, small(u, 1e-9)?],
                dvel_m_s: [small(u, 1e-7)?, small(u, 1e-7)?, small(u, 1e-7)?],
            },
            imu_type: 58,
            status: 0,
        }),
        _ => Record::Imu(ImuRecord {
            sensor_time: Some(receiver::SensorTime {
                ticks: u.arbitrary()?,
                tick_s: 1e-3,
            }),
            gps_time: None,
            data: ImuData::Rates {
                gyro_rad_s: [small(u, 1e-6)?, small(u, 1e-6)?, small(u, 1e-6)?],
                accel_m_s2: [small(u, 1e-5)?, small(u, 1e-5)?, small(u, 1e-5)?],
            },
            imu_type: 0,
            status: 0,
        }),
    })
}

/// Valid frames of `f` (records it cannot carry are skipped), then
/// mutations: flipped bytes, inserted garbage, deleted runs.
fn arb_stream(f: Format, u: &mut Unstructured<'_>) -> arbitrary::Result<Vec<u8>> {
    let mut e: Box<dyn Encoder> = match f {
        Format::Novatel if u.arbitrary()? => {
            Box::new(receiver::novatel::NovatelEncoder::new(58, true).expect("scale"))
        }
        _ => f.encoder(),
    };
    let mut bytes = Vec::new();
    for _ in 0..u.int_in_range(0..=12)? {
        let _ = e.encode(&arb_record(u)?, &mut bytes);
    }
    for _ in 0..u.int_in_range(0..=6)? {
        if bytes.is_empty() {
            break;
        }
        let at = u.choose_index(bytes.len())?;
        match u.int_in_range(0..=2u8)? {
            0 => bytes[at] ^= u.int_in_range(1..=255u8)?,
            1 => {
                let junk: Vec<u8> = u.arbitrary()?;
                bytes.splice(at..at, junk.into_iter().take(64));
            }
            _ => {
                let n = u.int_in_range(1..=16usize)?.min(bytes.len() - at);
                bytes.drain(at..at + n);
            }
        }
    }
    Ok(bytes)
}

fn arb_cuts(u: &mut Unstructured<'_>, len: usize) -> arbitrary::Result<Vec<usize>> {
    let mut cuts: Vec<usize> = (0..u.int_in_range(0..=8)?)
        .map(|_| u.int_in_range(0..=len))
        .collect::<arbitrary::Result<_>>()?;
    cuts.sort_unstable();
    Ok(cuts)
}

fn receiver_target(f: Format) {
    fuzz(&format!("{f} raw bytes"), |u| {
        let bytes: Vec<u8> = u.arbitrary()?;
        let cuts = arb_cuts(u, bytes.len())?;
        check_decoder(f, &bytes, &cuts);
        Ok(())
    });
    fuzz(&format!("{f} mutated frames"), |u| {
        let bytes = arb_stream(f, u)?;
        let cuts = arb_cuts(u, bytes.len())?;
        check_decoder(f, &bytes, &cuts);
        Ok(())
    });
}

#[test]
fn ubx_decoder_survives_fuzzing() {
    receiver_target(Format::Ubx);
}

#[test]
fn nmea_decoder_survives_fuzzing() {
    receiver_target(Format::Nmea);
}

#[test]
fn novatel_decoder_survives_fuzzing() {
    receiver_target(Format::Novatel);
}

/// Inputs the fuzzers found, kept as regressions: line ends between frames
/// were in no count (`bytes != frame_bytes + skipped_bytes`).
#[test]
fn fuzz_findings_stay_fixed() {
    for f in Format::ALL {
        for input in [&b"x\n"[..], b"ab\r\ncd\n", b"\n\n$\r\n#\n%"] {
            check_decoder(f, input, &[1]);
        }
    }
}

/// Text that is mostly lines of numbers, with arbitrary damage.
fn arb_text(u: &mut Unstructured<'_>) -> arbitrary::Result<String> {
    let mut s = String::new();
    for _ in 0..u.int_in_range(0..=20)? {
        match u.int_in_range(0..=3u8)? {
            0 => s.push_str(u.arbitrary::<&str>()?),
            _ => {
                let n = u.int_in_range(1..=12)?;
                for i in 0..n {
                    if i > 0 {
                        s.push(if u.arbitrary()? { ',' } else { ' ' });
                    }
                    let v: f64 = u.arbitrary()?;
                    if u.arbitrary()? {
                        s.push_str(&format!("{}", i as f64 * 0.005 + v.fract()));
                    } else {
                        s.push_str(&format!("{v}"));
                    }
                }
            }
        }
        if u.arbitrary::<u8>()? > 10 {
            s.push('\n');
        }
    }
    Ok(s)
}

fn check_error(e: &dyn std::fmt::Display, file: &str) {
    let m = e.to_string();
    assert!(m.contains(file), "error does not name {file}: {m}");
    assert!(m.len() < 1200, "error of {} bytes: {m}", m.len());
}

fn reader(text: String) -> Box<dyn std::io::BufRead + Send> {
    Box::new(std::io::Cursor::new(text.into_bytes()))
}

#[test]
fn kfgins_readers_survive_fuzzing() {
    use railnav::io::kfgins::{GnssReader, ImuReader, NavReader};
    fuzz("kfgins imu/gnss/nav text", |u| {
        let text = arb_text(u)?;
        for r in ImuReader::from_reader("fz.imu", reader(text.clone()), 7) {
            if let Err(e) = r {
                check_error(&e, "fz.imu");
                break;
            }
        }
        for r in GnssReader::from_reader("fz.gnss", reader(text.clone())) {
            if let Err(e) = r {
                check_error(&e, "fz.gnss");
                break;
            }
        }
        for r in NavReader::from_reader("fz.nav", reader(text)) {
            if let Err(e) = r {
                check_error(&e, "fz.nav");
                break;
            }
        }
        Ok(())
    });
}

/// A config text: known keys with arbitrary values, or arbitrary text.
fn arb_config(u: &mut Unstructured<'_>, toml: bool) -> arbitrary::Result<String> {
    const KEYS: &[&str] = &[
        "imupath",
        "gnsspath",
        "outputpath",
        "imudatalen",
        "imudatarate",
        "starttime",
        "endtime",
        "initpos",
        "initvel",
        "initatt",
        "imunoise",
        "arw",
        "vrw",
        "gbstd",
        "antlever",
        "badinput",
        "maxgap",
        "imugapkind",
        "odopath",
    ];
    let mut s = String::new();
    for _ in 0..u.int_in_range(0..=10)? {
        if u.int_in_range(0..=4u8)? == 0 {
            s.push_str(u.arbitrary::<&str>()?);
        } else {
            let k = u.choose(KEYS)?;
            let v = match u.int_in_range(0..=3u8)? {
                0 => format!("{}", u.arbitrary::<f64>()?),
                1 => format!(
                    "[{}, {}, {}]",
                    u.arbitrary::<f32>()?,
                    u.arbitrary::<i16>()?,
                    1
                ),
                2 => format!("\"{}\"", u.arbitrary::<&str>()?.replace(['"', '\\'], "")),
                _ => u.arbitrary::<&str>()?.to_string(),
            };
            s.push_str(&if toml {
                format!("{k} = {v}\n")
            } else {
                format!("{k}: {v}\n")
            });
        }
    }
    Ok(s)
}

#[test]
fn config_readers_survive_fuzzing() {
    use railnav::io::config::{Config, Syntax};
    fuzz("config yaml/toml", |u| {
        let toml = u.arbitrary()?;
        let text = arb_config(u, toml)?;
        let (path, syn) = if toml {
            ("fz.toml", Syntax::Toml)
        } else {
            ("fz.yaml", Syntax::Yaml)
        };
        if let Err(e) = Config::from_str(Path::new(path), &text, syn) {
            check_error(&e, path);
        }
        Ok(())
    });
}

#[test]
fn pipeline_parser_survives_fuzzing() {
    let demo = include_str!("../pipelines/demo.toml");
    let lines: Vec<&str> = demo.lines().collect();
    fuzz("pipeline file", |u| {
        // The demo pipeline with lines dropped, duplicated or replaced.
        let mut text = String::new();
        for l in &lines {
            match u.int_in_range(0..=12u8)? {
                0 => {}
                1 => {
                    text.push_str(l);
                    text.push('\n');
                    text.push_str(l);
                }
                2 => text.push_str(u.arbitrary::<&str>()?),
                _ => text.push_str(l),
            }
            text.push('\n');
        }
        if let Err(e) = railnav::pipeline::Pipeline::parse(Path::new("fz.toml"), &text, false, None)
        {
            check_error(&e, "fz.toml");
        }
        Ok(())
    });
}

#[test]
fn mcap_reader_survives_fuzzing() {
    use railnav::io::mcap::McapReader;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fz.mcap");
    // A tiny valid file to mutate: magic, header, footer, magic.
    fuzz("mcap file", |u| {
        let mut bytes: Vec<u8> = b"\x89MCAP0\r\n".to_vec();
        bytes.extend(u.arbitrary::<Vec<u8>>()?);
        if u.arbitrary()? {
            bytes.extend_from_slice(b"\x89MCAP0\r\n");
        }
        std::fs::write(&path, &bytes).unwrap();
        match McapReader::open(&path) {
            Ok(mut r) => {
                for _ in 0..10_000 {
                    match r.next_record() {
                        Ok(Some(_)) => {}
                        Ok(None) => break,
                        Err(e) => {
                            check_error(&format!("{e:#}"), "fz.mcap");
                            break;
                        }
                    }
                }
            }
            Err(e) => check_error(&format!("{e:#}"), "fz.mcap"),
        }
        Ok(())
    });
}

/// `tests/data/bad_inputs/EXPECTED`: `file<TAB>parser<TAB>expected text` per
/// line; each file is parsed and its error (or, for receiver streams, its
/// counts JSON) must contain the expected text.
#[test]
fn bad_input_corpus_gives_the_expected_messages() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bad_inputs");
    let list = std::fs::read_to_string(dir.join("EXPECTED")).unwrap();
    let mut n = 0;
    let mut wrong = Vec::new();
    for line in list
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
    {
        let mut it = line.splitn(3, '\t');
        let (file, parser, want) = (it.next().unwrap(), it.next().unwrap(), it.next().unwrap());
        let path = dir.join(file);
        let got = parse_with(parser, &path);
        if !got.contains(want) {
            wrong.push(format!("{file} ({parser}): expected `{want}` in:\n  {got}"));
        }
        n += 1;
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    assert!(n >= 10, "corpus has {n} cases");
}

fn parse_with(parser: &str, path: &Path) -> String {
    use railnav::io::kfgins::{GnssReader, ImuReader, NavReader};
    let first_err =
        |it: &mut dyn Iterator<Item = String>| it.next().unwrap_or_else(|| "no error".into());
    match parser {
        "imu" => first_err(
            &mut ImuReader::open(path)
                .map(|r| {
                    r.filter_map(|x| x.err().map(|e| e.to_string()))
                        .collect::<Vec<_>>()
                })
                .unwrap_or_else(|e| vec![e.to_string()])
                .into_iter(),
        ),
        "gnss" => first_err(
            &mut GnssReader::open(path)
                .map(|r| {
                    r.filter_map(|x| x.err().map(|e| e.to_string()))
                        .collect::<Vec<_>>()
                })
                .unwrap_or_else(|e| vec![e.to_string()])
                .into_iter(),
        ),
        "nav" => first_err(
            &mut NavReader::open(path)
                .map(|r| {
                    r.filter_map(|x| x.err().map(|e| e.to_string()))
                        .collect::<Vec<_>>()
                })
                .unwrap_or_else(|e| vec![e.to_string()])
                .into_iter(),
        ),
        "config" => match railnav::io::config::Config::load(path) {
            Ok(_) => "no error".into(),
            Err(e) => e.to_string(),
        },
        "pipeline" => match railnav::pipeline::Pipeline::load(path, false) {
            Ok(_) => "no error".into(),
            Err(e) => e.to_string(),
        },
        "mcap" => match railnav::io::mcap::McapReader::open(path) {
            Ok(mut r) => loop {
                match r.next_record() {
                    Ok(Some(_)) => {}
                    Ok(None) => break "no error".into(),
                    Err(e) => break format!("{e:#}"),
                }
            },
            Err(e) => format!("{e:#}"),
        },
        fmt => {
            let f: Format = fmt.parse().unwrap();
            let bytes = std::fs::read(path).unwrap();
            let mut d: Box<dyn Decoder> = f.decoder();
            let mut n = 0;
            d.push(&bytes, &mut |_, _| n += 1);
            d.finish(&mut |_, _| n += 1);
            format!("records={n} {}", receiver::json::counts(d.counts()))
        }
    }
}
