"""The evidence grid: every repair method with and without the evidence inside the
intervals (`det repair --evidence none|auto`), on fresh sim logs.

    .venv/bin/python benchmarks/bench_evidence.py [--per-cell 2] [--seed 33000] [--jobs 2] [--variant] [--camera realistic] [-o DIR]
    .venv/bin/python benchmarks/bench_evidence.py --methods linear,spline --merge   # rerun some methods, into the saved rows
    .venv/bin/python benchmarks/bench_evidence.py --kinds out-of-frame --merge       # rerun one kind's logs, into the saved rows

Cells: the four anomaly kinds x L1-L4 x the paper's three intervals (0.5 s 68:83, 1 s 60:90,
1.5 s 52:97), --per-cell logs each, seeds from --seed (the training logs are 10000-10023,
the evidence variances 20000, the other benchmarks 7000, 8000, 9000, 12000 and 40000; 31000
is the evidence's tuning set now, so report on 33000 and, with --variant, 34000; 46000 is the
ideal-against-realistic grid of docs/camera.md). --variant: sessions with the block wandering (90 px) and the room light drifting
(+30% over the session) instead of the still scene. Each log goes through detect, track and
repair with every method both ways; the score is the RMSE over the whole injected interval
against the IMU. Prints per (kind, speed) and per (kind, duration) the geometric means, then
the issue's checks one by one; every log's row goes to DIR/results.json.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import publish  # this folder: writes results/<name>.md
from rich.console import Console
from rich.progress import track as progress
from rich.table import Table

from dettools import detect, inject, registry, repair, topics
from dettools import track as track_stage
from dettools.log import LogReader
from dettools.record.sim import SimConfig, record_sim
from dettools.repair.config import RepairConfig

METHODS = registry.METHODS
MODES = registry.EVIDENCE
FRAME = "diffusion"  # the frame repair the checks are about
VARIANT = {"wander_px": 90.0, "light_drift": 0.3}


def tracked_log(job: dict) -> tuple[Path, np.ndarray, np.ndarray, list[Path]]:
    """A paper-length sim log of the job's kind, speed, duration and seed (the variant scene
    with job["variant"], through job["camera"], default ideal), injected at the paper's
    interval, detected and tracked: (the tracked log, its frame times, the IMU on the
    interval's frames, the files to delete after)."""
    kind, speed, dur, seed, tmp = job["kind"], job["speed"], job["duration"], job["seed"], Path(job["tmp"])
    s, e = inject.PAPER_INTERVALS[dur]
    stem = tmp / f"{kind}-{speed}-{dur}-{seed}"
    raw, inj, fdd, trk = (Path(f"{stem}-{x}.mcap") for x in ("raw", "inj", "fdd", "trk"))
    record_sim(SimConfig(speed=speed, seed=seed, camera=job.get("camera", "ideal"), **(VARIANT if job.get("variant") else {})), raw)
    inject.run(raw, inj, inject.InjectConfig(kind=kind, start_frame=s, end_frame=e, seed=seed))
    detect.run(inj, fdd, detect.DEFAULT)
    track_stage.run(fdd, trk, track_stage.TrackConfig())
    with LogReader(trk) as r:
        times = r.frame_times()
        ti, ai = r.angles(topics.IMU_ANGLE)
    return trk, times, np.interp(times[s:e], ti, ai), [raw, inj, fdd, trk]


def one(job: dict) -> dict:
    """One log through record, inject, detect, track and repair both ways (job["methods"]): its row."""
    s, e = inject.PAPER_INTERVALS[job["duration"]]
    trk, times, truth, files = tracked_log(job)
    stem = str(trk)[: -len("-trk.mcap")]
    row = {k: job[k] for k in ("kind", "speed", "duration", "seed")}
    for mode in MODES:
        rep = Path(f"{stem}-{mode}.mcap")
        # stretches 0: no self-validation, which only calibrates the bands (bench_bands.py scores
        # them) and leaves every method's fill as it is, at 3-6x the repair's cost (make bench)
        res = repair.run(trk, rep, RepairConfig(methods=job["methods"], evidence=mode, stretches=0))
        with LogReader(rep) as r:
            for m in job["methods"]:
                t, a = r.angles(topics.angle(m))
                row[f"{m}-{mode}"] = float(np.sqrt(np.mean((np.interp(times[s:e], t, a) - truth) ** 2)))
        fr = next((x for x in res if x["method"] == FRAME), None)
        if fr:
            row[f"{FRAME}-{mode}-read"] = [fr["marker_read"], fr["frames_repaired"]]
        rep.unlink()
    for p in files:
        p.unlink()
    return row


def gm(xs) -> float:
    return float(np.exp(np.mean(np.log(np.maximum(xs, 1e-6)))))


def table(rows: list[dict], by: str, title: str) -> Table:
    """Geometric mean RMSE per (kind, `by`) cell of each method both ways."""
    t = Table(title=title)
    for c in ("anomaly", by, *(f"{m} {e}" for m in ("gp", "kalman", "smoothing-spline", "spline", "csdi", FRAME) for e in MODES)):
        t.add_column(c, justify="right")
    for kind in registry.KINDS:
        for v in sorted({r[by] for r in rows}):
            rs = [r for r in rows if r["kind"] == kind and r[by] == v]
            if rs:
                t.add_row(kind, str(v), *(f"{gm([r[f'{m}-{e}'] for r in rs]):.2f}" for m in ("gp", "kalman", "smoothing-spline", "spline", "csdi", FRAME) for e in MODES))
    return t


def checks(rows: list[dict]) -> list[tuple[str, bool, str]]:
    """The issue's done-when checks: (what, held, the figures)."""
    out = []
    cells = {(r["kind"], r["speed"], r["duration"]) for r in rows}
    cell = {c: [r for r in rows if (r["kind"], r["speed"], r["duration"]) == c] for c in cells}
    for m in (FRAME, "gp"):
        lit = [(c, gm([r[f"{m}-auto"] for r in rs])) for c, rs in cell.items() if c[0] in ("lighting", "noise")]
        over = [f"{c[0]} {c[1]} {c[2]}s {v:.2f}" for c, v in sorted(lit) if v > 0.5]
        out.append((f"lighting and noise: every cell <= 0.5 deg, {m} with evidence", not over, f"{len(lit) - len(over)}/{len(lit)} cells; over: {', '.join(over) or 'none'}"))
        for kind in ("occlusion", "out-of-frame"):
            rs = [r for r in rows if r["kind"] == kind]
            ratio = gm([r[f"{m}-auto"] / r[f"{m}-none"] for r in rs])
            out.append((f"{kind}: {m} with / without evidence <= 0.7 (geomean)", ratio <= 0.7, f"{ratio:.2f}"))
    worse = []
    for c, rs in sorted(cell.items()):
        for m in METHODS:
            ratio = gm([r[f"{m}-auto"] for r in rs]) / gm([r[f"{m}-none"] for r in rs])
            if ratio > 1.05:
                worse.append(f"{m} {c[0]} {c[1]} {c[2]}s {ratio:.2f}")
    out.append(("no (method, cell) worse than 1.05x without evidence", not worse, f"{len(worse)} of {len(cell) * len(METHODS)}: {'; '.join(worse[:12])}{' ...' if len(worse) > 12 else ''}"))
    r1 = gm([r[f"{FRAME}-auto"] / r["gp-none"] for r in rows])
    r2 = gm([r[f"{FRAME}-auto"] / r["gp-auto"] for r in rows])
    out.append((f"{FRAME} with evidence <= 0.4x gp without (geomean, grid)", r1 <= 0.4, f"{r1:.2f}"))
    out.append((f"{FRAME} with evidence <= 1.0x gp with evidence (geomean, grid)", r2 <= 1.0, f"{r2:.2f}"))
    part = [r for r in rows if r["kind"] in ("occlusion", "out-of-frame")]
    r3 = gm([r[f"{FRAME}-auto"] / r["gp-auto"] for r in part])
    out.append((f"occlusion and out-of-frame: {FRAME} with evidence <= 0.85x gp with evidence", r3 <= 0.85, f"{r3:.2f}"))
    read = np.sum([r[f"{FRAME}-auto-read"] for r in rows], axis=0)
    out.append((f"ArUco reads >= 99% of {FRAME}'s frames (with evidence)", read[0] >= 0.99 * read[1], f"{read[0]}/{read[1]} = {read[0] / read[1]:.1%}"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-cell", type=int, default=2)
    ap.add_argument("--seed", type=int, default=33000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--variant", action="store_true", help="the block wandering and the room light drifting")
    ap.add_argument("--camera", choices=["ideal", "realistic"], default="ideal", help="the sim's camera (docs/camera.md): realistic is the hard case")
    ap.add_argument("-o", "--out", type=Path, default=Path("logs/bench/evidence"))
    ap.add_argument("--methods", default=",".join(METHODS), help="the methods to run (comma-separated; default: every one)")
    ap.add_argument("--merge", action="store_true", help="update the saved rows of the same logs with these methods' scores")
    ap.add_argument("--saved", action="store_true", help="print the tables and checks of the saved rows, run nothing")
    ap.add_argument("--durations", default="0.5,1.0,1.5", help="the paper's intervals to run, s (comma-separated)")
    ap.add_argument("--kinds", default=",".join(registry.KINDS), help="the anomaly kinds to run (comma-separated); the seeds stay those of the whole grid, so --merge updates the same logs")
    a = ap.parse_args()
    methods = tuple(a.methods.split(","))
    a.out.mkdir(parents=True, exist_ok=True)
    name = ("results-variant" if a.variant else "results") + ("" if a.camera == "ideal" else f"-{a.camera}") + ".json"
    if a.saved:
        return show(json.loads((a.out / name).read_text()), a.variant, a.out / name)
    with tempfile.TemporaryDirectory() as tmp:
        jobs, k = [], 0
        for kind in registry.KINDS:
            for speed in registry.SPEEDS:
                for dur in sorted(float(d) for d in a.durations.split(",")):
                    for _ in range(a.per_cell):
                        if kind not in a.kinds.split(","):
                            k += 1
                            continue
                        jobs.append({"kind": kind, "speed": speed, "duration": dur, "seed": a.seed + k, "tmp": tmp, "variant": a.variant, "camera": a.camera,
                                     "methods": methods})
                        k += 1
        with ProcessPoolExecutor(a.jobs) as pool:
            rows = list(progress(pool.map(one, jobs), total=len(jobs), description="logs"))
    if a.merge:  # the saved rows of the same logs, these methods' scores replaced
        new = {(r["kind"], r["speed"], r["duration"], r["seed"]): r for r in rows}
        rows = [{**r, **new.get((r["kind"], r["speed"], r["duration"], r["seed"]), {})} for r in json.loads((a.out / name).read_text())]
    (a.out / name).write_text(json.dumps(rows, indent=1))
    show(rows, a.variant, a.out / name)


def show(rows: list[dict], variant: bool, path: Path) -> None:
    """The tables and the targets' checks of `rows`."""
    con = Console(width=200)
    what = "wandering block, drifting light" if variant else "still scene"
    by_speed = table(rows, "speed", f"RMSE over the interval (deg, geometric mean over durations and logs), {what}")
    by_duration = table(rows, "duration", f"RMSE over the interval (deg, geometric mean over speeds and logs), {what}")
    con.print(by_speed)
    con.print(by_duration)
    kinds = Table(title=f"per anomaly kind: geometric mean of (with evidence / without), {what}")
    for c in ("anomaly", *METHODS):
        kinds.add_column(c, justify="right")
    for kind in registry.KINDS:
        rs = [r for r in rows if r["kind"] == kind]
        kinds.add_row(kind, *(f"{gm([r[f'{m}-auto'] / r[f'{m}-none'] for r in rs]):.2f}" for m in METHODS))
    con.print(kinds)
    notes = []
    for what_, held, fig in checks(rows):
        con.print(f"[{'green' if held else 'red'}]{'PASS' if held else 'FAIL'}[/] {what_}: {fig}")
        notes.append(f"- {'met' if held else 'not met'}: {what_}: {fig}")
    print(f"rows: {path}")
    publish.write("evidence" + ("-variant" if variant else ""), by_speed.title, *publish.from_rich(by_speed), notes=notes,
                  more=[(t.title, *publish.from_rich(t)) for t in (by_duration, kinds)])


if __name__ == "__main__":
    main()
