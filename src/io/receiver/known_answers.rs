//! Known-answer frames: UBX and NMEA made by pyubx2 / pynmeagps (independent
//! encoders), NovAtel ASCII logs from the OEM7 log reference, decoded here.

use super::*;

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// Decode `bytes` in one push and at end of stream.
pub(super) fn decode(f: Format, bytes: &[u8]) -> (Vec<Record>, Counts) {
    let mut d = f.decoder();
    let mut out = Vec::new();
    d.push(bytes, &mut |r, _| out.push(*r));
    d.finish(&mut |r, _| out.push(*r));
    (out, *d.counts())
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

// pyubx2 1.4.0: UBXMessage('NAV','NAV-PVT', GET, iTOW=388818250, 2024-12-19
// 12:00:00 UTC, nano=250000000, fixType=3, gnssFixOk=1, carrSoln=2, numSV=17,
// lon=-114.0306787, lat=51.1504371, height=1080358, hMSL=1097358, hAcc=14,
// vAcc=21, velN=1234, velE=-567, velD=89, sAcc=35, ...)
const NAV_PVT: &str = "b56201075c004ae52c17e8070c130c0000073200000080b2e60e038100119d4c08bcf3ef7c1e267c10008ebe10000e00000015000000d2040000c9fdffff590000004e0500009482fe01230000003f420f0078000000000000000000000000000000c451";
const NAV_COV: &str = "b562013640004ae52c1700010100000000000000000017b7d13917b7d1b8acc5a737faed6b3a0000000017b7d13a17b7d138000000000000000017b751390000000052499d396eb5";
// TIM-TP towMS=388819000, towSubMS=0.5 (2³¹ · 2⁻³² ms), qErr=-1234 ps, week 2345.
const TIM_TP: &str = "b5620d01100038e82c17000000802efbffff290902005c67";
// ESF-RAW / ESF-MEAS with gyro x,y,z = -4096, 123, -8388608 and accel x,y,z =
// -1024, 5000, 10045 (I24 counts), time tags 123456 / 777.
const ESF_RAW: &str = "b562100334000000000000f0ff0e40e201007b00000d40e201000000800540e2010000fcff1040e201008813001140e201003d27001240e201005022";
const ESF_MEAS: &str =
    "b56210022000090300000030000000f0ff0e7b00000d0000800500fcff10881300113d270012a59c";

#[test]
fn ubx_nav_pvt_decodes_to_the_fix_and_velocity_pyubx2_encoded() {
    let (r, c) = decode(Format::Ubx, &hex(NAV_PVT));
    assert!(c.clean() && c.decoded.get("NAV-PVT") == 1, "{c:?}");
    let [Record::Fix(f), Record::Vel(v)] = r[..] else {
        panic!("{r:?}")
    };
    // 2024-12-19 12:00:00.25 UTC + 18 s = Thursday 12:00:18.25 GPS, week 2345.
    assert_eq!((f.time.week, f.time.tow_s), (2345, 388_818.25));
    assert!(close(f.lat_deg, 51.150_437_1, 1e-12) && close(f.lon_deg, -114.030_678_7, 1e-12));
    assert!(close(f.height_m, 1080.358, 1e-9) && close(f.undulation_m, -17.0, 1e-9));
    let s = f.sigma_neu_m.unwrap();
    assert!(close(s[0], 0.014 / 2f64.sqrt(), 1e-12) && close(s[2], 0.021, 1e-12));
    assert_eq!((f.quality, f.num_sv), (FixQuality::RtkFixed, 17));
    assert_eq!(v.time, f.time);
    for (a, b) in v.vel_ned_m_s.iter().zip([1.234, -0.567, 0.089]) {
        assert!(close(*a, b, 1e-12));
    }
    assert!(v.has_vertical && close(v.sigma_m_s.unwrap(), 0.035, 1e-12));
}

#[test]
fn ubx_nav_cov_and_tim_tp_decode_to_pyubx2_values() {
    let bytes = [hex(NAV_PVT), hex(NAV_COV), hex(TIM_TP)].concat();
    let (r, c) = decode(Format::Ubx, &bytes);
    assert!(c.clean(), "{c:?}");
    let Record::Cov(cov) = r[2] else {
        panic!("{r:?}")
    };
    assert_eq!((cov.time.week, cov.time.tow_s), (2345, 388_818.25));
    let p = cov.pos_ned_m2.unwrap();
    let want = [0.0004, -0.0001, 0.00002, 0.0009, 0.0, 0.0016];
    for (a, b) in p.iter().zip(want) {
        assert!(close(*a, b, 1e-10), "{p:?}"); // f32 on the wire
    }
    assert!(close(cov.vel_ned_m2_s2.unwrap()[5], 3e-4, 1e-10));
    let Record::Time(e) = r[3] else {
        panic!("{r:?}")
    };
    assert_eq!((e.kind, e.time.week), (TimeEventKind::TimePulse, 2345));
    assert!(close(e.time.tow_s, 388_819.000_5, 1e-9));
    assert!(close(e.quant_err_s.unwrap(), -1.234e-9, 1e-18));
}

fn check_esf_sample(r: &Record, ticks: u32) {
    let Record::Imu(i) = r else { panic!("{r:?}") };
    assert_eq!(i.sensor_time.unwrap().ticks, ticks);
    let ImuData::Rates {
        gyro_rad_s,
        accel_m_s2,
    } = i.data
    else {
        panic!()
    };
    let g = gyro_rad_s.map(f64::to_degrees);
    assert!(close(g[0], -1.0, 1e-12) && close(g[1], 123.0 / 4096.0, 1e-12));
    assert!(close(g[2], -2048.0, 1e-9));
    assert!(close(accel_m_s2[0], -1.0, 1e-15) && close(accel_m_s2[2], 10045.0 / 1024.0, 1e-12));
}

#[test]
fn ubx_esf_raw_and_esf_meas_decode_to_scaled_rates() {
    let (r, c) = decode(Format::Ubx, &hex(ESF_RAW));
    assert!(c.clean() && r.len() == 1, "{c:?}");
    check_esf_sample(&r[0], 123_456);
    let (r, c) = decode(Format::Ubx, &hex(ESF_MEAS));
    assert!(c.clean() && r.len() == 1, "{c:?}");
    check_esf_sample(&r[0], 777);
}

#[test]
fn esf_blocks_are_i24_twos_complement() {
    // -4096 as I24 is 0xFFF000; the ublox crate's ESF-MEAS iterator reads
    // bit 23 as a direction flag and does not give -4096: the reason the ESF
    // blocks are decoded in ubx.rs.
    assert_eq!(ubx::i24(0x0EFF_F000), -4096);
    assert_eq!(ubx::i24(0x0580_0000), -8_388_608);
    assert_eq!(ubx::i24(0x0D7F_FFFF), 8_388_607);
    let frame = hex(ESF_MEAS);
    let payload = &frame[6..frame.len() - 2];
    use ublox::UbxProtocol;
    let Ok(ublox::proto27::PacketRef::EsfMeas(p)) =
        ublox::proto27::Proto27::match_packet(0x10, 0x02, payload)
    else {
        panic!("crate did not parse ESF-MEAS")
    };
    let first = p.data().next().unwrap();
    assert_ne!(first.data_field, -4096, "the crate now decodes I24: use it");
}

#[test]
fn ubx_resyncs_after_garbage_and_counts_bad_checksums_and_unknown_types() {
    let good = hex(TIM_TP);
    let mut bad = good.clone();
    bad[10] ^= 0x55; // payload byte: checksum fails
                     // MON-VER-like frame of an unknown type, valid checksum.
    let mut unknown = Vec::new();
    ubx::write_frame(&mut unknown, 0x0A, 0x04, &[1, 2, 3]);
    let bytes = [
        b"garbage\xB5 more".to_vec(),
        good.clone(),
        bad,
        unknown,
        vec![0xB5, 0x62, 0x01],
        good.clone(),
    ]
    .concat();
    let (r, c) = decode(Format::Ubx, &bytes);
    assert_eq!(r.len(), 2);
    assert_eq!(c.bad_checksum, 1);
    assert_eq!(c.unknown.get("0x0A-0x04"), 1);
    assert_eq!(c.decoded.get("TIM-TP"), 2);
    assert_eq!(c.resyncs, 3, "{c:?}"); // the garbage, the bad frame, the cut header
    assert_eq!(c.bytes, bytes.len() as u64);
    assert_eq!(c.bytes, c.frame_bytes + c.skipped_bytes);
    // Byte by byte gives the same.
    let mut d = Format::Ubx.decoder();
    let mut n = 0;
    for b in &bytes {
        d.push(std::slice::from_ref(b), &mut |_, _| n += 1);
    }
    d.finish(&mut |_, _| n += 1);
    assert_eq!((n, *d.counts()), (2, c));
}

// pynmeagps 1.1.8 sentences.
const ZDA: &str = "$GNZDA,120000.25,19,12,2024,00,00*73\r\n";
const GGA: &str =
    "$GNGGA,120000.25,5109.02623,N,11401.84072,W,4,17,0.9,1097.358,M,-17.0,M,,*70\r\n";
const GST: &str = "$GNGST,120000.25,0.02,0.015,0.01,0.0,0.012,0.011,0.025*4E\r\n";
const RMC: &str = "$GNRMC,120000.25,A,5109.02623,N,11401.84072,W,2.5,45.0,191224,,,R,*56\r\n";
const VTG: &str = "$GNVTG,45.0,T,,M,2.5,N,4.63,K,R*07\r\n";

#[test]
fn nmea_zda_gga_gst_decode_to_a_dated_fix_with_sigma() {
    let text = [ZDA, GGA, GST].concat();
    let (r, c) = decode(Format::Nmea, text.as_bytes());
    assert!(c.clean(), "{c:?}");
    let [Record::Time(z), Record::Fix(f)] = r[..] else {
        panic!("{r:?}")
    };
    assert_eq!(
        (z.kind, z.leap_s, z.time.tow_s),
        (TimeEventKind::UtcTime, 18, 388_818.25)
    );
    assert_eq!((f.time.week, f.time.tow_s), (2345, 388_818.25));
    assert!(close(f.lat_deg, 51.0 + 9.026_23 / 60.0, 1e-12));
    assert!(close(f.lon_deg, -(114.0 + 1.840_72 / 60.0), 1e-12));
    // GGA altitude is an f32 in the nmea crate.
    assert!(close(f.height_m, 1097.358 - 17.0, 1e-4) && close(f.undulation_m, -17.0, 1e-6));
    assert_eq!((f.quality, f.num_sv), (FixQuality::RtkFixed, 17));
    let s = f.sigma_neu_m.unwrap();
    assert!(close(s[0], 0.012, 1e-7) && close(s[1], 0.011, 1e-7) && close(s[2], 0.025, 1e-7));
}

#[test]
fn nmea_rmc_and_vtg_decode_to_horizontal_velocity() {
    let text = [RMC, VTG].concat();
    let (r, c) = decode(Format::Nmea, text.as_bytes());
    assert!(c.clean(), "{c:?}");
    assert_eq!(r.len(), 2, "{r:?}");
    let v_ms = 2.5 * 1852.0 / 3600.0;
    for rec in &r {
        let Record::Vel(v) = rec else { panic!("{r:?}") };
        assert!(!v.has_vertical && v.time.tow_s == 388_818.25);
        assert!(close(v.vel_ned_m_s[0], v_ms / 2f64.sqrt(), 1e-6));
        assert!(close(v.vel_ned_m_s[1], v_ms / 2f64.sqrt(), 1e-6));
    }
}

#[test]
fn nmea_counts_bad_checksums_unknown_sentences_and_undated_fixes() {
    let bad_gga = GGA.replace("*70", "*71");
    let body = "GPGSV,1,1,01,05,40,083,46";
    let gsv = format!("${body}*{:02X}\r\n", nmea::xor_checksum(body.as_bytes()));
    let text = format!("{GGA}noise{bad_gga}{gsv}{ZDA}{GGA}$GNGGA,1200");
    let (r, c) = decode(Format::Nmea, text.as_bytes());
    assert_eq!(c.bad_checksum, 1, "{c:?}");
    assert_eq!(c.unknown.get("GPGSV"), 1, "{c:?}");
    assert_eq!(c.no_record, 1, "the GGA before any date");
    assert_eq!(c.truncated, 1, "the cut last sentence");
    assert!(c.resyncs >= 1 && c.skipped_bytes >= 5);
    assert_eq!(r.iter().filter(|r| matches!(r, Record::Fix(_))).count(), 1);
}

// OEM7 Commands and Logs Reference, example logs.
const RAWIMUSXA: &str = "%RAWIMUSXA,2209,491674.014;04,41,2209,491674.013699,ea59fe00,329308016,-2706935,4508389,196192,417138,-1000837*038422a7\r\n";
const RAWIMUXA: &str = "#RAWIMUXA,USB1,0,64.5,FINESTEERING,2209,491740.110,02000020,0dc5,16809;04,41,2209,491740.109817,ea57fe00,329394068,-2396829,4481425,321199,257329,-936077*cf9c035d\r\n";
const BESTGNSSPOSA: &str = "#BESTGNSSPOSA,USB1,0,65.0,FINESTEERING,2209,487877.000,02000020,c292,16809;SOL_COMPUTED,PPP,51.15043712234,-114.03067870773,1097.3556,-17.0001,WGS84,0.0176,0.0123,0.0317,\"TSTR\",17.000,0.000,42,38,38,37,00,00,3f,37*5fea7d4b\r\n";
const BESTVELA: &str = "#BESTVELA,COM1,0,46.0,FINESTEERING,1642,160721.000,00000020,827b,6302;SOL_COMPUTED,DOPPLER_VELOCITY,0.150,0.000,0.0161,189.304443,-0.0042,0.0*976f0082\r\n";

#[test]
fn novatel_rawimusx_example_scales_epson_g320_counts_to_increments() {
    let (r, c) = decode(Format::Novatel, [RAWIMUSXA, RAWIMUXA].concat().as_bytes());
    assert!(c.clean() && r.len() == 2, "{c:?} {r:?}");
    let Record::Imu(i) = r[0] else { panic!() };
    assert_eq!(i.imu_type, 41);
    assert_eq!(i.status, 0xea59_fe00);
    let g = i.gps_time.unwrap();
    assert_eq!((g.week, g.tow_s), (2209, 491_674.013_699));
    let ImuData::Increments {
        dtheta_rad,
        dvel_m_s,
    } = i.data
    else {
        panic!()
    };
    // EG320N at 125 Hz: 0.2 mg/2¹⁶ and 0.008 °/s/2¹⁶ per LSB, over 1/125 s.
    let acc = 0.2 / 65536.0 * 9.80665e-3 / 125.0;
    let gyro = (0.008 / 65536.0f64).to_radians() / 125.0;
    assert!(close(dvel_m_s[2], 329_308_016.0 * acc, 1e-15));
    assert!(
        close(dvel_m_s[1], 2_706_935.0 * acc, 1e-15),
        "−Y field negated"
    );
    assert!(close(dvel_m_s[0], 4_508_389.0 * acc, 1e-15));
    assert!(close(dtheta_rad[2], 196_192.0 * gyro, 1e-18));
    assert!(close(dtheta_rad[1], -417_138.0 * gyro, 1e-18));
    assert!(close(dtheta_rad[0], -1_000_837.0 * gyro, 1e-18));
    // Gravity: about 9.85 m/s² on z (the unit sat level).
    assert!(close(dvel_m_s[2] * 125.0, 9.85, 0.05));
}

#[test]
fn novatel_bestpos_and_bestvel_examples_decode() {
    let (r, c) = decode(
        Format::Novatel,
        [BESTGNSSPOSA, BESTVELA].concat().as_bytes(),
    );
    assert!(c.clean() && r.len() == 2, "{c:?} {r:?}");
    let Record::Fix(f) = r[0] else { panic!() };
    assert_eq!((f.time.week, f.time.tow_s), (2209, 487_877.0));
    assert!(close(f.lat_deg, 51.150_437_122_34, 1e-14));
    assert!(close(f.lon_deg, -114.030_678_707_73, 1e-14));
    assert!(close(f.height_m, 1097.3556 - 17.0001, 1e-5));
    let s = f.sigma_neu_m.unwrap();
    assert!(close(s[0], 0.0176, 1e-7) && close(s[2], 0.0317, 1e-7));
    assert_eq!((f.quality, f.num_sv), (FixQuality::Dgnss, 38));
    let Record::Vel(v) = r[1] else { panic!() };
    assert!(
        close(v.time.tow_s, 160_720.85, 1e-6),
        "header time − latency"
    );
    let trk = 189.304_443f64.to_radians();
    assert!(close(v.vel_ned_m_s[0], 0.0161 * trk.cos(), 1e-12));
    assert!(close(v.vel_ned_m_s[1], 0.0161 * trk.sin(), 1e-12));
    assert!(close(v.vel_ned_m_s[2], 0.0042, 1e-12));
}

#[test]
fn novatel_counts_bad_crc_unknown_logs_and_resyncs_in_mixed_streams() {
    let bad = RAWIMUSXA.replace("*038422a7", "*038422a8");
    let unknown = "%INSPVASA,2209,490712.000;2209,490712.000000000,51.15043713712,-114.03067872932,1080.3580,0.0014,-0.0007,0.0015,-0.293782412,0.302470613,157.989827209,INS_SOLUTION_GOOD*a87ab88b\r\n";
    let mut bin = Vec::new();
    let mut e = novatel::NovatelEncoder::default();
    let fix = FixRecord {
        time: GpsTime {
            week: 2209,
            tow_s: 1.5,
        },
        lat_deg: 1.0,
        lon_deg: 2.0,
        height_m: 3.0,
        undulation_m: 0.0,
        sigma_neu_m: Some([0.5, 0.25, 0.125]), // exact in f32
        quality: FixQuality::RtkFixed,
        num_sv: 9,
    };
    e.encode(&Record::Fix(fix), &mut bin).unwrap();
    let mut bin_bad = bin.clone();
    bin_bad[40] ^= 1;
    let bytes = [
        b"\xAA\x44junk".to_vec(),
        bin.clone(),
        bad.into_bytes(),
        unknown.as_bytes().to_vec(),
        bin_bad,
        RAWIMUSXA.as_bytes().to_vec(),
        bin,
    ]
    .concat();
    let (r, c) = decode(Format::Novatel, &bytes);
    assert_eq!(r.len(), 3, "{r:?}");
    assert_eq!(c.bad_checksum, 2, "{c:?}");
    assert_eq!(c.unknown.get("INSPVAS"), 1, "{c:?}");
    assert_eq!(c.decoded.get("BESTPOS"), 2);
    assert_eq!(c.decoded.get("RAWIMUSX"), 1);
    assert_eq!(c.resyncs, 3);
    assert_eq!(c.bytes, c.frame_bytes + c.skipped_bytes);
    let Record::Fix(f) = r[0] else { panic!() };
    assert_eq!(f, fix);
}
