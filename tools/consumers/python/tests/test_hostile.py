"""Hostile neighbours: a process of the same user that is not part of a
running pipeline tries to publish into an internal channel (well-formed
samples, a forged END_OF_STREAM, random bytes), to publish on a tap, and to
attach a subscriber that never reads to a lossless internal channel. Each
attempt is refused by iceoryx2 at port creation (the channel admits exactly
its declared publisher and consumers, docs/security.md), the run finishes,
nothing is refused or lost, and its output is byte-identical to a run
without the neighbour. A neighbour that holds a publisher before the
pipeline starts makes the run refuse to start, naming the channel.
"""

import ctypes
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import railnav_channels as rc  # noqa: E402

import iceoryx2 as iox2  # noqa: E402,F401  (requirements.txt; missing fails, never skips)

from test_live import BIN  # noqa: E402

COUNT = 4000
BUFFER = 256
# the pipeline's channel history: its default (1024), at most the buffer
HISTORY = min(1024, BUFFER)


def pipeline_text(name):
    return f"""
[pipeline]
name = "{name}"
transport = "shm"

[channels.imu]
buffer = {BUFFER}
tap = true

[channels.relayed]
type = "imu"
buffer = {BUFFER}

[stages.src]
kind = "pattern_source"
count = {COUNT}
dt_s = 0.005
t0_s = 1000.0
rate_hz = 2000
outputs = {{ imu = "imu" }}

[stages.relay]
kind = "passthrough"
inputs = {{ in = "imu" }}
outputs = {{ out = "relayed" }}

[stages.sink]
kind = "file_sink"
format = "csv"
inputs = {{ imu = "relayed" }}
"""


def service(node, name, cls, safe_overflow, max_subscribers):
    """Open the service with the pipeline's own settings (as an attacker
    who read the pipeline file would)."""
    return (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(cls)
        .subscriber_max_buffer_size(BUFFER)
        .history_size(0)
        .enable_safe_overflow(safe_overflow)
        .max_publishers(1)
        .max_subscribers(max_subscribers)
        .open()
    )


def wait_for_tap_sample(node, pipeline):
    """Event to synchronise on: the real publisher is running once its tap
    delivers a sample."""
    deadline = time.monotonic() + 60
    while True:
        try:
            tap = (
                node.service_builder(iox2.ServiceName.new(f"railnav/{pipeline}/imu/tap"))
                .publish_subscribe(rc.ImuSample)
                .enable_safe_overflow(True)
                .open()
            )
            break
        except Exception:
            assert time.monotonic() < deadline, "the tap never appeared"
            time.sleep(0.01)
    sub = tap.subscriber_builder().create()
    while True:
        s = sub.receive()
        if s is not None:
            s.delete()
            return tap, sub
        assert time.monotonic() < deadline, "no sample on the tap"
        time.sleep(0.005)


def forged_samples():
    """A well-formed sample far in the future, a forged END_OF_STREAM, and
    50 random-byte samples."""
    good = rc.ImuSample()
    good.header.seq = 10**6
    good.header.t_s = 1e7
    good.header.layout = rc.LAYOUT_VERSION
    good.header.kind = rc.KIND_IMU
    eos = rc.ImuSample()
    eos.header.seq = 10**6 + 1
    eos.header.flags = rc.FLAG_END_OF_STREAM
    eos.header.layout = rc.LAYOUT_VERSION
    eos.header.kind = rc.KIND_IMU
    rnd = random.Random(14)
    noise = []
    for _ in range(50):
        b = bytes(rnd.getrandbits(8) for _ in range(ctypes.sizeof(rc.ImuSample)))
        noise.append(rc.ImuSample.from_buffer_copy(b))
    return [good, eos] + noise


def try_publish(svc, samples):
    """Create a publisher and send `samples`; the refusal text, or None if
    the publisher was admitted."""
    try:
        pub = svc.publisher_builder().create()
    except Exception as e:  # PublisherCreateError
        return repr(e)
    for m in samples:
        s = pub.loan_uninit()
        s = s.write_payload(m)
        s.send()
    return None


def run_once(tmp_path, tag, neighbour=None):
    name = f"pyhostile{os.getpid()}{tag}"
    pipe = tmp_path / f"{tag}.toml"
    pipe.write_text(pipeline_text(name))
    out = tmp_path / f"out-{tag}"
    run = subprocess.Popen([BIN, "run", str(pipe), "--out", str(out)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    results = None
    try:
        if neighbour:
            results = neighbour(name)
        so, se = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
    return run.returncode, so, se, out, results


def neighbour_attempts(pipeline):
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    tap, tap_sub = wait_for_tap_sample(node, pipeline)
    imu = service(node, f"railnav/{pipeline}/imu", rc.ImuSample, False, 1)
    refused = {}
    refused["publisher"] = try_publish(imu, forged_samples())
    refused["tap publisher"] = try_publish(tap, forged_samples())
    try:
        never_reads = imu.subscriber_builder().create()
        refused["subscriber"] = None
        refused["_keep"] = never_reads
    except Exception as e:  # SubscriberCreateError
        refused["subscriber"] = repr(e)
    return refused


def test_a_neighbour_is_refused_and_the_output_stays_byte_identical(tmp_path):
    rc0, so0, se0, out0, _ = run_once(tmp_path, "base")
    assert rc0 == 0, se0[-4000:]
    rc1, so1, se1, out1, refused = run_once(tmp_path, "hostile", neighbour_attempts)
    assert rc1 == 0, se1[-4000:]
    for what in ["publisher", "tap publisher"]:
        assert refused[what] is not None and "ExceedsMaxSupportedPublishers" in refused[what], refused
    assert refused["subscriber"] is not None and "ExceedsMaxSupportedSubscribers" in refused["subscriber"], refused
    a = (out0 / "sink.imu.csv").read_bytes()
    b = (out1 / "sink.imu.csv").read_bytes()
    assert len(a.splitlines()) == COUNT + 1
    assert a == b
    summary = json.loads((out1 / "summary.json").read_text())
    assert summary["ok"] is True
    for st in summary["stages"]:
        assert st["refused"] == 0 and st["gaps"] == 0 and st["undelivered"] == 0, st


def test_a_publisher_held_before_the_start_makes_the_run_refuse_to_start(tmp_path):
    name = f"pyhostilepre{os.getpid()}"
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    svc = (
        node.service_builder(iox2.ServiceName.new(f"railnav/{name}/imu"))
        .publish_subscribe(rc.ImuSample)
        .subscriber_max_buffer_size(BUFFER)
        .history_size(HISTORY)
        .enable_safe_overflow(False)
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(64)
        .create()
    )
    pub = svc.publisher_builder().create()
    pipe = tmp_path / "pre.toml"
    pipe.write_text(pipeline_text(name))
    r = subprocess.run([BIN, "run", str(pipe), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert f"railnav/{name}/imu" in r.stderr and "already has 1 publisher" in r.stderr, r.stderr[-3000:]
    del pub
