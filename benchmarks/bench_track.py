"""Tracking accuracy on clean 720p sim sessions: RMSE of /angle/camera against the IMU at the
frame times, and the fraction of frames where the marker was found.

    .venv/bin/python benchmarks/bench_track.py [--logs 8] [--jobs 2]
"""

from __future__ import annotations

import argparse
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from dettools import registry, topics, track
from dettools.log import LogReader
from dettools.record.sim import SimConfig, record_sim
from dettools.track import TrackConfig


def one(args):
    speed, seed, tmp = args
    log, out = Path(tmp) / f"{speed}-{seed}.mcap", Path(tmp) / f"{speed}-{seed}.t.mcap"
    record_sim(SimConfig(speed=speed, seed=seed), log)
    fit = track.run(log, out, TrackConfig())
    with LogReader(out) as r:
        t, a = r.angles(topics.ANGLE_CAMERA)
        ti, ai = r.angles(topics.IMU_ANGLE)
    return speed, seed, float(np.sqrt(np.mean((a - np.interp(t, ti, ai)) ** 2))), fit["found"] / fit["frames"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(a.jobs) as ex:
        jobs = [(registry.SPEEDS[i % 4], 700 + i, tmp) for i in range(a.logs)]
        res = list(ex.map(one, jobs))
    t = Table(title="track on clean 720p sim sessions (5 s each)")
    for c in ("speed", "seed", "RMSE vs IMU (deg)", "marker found"):
        t.add_column(c)
    for speed, seed, rmse, found in res:
        t.add_row(speed, str(seed), f"{rmse:.3f}", f"{found:.1%}")
    r = np.array([x[2] for x in res])
    t.add_row("all", "", f"{r.mean():.3f} mean, {r.max():.3f} max", f"{np.mean([x[3] for x in res]):.1%}")
    Console(width=100).print(t)


if __name__ == "__main__":
    main()
