#!/usr/bin/env bash
# Full soak of the railnav runtime: COUNT messages (default 5 000 000) over
# HOPS process hops (default 5: source -> 4 relays -> sink), iceoryx2 shm,
# release build. Passes when the sink received every message, in order, and
# no stage reports a gap, an undelivered send or a restart.
#
#   tools/soak/soak.sh [COUNT] [HOPS]
set -euo pipefail
COUNT=${1:-5000000}
HOPS=${2:-5}
cd "$(dirname "$0")/../.."
cargo build --release --bin railnav >&2
DIR=$(mktemp -d /tmp/railnav-soak.XXXXXX)
NAME="soak$$"
{
  cat <<EOT
[pipeline]
name = "$NAME"
tick_ms = 10

[stages.src]
kind = "pattern_source"
outputs = { imu = "h0" }
count = $COUNT
batch = 4096

[channels.h0]
type = "imu"
tap = false
EOT
  for ((h = 1; h < HOPS; h++)); do
    cat <<EOT

[stages.r$h]
kind = "passthrough"
inputs = { in = "h$((h - 1))" }
outputs = { out = "h$h" }

[channels.h$h]
type = "imu"
tap = false
EOT
  done
  cat <<EOT

[stages.sink]
kind = "stats_sink"
inputs = { last = "h$((HOPS - 1))" }
EOT
} > "$DIR/soak.toml"
START=$(date +%s.%N)
RUST_LOG=warn ./target/release/railnav run "$DIR/soak.toml" --out "$DIR/out"
END=$(date +%s.%N)
python3 - "$DIR/out" "$COUNT" "$START" "$END" <<'EOT'
import json, sys
out, count, t0, t1 = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
s = json.load(open(f"{out}/summary.json"))
st = json.load(open(f"{out}/sink.stats.json"))["last"]
bad = [x["name"] for x in s["stages"] if x["gaps"] or x["undelivered"] or x["restarts"]]
wall = t1 - t0
print(f"soak: {st['count']} of {count} messages, seq discontinuities {st['seq_discontinuities']}, "
      f"non-increasing t {st['non_increasing_t']}, stages with gaps/undelivered/restarts: {bad or 'none'}; "
      f"{wall:.1f} s wall, {count / wall:.0f} msg/s end to end")
ok = s["ok"] and st["count"] == count and st["seq_discontinuities"] == 0 and not bad
print("PASS" if ok else "FAIL")
sys.exit(0 if ok else 1)
EOT
rm -rf "$DIR"
