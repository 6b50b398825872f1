//! Bytes per second each receiver decoder sustains.
//!
//! For each format, encodes a survey-like stream (IMU at 200 Hz where the
//! format carries IMU, GNSS fix + velocity at 10 Hz; NovAtel binary and
//! ASCII separately), then decodes it in 64 KiB pushes, `--reps` times, and
//! prints the median and the worst run in MB/s and records/s.
//!
//!   cargo run --release --example bench_decoders -- --seconds 600 --reps 7

use railnav::io::receiver::{
    novatel::NovatelEncoder, Decoder, Encoder, FixQuality, FixRecord, Format, GpsTime, ImuData,
    ImuRecord, Record, SensorTime, VelRecord,
};
use std::time::Instant;

fn arg(name: &str, default: f64) -> f64 {
    let a: Vec<String> = std::env::args().collect();
    a.iter()
        .position(|x| x == name)
        .and_then(|i| a.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn stream(f: Format, enc: &mut dyn Encoder, seconds: f64) -> Vec<u8> {
    let mut out = Vec::new();
    let n = (seconds * 200.0) as u64;
    for k in 0..n {
        let t = GpsTime {
            week: 2345,
            tow_s: 388_800.0 + k as f64 * 0.005,
        };
        let s = (k as f64 * 0.01).sin();
        let data = if f == Format::Ubx {
            ImuData::Rates {
                gyro_rad_s: [0.01 * s, -0.02 * s, 0.1 * s],
                accel_m_s2: [0.3 * s, -0.1, 9.81],
            }
        } else {
            ImuData::Increments {
                dtheta_rad: [5e-5 * s, -1e-4 * s, 5e-4 * s],
                dvel_m_s: [1.5e-3 * s, -5e-4, 0.049],
            }
        };
        let imu = Record::Imu(ImuRecord {
            sensor_time: Some(SensorTime {
                ticks: (k * 5) as u32,
                tick_s: 1e-3,
            }),
            gps_time: Some(t),
            data,
            imu_type: 58,
            status: 0,
        });
        let _ = enc.encode(&imu, &mut out); // NMEA: no IMU
        if k % 20 == 0 {
            let v = Record::Vel(VelRecord {
                time: t,
                vel_ned_m_s: [10.0 * s, 2.0, 0.01],
                has_vertical: true,
                sigma_m_s: Some(0.03),
            });
            let fix = Record::Fix(FixRecord {
                time: t,
                lat_deg: 30.5 + 1e-6 * k as f64,
                lon_deg: 114.3 + 1e-6 * s,
                height_m: 20.0 + s,
                undulation_m: -12.0,
                sigma_neu_m: Some([0.01, 0.01, 0.02]),
                quality: FixQuality::RtkFixed,
                num_sv: 20,
            });
            enc.encode(&v, &mut out).unwrap();
            enc.encode(&fix, &mut out).unwrap();
        }
    }
    out
}

fn main() {
    let seconds = arg("--seconds", 600.0);
    let reps = arg("--reps", 7.0) as usize;
    println!("decoder          stream MB   median MB/s   worst MB/s   median Mrec/s  records");
    let cases: Vec<(&str, Format, Box<dyn Encoder>)> = vec![
        ("ubx", Format::Ubx, Format::Ubx.encoder()),
        ("nmea", Format::Nmea, Format::Nmea.encoder()),
        (
            "novatel binary",
            Format::Novatel,
            Box::new(NovatelEncoder::new(58, false).unwrap()),
        ),
        (
            "novatel ascii",
            Format::Novatel,
            Box::new(NovatelEncoder::new(58, true).unwrap()),
        ),
    ];
    for (name, f, mut enc) in cases {
        let bytes = stream(f, enc.as_mut(), seconds);
        let mut rates = Vec::new();
        let mut recs = 0;
        for _ in 0..reps {
            let mut d: Box<dyn Decoder> = f.decoder();
            let mut n = 0u64;
            let t0 = Instant::now();
            for chunk in bytes.chunks(64 * 1024) {
                d.push(chunk, &mut |_, _| n += 1);
            }
            d.finish(&mut |_, _| n += 1);
            let dt = t0.elapsed().as_secs_f64();
            assert!(d.counts().clean(), "{name}: {:?}", d.counts());
            recs = n;
            rates.push(bytes.len() as f64 / dt);
        }
        rates.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let med = rates[rates.len() / 2];
        println!(
            "{name:<16} {:>9.1}   {:>11.1}   {:>10.1}   {:>13.2}  {recs}",
            bytes.len() as f64 / 1e6,
            med / 1e6,
            rates[0] / 1e6,
            med / bytes.len() as f64 * recs as f64 / 1e6
        );
    }
}
