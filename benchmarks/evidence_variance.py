"""The evidence inside anomalous intervals (dettools/repair/evidence/readings.py), measured on sim logs:
per kind of reading (evidence.SOURCES), how many anomalous frames it reads and its RMS error
against the IMU (its variance is the square: evidence.VARIANCE), and the RMSE over the whole
interval of the angle methods with and without it (`det repair --evidence auto|none`).

Calibration logs: seeds from 20000 (the training logs use 10000-10023, the benchmarks 7000,
9000, 12000 and 40000), L1-L4, every anomaly kind, the paper's 1.5 s interval (52:97).

    .venv/bin/python benchmarks/evidence_variance.py [--per-cell 2] [--seed 20000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import track as progress
from rich.table import Table

from dettools import detect, inject, registry, repair, topics
from dettools import track as track_stage
from dettools.log import LogReader
from dettools.record.sim import SimConfig, record_sim
from dettools.repair.config import RepairConfig
from dettools.repair.evidence.readings import SOURCES, gather
from dettools.repair.series.angles import tracked

METHODS = ("spline", "gp")


def one(kind: str, speed: str, seed: int, tmp: Path) -> dict:
    raw, inj, fdd, trk = (tmp / f"{kind}-{speed}-{seed}-{x}.mcap" for x in ("raw", "inj", "fdd", "trk"))
    record_sim(SimConfig(speed=speed, seed=seed), raw)
    inject.run(raw, inj, inject.InjectConfig(kind=kind, start_frame=52, end_frame=97, seed=seed))
    detect.run(inj, fdd, detect.DEFAULT)
    track_stage.run(fdd, trk, track_stage.TrackConfig())
    with LogReader(trk) as r:
        times, angle, valid = tracked(r, trk)
        ev = gather(r, angle, valid)
        ti, ai = r.angles(topics.IMU_ANGLE)
    truth = np.interp(times, ti, ai)
    inside = np.zeros(len(times), bool)
    inside[52:97] = True
    out = {"kind": kind, "speed": speed, "seed": seed, "frames": int(inside.sum()), "readings": {}}
    for s in SOURCES:
        pick = np.array([x == s for x in ev.source]) & ~ev.rejected
        out["readings"][s] = (ev.angle[pick] - truth[pick]).tolist()
    out["rejected"] = int(ev.rejected.sum())
    for mode in registry.EVIDENCE:
        rep = tmp / f"{kind}-{speed}-{seed}-{mode}.mcap"
        repair.run(trk, rep, RepairConfig(methods=METHODS, evidence=mode))
        with LogReader(rep) as r:
            for m in METHODS:
                _, a = r.angles(topics.angle(m))
                out[f"{m}-{mode}"] = float(np.sqrt(np.mean((a[inside] - truth[inside]) ** 2)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-cell", type=int, default=2)
    ap.add_argument("--seed", type=int, default=20000)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    cells = [(k, s, a.seed + 10 * i + j) for i, (k, s) in enumerate((k, s) for k in registry.KINDS for s in registry.SPEEDS)
             for j in range(a.per_cell)]
    with tempfile.TemporaryDirectory() as tmp:
        rows = [one(k, s, seed, Path(tmp)) for k, s, seed in progress(cells, description="logs")]
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    t = Table(title="readings inside 1.5 s anomalies (52:97), by kind: frames read, RMS error vs IMU (deg)")
    for c in ("anomaly", "frames", *SOURCES, "rejected", *(f"{m} {e}" for m in METHODS for e in registry.EVIDENCE)):
        t.add_column(c)
    for kind in registry.KINDS:
        rs = [r for r in rows if r["kind"] == kind]
        cells_ = [kind, str(sum(r["frames"] for r in rs))]
        for s in SOURCES:
            err = np.concatenate([np.array(r["readings"][s]) for r in rs])
            cells_.append(f"{err.size}, {np.sqrt(np.mean(err ** 2)):.2f}" if err.size else "0")
        cells_.append(str(sum(r["rejected"] for r in rs)))
        for m in METHODS:
            for e in registry.EVIDENCE:
                cells_.append(f"{np.exp(np.mean(np.log([r[f'{m}-{e}'] for r in rs]))):.2f}")
        t.add_row(*cells_)
    Console(width=160).print(t)
    print("(method columns: geometric mean over the logs of the RMSE over the whole interval, deg)")
    allerr = {s: np.concatenate([np.array(r["readings"][s]) for r in rows]) for s in SOURCES}
    print("variance (deg^2) by kind of reading, all anomalies:", {s: round(float(np.mean(e ** 2)), 3) for s, e in allerr.items() if e.size})


if __name__ == "__main__":
    main()
