"""What `det process` costs on a log, stage by stage: each stage's wall time and the CPU time it
used (every thread of the process, from getrusage), and the repair's parts, beside a plain decode of the log's frames
(full colour, luma, and the half-size colour detect reads) in the same run. Two cores give at
most 2 s of CPU a second: a stage's CPU over two is the least wall time it could take on them
at the same work (docs/performance.md, "The profile of det process").

    .venv/bin/python benchmarks/profile_process.py LOG [--out OUT.mcap]

e.g. on the 3-gap 60 s log of benchmarks/long_log.sh:

    .venv/bin/python benchmarks/profile_process.py /tmp/dettools-long/i3.mcap
"""

from __future__ import annotations

import argparse
import resource
import time

from rich.console import Console
from rich.table import Table

from dettools import detect, process, repair, runtime, track
from dettools.log import LogReader, messages
from dettools.log.passes import Pass
from dettools.repair.evidence import readings as evidence
from dettools.repair.frames import video
from dettools.repair.series import angles


def cpu() -> float:
    """CPU seconds this process has used (user and system, all threads)."""
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log")
    ap.add_argument("--out", default="/tmp/profile_process.mcap", help="where det process writes (overwritten)")
    a = ap.parse_args()
    runtime.configure()
    rows = []
    with LogReader(a.log) as r:
        data = [m.data for _, _, m in r.messages(["/camera/image"], log_time_order=True)]
    for name, decode in (("decode: full colour", messages.decode_image), ("decode: luma", messages.decode_gray),
                         ("decode: half-size colour", lambda d: messages.decode_image(d, 2))):
        w, c = time.perf_counter(), cpu()
        for x in data:
            decode(x)
        rows.append((name, time.perf_counter() - w, cpu() - c))
    n = len(data)
    del data
    # each stage's run, and the repair's parts, timed where their callers look them up (a part
    # is listed as it ends: the repair's before the repair)
    parts = [("detect", detect, "run"), ("track", track, "run"), ("repair", repair, "run"),
             ("  repair: the gaps' evidence", evidence, "gather"), ("  repair: the stretches degraded, read, their evidence", angles, "validation"),
             ("  repair: the scan of track's markers", video, "_scan"), ("  repair: the frame method on the gaps", video, "_repair"),
             ("  repair: the frame method on the stretches (--frame-bands model)", video, "_validate"),
             ("  repair: the frame method's stretches scored by its prior", video, "_validate_by_prior"), ("  repair: the angle methods", angles, "prepare"),
             ("  repair: the copy with the new channels", Pass, "write")]
    for name, owner, attr in parts:
        real = getattr(owner, attr)

        def timed(*args, _real=real, _name=name, **kw):
            w, c = time.perf_counter(), cpu()
            try:
                return _real(*args, **kw)
            finally:
                rows.append((_name, time.perf_counter() - w, cpu() - c))

        setattr(owner, attr, timed)
    w, c = time.perf_counter(), cpu()
    process.run(a.log, a.out, process.ProcessConfig(), force=True)
    rows.append(("det process (all of it)", time.perf_counter() - w, cpu() - c))
    t = Table(title=f"{a.log}: {n} frames")
    for col in ("part", "wall s", "CPU s", "cores used", "CPU / 2 (its floor on 2 cores), s"):
        t.add_column(col, justify="left" if col == "part" else "right")
    for name, wall, used in rows:
        t.add_row(name, f"{wall:.2f}", f"{used:.2f}", f"{used / wall:.2f}", f"{used / 2:.2f}")
    Console().print(t)


if __name__ == "__main__":  # det process's spans start worker processes by spawning
    main()
