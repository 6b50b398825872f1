#!/usr/bin/env bash
# Kill soak of the demo chain (ingest -> timesync -> mech <-> filter ->
# smoother -> monitor -> output, two recorders) on a survey in KF-GINS files
# (e.g. `railnav sim --scenario straight_1km --out DIR`, 37 min of data),
# paced at RATE; every EVERY_S seconds one stage chosen at random (seeded)
# gets kill -9. Then the same pipeline runs unfaulted at full speed, and the
# output CSVs of both are compared row by row. Prints per kill the stage and
# the restart time (the kill to the restarted stage's "stage ready" log
# line), per stage its restarts / resumed / state_lost / gaps / missed, the
# runs' endings and the rows that differ or are missing.
#
#   tools/soak/kill_demo_soak.sh SURVEY_DIR [EVERY_S=60] [SEED=1] [RATE=1x]
# (RAILNAV_BIN=path uses that binary instead of building the release one;
# it must be named `railnav`)
set -euo pipefail
SURVEY=$(realpath "$1")
EVERY_S=${2:-60}
SEED=${3:-1}
RATE=${4:-1x}
cd "$(dirname "$0")/../.."
ROOT=$PWD
if [ -z "${RAILNAV_BIN:-}" ]; then
  cargo build --release --bin railnav >&2
  RAILNAV_BIN=./target/release/railnav
fi
DIR=$(mktemp -d /tmp/railnav-demosoak.XXXXXX)
NAME="demosoak$$"
pipeline() { # NAME RATE
  sed -e "s/name = \"demo\"/name = \"$1\"/" \
      -e 's/max_restarts = 3/max_restarts = 100\nrestart_backoff_ms = 100/' \
      -e "s/gps_week = 2345/gps_week = 2345\nrate = \"$2\"/" \
      -e "s#\.\./data/sample/config.yaml#$SURVEY/config.yaml#" \
      -e "s#\.\./data/sample/#$SURVEY/#" \
      "$ROOT/pipelines/demo.toml"
}
pipeline "$NAME" "$RATE" > "$DIR/soak.toml"
pipeline "${NAME}ref" max > "$DIR/ref.toml"
STAGES=(ingest timesync mech filter smoother monitor output record_sensors record_nav)
RUST_LOG=info "$RAILNAV_BIN" run "$DIR/soak.toml" --out "$DIR/out" \
  > "$DIR/run.stdout" 2> "$DIR/run.stderr" &
RUN=$!
stage_pid() { # newest `railnav stage NAME --pipeline FILE` process
  pgrep -n -f "railnav stage $1 --pipeline $DIR/soak.toml" || true
}
RANDOM=$SEED
: > "$DIR/kills.txt"
while kill -0 $RUN 2>/dev/null; do
  sleep "$EVERY_S"
  kill -0 $RUN 2>/dev/null || break
  st=${STAGES[$((RANDOM % ${#STAGES[@]}))]}
  pid=$(stage_pid "$st")
  [ -n "$pid" ] || continue
  echo "$(date +%s.%N) $st $pid" >> "$DIR/kills.txt"
  kill -9 "$pid" || true
done
RC=0; wait $RUN || RC=$?
RRC=0
RUST_LOG=info "$RAILNAV_BIN" run "$DIR/ref.toml" --out "$DIR/ref" \
  > "$DIR/ref.stdout" 2> "$DIR/ref.stderr" || RRC=$?
python3 - "$DIR" "$RC" "$RRC" <<'EOT'
import json, re, sys, datetime, glob, os
d, rc, rrc = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
s = json.load(open(f"{d}/out/summary.json"))
r = json.load(open(f"{d}/ref/summary.json"))
log = re.sub(r"\x1b\[[0-9;]*m", "", open(f"{d}/run.stderr").read())
ready = []
for m in re.finditer(r"(\S+Z)\s+INFO stage ready stage=\"(\w+)\".*restarts=(\d+)", log):
    t = datetime.datetime.fromisoformat(m.group(1).replace("Z", "+00:00")).timestamp()
    if int(m.group(3)) > 0:
        ready.append((t, m.group(2)))
replays = re.findall(r"state rebuilt from its input journal.*?stage=\"(\w+)\".*?replayed=(\d+) replay_s=([\d.]+)", log)
print(f"soak run: exit {rc}, ending {s['ending']}, ok {s['ok']}, wall {s['wall_s']:.0f} s")
print(f"reference run (unfaulted, full speed): exit {rrc}, ending {r['ending']}")
times = {}
for line in open(f"{d}/kills.txt"):
    t, stage, pid = line.split()
    t = float(t)
    nxt = [x for x in ready if x[1] == stage and x[0] > t]
    dt = (min(nxt)[0] - t) if nxt else float("nan")
    times.setdefault(stage, []).append(dt)
    print(f"kill -9 {stage:14} pid {pid}: ready again after {dt:.3f} s")
for stage, v in sorted(times.items()):
    v = sorted(x for x in v if x == x)
    if v:
        print(f"restart time {stage:14}: n={len(v)} median {v[len(v)//2]:.3f} s, worst {v[-1]:.3f} s")
by = {}
for st, n, secs in replays:
    by.setdefault(st, []).append((int(n), float(secs)))
for st, v in sorted(by.items()):
    w = max(v, key=lambda x: x[1])
    print(f"journal replay {st:14}: n={len(v)} worst {w[1]:.3f} s ({w[0]} messages)")
for x in s["stages"]:
    print(f"{x['name']:14} restarts {x['restarts']} resumed {x['resumed']} state_lost {x['state_lost']} "
          f"gaps {x['gaps']} missed {x['missed']} undelivered {x['undelivered']} ending {x['ending']}")
for f in sorted(glob.glob(f"{d}/ref/*.csv")):
    n = os.path.basename(f)
    a = open(f).read().splitlines()
    b = open(f"{d}/out/{n}").read().splitlines() if os.path.exists(f"{d}/out/{n}") else []
    diff = sum(1 for x, y in zip(a, b) if x != y)
    print(f"{n}: {len(a)} rows unfaulted, {len(b)} after the kills: {diff} differ, "
          f"{max(0, len(a) - len(b))} missing, {max(0, len(b) - len(a))} extra")
EOT
echo "files in $DIR"
