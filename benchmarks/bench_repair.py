"""Repair benchmark: every method on held-out sim logs with one injected 1 s anomaly.

    .venv/bin/python benchmarks/bench_repair.py [--per-kind 3] [--jobs 2] [--samples N] [--steps 10] [--seed-offset 8000]
    .venv/bin/python benchmarks/bench_repair.py --grid [--per-cell 5]   # the grid: L1-L4 x 0.5/1/1.5 s occlusions
    .venv/bin/python benchmarks/bench_repair.py --camera realistic       # the same through the realistic camera (the hard case)
    .venv/bin/python benchmarks/bench_repair.py --grid --per-cell 2 --model M.safetensors   # one diffusion model alone

Logs: the FDD benchmark's plan (benchmarks/bench_fdd.py) at a seed offset that neither the
shipped models' training logs (seeds 10000-10023) nor any tuning used; --per-kind logs of each
anomaly kind. Each goes through detect, track and repair with every method, and is scored
against the IMU on the injected interval (dettools.report.score_log).

Prints, per method: RMSE (deg, mean and std over logs), the frames of the interval where the
method has an angle (a learned frame repair has none where ArUco cannot read its output), SSI,
ESI, and the RMSE as a ratio to the best classical baseline measured in the same run. Then
the autoencoder's round trip on crops of clean held-out logs: ArUco detection and angle error.
Every log's rows, at full precision, go to results.json in the run's folder (logs/bench/...):
two versions are compared there, not on the rounded tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import publish  # this folder: writes results/<name>.md
import torch
from rich.console import Console
from rich.progress import track as progress_track
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_fdd import _make, plan  # noqa: E402

from dettools import detect, registry, track, vision  # noqa: E402
from dettools.log import LogReader  # noqa: E402
from dettools.repair import DECODES, RepairConfig, run  # noqa: E402
from dettools.repair.frames.diffusion.checkpoint import load  # noqa: E402
from dettools.repair.frames.diffusion.data import Clips, to_bgr, to_tensor  # noqa: E402
from dettools.repair.frames.video import DEFAULT_MODELS  # noqa: E402
from dettools.repair.series.baselines import METHODS  # noqa: E402
from dettools.report import score_log  # noqa: E402
from dettools.track import TrackConfig  # noqa: E402

LEARNED = list(registry.LEARNED_METHODS)


def frame_quality(rep: Path, method: str = "diffusion") -> dict:
    """The repaired frames of the injected interval against the true ones (/truth/camera/image):
    the share ArUco read (an angle message whose samples is not 0: not interpolated), and PSNR
    (dB) and SSIM (scikit-image), over the whole frame and over the block's box (the crop
    square, 3 marker sides, round the marker in the true frame: what the model draws)."""
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity

    from dettools import topics
    from dettools.log.messages import decode_angle, decode_image
    from dettools.repair.frames.crops import CROP_SIDES

    with LogReader(rep) as r:
        (iv,) = r.intervals(topics.TRUTH_ANOMALY)
        s = r.session()
        inside = range(iv.start_frame, iv.end_frame)
        truth = {i: decode_image(m.data) for i, (_, _, m) in enumerate(r.messages([topics.TRUTH_CAMERA_IMAGE], log_time_order=True)) if i in inside}
        repd = {i: decode_image(m.data) for i, (_, _, m) in enumerate(r.messages([topics.repaired_image(method)], log_time_order=True)) if i in inside}
        read = [decode_angle(m.data) for _, _, m in r.messages([topics.angle(method)])]
    read = {a.frame: a.samples != 0 for a in read if a.frame in inside}
    det = vision.make_detector(s["scene.dictionary"])
    mid = int(s["scene.marker_id"])
    out = {"frames": len(inside), "read": sum(read.values()), "psnr": [], "ssim": [], "psnr_box": [], "ssim_box": []}
    for i in inside:
        a, b = truth[i], repd[i]
        out["psnr"].append(peak_signal_noise_ratio(a, b, data_range=255))
        out["ssim"].append(structural_similarity(a, b, channel_axis=2, data_range=255))
        m = vision.detect(det, cv2.cvtColor(a, cv2.COLOR_BGR2GRAY), mid)
        if m is None:
            continue
        h = CROP_SIDES * float(vision.side(m.corners)) / 2
        (cx, cy), (H, W) = m.center, a.shape[:2]
        y0, y1, x0, x1 = max(0, int(cy - h)), min(H, int(cy + h)), max(0, int(cx - h)), min(W, int(cx + h))
        out["psnr_box"].append(peak_signal_noise_ratio(a[y0:y1, x0:x1], b[y0:y1, x0:x1], data_range=255))
        out["ssim_box"].append(structural_similarity(a[y0:y1, x0:x1], b[y0:y1, x0:x1], channel_axis=2, data_range=255))
    return {k: float(np.mean(v)) if isinstance(v, list) and v else v for k, v in out.items()}


def _run(args) -> list[dict]:
    path, samples, model, steps, decode = args
    torch.set_num_threads(1)
    d = path.with_suffix("")
    fdd, tr, rep, paper = (Path(f"{d}.{n}.mcap") for n in ("fdd", "trk", "rep", "paper"))
    try:
        detect.run(path, fdd, detect.DEFAULT, force=True)
        track.run(fdd, tr, TrackConfig(), force=True)
        if model:  # --model: that diffusion model alone (e.g. one trained on a time budget)
            run(tr, rep, RepairConfig(methods=("diffusion",), samples=samples, model=model, steps=steps, decode=decode), force=True)
            # the report names it diffusion+evidence where the evidence was used (the default)
            return [{**r, "method": "diffusion"} for r in score_log(rep)[0] if r["method"].split("+")[0] == "diffusion"] + [{"method": "diffusion:frames", **frame_quality(rep)}]
        run(tr, rep, RepairConfig(methods=(*METHODS, *LEARNED), samples=samples, steps=steps, decode=decode), force=True)
        rows, _ = score_log(rep)
        rows.append({"method": "diffusion:frames", **frame_quality(rep)})
        # the same model conditioned as the paper describes (Clip_A and Clip_B only: the blend prior)
        run(tr, paper, RepairConfig(methods=("diffusion",), samples=samples or 1, steps=steps, prior="blend"), force=True)
        rows += [{**r, "method": "diffusion-blend"} for r in score_log(paper)[0] if r["method"] == "diffusion"]
    finally:
        for p in (fdd, tr, rep, paper):
            p.unlink(missing_ok=True)
    return rows


def ae_check(paths: list[Path]) -> dict:
    """The autoencoder alone: what its round trip loses, before the diffusion model is trusted on its latents."""
    model, _, _ = load(DEFAULT_MODELS["diffusion"])
    with tempfile.TemporaryDirectory(prefix="detcrops-") as store:
        return _ae_check(paths, model, Clips(paths, model.cfg.resolution, Path(store)))


def _ae_check(paths: list[Path], model, clips: Clips) -> dict:
    rng = np.random.default_rng(0)
    n = found = 0
    errs = []
    for k, p in enumerate(paths):
        with LogReader(p) as r:
            s = r.session()
        det = vision.make_detector(s["scene.dictionary"])
        mid = int(s["scene.marker_id"])
        for i in range(0, clips.frames(k), 5):
            c = clips.centres[k][i]
            if np.isnan(c[0]):
                continue
            x = clips.crop(k, i, c + rng.uniform(-0.1, 0.1, 2) * clips.R)
            m0 = vision.detect(det, cv2.cvtColor(x, cv2.COLOR_BGR2GRAY), mid)
            if m0 is None:
                continue  # not readable even before the round trip
            with torch.no_grad():
                y = to_bgr(model.decode(model.encode(to_tensor(x[None]))))[0]
            m1 = vision.detect(det, cv2.cvtColor(y, cv2.COLOR_BGR2GRAY), mid)
            n += 1
            if m1 is not None:
                found += 1
                errs.append(abs((m1.angle_deg - m0.angle_deg + 180) % 360 - 180))
    return {"crops": n, "read": found, "err_mean": float(np.mean(errs)) if errs else None, "err_p95": float(np.quantile(errs, 0.95)) if errs else None}


DURATIONS = {"0.5": (68, 83), "1": (60, 90), "1.5": (52, 97)}  # the paper's (S_A, E_A)
CELL_METHODS = ["diffusion", "spline", "fft", "smoothing-spline", "kalman", "gp", "regress", "csdi", "diffusion-blend"]


def grid(a) -> None:
    """RMSE per cell (speed x gap length) of every method, and diffusion's ratio to each."""
    out = Path(f"logs/bench/repair-grid-{a.seed_offset}" + ("" if a.camera == "ideal" else f"-{a.camera}"))
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for si, speed in enumerate(registry.SPEEDS):
        for di, (dur, (s, e)) in enumerate(DURATIONS.items()):
            for j in range(a.per_cell):
                seed = a.seed_offset + 100 * si + 10 * di + j
                jobs.append({"name": f"{speed}-{dur}-{j}", "sim": {"speed": speed, "seed": seed, "camera": a.camera},
                             "inject": {"kind": "occlusion", "start_frame": s, "end_frame": e, "seed": seed}})
    with ProcessPoolExecutor(a.jobs) as ex:
        paths = list(progress_track(ex.map(_make, jobs, [out] * len(jobs)), total=len(jobs), description="make logs"))
        scored = list(progress_track(ex.map(_run, [(p, a.samples, a.model, a.steps, a.decode) for p in paths]), total=len(jobs), description="detect, track, repair"))
    cells, extra = {}, {}
    frames: dict = {}
    for job, rows in zip(jobs, scored):
        speed, dur, _ = job["name"].split("-")
        for r in rows:
            if r["method"] == "diffusion:frames":
                frames.setdefault((speed, dur), []).append(r)
                continue
            if r.get("rmse") is not None:
                cells.setdefault((speed, dur), {}).setdefault(r["method"], []).append(r["rmse"])
            if r["method"] in ("diffusion", "csdi", "diffusion-blend"):
                e = extra.setdefault(r["method"], {"frames": 0, "covered": 0, "band": [], "width": []})
                e["frames"] += r["frames"]
                e["covered"] += r["covered"]
                if r.get("band_coverage") is not None:
                    e["band"].append(r["band_coverage"])
                    e["width"].append(r["band_width"])
    name = f"results-{Path(a.model).stem}-samples{a.samples or 'default'}-steps{a.steps}-{a.decode}.json" if a.model else "results.json"
    (out / name).write_text(json.dumps({"cells": {f"{k[0]} {k[1]}": v for k, v in cells.items()}, "rows": scored, "model": a.model}, indent=1, default=str))
    print_frame_quality(frames)
    if a.model:
        for (speed, dur), ms in sorted(cells.items()):
            print(f"{speed} {dur} s: diffusion ({a.model}) RMSE {np.mean(ms['diffusion']):.2f} deg over {len(ms['diffusion'])} logs")
        print(f"geometric mean over cells: {float(np.exp(np.mean([np.log(np.mean(ms['diffusion'])) for ms in cells.values()]))):.3f} deg")
        e = extra.get("diffusion")
        if e and e["band"]:  # --samples N > 1
            print(f"the truth inside the 5-95% band on {100 * np.mean(e['band']):.0f}% of the gap frames (nominal 90%), mean width {np.mean(e['width']):.2f} deg")
        return
    t = Table(title=f"Occlusion repair RMSE (deg, mean over {a.per_cell} held-out logs per cell) against the IMU")
    for c in ["cell", *CELL_METHODS, "diff/best(spline,fft)"]:
        t.add_column(c, justify="left" if c == "cell" else "right")
    ratios = {m: [] for m in CELL_METHODS}
    for (speed, dur), ms in sorted(cells.items()):
        mean = {m: float(np.mean(ms[m])) for m in CELL_METHODS if m in ms}
        for m in mean:
            ratios[m].append(mean["diffusion"] / mean[m])
        t.add_row(f"{speed} {dur} s", *[f"{mean[m]:.2f}" if m in mean else "-" for m in CELL_METHODS],
                  f"{mean['diffusion'] / min(mean['spline'], mean['fft']):.2f}")
    t.add_row("geo. mean of diffusion / method", *[f"{float(np.exp(np.mean(np.log(ratios[m])))):.2f}" if ratios[m] else "-" for m in CELL_METHODS], "")
    c = Console(width=180)
    c.print(t)
    notes = []
    for m, e in extra.items():
        band = f"the truth inside its 5-95% band on {100 * np.mean(e['band']):.0f}% of them (nominal 90%), mean width {np.mean(e['width']):.2f} deg" if e["band"] else "no band"
        notes.append(f"{m}: an angle on {100 * e['covered'] / max(1, e['frames']):.1f}% of the gap frames; {band}")
        c.print(notes[-1])
    publish.write("repair-grid" + ("" if a.camera == "ideal" else f"-{a.camera}"), t.title, *publish.from_rich(t), notes=[f"- {n}" for n in notes])


def print_frame_quality(frames: dict) -> None:
    """Per cell: the share of the diffusion's repaired frames ArUco read, PSNR and SSIM."""
    t = Table(title="Diffusion's repaired frames against the true ones (mean over the cell's logs)")
    for c in ("cell", "ArUco read", "PSNR dB, frame", "SSIM, frame", "PSNR dB, block box", "SSIM, block box"):
        t.add_column(c, justify="left" if c == "cell" else "right")
    tot = [0, 0]
    for (speed, dur), fs in sorted(frames.items()):
        n, rd = sum(f["frames"] for f in fs), sum(f["read"] for f in fs)
        tot[0] += n
        tot[1] += rd
        t.add_row(f"{speed} {dur} s", f"{100 * rd / n:.1f}%", *[f"{np.mean([f[k] for f in fs]):.2f}" if "psnr" in k else f"{np.mean([f[k] for f in fs]):.3f}" for k in ("psnr", "ssim", "psnr_box", "ssim_box")])
    if tot[0]:
        t.add_row("all", f"{100 * tot[1] / tot[0]:.1f}%", "", "", "", "")
    Console(width=180).print(t)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-kind", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--samples", type=int, default=None, help="draws per gap (default: det repair's, 1 for diffusion, 8 for csdi)")
    ap.add_argument("--steps", type=int, default=RepairConfig.steps, help="diffusion sampling steps (default: det repair's)")
    ap.add_argument("--decode", choices=DECODES, default=DECODES[0], help="the frame models' decode (default: det repair's)")
    ap.add_argument("--seed-offset", type=int, default=8000)
    ap.add_argument("--grid", action="store_true", help="the grid instead: L1-L4 x 0.5/1/1.5 s occlusions")
    ap.add_argument("--per-cell", type=int, default=5)
    ap.add_argument("--model", default=None, help="--grid only: score this diffusion model alone (the logs are the grid's first --per-cell of each cell)")
    ap.add_argument("--camera", choices=["ideal", "realistic"], default="ideal", help="the sim's camera (docs/camera.md): realistic is the hard case")
    a = ap.parse_args()
    if a.grid:
        a.seed_offset = a.seed_offset if a.seed_offset != 8000 else 9000
        return grid(a)
    out = Path(f"logs/bench/repair-{a.seed_offset}" + ("" if a.camera == "ideal" else f"-{a.camera}"))
    out.mkdir(parents=True, exist_ok=True)
    # every kind but dropped frames, which leave no frame in the interval to score
    jobs = [j for j in plan(a.seed_offset, a.camera) if j["inject"] is not None and j["inject"]["kind"] != "dropped" and int(j["name"].rsplit("-", 1)[1]) < a.per_kind]
    clean = [j for j in plan(a.seed_offset, a.camera) if j["inject"] is None][:4]
    with ProcessPoolExecutor(a.jobs) as ex:
        paths = list(progress_track(ex.map(_make, jobs + clean, [out] * len(jobs + clean)), total=len(jobs + clean), description="make logs"))
        rows = [r for rs in progress_track(ex.map(_run, [(p, a.samples, None, a.steps, a.decode) for p in paths[: len(jobs)]]), total=len(jobs), description="detect, track, repair")
                for r in rs]
    ae = ae_check(paths[len(jobs):])
    (out / "results.json").write_text(json.dumps({"rows": rows, "ae": ae}, indent=1, default=str))
    rows = [r for r in rows if r["method"] != "diffusion:frames"]
    methods = sorted({r["method"] for r in rows})
    classical = [m for m in methods if m in METHODS]
    mean_rmse = {m: np.mean([r["rmse"] for r in rows if r["method"] == m and r.get("rmse") is not None]) for m in methods}
    best = min(classical, key=lambda m: mean_rmse[m])
    t = Table(title=f"Repair on {len(jobs)} held-out sim logs (1 s anomaly at 60:90; {a.per_kind} per kind), against the IMU")
    for c in ("method", "RMSE deg", "covered", "SSI", "ESI", f"RMSE / {best}"):
        t.add_column(c, justify="left" if c == "method" else "right")
    for m in sorted(methods, key=lambda m: mean_rmse[m]):
        rs = [r for r in rows if r["method"] == m]
        rm = [r["rmse"] for r in rs if r.get("rmse") is not None]
        ss = [r["ssi"] for r in rs if r.get("ssi") is not None]
        es = [r["esi"] for r in rs if r.get("esi") is not None]
        cov = sum(r["covered"] for r in rs) / max(1, sum(r["frames"] for r in rs))
        t.add_row(m, f"{np.mean(rm):.2f} ± {np.std(rm):.2f}", f"{100 * cov:.0f}%", f"{np.mean(ss):.2f}" if ss else "-",
                  f"{np.mean(es):.2f}" if es else "-", f"{mean_rmse[m] / mean_rmse[best]:.2f}")
    c = Console(width=120)
    c.print(t)
    note = (f"autoencoder round trip on {ae['crops']} crops of {len(clean)} clean held-out logs: ArUco reads {ae['read']}/{ae['crops']}, "
            f"angle error mean {ae['err_mean']:.2f} deg, 95% {ae['err_p95']:.2f} deg" if ae["err_mean"] is not None else f"autoencoder: {ae}")
    c.print(note)
    publish.write("repair" + ("" if a.camera == "ideal" else f"-{a.camera}"), t.title, *publish.from_rich(t), notes=[note])


if __name__ == "__main__":
    main()
