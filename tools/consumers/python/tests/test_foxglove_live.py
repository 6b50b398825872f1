"""The `foxglove_server` stage seen from clients written without railnav code.

Runs pipelines/live-view.toml (the demo chain with a `foxglove_server`
stage; renamed, data paths made absolute, port 0) and checks:
- a client built on the `websockets` package, speaking the Foxglove WebSocket
  protocol (subprotocol `foxglove.websocket.v1`: serverInfo, advertise,
  subscribe, binary messageData opcode 1), subscribes to `/nav.filter`,
  decodes its messages with `protobuf` from the advertised descriptor, and
  every decoded message equals the recorder's raw message of the same
  sequence number bit for bit; SIGTERM then ends the run `stopped` (143)
  within the drain bound, and the viewer is in `<out>/live.viewers.json`;
- tools/foxglove/railnav-layout.json has the structure of a Foxglove layout
  (configById, a layout tree whose leaves are exactly its panels, Map, Plot
  and RawMessages configs), and every topic and first field its message
  paths name is advertised by the running server;
- a viewer that subscribes to everything and then stops reading leaves the
  pipeline's outputs byte-identical to a run without viewers, and its drops
  are counted (> 0) in live.viewers.json and in the stage's WARN line;
- the server binds loopback by default: a connect to another address of the
  host fails, and succeeds once `bind` names 0.0.0.0.

Synchronisation is on events: the stage's "serving ... on ws://" log line,
socket accepts and received messages; never on sleeps.
"""

import base64
import json
import os
import queue
import signal
import socket
import struct
import subprocess
import threading
from pathlib import Path

import mcap.reader as mcap_reader
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[3]
SUBPROTOCOL = "foxglove.websocket.v1"
# 2024-12-19 00:00:00 UTC and the day after, Unix ns
DAY = (1_734_566_400_000_000_000, 1_734_652_800_000_000_000)
LAYOUT = ROOT / "tools" / "foxglove" / "railnav-layout.json"


from railnav_bin import railnav_bin  # noqa: E402

BIN = railnav_bin()


RECORD_NAV = """
[stages.rec]
kind = "recorder"
file = "nav.mcap"
inputs = { nav = "nav.filter" }
"""


def pipeline(tmp, tag, rate=None, server=True, bind="127.0.0.1:0", record=False):
    """pipelines/live-view.toml as pipeline `tag`, written under tmp: data
    paths absolute, `rate` (None: as fast as it goes), `bind`, without the
    live stage when not `server`, with nav.filter recorded (<out>/nav.mcap)
    when `record`."""
    text = (ROOT / "pipelines" / "live-view.toml").read_text()
    text = text.replace('name = "live-view"', f'name = "pyfox{tag}{os.getpid()}"')
    text = text.replace("../data/sample/", f"{ROOT}/data/sample/")
    text = text.replace('rate = "1x"', f'rate = "{rate}"' if rate else "")
    assert 'bind = "127.0.0.1:8765"' in text
    text = text.replace('bind = "127.0.0.1:8765"', f'bind = "{bind}"')
    if not server:
        text = text.split("# The live view")[0]
    if record:
        text += RECORD_NAV
    p = tmp / f"{tag}.toml"
    p.write_text(text)
    return p


class Run:
    """`railnav run` with its log lines on a queue (stderr and stdout)."""

    def __init__(self, pipe, out):
        assert BIN, "railnav binary not built (cargo build)"
        self.out = out
        self.proc = subprocess.Popen([BIN, "run", str(pipe), "--out", str(out)],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = queue.Queue()
        self.log = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.log.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def wait_line(self, needle, timeout=300):
        while True:
            line = self.lines.get(timeout=timeout)
            assert line is not None, "pipeline ended before: " + needle + "\n" + "".join(self.log[-40:])
            if needle in line:
                return line

    def url(self):
        line = self.wait_line("foxglove_server: serving")
        return line.split(" on ", 1)[1].split()[0]

    def finish(self, timeout=600):
        rc = self.proc.wait(timeout=timeout)
        return rc


def decoder(channel):
    """The protobuf message class of an advertised channel."""
    assert channel["schemaEncoding"] == "protobuf"
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def hello(ws):
    """serverInfo, then the advertised channels by topic."""
    info = json.loads(ws.recv(timeout=60))
    assert info["op"] == "serverInfo", info
    adv = json.loads(ws.recv(timeout=60))
    assert adv["op"] == "advertise", adv
    return info, {c["topic"]: c for c in adv["channels"]}


PANEL_KEYS = {
    "Map": {"customTileUrl", "disabledTopics", "followTopic", "layer", "topicColors"},
    "Plot": {"paths", "xAxisVal"},
    "RawMessages": {"diffEnabled", "diffMethod", "diffTopicPath", "showFullMessageForDiff",
                    "topicPath"},
}


def leaves(node):
    if isinstance(node, str):
        return [node]
    assert set(node) <= {"direction", "first", "second", "splitPercentage"}, node
    assert node["direction"] in ("row", "column"), node
    return leaves(node["first"]) + leaves(node["second"])


def check_path(path, chans):
    """A message path `/topic{filter}.field[...]...` names an advertised
    topic (the longest match, as Foxglove resolves it) and a field of it."""
    topics = [t for t in chans if path == t or (path.startswith(t) and path[len(t)] in ".{[")]
    assert topics, f"{path}: no advertised topic"
    topic = max(topics, key=len)
    rest = path[len(topic):]
    fields = decoder(chans[topic]).DESCRIPTOR.fields_by_name
    if rest.startswith("{"):
        flt, rest = rest[1:].split("}", 1)
        assert flt.split("==")[0] in fields, (path, flt)
    if rest:
        assert rest[0] == ".", path
        name = rest[1:].split(".")[0].split("[")[0]
        assert name in fields, (path, name, sorted(fields))
    return topic


def check_layout(chans):
    layout = json.loads(LAYOUT.read_text())
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(layout)
    panels = layout["configById"]
    assert sorted(leaves(layout["layout"])) == sorted(panels)
    kinds = {p.split("!")[0] for p in panels}
    assert kinds == set(PANEL_KEYS), kinds
    plotted = []
    for pid, cfg in panels.items():
        kind = pid.split("!")[0]
        assert PANEL_KEYS[kind] <= set(cfg), (pid, sorted(cfg))
        if kind == "Map":
            assert chans[cfg["followTopic"]]["schemaName"] == "foxglove.LocationFix"
            for t in cfg["topicColors"]:
                assert chans[t]["schemaName"] == "foxglove.LocationFix", t
        elif kind == "Plot":
            assert cfg["xAxisVal"] in ("timestamp", "index", "custom", "currentCustom")
            for p in cfg["paths"]:
                assert {"value", "enabled", "timestampMethod"} <= set(p), p
                plotted.append(check_path(p["value"], chans))
            if cfg["xAxisVal"] == "custom":
                check_path(cfg["xAxisPath"]["value"], chans)
        else:
            check_path(cfg["topicPath"], chans)
    assert {"/accuracy", "/irregularity", "/nav.filter"} <= set(plotted), plotted


def raw_nav_by_seq(path):
    """{seq: (lat, lon, h) raw f64 bytes} of the recorder's raw nav.filter."""
    out = {}
    with open(path, "rb") as f:
        for _, channel, m in mcap_reader.make_reader(f).iter_messages(topics=["nav.filter"]):
            seq = struct.unpack_from("<Q", m.data, 0)[0]
            out[seq] = m.data[32:56]
    return out


def test_a_websockets_client_subscribes_to_nav_filter_and_decodes_protobuf(tmp_path):
    run = Run(pipeline(tmp_path, "ws", rate="4x", record=True), tmp_path / "out")
    try:
        url = run.url()
        assert url.startswith("ws://127.0.0.1:"), url
        with connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            info, chans = hello(ws)
            assert info["name"].startswith("railnav")
            for t in ["/nav.filter", "/nav.filter/fix", "/nav.filter/pose", "/gnss/fix",
                      "/accuracy", "/irregularity", "/nav.smoothed/pose"]:
                assert t in chans, sorted(chans)
            check_layout(chans)
            nav = chans["/nav.filter"]
            assert nav["schemaName"] == "railnav.NavState" and nav["encoding"] == "protobuf"
            Nav = decoder(nav)
            ws.send(json.dumps({"op": "subscribe",
                                "subscriptions": [{"id": 5, "channelId": nav["id"]}]}))
            got = []
            while len(got) < 200:
                frame = ws.recv(timeout=120)
                assert isinstance(frame, bytes), frame[:200]
                op, sub, log_time = struct.unpack_from("<BIQ", frame, 0)
                assert (op, sub) == (1, 5)
                assert DAY[0] <= log_time < DAY[1], log_time
                got.append(Nav.FromString(frame[13:]))
        run.proc.send_signal(signal.SIGTERM)
        assert run.finish(timeout=60) == 143, "".join(run.log[-40:])
    finally:
        if run.proc.poll() is None:
            run.proc.kill()
    seqs = [m.header.seq for m in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    raw = raw_nav_by_seq(tmp_path / "out" / "nav.mcap")
    for m in got:
        assert struct.pack("<3d", m.lat_rad, m.lon_rad, m.h_m) == raw[m.header.seq], m.header.seq
    viewers = json.loads((tmp_path / "out" / "live.viewers.json").read_text())["viewers"]
    assert len(viewers) == 1 and viewers[0]["sent"] >= 200, viewers
    assert viewers[0]["sent"] + viewers[0]["dropped"] == viewers[0]["offered"], viewers


def stalled_viewer(url):
    """A raw-socket viewer with a small receive buffer: handshake, read the
    advertise, subscribe to every channel, then never read again."""
    host, port = url[len("ws://"):].rsplit(":", 1)
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((host, int(port)))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n").encode())
    f = s.makefile("rb")
    status = f.readline()
    assert b" 101 " in status, status
    while f.readline() not in (b"\r\n", b""):
        pass

    def frame():
        b0, b1 = f.read(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", f.read(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", f.read(8))[0]
        return b0 & 0x0F, f.read(n)

    texts = []
    while len(texts) < 2:
        op, data = frame()
        if op == 1:
            texts.append(json.loads(data))
    assert texts[1]["op"] == "advertise"
    subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(texts[1]["channels"])]
    payload = json.dumps({"op": "subscribe", "subscriptions": subs}).encode()
    mask = os.urandom(4)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    n = len(payload)
    head = (bytes([0x81, 0x80 | n]) if n < 126
            else bytes([0x81, 0x80 | 126]) + struct.pack(">H", n) if n < 65536
            else bytes([0x81, 0x80 | 127]) + struct.pack(">Q", n))
    s.sendall(head + mask + masked)
    return s, f


def outputs(out):
    """Every data file of a run (not the server's own files or the summary)."""
    skip = {"summary.json", "live.endpoint", "live.viewers.json"}
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())
            if p.is_file() and p.name not in skip and not p.name.endswith(".mcap")}


def test_a_viewer_that_stops_reading_leaves_outputs_identical_and_its_drops_counted(tmp_path):
    plain = Run(pipeline(tmp_path, "plain", rate="20x", server=False), tmp_path / "plain")
    assert plain.finish() == 0, "".join(plain.log[-40:])

    run = Run(pipeline(tmp_path, "stall", rate="20x"), tmp_path / "stall")
    s = None
    try:
        s, _ = stalled_viewer(run.url())
        warn = run.wait_line("dropped (it read too slowly)")
        assert run.finish() == 0, "".join(run.log[-40:])
    finally:
        if s:
            s.close()
        if run.proc.poll() is None:
            run.proc.kill()
    a, b = outputs(tmp_path / "plain"), outputs(tmp_path / "stall")
    assert set(a) == set(b) and len(a) >= 4, (sorted(a), sorted(b))
    for name in a:
        assert a[name] == b[name], name
    viewers = json.loads((tmp_path / "stall" / "live.viewers.json").read_text())["viewers"]
    assert len(viewers) == 1, viewers
    v = viewers[0]
    assert v["dropped"] > 0 and v["sent"] + v["dropped"] == v["offered"], v
    assert f"{v['dropped']} dropped" in warn, warn
    summary = json.loads((tmp_path / "stall" / "summary.json").read_text())
    assert summary["ending"] == "finished"
    print(f"stalled viewer: offered {v['offered']}, sent {v['sent']}, dropped {v['dropped']}")


def other_address():
    """An address of this host that is not 127.0.0.1: its outward interface
    (a UDP connect sends nothing), else 127.0.0.2 (also this host, but not
    the address a 127.0.0.1 socket is bound to)."""
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        u.connect(("192.0.2.1", 9))
        ip = u.getsockname()[0]
    except OSError:
        ip = "127.0.0.1"
    finally:
        u.close()
    return ip if ip != "127.0.0.1" else "127.0.0.2"


def test_the_default_bind_is_loopback_and_another_address_must_be_set(tmp_path):
    ip = other_address()
    for bind, reachable in [("127.0.0.1:0", False), ("0.0.0.0:0", True)]:
        tag = "lo" if not reachable else "any"
        run = Run(pipeline(tmp_path, tag, rate="4x", bind=bind), tmp_path / tag)
        try:
            port = int(run.url().rsplit(":", 1)[1])
            try:
                socket.create_connection((ip, port), timeout=10).close()
                ok = True
            except OSError:
                ok = False
            assert ok == reachable, (bind, ip, port)
            run.proc.send_signal(signal.SIGTERM)
            assert run.finish(timeout=60) == 143
        finally:
            if run.proc.poll() is None:
                run.proc.kill()
    # without `bind`, the stage listens on loopback (its declared default)
    r = subprocess.run([BIN, "stages", "foxglove_server"], capture_output=True, text=True)
    assert '"127.0.0.1:8765"' in r.stdout, r.stdout
