"""railnav_channels.py matches include/railnav_channels.h byte for byte.

Compiles a small C program (cc) that prints sizeof/offsetof of every field
named in the ctypes classes, and compares it with ctypes. Rust's message list
drives the check of both against Rust (tests/channel_layout.rs).
"""

import ctypes
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[3]
sys.path.insert(0, str(HERE.parent))

import railnav_channels as rc  # noqa: E402

HEADER = ROOT / "include" / "railnav_channels.h"


def c_name(cls):
    """C typedef of a ctypes class: ``ImuSample`` -> ``railnav_imu_sample_t``."""
    return "railnav_" + re.sub(r"(?<!^)(?=[A-Z])", "_", cls.__name__).lower() + "_t"


#: The header and every message class of the module (BY_KIND), by C name.
C_NAMES = {cls: c_name(cls) for cls in [rc.Header, *rc.BY_KIND.values()]}


def python_facts():
    out = []
    for cls, cname in C_NAMES.items():
        out.append(f"size {cname} {ctypes.sizeof(cls)}")
        for name, _ in cls._fields_:
            f = getattr(cls, name)
            out.append(f"field {cname} {name} {f.offset} {f.size}")
    return out


def c_facts(tmp_path):
    lines = ["#include <stddef.h>", "#include <stdio.h>", '#include "railnav_channels.h"', "int main(void) {"]
    for cls, cname in C_NAMES.items():
        lines.append(f'  printf("size %s %zu\\n", "{cname}", sizeof({cname}));')
        for name, _ in cls._fields_:
            lines.append(
                f'  printf("field %s %s %zu %zu\\n", "{cname}", "{name}", '
                f"offsetof({cname}, {name}), sizeof((({cname} *)0)->{name}));"
            )
    lines += ["  return 0;", "}"]
    src = tmp_path / "layout.c"
    src.write_text("\n".join(lines))
    exe = tmp_path / "layout"
    subprocess.run(
        ["cc", "-std=c11", "-Wall", "-Werror", "-I", str(HEADER.parent), str(src), "-o", str(exe)],
        check=True,
    )
    return subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.splitlines()


def test_ctypes_match_c_header(tmp_path):
    assert shutil.which("cc"), "needs a C compiler (cc); CI has one: a missing one fails, never skips"
    py = python_facts()
    c = c_facts(tmp_path)
    assert py == c


def test_every_c_field_is_in_ctypes():
    """Each struct's field list in the header equals the ctypes field list."""
    text = HEADER.read_text()
    structs = {name: body for body, name in re.findall(r"typedef struct \w+ \{([^}]*)\} (\w+);", text)}
    assert set(structs) == set(C_NAMES.values())
    for cls, cname in C_NAMES.items():
        body = re.sub(r"/\*.*?\*/", "", structs[cname], flags=re.S)
        names = re.findall(r"\b(\w+)\s*(?:\[[^\]]*\])*\s*;", body)
        assert names == [n for n, _ in cls._fields_], cname


def test_type_names_and_constants_match_header():
    text = HEADER.read_text()
    defines = dict(re.findall(r"#define (RAILNAV_\w+) (.+)", text))
    for kind, cls in rc.BY_KIND.items():
        macro = "RAILNAV_TYPE_NAME_" + kind.upper()
        assert defines[macro].strip() == f'"{cls.type_name()}"'
    assert defines["RAILNAV_LAYOUT_VERSION"].strip() == f"{rc.LAYOUT_VERSION}u"
    for name in ["END_OF_STREAM", "AFTER_GAP", "INVALID", "RESTARTED"]:
        bit = int(re.match(r"\(1u << (\d+)\)", defines["RAILNAV_FLAG_" + name]).group(1))
        assert getattr(rc, "FLAG_" + name) == 1 << bit
    for kind_id, cls in rc.BY_KIND_ID.items():
        kind = [k for k, c in rc.BY_KIND.items() if c is cls][0]
        assert defines["RAILNAV_KIND_" + kind.upper()].strip() == f"{kind_id}u"


def test_from_bytes_checks_size_layout_kind():
    m = rc.ImuSample()
    m.header.layout = rc.LAYOUT_VERSION
    m.header.kind = rc.KIND_IMU
    m.dvel_mps[2] = -0.049
    b = bytes(m)
    back = rc.from_bytes(rc.ImuSample, b)
    assert back.dvel_mps[2] == -0.049
    with pytest.raises(ValueError, match="expected 96"):
        rc.from_bytes(rc.ImuSample, b[:95])
    bad = bytearray(b)
    bad[20] = 9
    with pytest.raises(ValueError, match="layout"):
        rc.from_bytes(rc.ImuSample, bytes(bad))
    nav = rc.NavState()
    nav.header.layout = rc.LAYOUT_VERSION
    nav.header.kind = rc.KIND_GNSS
    with pytest.raises(ValueError, match="kind"):
        rc.from_bytes(rc.NavState, bytes(nav))
    d = rc.to_dict(back)
    assert d["dvel_mps"] == [0.0, 0.0, -0.049]
    assert "_pad" not in d
