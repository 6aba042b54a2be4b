"""FDD detection benchmark: sim logs with one injected 1 s anomaly (10 of each
kind: the paper's four, intruders and lighting of varied contrast, and the real cameras' nine,
registry.REAL_KINDS) and 20 clean logs (the hand wandering near the frame's edges, the light drifting), scored for the
default settings and for --preset paper; --camera realistic: the same sessions through the
realistic camera (docs/camera.md), the hard case.

    .venv/bin/python benchmarks/bench_fdd.py [--jobs 2] [--seed-offset 2000] [--camera realistic]

The defaults were chosen looking at the seed-offset-0 set; --seed-offset 2000 is a fresh set.

Logs are generated once into --out and reused. Prints, per kind and preset: logs whose single
detected interval has IoU >= 0.9 with the injected one, the mean IoU, the start and end errors
(frames), and the false intervals on the clean logs.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import publish  # this folder: writes results/<name>.md
from rich.console import Console
from rich.progress import track
from rich.table import Table

from dettools import detect, inject, registry, topics
from dettools.detect import PRESETS
from dettools.inject import InjectConfig
from dettools.log import LogReader
from dettools.metrics import false_intervals, match_intervals, slots
from dettools.record.sim import SimConfig, record_sim

KINDS = list(registry.INJECT_KINDS)
SPEEDS = list(registry.SPEEDS)


def plan(offset: int = 0, camera: str = "ideal", per_kind: int = 10) -> list[dict]:
    """The logs (per_kind per kind, 20 clean); `offset` shifts every seed (a fresh set the defaults were not tuned on)."""
    jobs = []
    for k, kind in enumerate(KINDS):
        for j in range(per_kind):
            seed = offset + 100 + 10 * k + j
            rng = np.random.default_rng(seed)
            inj = {"kind": kind, "start_frame": 60, "end_frame": 90, "seed": seed}
            if kind == "occlusion" and j % 2 == 0:
                inj["low_contrast"] = int(rng.uniform(12, 35))  # grey levels from the table's colour
            if kind == "lighting":
                inj["strength"] = float(np.round(rng.uniform(0.03, 0.4), 3))
            if kind == "noise":
                inj["strength"] = float(np.round(rng.uniform(0.2, 0.6), 3))
            jobs.append({"name": f"{kind}-{j}", "sim": {"speed": SPEEDS[j % 4], "seed": seed, "camera": camera}, "inject": inj})
    for j in range(20):
        seed = offset + 500 + j
        drift = float(np.round(np.random.default_rng(seed).uniform(-0.2, 0.2), 3))
        jobs.append({"name": f"clean-{j}", "sim": {"speed": SPEEDS[j % 4], "seed": seed, "wander_px": 110.0, "light_drift": drift, "camera": camera},
                     "inject": None})
    return jobs


def _make(job: dict, out: Path) -> Path:
    raw = out / f"{job['name']}.raw.mcap"
    final = out / f"{job['name']}.mcap"
    if final.exists():
        return final
    record_sim(SimConfig(**job["sim"]), raw, force=True)
    if job["inject"] is None:
        raw.rename(final)
        return final
    inj = dict(job["inject"])
    low = inj.pop("low_contrast", None)
    if low is not None:  # a dark sleeve over a dark table: the polygon close to the table's colour
        with LogReader(raw) as r:
            plate = cv2.imdecode(np.frombuffer(r.attachment(topics.ATTACHMENT_BACKGROUND), np.uint8), cv2.IMREAD_COLOR)
        inj["color"] = tuple(int(np.clip(c - low, 0, 255)) for c in plate.reshape(-1, 3).mean(axis=0))
    inject.run(raw, final, InjectConfig(**inj), force=True)
    raw.unlink()
    return final


def _score(args) -> dict:
    job, path, preset = args
    out = path.with_name(f"{path.stem}.{preset}.fdd.mcap")
    found = detect.run(path, out, PRESETS[preset], force=True)
    out.unlink()
    with LogReader(path) as r:
        t = r.frame_times()
        period, t0 = LogReader.frame_period_ns(t), int(t[0])
        # in frame slots of time: the frame range where frames are evenly spaced, the gap for dropped frames
        truth = [slots(iv, t0, period) for iv in r.intervals(topics.TRUTH_ANOMALY)]
    f = [slots(iv, t0, period) for iv in found]
    m = match_intervals(truth, f)
    return {"name": job["name"], "kind": job["inject"]["kind"] if job["inject"] else "clean", "preset": preset,
            "found": f, "reasons": [iv.kind for iv in found], "match": m, "false": false_intervals(truth, f)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="default logs/bench/fdd (logs/bench/fdd-OFFSET with --seed-offset)")
    ap.add_argument("--seed-offset", type=int, default=0, help="shift every seed: 0 is the set the defaults were chosen on")
    ap.add_argument("--preset", action="append", choices=list(PRESETS), default=None, help="only these presets (default: all)")
    ap.add_argument("--camera", choices=["ideal", "realistic"], default="ideal")
    ap.add_argument("--per-kind", type=int, default=10, help="logs per anomaly kind (the 20 clean logs stay)")
    a = ap.parse_args()
    a.out = a.out or Path("logs/bench/fdd" + (f"-{a.seed_offset}" if a.seed_offset else "") + ("" if a.camera == "ideal" else f"-{a.camera}"))
    a.out.mkdir(parents=True, exist_ok=True)
    jobs = plan(a.seed_offset, a.camera, a.per_kind)
    with ProcessPoolExecutor(a.jobs) as ex:
        paths = list(track(ex.map(_make, jobs, [a.out] * len(jobs)), total=len(jobs), description="make logs"))
        presets = a.preset or list(PRESETS)
        tasks = [(j, p, preset) for preset in presets for j, p in zip(jobs, paths)]
        scored = list(track(ex.map(_score, tasks), total=len(tasks), description="detect"))
    (a.out / f"results-{'-'.join(presets)}.json").write_text(json.dumps(scored, indent=1, default=str))
    table = Table(title=f"FDD on {len(jobs) - 20} anomalous (1 s, frames 60:90) and 20 clean 720p sim logs, {a.camera} camera")
    for c in ("preset", "kind", "logs", "one interval, IoU>=0.9", "mean IoU", "start err", "end err", "false intervals"):
        table.add_column(c, justify="left" if c in ("preset", "kind") else "right")
    for preset in presets:
        for kind in KINDS + ["clean"]:
            rs = [r for r in scored if r["preset"] == preset and r["kind"] == kind]
            if kind == "clean":
                table.add_row(preset, kind, str(len(rs)), "", "", "", "", str(sum(len(r["found"]) for r in rs)))
                continue
            ok = sum(1 for r in rs if len(r["found"]) == 1 and r["match"][0]["iou"] >= 0.9)
            ious = [r["match"][0]["iou"] for r in rs]
            se = [r["match"][0]["start_error"] for r in rs if r["match"][0]["start_error"] is not None]
            ee = [r["match"][0]["end_error"] for r in rs if r["match"][0]["end_error"] is not None]
            table.add_row(preset, kind, str(len(rs)), f"{ok}/{len(rs)}", f"{np.mean(ious):.3f}",
                          f"{np.mean(se):+.1f}" if se else "-", f"{np.mean(ee):+.1f}" if ee else "-", str(sum(r["false"] for r in rs)))
    Console(width=130).print(table)
    name = "fdd" + (f"-{a.seed_offset}" if a.seed_offset else "") + ("" if a.camera == "ideal" else f"-{a.camera}")
    header, rows = publish.from_rich(table)
    cells = []
    for preset in presets:
        rs = [r for r in scored if r["preset"] == preset]
        anom = [r for r in rs if r["kind"] != "clean"]
        ok = sum(1 for r in anom if len(r["found"]) == 1 and r["match"][0]["iou"] >= 0.9)
        cells.append(f"{preset} {ok}/{len(anom)}, {sum(len(r['found']) for r in rs if r['kind'] == 'clean')} false")
    which = "the set the defaults were chosen on" if a.seed_offset == 0 else f"fresh set {a.seed_offset}"
    headline = [(f"FDD, {which}, {a.camera} camera: anomalies found as one interval with IoU >= 0.9; false intervals on the 20 clean logs",
                 "; ".join(cells))]
    publish.write(name, table.title, header, rows, headline=headline)


if __name__ == "__main__":
    main()
