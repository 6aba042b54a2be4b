"""Two versions of dettools timed alternately on one log: a pass (track or detect, defaults), the
best of --reps in one process, as a ratio against a plain decode of the same frames in that
process; the other version's package checked out into a temporary worktree and run with this
interpreter (PYTHONPATH), so both share the environment. Alternating is the comparison on these
noisy machines: a whole `make bench` moves by a quarter between two runs.

    .venv/bin/python benchmarks/alternate.py LOG --against fb700d1 --pass track [--rounds 3] [--reps 3]

LOG: a log the pass reads (track: a detected log; detect: an injected one).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# the timing itself, run in a fresh interpreter of either version
ONE = """
import sys, time
from dettools import runtime
runtime.tune_allocator()
from dettools import detect, track
from dettools.log import LogReader, messages
what, log, out, reps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
with LogReader(log) as r:
    data = [m.data for _, _, m in r.messages(["/camera/image"], log_time_order=True)]
def best(f):
    times = []
    for _ in range(reps):
        t = time.perf_counter(); f(); times.append(time.perf_counter() - t)
    return min(times)
def decode_all():
    for x in data:
        messages.decode_image(x)
dec = best(decode_all)
if what == "track":
    t = best(lambda: track.run(log, out, track.TrackConfig(), force=True))
else:
    t = best(lambda: detect.run(log, out, detect.DEFAULT, force=True))
print(f"{t:.3f} {dec:.3f}")
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", type=Path)
    ap.add_argument("--against", required=True, help="the other version: a git revision")
    ap.add_argument("--pass", dest="what", choices=["track", "detect"], default="track")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="det-alternate-") as tmp:
        wt = Path(tmp) / "against"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-f", str(wt), a.against], check=True, capture_output=True)
        try:
            for k in range(a.rounds):
                for name, path in ((a.against, wt), ("working tree", ROOT)):
                    env = {**os.environ, "PYTHONPATH": str(path)}
                    got = subprocess.run([sys.executable, "-c", ONE, a.what, str(a.log), str(Path(tmp) / "out.mcap"), str(a.reps)],
                                         env=env, check=True, capture_output=True, text=True).stdout.split()
                    t, dec = float(got[-2]), float(got[-1])
                    print(f"round {k + 1} {name:>14}: {a.what} {t:.3f} s, decode {dec:.3f} s, {dec / t:.2f}x the decode", flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)


if __name__ == "__main__":
    main()
