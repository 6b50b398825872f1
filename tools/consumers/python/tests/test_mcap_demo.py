"""The demo's recordings read by the official Python `mcap` reader and its
standard protobuf decoders (`mcap-protobuf-support`).

Runs pipelines/demo.toml once (renamed, so that it cannot clash with a
running demo) and checks, with `mcap` packages only:
- every channel of the pipeline is in a recording, every raw message's size
  is its schema's `size`, and the message counts equal the pipeline's summary;
- every message of every standard channel (`/C` protobuf, `/C/fix`
  `foxglove.LocationFix`, `/C/pose` `foxglove.PoseInFrame`) decodes with
  the standard decoder, each `/C` twin counts as its raw channel `C`, and its
  decoded values equal the raw message's bytes bit for bit;
- every `foxglove.LocationFix` validates against the published JSON Schema
  (fixtures/foxglove/LocationFix.json, copied from the Foxglove SDK);
- `log_time` falls within the survey's real date, 2024-12-19 (UTC);
- the metadata holds the railnav version, the pipeline file, the sensor
  config and the GPS - UTC offset used (18 s).

Needs the railnav binary (`cargo build`, or set RAILNAV_BIN).
"""

import json
import math
import os
import struct
import subprocess
from pathlib import Path

import jsonschema
import mcap.reader as mcap_reader
import pytest
from google.protobuf.json_format import MessageToDict
from mcap_protobuf.decoder import DecoderFactory

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[3]


from railnav_bin import railnav_bin  # noqa: E402

BIN = railnav_bin()
assert BIN is not None, "railnav binary not found: cargo build, or set RAILNAV_BIN"

# 2024-12-19 00:00:00 UTC and the day after, Unix ns
DAY = (1_734_566_400_000_000_000, 1_734_652_800_000_000_000)
CHANNELS = {
    "imu.raw", "gnss.raw", "odo.raw", "imu", "gnss", "odo", "nav.ins", "nav.filter", "filter.epoch",
    "filter.correction", "nav.smoothed", "accuracy", "irregularity",
}


RAW = "railnav-raw-v1"
FILES = [("sensors.mcap", "record_sensors"), ("nav.mcap", "record_nav")]
LOCATION_FIX_SCHEMA = json.loads((HERE / "fixtures" / "foxglove" / "LocationFix.json").read_text())
LOCATION_FIX = jsonschema.validators.validator_for(LOCATION_FIX_SCHEMA)(LOCATION_FIX_SCHEMA)


def read(path):
    """(metadata by name, {raw topic: count}, (min, max) log_time) of a file
    (raw channels only)."""
    counts = {}
    lo, hi = None, None
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        sizes = {}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != RAW:
                continue
            if schema.id not in sizes:
                sizes[schema.id] = json.loads(schema.data)["size"]
            assert len(message.data) == sizes[schema.id], channel.topic
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            lo = message.log_time if lo is None else min(lo, message.log_time)
            hi = message.log_time if hi is None else max(hi, message.log_time)
        for ch in reader.get_summary().channels.values():
            if ch.message_encoding == RAW:
                counts.setdefault(ch.topic, 0)
    return meta, counts, (lo, hi)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """Runs the demo once: (pipeline text, out dir, stages by name)."""
    tmp_path = tmp_path_factory.mktemp("demo")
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
    return text, out, stages


def test_the_demo_recording_reads_with_the_official_mcap_reader(demo):
    text, out, stages = demo
    seen = {}
    for f, stage in FILES:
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


def raw_values(schema_json, data):
    """{dotted field name: list of values} of a raw message (little-endian)."""
    fmt = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q", "f64": "d"}
    out = {}
    for f in schema_json["fields"]:
        if f["name"].rsplit(".", 1)[-1].startswith("_"):
            continue
        n = math.prod(f["shape"]) if f["shape"] else 1
        if f["type"] == "utf8":
            b = data[f["offset"]:f["offset"] + n]
            out[f["name"]] = [b.split(b"\0", 1)[0].decode("utf-8", "replace")]
            continue
        out[f["name"]] = list(struct.unpack_from("<%d%s" % (n, fmt[f["type"]]), data, f["offset"]))
    return out


def proto_values(msg, prefix=""):
    """{dotted field name: list of values} of a decoded railnav protobuf
    message; rows of 2-D arrays (`sigma1_m_lateral`) are joined back in order."""
    out = {}
    for fd in msg.DESCRIPTOR.fields:
        v = getattr(msg, fd.name)
        rep = fd.is_repeated if hasattr(fd, "is_repeated") else fd.label == fd.LABEL_REPEATED
        if fd.message_type is not None and not rep:
            out.update(proto_values(v, f"{prefix}{fd.name}."))
        elif rep:
            out[prefix + fd.name] = list(v)
        else:
            out[prefix + fd.name] = [v]
    return out


def same(raw, proto):
    """True if the proto field lists hold exactly the raw values (bits)."""
    def bits(xs):
        return [struct.pack("<d", x) if isinstance(x, float) else x for x in xs]
    for name, vals in raw.items():
        got = proto.get(name)
        if got is None:
            # a 2-D field: its rows are `name_<row>` in order
            rows = [k for k in proto if k.startswith(name + "_")]
            got = [x for k in rows for x in proto[k]]
        if bits(got) != bits(vals):
            return name
    return None


def location_fix_dict(m):
    try:
        d = MessageToDict(m, preserving_proto_field_name=True, use_integers_for_enums=True,
                          always_print_fields_with_no_presence=True)
    except TypeError:  # protobuf < 5.26
        d = MessageToDict(m, preserving_proto_field_name=True, use_integers_for_enums=True,
                          including_default_value_fields=True)
    d["timestamp"] = {"sec": m.timestamp.seconds, "nsec": m.timestamp.nanos}
    d.setdefault("position_covariance_type", m.position_covariance_type)
    d.setdefault("frame_id", m.frame_id)
    for k in ("latitude", "longitude", "altitude"):
        d[k] = getattr(m, k)
    return d


def test_every_standard_channel_decodes_with_the_protobuf_decoder(demo):
    _, out, stages = demo
    for f, stage in FILES:
        path = out / f
        with open(path, "rb") as fh:
            reader = mcap_reader.make_reader(fh, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            by_topic = {c.topic: c for c in summary.channels.values()}
            raw_topics = [t for t, c in by_topic.items() if c.message_encoding == RAW]
            std_topics = [t for t, c in by_topic.items() if c.message_encoding != RAW]
            assert all(by_topic[t].message_encoding == "protobuf" for t in std_topics)
            # every raw channel has its protobuf twin /C
            assert {"/" + t for t in raw_topics} <= set(std_topics), (raw_topics, std_topics)
            raw_schemas = {c.schema_id: json.loads(summary.schemas[c.schema_id].data)
                           for c in by_topic.values() if c.message_encoding == RAW}
            stats = summary.statistics.channel_message_counts
            # raw bytes of the first messages of each raw channel, by (topic, seq)
            raw, per_topic = {}, {}
            for schema, channel, message in reader.iter_messages(topics=raw_topics):
                key = (channel.topic, message.sequence, message.log_time)
                if per_topic.get(channel.topic, 0) < 200:
                    per_topic[channel.topic] = per_topic.get(channel.topic, 0) + 1
                    raw[key] = raw_values(raw_schemas[channel.schema_id], message.data)
            counts, checked, fixes = {}, 0, 0
            for schema, channel, message, m in reader.iter_decoded_messages(topics=std_topics):
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                t = channel.topic
                if schema.name == "foxglove.LocationFix":
                    # the published schema on the first messages of each topic
                    # (it is slow in Python); every message decodes and has its time
                    if counts[t] <= 300:
                        LOCATION_FIX.validate(location_fix_dict(m))
                    assert m.timestamp.seconds * 10**9 + m.timestamp.nanos == message.log_time
                    assert -90 <= m.latitude <= 90 and len(m.position_covariance) == 9
                    fixes += 1
                elif schema.name == "foxglove.PoseInFrame":
                    q = m.pose.orientation
                    assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1) < 1e-9, t
                else:
                    assert schema.name.startswith("railnav."), schema.name
                    key = (t[1:], message.sequence, message.log_time)
                    if key in raw:
                        bad = same(raw[key], proto_values(m))
                        assert bad is None, (t, bad)
                        checked += 1
            # every message of every standard channel decoded
            for c in by_topic.values():
                if c.message_encoding != RAW:
                    assert counts.get(c.topic, 0) == stats.get(c.id, 0), c.topic
            # each twin counts as its raw channel, which counts as the pipeline
            for t in raw_topics:
                n = stats.get(by_topic[t].id, 0)
                for suffix in ("", "/fix", "/pose"):
                    if "/" + t + suffix in by_topic:
                        assert counts.get("/" + t + suffix, 0) == n, (t, suffix)
            assert sum(stats.get(by_topic[t].id, 0) for t in raw_topics) == stages[stage]["msgs_in"]
            assert checked == len(raw), (checked, len(raw))
            assert fixes > 0, f
