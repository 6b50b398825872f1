"""A recorder killed with SIGKILL at a random point of a paced run, then
`railnav mcap recover`, checked with the official Python `mcap` reader only:

- the damaged file, streamed by `mcap`'s StreamReader until it stops at the
  damage, gives the messages of its complete chunks;
- the recovered file opens with `mcap.reader.make_reader`, has a summary
  with statistics and a chunk index, and holds exactly those messages, bit
  for bit, in order (sequence numbers 0, 1, 2, ... with no gap);
- `railnav mcap recover` says how many messages and chunks it kept.

The kill is synchronised on the file: it comes once the recording has
grown past a random size (seeded), never after a sleep.
"""

import os
import random
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import mcap.reader as mcap_reader
from mcap.stream_reader import StreamReader
from mcap.records import Channel, Message
from mcap.exceptions import McapError

from test_mcap_demo import BIN

RAW = "railnav-raw-v1"


def stage_pids(name, pipeline):
    out = []
    for e in os.listdir("/proc"):
        if not e.isdigit():
            continue
        try:
            args = Path(f"/proc/{e}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        args = [a.decode(errors="replace") for a in args]
        if len(args) > 3 and args[1] == "stage" and args[2] == name and str(pipeline) in args:
            out.append(int(e))
    return out


def raw_messages_until_damage(path):
    """(sequence, data) of raw messages, streamed until the reader stops."""
    chans = {}
    out = []
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Channel):
                    chans[rec.id] = rec
                elif isinstance(rec, Message) and chans[rec.channel_id].message_encoding == RAW:
                    out.append((rec.sequence, bytes(rec.data)))
        except (McapError, EOFError, ValueError, AssertionError, Exception):  # noqa: B014
            pass
    return out


def test_recover_after_kill_9_keeps_every_complete_chunk(tmp_path):
    rng = random.Random(13)
    name = f"recover{os.getpid()}"
    pipe = tmp_path / f"{name}.toml"
    pipe.write_text(
        f"""
[pipeline]
name = "{name}"
transport = "shm"
max_restarts = 0

[channels.imu]
buffer = 4096

[stages.src]
kind = "pattern_source"
count = 60000
dt_s = 0.005
t0_s = 1000.0
rate_hz = 2000
outputs = {{ imu = "imu" }}

[stages.rec]
kind = "recorder"
inputs = {{ imu = "imu" }}
chunk_kib = 32
flush_s = 0.1
"""
    )
    out = tmp_path / "out"
    log = open(tmp_path / "run.log", "wb")
    run = subprocess.Popen([BIN, "run", str(pipe), "--out", str(out)], stdout=log, stderr=log)
    rec = out / "rec.mcap"
    target = rng.randint(150_000, 600_000)
    deadline = time.monotonic() + 120
    try:
        while not (rec.exists() and rec.stat().st_size >= target):
            assert run.poll() is None, (tmp_path / "run.log").read_text()
            assert time.monotonic() < deadline, f"the recording never reached {target} bytes"
            time.sleep(0.02)
        pids = stage_pids("rec", pipe)
        assert len(pids) == 1, pids
        os.kill(pids[0], signal.SIGKILL)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGTERM)
        run.wait(timeout=60)
    damaged = tmp_path / "damaged.mcap"
    shutil.copy(rec, damaged)
    want = raw_messages_until_damage(damaged)
    assert len(want) > 0

    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run(
        [BIN, "mcap", "recover", str(damaged), "-o", str(fixed)],
        capture_output=True,
        text=True,
        check=True,
    )
    m = re.match(r"recovered (\d+) messages in (\d+) chunks", r.stdout)
    assert m, r.stdout
    print(r.stdout)
    chunks = int(m.group(2))
    assert chunks >= 1, r.stdout

    with open(fixed, "rb") as f:
        reader = mcap_reader.make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert len(summary.chunk_indexes) >= 1
        got = [
            (msg.sequence, bytes(msg.data))
            for _, ch, msg in reader.iter_messages()
            if ch.message_encoding == RAW
        ]
        total = sum(1 for _ in reader.iter_messages())
        assert summary.statistics.message_count == total
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert got == want
    # The recording is lossless up to the cut: 0, 1, 2, ...
    assert [s for s, _ in got] == list(range(len(got)))
    assert meta["railnav.recovered"]["messages"] == str(total)
    assert "railnav" in meta
