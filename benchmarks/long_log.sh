#!/bin/bash
# The 60 s 1280x720 log of docs/performance.md: every pass timed whole (start-up included) against a
# plain decode of the same frames and a copy of the log, in one run.
#   bash benchmarks/long_log.sh [DIR]     (DIR: where the logs go, about 5 GB; default /tmp/dettools-long)
# The log: a sim session (L2, seed 5) with three 1 s occlusions at frames 300, 900 and 1500 (and
# the same with the first alone, and none), each detected and tracked with the defaults.
set -e
D=${1:-/tmp/dettools-long}; B=$(cd "$(dirname "$0")/.." && pwd)/.venv/bin; O=$D/times.txt
mkdir -p "$D"; : > "$O"
q() { "$@" > /dev/null 2>&1; }
q $B/det record --source sim --speed L2 --seed 5 --seconds 60 --width 1280 --height 720 -o $D/raw.mcap --force
q $B/det inject $D/raw.mcap --kind occlusion --interval 300:330 -o $D/i1.mcap --force
q $B/det inject $D/i1.mcap --kind occlusion --interval 900:930 -o $D/i2.mcap --force
q $B/det inject $D/i2.mcap --kind occlusion --interval 1500:1530 -o $D/i3.mcap --force
for x in raw i1; do q $B/det detect $D/$x.mcap -o $D/$x-d.mcap --force; q $B/det track $D/$x-d.mcap -o $D/$x-t.mcap --force; done
# the reference decode in a fresh interpreter, with glibc's allocator as it comes and tuned as the
# det command tunes it (dettools/runtime.py); the faster is the reference
for how in default tuned; do $B/python - "$D" $how >> "$O" <<'P'
import sys, time
from dettools import runtime
if sys.argv[2] == "tuned":
    runtime.tune_allocator()
from dettools.log import LogReader, messages
with LogReader(f"{sys.argv[1]}/i3.mcap") as r:
    data = [m.data for _, _, m in r.messages(["/camera/image"], log_time_order=True)]
t = time.perf_counter()
for x in data:
    messages.decode_image(x)
print(f"decode {len(data)} frames, allocator {sys.argv[2]}, {time.perf_counter() - t:.2f} s")
P
done
$B/python - "$D" >> "$O" <<'P'
import sys, time
from dettools.log import LogReader
from dettools.log.writer import LogWriter
d = sys.argv[1]
t = time.perf_counter()
with LogReader(f"{d}/raw-t.mcap") as r, LogWriter(f"{d}/copy.mcap", force=True) as w:
    w.copy_forward(r)
print(f"copy of the clean tracked log {time.perf_counter() - t:.2f} s")
P
T() { /usr/bin/time -f "$1 %e s %M kB" "${@:2}" > /dev/null 2>> $D/err.txt; tail -1 $D/err.txt >> $O; }
T "detect i3" $B/det detect $D/i3.mcap -o $D/i3-d.mcap --force
T "track after detect i3" $B/det track $D/i3-d.mcap -o $D/i3-t.mcap --force
T "track on its own scan i3" $B/det track $D/i3.mcap -o $D/i3-own.mcap --force
T "repair diffusion, no interval" $B/det repair $D/raw-t.mcap --method diffusion -o $D/r0.mcap --force
T "repair diffusion, 1 gap" $B/det repair $D/i1-t.mcap --method diffusion -o $D/r1.mcap --force
T "repair diffusion, 3 gaps" $B/det repair $D/i3-t.mcap --method diffusion -o $D/r3.mcap --force
T "repair gp, 1 gap" $B/det repair $D/i1-t.mcap --method gp -o $D/g1.mcap --force
T "repair gp, 3 gaps" $B/det repair $D/i3-t.mcap --method gp -o $D/g3.mcap --force
T "process (gp, diffusion), 3 gaps" $B/det process $D/i3.mcap -o $D/p3.mcap --force
cat "$O"
