#!/bin/bash
# The mixed 60 s log of docs/performance.md: a 720x720 sim session (L2, seed 42) with three 1 s
# anomalies of three kinds (occlusion at 300:330, lighting at 900:930, impulse noise at
# 1500:1530; m3.mcap) and the first alone (m1.mcap), each detected and tracked; then, timed whole
# (start-up included), `det repair --method diffusion` with its defaults on both, twice, and `det
# process` on the raw 3-gap log. A gap's cost is (3-gap pass - 1-gap pass) / 2: the two later gaps
# are of kinds the first is not, so each brings its own self-validation stretches.
#   bash benchmarks/mixed_log.sh [DIR]     (DIR: where the logs go, about 1.5 GB; default /tmp/dettools-mixed)
set -e
D=${1:-/tmp/dettools-mixed}; B=$(cd "$(dirname "$0")/.." && pwd)/.venv/bin; O=$D/times.txt
mkdir -p "$D"; : > "$O"
q() { "$@" > /dev/null 2>&1; }
q $B/det record --source sim --speed L2 --seed 42 --seconds 60 -o $D/raw.mcap --force
q $B/det inject $D/raw.mcap --kind occlusion --interval 300:330 -o $D/m1.mcap --force
q $B/det inject $D/m1.mcap --kind lighting --interval 900:930 -o $D/m2.mcap --force
q $B/det inject $D/m2.mcap --kind noise --interval 1500:1530 -o $D/m3.mcap --force
for x in m1 m3; do q $B/det detect $D/$x.mcap -o $D/$x-d.mcap --force; q $B/det track $D/$x-d.mcap -o $D/$x-t.mcap --force; done
T() { /usr/bin/time -f "$1 %e s" "${@:2}" > /dev/null 2>> $D/err.txt; tail -1 $D/err.txt >> $O; }
for k in 1 2; do
  T "repair diffusion, 1 gap" $B/det repair $D/m1-t.mcap --method diffusion -o $D/r1.mcap --force
  T "repair diffusion, 3 gaps" $B/det repair $D/m3-t.mcap --method diffusion -o $D/r3.mcap --force
done
T "process (gp, diffusion), 3 gaps" $B/det process $D/m3.mcap -o $D/p3.mcap --force
cat "$O"
