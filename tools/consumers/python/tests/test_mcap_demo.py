"""The demo's recordings read by the official Python `mcap` reader.

Runs pipelines/demo.toml (renamed, so that it cannot clash with a running
demo) and checks, with `mcap.reader` only:
- every channel of the pipeline is in a recording, every message's size is
  its schema's `size`, and the message counts equal the pipeline's summary;
- `log_time` falls within the survey's real date, 2024-12-19 (UTC);
- the metadata holds the railnav version, the pipeline file, the sensor
  config and the GPS - UTC offset used (18 s).

Skipped when the `mcap` package or the railnav binary is missing
(`cargo build`, or set RAILNAV_BIN).
"""

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

mcap_reader = pytest.importorskip("mcap.reader")

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[3]


def railnav_bin():
    env = os.environ.get("RAILNAV_BIN")
    if env:
        return env
    for p in [ROOT / "target" / "debug" / "railnav", ROOT / "target" / "release" / "railnav"]:
        if p.exists():
            return str(p)
    return shutil.which("railnav")


BIN = railnav_bin()
pytestmark = pytest.mark.skipif(BIN is None, reason="railnav binary not built (cargo build)")

# 2024-12-19 00:00:00 UTC and the day after, Unix ns
DAY = (1_734_566_400_000_000_000, 1_734_652_800_000_000_000)
CHANNELS = {
    "imu.raw", "gnss.raw", "odo.raw", "imu", "gnss", "odo", "nav.ins", "nav.filter", "filter.epoch",
    "filter.correction", "nav.smoothed", "accuracy", "irregularity",
}


def read(path):
    """(metadata by name, {topic: count}, (min, max) log_time) of a file."""
    counts = {}
    lo, hi = None, None
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        sizes = {}
        for schema, channel, message in reader.iter_messages():
            if schema.id not in sizes:
                sizes[schema.id] = json.loads(schema.data)["size"]
            assert len(message.data) == sizes[schema.id], channel.topic
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            lo = message.log_time if lo is None else min(lo, message.log_time)
            hi = message.log_time if hi is None else max(hi, message.log_time)
        for ch in reader.get_summary().channels.values():
            counts.setdefault(ch.topic, 0)
    return meta, counts, (lo, hi)


def test_the_demo_recording_reads_with_the_official_mcap_reader(tmp_path):
    name = f"pymcapdemo{os.getpid()}"
    text = (ROOT / "pipelines" / "demo.toml").read_text()
    text = text.replace('name = "demo"', f'name = "{name}"')
    text = text.replace("../data/sample/", f"{ROOT}/data/sample/")
    pipe = tmp_path / "demo.toml"
    pipe.write_text(text)
    out = tmp_path / "out"
    r = subprocess.run([BIN, "run", str(pipe), "--out", str(out)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    stages = {s["name"]: s for s in summary["stages"]}

    seen = {}
    for f, stage in [("sensors.mcap", "record_sensors"), ("nav.mcap", "record_nav")]:
        meta, counts, (lo, hi) = read(out / f)
        assert sum(counts.values()) == stages[stage]["msgs_in"], f
        assert DAY[0] <= lo <= hi < DAY[1], (f, lo, hi)
        assert meta["railnav"]["railnav_version"]
        assert meta["railnav.pipeline"]["text"] == text
        assert "gpsweek: 2345" in meta["railnav.config.mech"]["text"]
        assert meta["railnav.time"]["gps_minus_utc_s"] == "18"
        assert all(v == "yes" for v in meta["railnav.end_of_stream"].values()), meta
        seen.update(counts)
    assert set(seen) == CHANNELS

    ingest, mech, filt = stages["ingest"], stages["mech"], stages["filter"]
    n_imu = mech["msgs_out"]
    n_odo = seen["odo.raw"]
    assert n_odo > 0 and seen["odo"] == n_odo
    n_gnss = ingest["msgs_out"] - n_imu - n_odo
    assert seen["imu.raw"] == seen["imu"] == n_imu
    assert seen["gnss.raw"] == seen["gnss"] == n_gnss
    assert seen["nav.ins"] == seen["nav.filter"] == seen["nav.smoothed"] == n_imu
    assert seen["filter.correction"] == mech["msgs_in"] - n_imu
    assert seen["filter.epoch"] + seen["filter.correction"] + n_imu == filt["msgs_out"]
    assert seen["accuracy"] + seen["irregularity"] == stages["monitor"]["msgs_out"]
