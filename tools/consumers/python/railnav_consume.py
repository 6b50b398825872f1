#!/usr/bin/env python3
"""Subscribe to a railnav channel over iceoryx2 shared memory and print or
save its messages.

    pip install -r tools/consumers/python/requirements.txt
    python3 tools/consumers/python/railnav_consume.py --pipeline demo \
        --channel nav.filter --kind nav --csv nav.csv

It opens the consumer tap ``railnav/<pipeline>/<channel>/tap`` (or, with
``--direct``, ``railnav/<pipeline>/<channel>`` itself, allowed only for
``drop_oldest`` channels and ``health``). It never creates a service and it
requires ``enable_safe_overflow = true``: opening a lossless (``block``)
service fails, so this consumer can never slow the pipeline down; when it is
too slow it loses the oldest samples, and it counts them from the sequence
numbers. See docs/channels.md.

It polls (drains every ``--poll-ms``, default 10 ms) instead of waiting on
events: robust against lost wake-ups, ~1% of a core. It ends on the
END_OF_STREAM flag, after ``--count`` messages, after ``--idle-timeout``
seconds of silence (off by default: silence is not the end of a stream), or
on Ctrl-C.
"""

import argparse
import csv
import ctypes
import json
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import railnav_channels as rc  # noqa: E402


def flatten(prefix, v, out):
    if isinstance(v, ctypes.Structure):
        for n, _ in v._fields_:
            if not n.startswith("_"):
                flatten(f"{prefix}{n}.", getattr(v, n), out)
    elif isinstance(v, ctypes.Array):
        for i, x in enumerate(v):
            flatten(f"{prefix[:-1]}[{i}].", x, out)
    else:
        out[prefix[:-1]] = v
    return out


def open_subscriber(iox2, node, service, cls, buffer, wait_s):
    """Open (never create) ``service`` with safe overflow; retry until it exists."""
    name = iox2.ServiceName.new(service)
    deadline = time.monotonic() + wait_s
    while True:
        try:
            svc = (
                node.service_builder(name)
                .publish_subscribe(cls)
                .enable_safe_overflow(True)
                .open()
            )
            break
        except Exception as e:  # PublishSubscribeOpenError
            text = repr(e)
            if "DoesNotExist" not in text and "InsufficientPermissions" not in text:
                # IncompatibleOverflowBehavior: a lossless channel; IncompatibleTypes:
                # wrong --kind or layout version. Both are permanent.
                raise SystemExit(f"railnav_consume: cannot open {service}: {text}")
            if time.monotonic() > deadline:
                raise SystemExit(f"railnav_consume: service {service} does not exist (waited {wait_s} s)")
            time.sleep(0.01)
    b = svc.subscriber_builder()
    if buffer:
        b = b.buffer_size(buffer)
    sub = b.create()
    sub.receive()  # attach right away (see shared notes: start-up loss)
    return svc, sub


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pipeline", required=True, help="pipeline name ([pipeline] name in the TOML)")
    ap.add_argument("--channel", required=True, help="railnav channel, e.g. nav.filter")
    ap.add_argument("--kind", required=True, choices=sorted(rc.BY_KIND), help="message kind of the channel")
    ap.add_argument("--direct", action="store_true", help="subscribe to the channel itself (drop_oldest channels, health)")
    ap.add_argument("--buffer", type=int, default=0, help="subscriber buffer (<= the channel's buffer); default: the service's maximum")
    ap.add_argument("--count", type=int, default=0, help="stop after N messages")
    ap.add_argument("--idle-timeout", type=float, default=0.0, help="stop after S seconds without messages (0 = never)")
    ap.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the service to appear")
    ap.add_argument("--poll-ms", type=float, default=10.0, help="drain interval, ms")
    ap.add_argument("--csv", type=Path, help="write flattened messages to this CSV file")
    ap.add_argument("--jsonl", type=Path, help="write messages as JSON lines to this file")
    ap.add_argument("--quiet", action="store_true", help="do not print messages to stdout")
    a = ap.parse_args(argv)

    import iceoryx2 as iox2

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    cls = rc.BY_KIND[a.kind]
    service = f"railnav/{a.pipeline}/{a.channel}" + ("" if a.direct else "/tap")
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    _svc, sub = open_subscriber(iox2, node, service, cls, a.buffer, a.wait)
    print(f"railnav_consume: subscribed to {service} ({cls.type_name()})", file=sys.stderr)

    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(flag=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))

    csv_file = csv_writer = None
    jsonl = open(a.jsonl, "w") if a.jsonl else None
    received = lost = 0
    last_seq = None
    eos = False
    last_msg = time.monotonic()
    try:
        while not stop["flag"] and not eos:
            got = False
            while True:
                s = sub.receive()
                if s is None:
                    break
                got = True
                msg = cls.from_buffer_copy(s.payload().contents)
                s.delete()  # release the shared-memory sample at once
                h = rc.header_of(msg)
                if h.flags & rc.FLAG_END_OF_STREAM:
                    eos = True  # an EOS message carries no data
                    break
                if last_seq is not None and h.seq > last_seq + 1:
                    lost += h.seq - last_seq - 1
                last_seq = h.seq
                received += 1
                row = flatten("", msg, {})
                if csv_file is None and a.csv:
                    csv_file = open(a.csv, "w", newline="")
                    csv_writer = csv.DictWriter(csv_file, fieldnames=list(row))
                    csv_writer.writeheader()
                if csv_writer:
                    csv_writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in row.items()})
                if jsonl:
                    jsonl.write(json.dumps(rc.to_dict(msg)) + "\n")
                if not a.quiet:
                    print(f"{a.channel} seq={h.seq} t_s={h.t_s!r}", flush=False)
                if a.count and received >= a.count:
                    stop["flag"] = True
                    break
            now = time.monotonic()
            if got:
                last_msg = now
            elif a.idle_timeout and now - last_msg > a.idle_timeout:
                print(f"railnav_consume: no message for {a.idle_timeout} s, stopping", file=sys.stderr)
                break
            if not stop["flag"] and not eos:
                time.sleep(a.poll_ms / 1000.0)
    finally:
        if csv_file:
            csv_file.close()
        if jsonl:
            jsonl.close()
    print(
        f"railnav_consume: {received} messages, {lost} lost to overflow (sequence gaps), "
        f"end_of_stream={'yes' if eos else 'no'}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
