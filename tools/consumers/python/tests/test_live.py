"""Live test: a real railnav pipeline (shm transport, one process per stage)
publishes IMU samples; the Python consumer receives them through the
channel's tap over iceoryx2 and we check every value.

Checks:
- the consumer subscribes before the pipeline starts, receives the stream,
  sees END_OF_STREAM and reports 0 messages lost;
- every received message equals, field by field, the pattern_source formula,
  and equals bit for bit the same message in the recorder stage's MCAP file;
- the consumer cannot open the lossless channel itself (safe overflow refused).

Fails when the iceoryx2 Python package or the railnav binary is missing
(build it with `cargo build`; or set RAILNAV_BIN): CI provides both.
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import railnav_channels as rc  # noqa: E402
ROOT = HERE.parents[3]
CONSUMER = HERE.parent / "railnav_consume.py"

import iceoryx2 as iox2  # noqa: E402,F401  (requirements.txt; missing fails, never skips)


from railnav_bin import railnav_bin  # noqa: E402

BIN = railnav_bin()
assert BIN is not None, "railnav binary not found: cargo build, or set RAILNAV_BIN"

COUNT = 3000
DT = 0.005


def pipeline_text(name):
    return f"""
[pipeline]
name = "{name}"
transport = "shm"

[channels.imu]
buffer = 4096
tap = true

[stages.src]
kind = "pattern_source"
count = {COUNT}
dt_s = {DT}
t0_s = 1000.0
rate_hz = 2000
outputs = {{ imu = "imu" }}

[stages.sink]
kind = "stats_sink"
inputs = {{ imu = "imu" }}

[stages.rec]
kind = "recorder"
inputs = {{ imu = "imu" }}
"""


def test_python_consumer_receives_live_pipeline(tmp_path):
    name = f"pytest{os.getpid()}"
    pipe = tmp_path / "live.toml"
    pipe.write_text(pipeline_text(name))
    out = tmp_path / "out"
    jsonl = tmp_path / "imu.jsonl"

    consumer = subprocess.Popen(
        [sys.executable, str(CONSUMER), "--pipeline", name, "--channel", "imu", "--kind", "imu",
         "--quiet", "--wait", "60", "--jsonl", str(jsonl), "--poll-ms", "2"],
        stderr=subprocess.PIPE, text=True,
    )
    try:
        run = subprocess.run([BIN, "run", str(pipe), "--out", str(out)], capture_output=True,
                             text=True, timeout=120)
        assert run.returncode == 0, run.stderr[-4000:]
        _, err = consumer.communicate(timeout=60)
    finally:
        if consumer.poll() is None:
            consumer.kill()
    assert consumer.returncode == 0, err
    assert "end_of_stream=yes" in err, err
    assert "0 lost to overflow" in err, err

    rows = [json.loads(l) for l in jsonl.read_text().splitlines()]
    # The consumer may attach a few ms after the source started publishing (the
    # source waits for its pipeline consumers, not for taps), so it sees a
    # contiguous suffix of the stream: no gap, nothing after the end.
    assert len(rows) >= COUNT // 2, (len(rows), err)
    first = rows[0]["header"]["seq"]
    for r in rows:
        i = r["header"]["seq"]
        x = float(i)
        assert r["header"]["t_s"] == 1000.0 + x * DT
        assert r["header"]["kind"] == 1 and r["header"]["layout"] == rc.LAYOUT_VERSION
        assert r["header"]["flags"] == 0
        assert math.isclose(r["dtheta_rad"][0], 1e-5 * math.sin(x * 0.01), rel_tol=0, abs_tol=1e-20)
        assert r["dtheta_rad"][1] == 2e-5
        assert math.isclose(r["dtheta_rad"][2], -1e-5 * math.cos(x * 0.02), rel_tol=0, abs_tol=1e-20)
        assert r["dvel_mps"] == [1e-3, 0.0, -9.80665 * DT]
        assert r["dt_s"] == (0.0 if i == 0 else DT)
    assert [r["header"]["seq"] for r in rows] == list(range(first, COUNT))

    # Bit-exact against the recorder stage's MCAP file of the same run.
    dump = subprocess.run([BIN, "mcap", "dump", str(out / "rec.mcap"), "--channel", "imu",
                           "--format", "json"], capture_output=True, text=True, check=True)
    rec = [json.loads(l) for l in dump.stdout.splitlines()]
    assert len(rec) == COUNT
    for a, b in zip(rows, rec[first:]):
        assert a["header"]["seq"] == b["header.seq"]
        assert a["header"]["t_s"] == b["header.t_s"]
        assert a["dtheta_rad"] == b["dtheta_rad"]
        assert a["dvel_mps"] == b["dvel_mps"]
        assert a["dt_s"] == b["dt_s"]


def test_consumer_refuses_lossless_channel(tmp_path):
    """--direct on a `block` channel fails at open (IncompatibleOverflowBehavior):
    a consumer can never make the pipeline wait."""
    name = f"pytestdirect{os.getpid()}"
    pipe = tmp_path / "live.toml"
    pipe.write_text(pipeline_text(name).replace(f"count = {COUNT}", "count = 400000")
                    .replace("rate_hz = 2000", "rate_hz = 1000"))
    run = subprocess.Popen([BIN, "run", str(pipe), "--out", str(tmp_path / "out")],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run(
            [sys.executable, str(CONSUMER), "--pipeline", name, "--channel", "imu", "--kind",
             "imu", "--direct", "--quiet", "--wait", "30", "--count", "1"],
            capture_output=True, text=True, timeout=60,
        )
        assert r.returncode != 0
        assert "IncompatibleOverflowBehavior" in r.stderr, r.stderr
    finally:
        run.terminate()
        run.wait(timeout=60)
