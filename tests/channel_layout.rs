//! The C header `include/railnav_channels.h` and the Python module
//! `tools/consumers/python/railnav_channels.py` match the Rust message contract
//! byte for byte. Both checks are driven by the message list (`MsgKind::ALL`)
//! and the field lists of `railnav::msg::fields`: for every kind, the size and
//! alignment of its struct, the offset, size and scalar type of every field of
//! its flattened field list (nested structs included: `nav.header.t_s`), its
//! type name and its kind id; plus the header struct and the flag / code
//! constants. A kind added to the list without a C struct, a C type-name macro,
//! a C kind constant, or a Python class fails these tests.
//!
//! C: a small program is generated, compiled with `cc` (`-Wpadded -Werror`:
//! implicit padding in C is an error too) and run. Python: a small script
//! walks the ctypes classes. Their output is compared line by line with the
//! same facts computed in Rust.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use railnav::msg::*;

/// One struct of the contract: the header, or the struct of a kind.
struct Layout {
    /// C typedef name: `railnav_imu_sample_t`.
    c_name: String,
    kind: Option<MsgKind>,
    size: usize,
    align: usize,
    fields: Vec<FieldDesc>,
}

/// `ImuSample` -> `imu_sample`.
fn snake(camel: &str) -> String {
    let mut out = String::new();
    for (i, ch) in camel.chars().enumerate() {
        if ch.is_ascii_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(ch.to_ascii_lowercase());
    }
    out
}

fn layouts() -> Vec<Layout> {
    let mut header = Vec::new();
    <Header as FieldLayout>::push_fields(&mut header, "", 0);
    let mut v = vec![Layout {
        c_name: "railnav_header_t".into(),
        kind: None,
        size: core::mem::size_of::<Header>(),
        align: core::mem::align_of::<Header>(),
        fields: header,
    }];
    for k in MsgKind::ALL {
        v.push(Layout {
            c_name: format!("railnav_{}_t", snake(k.struct_name())),
            kind: Some(k),
            size: k.size(),
            align: railnav::with_msg_type!(k, T => core::mem::align_of::<T>()),
            fields: k.fields(),
        });
    }
    v
}

/// The scalar type a field is stored as in C and ctypes (text is `uint8_t`).
fn storage_scalar(f: &FieldDesc) -> &'static str {
    match f.scalar {
        Scalar::Utf8 => Scalar::U8.name(),
        s => s.name(),
    }
}

/// The facts both Rust and C state about one struct.
fn rust_facts(l: &Layout) -> Vec<String> {
    let mut out = vec![
        format!("size {} {}", l.c_name, l.size),
        format!("align {} {}", l.c_name, l.align),
    ];
    for f in &l.fields {
        out.push(format!(
            "field {} {} {} {} {}",
            l.c_name,
            f.name,
            f.offset,
            f.size(),
            storage_scalar(f)
        ));
    }
    if let Some(k) = l.kind {
        out.push(format!("type_name {} {}", l.c_name, k.type_name()));
        out.push(format!("kind {} {}", l.c_name, k as u16));
    }
    out
}

fn header_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("include/railnav_channels.h")
}

/// The C statements that print [`rust_facts`] of `l`.
fn c_statements(l: &Layout, body: &mut String) {
    let c = &l.c_name;
    writeln!(body, "  printf(\"size %s %zu\\n\", \"{c}\", sizeof({c}));").unwrap();
    writeln!(
        body,
        "  printf(\"align %s %zu\\n\", \"{c}\", _Alignof({c}));"
    )
    .unwrap();
    for f in &l.fields {
        let member = format!("(({c} *)0)->{}", f.name);
        let elem = format!("{member}{}", "[0]".repeat(f.shape.len()));
        writeln!(
            body,
            "  printf(\"field %s %s %zu %zu %s\\n\", \"{c}\", \"{n}\", offsetof({c}, {n}), \
             sizeof({member}), SCALAR({elem}));",
            n = f.name
        )
        .unwrap();
    }
    if let Some(k) = l.kind {
        let upper = k.name().to_uppercase();
        writeln!(
            body,
            "  printf(\"type_name %s %s\\n\", \"{c}\", RAILNAV_TYPE_NAME_{upper});"
        )
        .unwrap();
        writeln!(
            body,
            "  printf(\"kind %s %u\\n\", \"{c}\", (unsigned)RAILNAV_KIND_{upper});"
        )
        .unwrap();
    }
}

/// Runs the generated C program and returns its output lines.
fn c_lines(layouts: &[Layout], consts: &[(String, u64)]) -> Vec<String> {
    let dir = tempfile::tempdir().expect("tempdir");
    let src = dir.path().join("layout.c");
    let exe = dir.path().join("layout");
    let mut prog = String::from(
        "#include <stddef.h>\n#include <stdint.h>\n#include <stdio.h>\n#include \"railnav_channels.h\"\n\
         #define SCALAR(x) _Generic((x), double: \"f64\", uint8_t: \"u8\", uint16_t: \"u16\", \
         uint32_t: \"u32\", uint64_t: \"u64\", default: \"other\")\nint main(void) {\n",
    );
    for l in layouts {
        c_statements(l, &mut prog);
    }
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
        "cc failed on include/railnav_channels.h (a kind of the message list without its C \
         struct, RAILNAV_TYPE_NAME_* or RAILNAV_KIND_* fails here):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Command::new(&exe).output().expect("run layout program");
    assert!(run.status.success());
    lines(&run.stdout)
}

fn lines(out: &[u8]) -> Vec<String> {
    String::from_utf8(out.to_vec())
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

/// Asserts two fact lists are equal, listing the differing lines.
fn assert_same_facts(what: &str, rust: &[String], other: &[String]) {
    let mismatches: Vec<String> = rust
        .iter()
        .zip(other.iter())
        .filter(|(r, c)| r != c)
        .map(|(r, c)| format!("  rust: {r}\n  {what}: {c}"))
        .collect();
    assert!(
        mismatches.is_empty(),
        "{what} differs from src/msg:\n{}",
        mismatches.join("\n")
    );
    assert_eq!(rust.len(), other.len(), "{what}: line counts differ");
}

#[test]
fn c_header_matches_rust_layout() {
    let layouts = layouts();
    let consts = constants();
    let mut rust: Vec<String> = layouts.iter().flat_map(rust_facts).collect();
    for (name, v) in &consts {
        rust.push(format!("const {name} {v}"));
    }
    let c = c_lines(&layouts, &consts);
    assert_same_facts("C", &rust, &c);
    // A non-trivial number of facts were compared.
    assert!(rust.len() > 150, "{} facts", rust.len());
}

/// Walks the ctypes classes of the Python module: for each kind named on the
/// command line, the same facts as [`rust_facts`] plus each field's shape.
const PY_WALK: &str = r#"
import ctypes, sys
sys.path.insert(0, sys.argv[1])
import railnav_channels as rc
SCALARS = {ctypes.c_double: "f64", ctypes.c_uint8: "u8", ctypes.c_uint16: "u16",
           ctypes.c_uint32: "u32", ctypes.c_uint64: "u64"}
def walk(cls, cname, prefix, base):
    for name, t in cls._fields_:
        off = base + getattr(cls, name).offset
        if isinstance(t, type) and issubclass(t, ctypes.Structure):
            walk(t, cname, prefix + name + ".", off)
            continue
        el, shape = t, []
        while hasattr(el, "_length_"):
            shape.append(str(el._length_))
            el = el._type_
        print(f"field {cname} {prefix}{name} {off} {ctypes.sizeof(t)} {SCALARS.get(el, el.__name__)}")
        print(f"shape {cname} {prefix}{name} [{','.join(shape)}]")
def facts(cls, cname, kind):
    print(f"size {cname} {ctypes.sizeof(cls)}")
    print(f"align {cname} {ctypes.alignment(cls)}")
    walk(cls, cname, "", 0)
    if kind is not None:
        print(f"type_name {cname} {cls.type_name()}")
        ids = [i for i, c in rc.BY_KIND_ID.items() if c is cls]
        print(f"kind {cname} {ids[0] if len(ids) == 1 else ids}")
        print(f"const KIND_{kind.upper()} {getattr(rc, 'KIND_' + kind.upper())}")
facts(rc.Header, "railnav_header_t", None)
for arg in sys.argv[2:]:
    kind, cname = arg.split("=")
    facts(rc.BY_KIND[kind], cname, kind)
print(f"const LAYOUT_VERSION {rc.LAYOUT_VERSION}")
"#;

/// [`rust_facts`] in the form the Python walk prints them.
fn rust_python_facts(l: &Layout) -> Vec<String> {
    let mut out = Vec::new();
    for line in rust_facts(l) {
        let is_field = line.starts_with("field ");
        out.push(line);
        if is_field {
            let f = &l.fields[out.iter().filter(|x| x.starts_with("field ")).count() - 1];
            let dims: Vec<String> = f.shape.iter().map(|d| d.to_string()).collect();
            out.push(format!(
                "shape {} {} [{}]",
                l.c_name,
                f.name,
                dims.join(",")
            ));
        }
    }
    if let Some(k) = l.kind {
        out.push(format!(
            "const KIND_{} {}",
            k.name().to_uppercase(),
            k as u16
        ));
    }
    out
}

#[test]
fn python_module_matches_rust_layout() {
    let layouts = layouts();
    let mut rust: Vec<String> = layouts.iter().flat_map(rust_python_facts).collect();
    rust.push(format!("const LAYOUT_VERSION {LAYOUT_VERSION}"));
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/consumers/python");
    let args: Vec<String> = layouts
        .iter()
        .filter_map(|l| Some(format!("{}={}", l.kind?.name(), l.c_name)))
        .collect();
    let out = Command::new("python3")
        .arg("-c")
        .arg(PY_WALK)
        .arg(&dir)
        .args(&args)
        .output()
        .expect("run python3 (required for this test)");
    assert!(
        out.status.success(),
        "the Python walk of railnav_channels.py failed (a kind of the message list without \
         its ctypes class in BY_KIND / BY_KIND_ID fails here):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_same_facts("Python", &rust, &lines(&out.stdout));
    assert!(rust.len() > 300, "{} facts", rust.len());
}

/// Every field list tiles its struct (no implicit padding in Rust, so raw
/// bytes are fully defined and MCAP bytes are stable), and the C / Python
/// checks above therefore cover every byte of every message.
#[test]
fn field_lists_cover_every_byte_of_every_struct() {
    for l in layouts() {
        let mut end = 0;
        for f in &l.fields {
            assert_eq!(
                f.offset, end,
                "{}: implicit padding before field {}",
                l.c_name, f.name
            );
            end = f.offset + f.size();
        }
        assert_eq!(end, l.size, "{}: implicit tail padding", l.c_name);
    }
    assert_eq!(
        layouts().len(),
        MsgKind::ALL.len() + 1,
        "header + one struct per kind"
    );
}

/// (C macro, Rust value) for every constant the header mirrors.
fn constants() -> Vec<(String, u64)> {
    let named: Vec<(&'static str, u64)> = vec![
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
        ("RAILNAV_SMOOTHER_NONE", smoother_kind::NONE as u64),
        (
            "RAILNAV_SMOOTHER_FIXED_LAG",
            smoother_kind::FIXED_LAG as u64,
        ),
        ("RAILNAV_SMOOTHER_RTS", smoother_kind::RTS as u64),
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
    let mut v: Vec<(String, u64)> = named.into_iter().map(|(n, x)| (n.to_owned(), x)).collect();
    // One kind constant per entry of the message list.
    for k in MsgKind::ALL {
        v.push((
            format!("RAILNAV_KIND_{}", k.name().to_uppercase()),
            k as u16 as u64,
        ));
    }
    v
}
