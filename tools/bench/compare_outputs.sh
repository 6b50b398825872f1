#!/usr/bin/env bash
# Byte-for-byte comparison of every data output of two railnav binaries, for
# changes that must not move a bit (refactors, speed work):
#   tools/bench/compare_outputs.sh BASE_BIN NEW_BIN [WORKDIR]
# Compares, on data/sample and on a `railnav sim` survey:
# - `railnav process` outputs (.nav, std, IMU errors) over every transport;
# - `railnav run pipelines/demo.toml` file-sink outputs;
# - the messages of an MCAP recording of every demo channel (`mcap dump`;
#   the files themselves hold wall-clock publish times).
# Prints one line per comparison and exits non-zero on any difference.
set -uo pipefail
base=$(realpath "$1"); new=$(realpath "$2")
root=$(cd "$(dirname "$0")/../.." && pwd)
work=${3:-$(mktemp -d /tmp/railnav-compare.XXXXXX)}
mkdir -p "$work"
fail=0
same() { # label, dir_a, dir_b
  if diff -rq "$2" "$3" >/dev/null; then echo "identical  $1 ($(find "$2" -type f | wc -l) files)";
  else echo "DIFFERENT  $1"; diff -rq "$2" "$3" | head -5; fail=1; fi
}
run_pair() { # label, command args... (OUT replaced by the output dir)
  local label=$1; shift
  for who in base new; do
    local bin=$base; [ $who = new ] && bin=$new
    local out="$work/$label/$who"; rm -rf "$out"; mkdir -p "$out"
    "$bin" "${@//OUT/$out}" >"$work/$label/$who.log" 2>&1 || { echo "FAILED     $label ($who): see $work/$label/$who.log"; fail=1; }
    # the pipeline file `process` generates for a transport run is named after its pid;
    # process's summary.json holds wall-clock figures (its counts are in the logs)
    rm -f "$out/railnav_process_pipeline.toml" "$out/summary.json"
  done
}
run_both() { run_pair "$@"; same "$1" "$work/$1/base" "$work/$1/new"; }
survey="$work/sim_straight_1km_s1"
[ -d "$survey" ] || "$base" sim --scenario straight_1km --seed 1 --out "$survey" >/dev/null 2>&1
for t in direct inproc shm; do
  run_both "process-sample-$t" process "$root/data/sample/config.yaml" --transport $t --out OUT
done
run_both "process-sim-s1" process "$survey/config.yaml" --out OUT
# the demo (it records every channel itself), under its own pipeline name so
# that concurrent comparisons do not collide
sed -e "s#\.\./data/sample#$root/data/sample#g" -e "s#^name = \"demo\"#name = \"cmp$$\"#" \
  "$root/pipelines/demo.toml" > "$work/demo_rec.toml"
run_pair "run-demo" run "$work/demo_rec.toml" --out OUT
for who in base new; do
  bin=$base; [ $who = new ] && bin=$new
  # every message of every recording, every column but publish_time_ns (wall
  # clock), sorted: a recorder interleaves channels in arrival order, which the
  # scheduling decides
  for f in $(find "$work/run-demo/$who" -name '*.mcap' | sort); do
    "$bin" mcap dump "$f" 2>/dev/null | grep -v '^#\|^channel\|^$' \
      | awk -F, -v OFS=, '{$3=""; print}'
  done | LC_ALL=C sort > "$work/run-demo/$who.dump"
  # summary/timing files hold wall-clock figures: compare data outputs only
  find "$work/run-demo/$who" \( -name '*.mcap' -o -name 'summary.json' -o -name '*.log' \) -delete
done
same "run-demo (file sinks)" "$work/run-demo/base" "$work/run-demo/new"
if cmp -s "$work/run-demo/base.dump" "$work/run-demo/new.dump"; then
  echo "identical  run-demo MCAP messages ($(wc -l < "$work/run-demo/new.dump") dump lines)"
else echo "DIFFERENT  run-demo MCAP messages"; fail=1; fi
exit $fail
