//! The C header `include/railnav_channels.h` matches `src/msg/mod.rs` byte for
//! byte: every struct's size, every field's offset and size, the type-name
//! strings iceoryx2 checks at open, and the flag / kind / code constants.
//!
//! A small C program is generated from the table below, compiled with `cc`
//! (`-Wpadded -Werror`: implicit padding in C is an error too) and run; its
//! output is compared line by line with the same facts computed in Rust.
//! The table itself is checked against the field list parsed from
//! `src/msg/mod.rs`, so a field added in Rust but not here fails the test.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

use iceoryx2::prelude::ZeroCopySend;
use railnav::msg::*;

fn field_size<F>(_: *const F) -> usize {
    core::mem::size_of::<F>()
}

macro_rules! field_size {
    ($t:ty, $f:ident) => {{
        let u = core::mem::MaybeUninit::<$t>::uninit();
        let p = u.as_ptr();
        // SAFETY: addr_of! on a field of an uninitialised value creates no reference.
        field_size(unsafe { core::ptr::addr_of!((*p).$f) })
    }};
}

struct Table {
    /// (rust name, c name, c type-name macro or "")
    structs: Vec<(&'static str, &'static str, &'static str)>,
    /// rust struct name -> field names in declaration order
    fields: BTreeMap<&'static str, Vec<&'static str>>,
    rust_lines: Vec<String>,
    c_body: String,
}

macro_rules! table {
    ($( $rust:ident => $c:literal, $tn:literal, [ $($f:ident),* $(,)? ] );* $(;)?) => {{
        let mut t = Table { structs: vec![], fields: BTreeMap::new(), rust_lines: vec![], c_body: String::new() };
        $(
            t.structs.push((stringify!($rust), $c, $tn));
            t.fields.insert(stringify!($rust), vec![$(stringify!($f)),*]);
            t.rust_lines.push(format!("size {} {}", $c, core::mem::size_of::<$rust>()));
            t.rust_lines.push(format!("align {} {}", $c, core::mem::align_of::<$rust>()));
            writeln!(t.c_body, "  printf(\"size %s %zu\\n\", \"{0}\", sizeof({0}));", $c).unwrap();
            writeln!(t.c_body, "  printf(\"align %s %zu\\n\", \"{0}\", _Alignof({0}));", $c).unwrap();
            $(
                t.rust_lines.push(format!(
                    "field {} {} {} {}",
                    $c,
                    stringify!($f),
                    core::mem::offset_of!($rust, $f),
                    field_size!($rust, $f)
                ));
                writeln!(
                    t.c_body,
                    "  printf(\"field %s %s %zu %zu\\n\", \"{0}\", \"{1}\", offsetof({0}, {1}), sizeof((({0} *)0)->{1}));",
                    $c, stringify!($f)
                ).unwrap();
            )*
            if !$tn.is_empty() {
                // SAFETY: type_name() only returns the static name.
                let name = unsafe { <$rust as ZeroCopySend>::type_name() };
                t.rust_lines.push(format!("type_name {} {}", $c, name));
                writeln!(t.c_body, "  printf(\"type_name %s %s\\n\", \"{}\", {});", $c, $tn).unwrap();
            }
        )*
        t
    }};
}

fn table() -> Table {
    table! {
        Header => "railnav_header_t", "", [seq, t_s, flags, layout, kind, sync];
        ImuSample => "railnav_imu_sample_t", "RAILNAV_TYPE_NAME_IMU",
            [header, dtheta_rad, dvel_mps, dt_s, status, _pad];
        GnssFix => "railnav_gnss_fix_t", "RAILNAV_TYPE_NAME_GNSS",
            [header, lat_rad, lon_rad, h_m, pos_std_ned_m, vel_ned_mps, vel_std_ned_mps,
             has_vel, quality, n_sats, _pad];
        OdoSample => "railnav_odo_sample_t", "RAILNAV_TYPE_NAME_ODO",
            [header, ddist_m, dt_s, speed_mps, status, _pad];
        NavState => "railnav_nav_state_t", "RAILNAV_TYPE_NAME_NAV",
            [header, lat_rad, lon_rad, h_m, vel_ned_mps, att_rpy_rad, q_nb, pos_std_ned_m,
             vel_std_ned_mps, att_std_rad, omega_ib_b_radps, f_b_mps2, dist_m, status, _pad];
        FilterEpoch => "railnav_filter_epoch_t", "RAILNAV_TYPE_NAME_FILTER_EPOCH",
            [header, dt_s, lat_rad, lon_rad, h_m, vel_ned_mps, q_nb, gyro_bias_radps,
             acc_bias_mps2, gyro_scale, acc_scale, x_minus, x_plus, dx_fed_back, p_minus,
             p_plus, phi, dist_m, status, _pad];
        Correction => "railnav_correction_t", "RAILNAV_TYPE_NAME_CORRECTION",
            [header, slot, t_apply_s, dx];
        SmoothedState => "railnav_smoothed_state_t", "RAILNAV_TYPE_NAME_SMOOTHED",
            [nav, lag_s, gyro_bias_radps, acc_bias_mps2];
        AccuracyReport => "railnav_accuracy_report_t", "RAILNAV_TYPE_NAME_ACCURACY",
            [header, chainage_start_m, chainage_end_m, scales_m, sigma1_m, adev_m, rms_m,
             sigma1_limit_m, adev_limit_m, n_points, with_reference, exceed_mask, _pad];
        IrregularityEvent => "railnav_irregularity_event_t", "RAILNAV_TYPE_NAME_IRREGULARITY",
            [header, chainage_m, lat_rad, lon_rad, h_m, value_m, limit_m, indicator, channel, _pad];
        Health => "railnav_health_t", "RAILNAV_TYPE_NAME_HEALTH",
            [header, stage, pid, state, n_inputs, n_outputs, _pad, received, gap_msgs,
             published, undelivered, rejected, restarts, _pad2];
    }
}

/// (C macro, Rust value) for every constant the header mirrors.
fn constants() -> Vec<(&'static str, u64)> {
    let mut v: Vec<(&'static str, u64)> = vec![
        ("RAILNAV_LAYOUT_VERSION", LAYOUT_VERSION as u64),
        ("RAILNAV_N_STATES", N_STATES as u64),
        ("RAILNAV_N_STATES_SQ", N_STATES_SQ as u64),
        ("RAILNAV_N_SCALES", N_SCALES as u64),
        ("RAILNAV_MAX_PORTS", MAX_PORTS as u64),
        ("RAILNAV_FLAG_END_OF_STREAM", flags::END_OF_STREAM as u64),
        ("RAILNAV_FLAG_AFTER_GAP", flags::AFTER_GAP as u64),
        ("RAILNAV_FLAG_INVALID", flags::INVALID as u64),
        ("RAILNAV_FLAG_RESTARTED", flags::RESTARTED as u64),
        ("RAILNAV_GNSS_QUALITY_NONE", gnss_quality::NONE as u64),
        ("RAILNAV_GNSS_QUALITY_SINGLE", gnss_quality::SINGLE as u64),
        ("RAILNAV_GNSS_QUALITY_DGPS", gnss_quality::DGPS as u64),
        (
            "RAILNAV_GNSS_QUALITY_RTK_FIXED",
            gnss_quality::RTK_FIXED as u64,
        ),
        (
            "RAILNAV_GNSS_QUALITY_RTK_FLOAT",
            gnss_quality::RTK_FLOAT as u64,
        ),
        ("RAILNAV_NAV_ALIGNED", nav_status::ALIGNED as u64),
        ("RAILNAV_NAV_GNSS_UPDATED", nav_status::GNSS_UPDATED as u64),
        ("RAILNAV_NAV_NHC_UPDATED", nav_status::NHC_UPDATED as u64),
        ("RAILNAV_NAV_ODO_UPDATED", nav_status::ODO_UPDATED as u64),
        ("RAILNAV_NAV_ZUPT_UPDATED", nav_status::ZUPT_UPDATED as u64),
        ("RAILNAV_NAV_CORRECTED", nav_status::CORRECTED as u64),
        ("RAILNAV_NAV_SMOOTHED", nav_status::SMOOTHED as u64),
        (
            "RAILNAV_NAV_PLAY_CONSIDER",
            nav_status::PLAY_CONSIDER as u64,
        ),
        ("RAILNAV_AXIS_ALONG", axis::ALONG as u64),
        ("RAILNAV_AXIS_LATERAL", axis::LATERAL as u64),
        ("RAILNAV_AXIS_VERTICAL", axis::VERTICAL as u64),
        (
            "RAILNAV_INDICATOR_SHORTWAVE_30M",
            indicator::SHORTWAVE_30M as u64,
        ),
        (
            "RAILNAV_INDICATOR_LONGWAVE_300M",
            indicator::LONGWAVE_300M as u64,
        ),
        (
            "RAILNAV_INDICATOR_MIDCHORD_10M",
            indicator::MIDCHORD_10M as u64,
        ),
        ("RAILNAV_IRR_CHANNEL_VERTICAL", irr_channel::VERTICAL as u64),
        ("RAILNAV_IRR_CHANNEL_LATERAL", irr_channel::LATERAL as u64),
        ("RAILNAV_STAGE_STARTING", stage_state::STARTING as u64),
        ("RAILNAV_STAGE_READY", stage_state::READY as u64),
        ("RAILNAV_STAGE_RUNNING", stage_state::RUNNING as u64),
        ("RAILNAV_STAGE_DRAINING", stage_state::DRAINING as u64),
        ("RAILNAV_STAGE_FINISHED", stage_state::FINISHED as u64),
        ("RAILNAV_STAGE_FAILED", stage_state::FAILED as u64),
    ];
    let kinds = [
        ("RAILNAV_KIND_IMU", MsgKind::Imu),
        ("RAILNAV_KIND_GNSS", MsgKind::Gnss),
        ("RAILNAV_KIND_ODO", MsgKind::Odo),
        ("RAILNAV_KIND_NAV", MsgKind::Nav),
        ("RAILNAV_KIND_FILTER_EPOCH", MsgKind::FilterEpoch),
        ("RAILNAV_KIND_CORRECTION", MsgKind::Correction),
        ("RAILNAV_KIND_SMOOTHED", MsgKind::Smoothed),
        ("RAILNAV_KIND_ACCURACY", MsgKind::Accuracy),
        ("RAILNAV_KIND_IRREGULARITY", MsgKind::Irregularity),
        ("RAILNAV_KIND_HEALTH", MsgKind::Health),
    ];
    assert_eq!(
        kinds.len(),
        MsgKind::ALL.len(),
        "every MsgKind has a C constant"
    );
    for (name, k) in kinds {
        v.push((name, k as u16 as u64));
    }
    v
}

fn header_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("include/railnav_channels.h")
}

/// Runs the generated C program and returns its output lines.
fn c_lines(t: &Table, consts: &[(&str, u64)]) -> Vec<String> {
    let dir = tempfile::tempdir().expect("tempdir");
    let src = dir.path().join("layout.c");
    let exe = dir.path().join("layout");
    let mut prog = String::new();
    prog.push_str("#include <stddef.h>\n#include <stdio.h>\n#include \"railnav_channels.h\"\nint main(void) {\n");
    prog.push_str(&t.c_body);
    for (name, _) in consts {
        writeln!(
            prog,
            "  printf(\"const %s %llu\\n\", \"{0}\", (unsigned long long)({0}));",
            name
        )
        .unwrap();
    }
    prog.push_str("  return 0;\n}\n");
    std::fs::write(&src, prog).expect("write layout.c");
    let include = header_path().parent().unwrap().to_path_buf();
    let out = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Wpadded", "-Werror", "-I"])
        .arg(&include)
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("run cc (a C compiler is required for this test)");
    assert!(
        out.status.success(),
        "cc failed on include/railnav_channels.h:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Command::new(&exe).output().expect("run layout program");
    assert!(run.status.success());
    String::from_utf8(run.stdout)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

#[test]
fn c_header_matches_rust_layout() {
    let t = table();
    let consts = constants();
    let mut rust = t.rust_lines.clone();
    for (name, v) in &consts {
        rust.push(format!("const {name} {v}"));
    }
    let c = c_lines(&t, &consts);
    let mismatches: Vec<String> = rust
        .iter()
        .zip(c.iter())
        .filter(|(r, c)| r != c)
        .map(|(r, c)| format!("  rust: {r}\n  C:    {c}"))
        .collect();
    assert_eq!(rust.len(), c.len(), "line counts differ");
    assert!(
        mismatches.is_empty(),
        "include/railnav_channels.h differs from src/msg/mod.rs:\n{}",
        mismatches.join("\n")
    );
    // A non-trivial number of facts were compared.
    assert!(rust.len() > 150, "{} facts", rust.len());
}

/// No implicit padding anywhere in Rust: fields are contiguous and fill the
/// struct exactly (so raw bytes are fully defined and MCAP bytes are stable).
#[test]
fn rust_structs_have_no_implicit_padding() {
    let t = table();
    let mut by_struct: BTreeMap<String, (usize, Vec<(usize, usize, String)>)> = BTreeMap::new();
    for line in &t.rust_lines {
        let w: Vec<&str> = line.split(' ').collect();
        match w[0] {
            "size" => by_struct.entry(w[1].into()).or_default().0 = w[2].parse().unwrap(),
            "field" => by_struct.entry(w[1].into()).or_default().1.push((
                w[3].parse().unwrap(),
                w[4].parse().unwrap(),
                w[2].into(),
            )),
            _ => {}
        }
    }
    for (name, (size, mut fields)) in by_struct {
        fields.sort();
        let mut end = 0;
        for (off, sz, f) in &fields {
            assert_eq!(*off, end, "{name}: implicit padding before field {f}");
            end = off + sz;
        }
        assert_eq!(end, size, "{name}: implicit tail padding");
    }
}

/// The table above lists every field of every message struct in src/msg/mod.rs.
#[test]
fn table_covers_every_field_of_src_msg() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/msg/mod.rs");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut parsed: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut current: Option<String> = None;
    for line in text.lines() {
        let l = line.trim();
        if let Some(rest) = l.strip_prefix("pub struct ") {
            let name = rest
                .split(|c: char| !c.is_alphanumeric() && c != '_')
                .next()
                .unwrap();
            current = Some(name.to_owned());
            parsed.entry(name.to_owned()).or_default();
            continue;
        }
        if l.starts_with('}') {
            current = None;
            continue;
        }
        if let (Some(s), Some(rest)) = (&current, l.strip_prefix("pub ")) {
            if let Some((field, _)) = rest.split_once(':') {
                parsed.get_mut(s).unwrap().push(field.trim().to_owned());
            }
        }
    }
    let t = table();
    let listed: BTreeMap<String, Vec<String>> = t
        .fields
        .iter()
        .map(|(k, v)| (k.to_string(), v.iter().map(|s| s.to_string()).collect()))
        .collect();
    assert_eq!(
        listed, parsed,
        "tests/channel_layout.rs table vs src/msg/mod.rs"
    );
    assert_eq!(
        t.structs.len(),
        MsgKind::ALL.len() + 1,
        "header + one struct per kind"
    );
}
