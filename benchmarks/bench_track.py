"""Tracking accuracy on clean 720p sim sessions, ideal and realistic camera side by side: RMSE
of /angle/camera against the IMU at the frame times, the share of frames where the marker was
found, and the intervals FDD (defaults) finds on them (every one false: the sessions are clean).

    .venv/bin/python benchmarks/bench_track.py [--per-speed 2] [--seed 42000] [--effects] [--jobs 2]

Speeds: the paper's L1-L4 and the human-like operator; cameras: ideal and realistic
(docs/camera.md), and with --effects each realistic effect alone. Seeds from --seed (42000 is
fresh: no default was chosen on it); the same seed under each camera is the same session.
"""

from __future__ import annotations

import argparse
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import publish  # this folder: writes results/<name>.md
from rich.console import Console
from rich.progress import track as progress
from rich.table import Table

from dettools import detect, registry, topics, track
from dettools.log import LogReader
from dettools.record.camera import EFFECTS
from dettools.record.sim import SimConfig, record_sim
from dettools.track import TrackConfig


def one(job):
    speed, seed, camera, effects, tmp = job
    stem = Path(tmp) / f"{speed}-{seed}-{camera}-{effects or 'all'}"
    log, fdd, out = (Path(f"{stem}{x}.mcap") for x in ("", ".fdd", ".t"))
    record_sim(SimConfig(speed=speed, seed=seed, camera=camera, camera_effects=effects), log)
    false = len(detect.run(log, fdd, detect.DEFAULT))
    fit = track.run(log, out, TrackConfig())
    with LogReader(out) as r:
        t, a = r.angles(topics.ANGLE_CAMERA)
        ti, ai = r.angles(topics.IMU_ANGLE)
    for p in (log, fdd, out):
        p.unlink()
    return {"speed": speed, "seed": seed, "camera": effects or camera, "rmse": float(np.sqrt(np.mean((a - np.interp(t, ti, ai)) ** 2))),
            "found": fit["found"] / fit["frames"], "false": false}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-speed", type=int, default=2, help="sessions per speed and camera")
    ap.add_argument("--seed", type=int, default=42000)
    ap.add_argument("--effects", action="store_true", help="also each realistic effect alone")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    speeds = registry.RECORD_SPEEDS
    cameras = [("ideal", ""), ("realistic", "")] + ([("ideal", e) for e in EFFECTS] if a.effects else [])
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(a.jobs) as ex:
        jobs = [(s, a.seed + k * len(speeds) + i, cam, eff, tmp) for i, s in enumerate(speeds) for k in range(a.per_speed) for cam, eff in cameras]
        res = list(progress(ex.map(one, jobs), total=len(jobs), description="sessions"))
    names = list(dict.fromkeys(r["camera"] for r in res))
    t = Table(title=f"track on clean 720p sim sessions (5 s, {a.per_speed} per speed, seeds from {a.seed}): RMSE vs IMU deg (max) / marker found / FDD intervals")
    t.add_column("speed")
    for n in names:
        t.add_column(n)
    for s in (*speeds, "all"):
        row = [s]
        for n in names:
            got = [r for r in res if r["camera"] == n and (s == "all" or r["speed"] == s)]
            rm = np.array([r["rmse"] for r in got])
            row.append(f"{rm.mean():.3f} ({rm.max():.3f}) / {min(r['found'] for r in got):.1%} / {sum(r['false'] for r in got)}")
        t.add_row(*row)
    Console(width=160).print(t)
    header, rows = publish.from_rich(t)
    every = {n: np.array([r["rmse"] for r in res if r["camera"] == n]) for n in names}
    publish.write("track", t.title, header, rows, headline=[
        (f"Tracking on {len(every['ideal'])} clean sim sessions per camera: RMSE against the IMU, mean (worst), ideal / realistic camera",
         f"{every['ideal'].mean():.3f} ({every['ideal'].max():.3f}) / {every['realistic'].mean():.3f} ({every['realistic'].max():.3f}) deg")])


if __name__ == "__main__":
    main()
