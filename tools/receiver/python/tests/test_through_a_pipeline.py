"""Promise: UBX made by pyubx2 and NMEA made by pynmeagps (independent
encoders), sent over TCP into a running pipeline's `receiver_source`, come
out of its channels as the values they were given.

The pipeline (receiver_source listening on a free loopback port, file_sink
writing every channel as CSV) is started with `railnav run`; the test waits
for the stage's `<out>/rx.endpoint` file (written once the socket listens),
connects, sends the capture and closes (`end_on_disconnect = true` ends the
run). RAILNAV_BIN names the binary (tools/test.sh sets it); a missing
binary fails the test.
"""

import csv
import datetime
import math
import os
import random
import socket
import subprocess
import time

import pytest
from pynmeagps import GET as NMEA_GET
from pynmeagps import NMEAMessage
from pyubx2 import GET, UBXMessage

RAILNAV = os.environ.get("RAILNAV_BIN", "target/debug/railnav")
GPS_UTC_S = 18  # GPS - UTC since 2017-01-01
WEEK_S = 604800

PIPELINE = """
[pipeline]
name = "{name}"
transport = "shm"
tick_ms = 10

[stages.rx]
kind = "receiver_source"
connect = "tcp://127.0.0.1:0"
format = "{fmt}"
outputs = {outputs}
imu_rate_hz = 200
end_on_disconnect = true

[stages.out]
kind = "file_sink"
format = "csv"
inputs = {outputs}
"""


def run_pipeline(tmp_path, fmt, outputs, stream):
    """Runs the pipeline, feeds `stream` over TCP; returns {channel: rows}."""
    assert os.path.exists(RAILNAV), f"railnav binary not found at {RAILNAV}"
    name = f"pyrx-{fmt}-{os.getpid()}"
    pfile = tmp_path / "rx.toml"
    pfile.write_text(PIPELINE.format(name=name, fmt=fmt, outputs=outputs))
    out = tmp_path / "out"
    log = open(tmp_path / "run.log", "w")
    proc = subprocess.Popen([RAILNAV, "run", str(pfile), "--out", str(out)],
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        endpoint = out / "rx.endpoint"
        deadline = time.monotonic() + 60
        while not endpoint.exists():
            assert proc.poll() is None, (tmp_path / "run.log").read_text()
            assert time.monotonic() < deadline, "no rx.endpoint after 60 s"
            time.sleep(0.01)
        host, port = endpoint.read_text().strip().removeprefix("tcp://").rsplit(":", 1)
        with socket.create_connection((host, int(port))) as s:
            s.sendall(stream)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    assert rc == 0, (tmp_path / "run.log").read_text()

    def rows(ch):
        with open(out / f"out.{ch}.csv") as f:
            return list(csv.DictReader(f))

    return {ch: rows(ch) for ch in ("imu", "gnss") if (out / f"out.{ch}.csv").exists()}


def gps_s(dt):
    """Continuous GPS seconds of a UTC datetime."""
    return (dt - datetime.datetime(1980, 1, 6)).total_seconds() + GPS_UTC_S


def i24(v, t):
    return ((v & 0xFFFFFF) | (t << 24)).to_bytes(4, "little")


def test_ubx_from_pyubx2_through_a_running_pipeline(tmp_path):
    rng = random.Random(7)
    t0 = datetime.datetime(2024, 12, 19, 12, 0, 0)
    stream, imu, fixes = b"", [], []
    tag0, n = 100_000, 400  # 2 s at 200 Hz, 1 ms ticks
    for k in range(n):
        gyro = [rng.randint(-400_000, 400_000) for _ in range(3)]
        acc = [rng.randint(-20_000, 20_000) for _ in range(3)]
        tag = tag0 + 5 * k
        blocks = b"".join(i24(v, ty) + tag.to_bytes(4, "little")
                          for v, ty in zip(gyro + acc, [14, 13, 5, 16, 17, 18]))
        stream += UBXMessage("ESF", "ESF-RAW", GET, payload=bytes(4) + blocks).serialize()
        # ESF-RAW axes: 14 gyro x, 13 gyro y, 5 gyro z, 16/17/18 accel x/y/z
        imu.append(([math.radians(v / 4096) for v in gyro], [v / 1024 for v in acc]))
        if k % 50 == 0:  # NAV-PVT at 4 Hz
            t = t0 + datetime.timedelta(milliseconds=5 * k)
            lat, lon = round(51 + rng.uniform(-1, 1), 7), round(-114 + rng.uniform(-1, 1), 7)
            h_mm = rng.randint(0, 2_000_000)
            stream += UBXMessage(
                "NAV", "NAV-PVT", GET, iTOW=round((gps_s(t) % WEEK_S) * 1000),
                year=t.year, month=t.month, day=t.day, hour=t.hour, min=t.minute,
                second=t.second, validDate=1, validTime=1, fullyResolved=1, tAcc=30,
                nano=t.microsecond * 1000, fixType=3, gnssFixOk=1, carrSoln=2, numSV=21,
                lon=lon, lat=lat, height=h_mm, hMSL=h_mm + 17_000, hAcc=12, vAcc=20,
                velN=0, velE=0, velD=0, gSpeed=0, headMot=0, sAcc=10, headAcc=1.0, pDOP=1.1,
            ).serialize()
            fixes.append((gps_s(t), lat, lon, h_mm / 1000))
    got = run_pipeline(tmp_path, "ubx",
                       '{ imu = "imu.raw", gnss = "gnss.raw", time = "time.raw" }', stream)

    assert len(got["imu"]) == n
    for k, (row, (w, f)) in enumerate(zip(got["imu"], imu)):
        assert float(row["t_s"]) == pytest.approx((tag0 + 5 * k) * 1e-3, abs=1e-9)
        dt = float(row["dt_s"])
        assert dt == (0.0 if k == 0 else pytest.approx(0.005, abs=1e-9))
        if k == 0:
            continue
        for ax, c in enumerate("xyz"):
            assert float(row[f"dtheta_{c}_rad"]) == pytest.approx(w[ax] * dt, rel=1e-9, abs=1e-15)
            assert float(row[f"dvel_{c}_mps"]) == pytest.approx(f[ax] * dt, rel=1e-9, abs=1e-15)

    assert len(got["gnss"]) == len(fixes)
    for row, (t, lat, lon, h) in zip(got["gnss"], fixes):
        assert float(row["t_s"]) == pytest.approx(t, abs=1e-6)
        assert float(row["lat_rad"]) == pytest.approx(math.radians(lat), abs=1e-12)
        assert float(row["lon_rad"]) == pytest.approx(math.radians(lon), abs=1e-12)
        assert float(row["h_m"]) == pytest.approx(h, abs=1e-9)
        # hAcc 12 mm spread over north and east; vAcc 20 mm
        assert float(row["std_n_m"]) == pytest.approx(0.012 / math.sqrt(2), rel=1e-9)
        assert float(row["std_d_m"]) == pytest.approx(0.020, rel=1e-9)
        assert int(row["n_sats"]) == 21


def test_nmea_from_pynmeagps_through_a_running_pipeline(tmp_path):
    rng = random.Random(8)
    t0 = datetime.datetime(2024, 12, 19, 12, 0, 0)
    text, fixes = b"", []
    for k in range(20):
        t = t0 + datetime.timedelta(milliseconds=250 * k)
        lat, lon = 51 + rng.uniform(-1, 1), -114 + rng.uniform(-1, 1)
        alt, sep = round(rng.uniform(0, 2000), 4), round(rng.uniform(-40, 40), 4)
        sd = [round(rng.uniform(0.005, 0.5), 3) for _ in range(3)]
        tt = t.time()
        text += NMEAMessage("GN", "ZDA", NMEA_GET, time=tt, day=t.day, month=t.month,
                            year=t.year, ltzh="00", ltzn="00").serialize()
        text += NMEAMessage(
            "GN", "GGA", NMEA_GET, hpnmeamode=True, time=tt, lat=lat, NS="N", lon=lon,
            EW="W", quality=4, numSV=14, HDOP=0.8, alt=alt, altUnit="M", sep=sep,
            sepUnit="M", diffAge="", diffStation="",
        ).serialize()
        text += NMEAMessage("GN", "GST", NMEA_GET, time=tt, rangeRms=0.1, stdMajor=sd[0],
                            stdMinor=sd[1], orient=0.0, stdLat=sd[0], stdLong=sd[1],
                            stdAlt=sd[2]).serialize()
        fixes.append((gps_s(t), lat, lon, alt + sep, sd))
    got = run_pipeline(tmp_path, "nmea", '{ gnss = "gnss.raw", time = "time.raw" }', text)

    assert len(got["gnss"]) == len(fixes)
    arcmin_1e7_rad = math.radians(1e-7 / 60)  # hpnmeamode: 7 decimals of minutes
    for row, (t, lat, lon, h, sd) in zip(got["gnss"], fixes):
        assert float(row["t_s"]) == pytest.approx(t, abs=0.5e-3)
        assert abs(float(row["lat_rad"]) - math.radians(lat)) <= arcmin_1e7_rad
        # pynmeagps is given west longitude as a negative number with EW="W"
        assert abs(abs(float(row["lon_rad"])) - math.radians(abs(lon))) <= arcmin_1e7_rad
        assert float(row["h_m"]) == pytest.approx(h, abs=1e-3)
        assert [float(row[k]) for k in ("std_n_m", "std_e_m", "std_d_m")] == pytest.approx(sd, abs=1e-6)
        assert int(row["n_sats"]) == 14
