"""The calibrated bands and `--method auto` on fresh sim logs, both evidence modes.

    .venv/bin/python benchmarks/bench_bands.py [--logs 48] [--seed 36000] [--variant] [--camera realistic] [--jobs 2] [-o DIR]

Logs: the evidence issue's grid, the four anomaly kinds x the speeds L1-L4 x the paper's three
intervals (0.5 s 68:83, 1 s 60:90, 1.5 s 52:97) in 5 s clips, each cell once in 48 logs
(--variant: the wander/light-drift scene of bench_evidence.VARIANT), seeds from --seed (36000: fresh; the reference
calibration is 35000, the evidence grids 31000-34000). Each log is detected, tracked and
repaired with `--method auto` (every default candidate) both ways. Per method: the RMSE over the
injected interval against the IMU, the share of the interval's frames whose band holds the IMU
(the empirical coverage of the nominal 90%), the band's mean width, and where it was calibrated.
Prints coverage pooled, per kind and per speed, auto against the oracle (the best candidate per
log, with hindsight) and against the GP; every row goes to DIR/results.json and the coverage
figure to DIR/coverage.png.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import publish  # this folder: writes results/<name>.md
from bench_evidence import tracked_log  # the same sim logs as the evidence grid (this folder)
from rich.console import Console
from rich.table import Table

from dettools import inject, registry, repair, topics
from dettools.log import LogReader
from dettools.repair.bands import calibrate
from dettools.repair.config import RepairConfig

DURATIONS = (0.5, 1.0, 1.5)
LEVELS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)  # nominal coverages of the reliability diagram
SHOWN = ("gp", "kalman", "smoothing-spline", "spline", "linear", "diffusion", "auto")


def one(job: dict) -> dict:
    """One log detected, tracked and repaired with auto both ways: its row."""
    s, e = inject.PAPER_INTERVALS[job["duration"]]
    trk, times, truth, files = tracked_log(job)
    stem = str(trk)[: -len("-trk.mcap")]
    row = {k: job[k] for k in ("kind", "speed", "duration", "seed")} | {"variant": bool(job.get("variant")), "truth": truth.round(4).tolist()}
    for mode in registry.EVIDENCE:
        rep = Path(f"{stem}-{mode}.mcap")
        cfg = RepairConfig(methods=(registry.AUTO,), evidence=mode)
        keep: list = []
        repair.run(trk, rep, cfg, keep=keep)
        with LogReader(rep) as r:
            par = next(p for p in reversed(r.passes()) if p.get(topics.PROV_TOOL) == "det repair")[topics.PROV_PARAMETERS]
            row[f"validation-{mode}"] = par.get("validation")
            for m in (*registry.AUTO_CANDIDATES, registry.AUTO):
                t, a, lo, hi = r.angles(topics.angle(m), bands=True)
                idx = np.clip(np.searchsorted(t, times[s:e]), 0, len(t) - 1)
                f, lo_, hi_ = a[idx], lo[idx], hi[idx]
                has = ~np.isnan(lo_)
                row.setdefault(f"fills-{mode}", {})[m] = f.round(4).tolist()
                row[f"{m}-{mode}"] = {"rmse": float(np.sqrt(np.mean((f - truth) ** 2))), "banded": int(has.sum()), "frames": e - s,
                                      "covered": int(np.sum(has & (truth >= lo_) & (truth <= hi_))), "width": float(np.nansum(hi_ - lo_))}
        row[f"levels-{mode}"] = _levels(keep[0], cfg, truth, s, e, row[f"validation-{mode}"]) if keep else {}
        # each method's errors on each stretch (against the tracked angle), for offline study of the choice rule
        row[f"stretches-{mode}"] = {m: [np.round(e_[k][0], 4).tolist() for k in sorted(e_)] for m, e_ in keep[0].validation.errors.items()} if keep else {}
        rep.unlink()
    for p in files:
        p.unlink()
    return row


def _levels(kept, cfg, truth, s: int, e: int, report: list) -> dict:
    """{method: [[covered, banded] per LEVELS]}: each method's band re-made at each nominal
    coverage from what its pass made it of (calibrate.bands on kept.fills; kept: repair.Kept), scored on [s, e);
    auto's by calibrate.auto as the pass made it (report: the pass's validation record)."""
    import copy
    from dataclasses import replace

    from dettools.repair.bands import calibrate

    out = {}
    val = kept.validation
    for m, f in kept.fills.items():
        got = [calibrate.bands(val, m, f, replace(cfg, coverage=c))[:2] for c in LEVELS]
        out[m] = [[int(np.sum((truth >= lo[s:e]) & (truth <= hi[s:e]))), int(np.sum(~np.isnan(lo[s:e])))] for lo, hi in got]
    n = len(next(iter(kept.fills.values())).fill)
    out["auto"] = []
    for c in LEVELS:
        _, (lo, hi, _), _ = calibrate.auto(val, kept.fills, copy.deepcopy(report), replace(cfg, coverage=c), n)
        out["auto"].append([int(np.sum((truth >= lo[s:e]) & (truth <= hi[s:e]))), int(np.sum(~np.isnan(lo[s:e])))])
    return out


def gm(xs) -> float:
    return float(np.exp(np.mean(np.log(np.maximum(xs, 1e-6)))))


def coverage(rows, m, mode, keep=lambda r: True) -> tuple[float, float, int]:
    """(pooled coverage, mean width deg, banded frames) of method m over the rows kept."""
    got = [r[f"{m}-{mode}"] for r in rows if keep(r)]
    banded = sum(g["banded"] for g in got)
    if banded == 0:
        return float("nan"), float("nan"), 0
    return sum(g["covered"] for g in got) / banded, sum(g["width"] for g in got) / banded, banded


def report(rows: list[dict], out: Path) -> None:
    con = Console()
    tables, notes = [], []

    def note(line: str) -> None:  # printed, and kept whole for results/bands.md (not as the console wraps it)
        con.print(line)
        notes.append(line)

    for mode in registry.EVIDENCE:
        t = Table(title=f"90% band, evidence {mode}: coverage (mean width deg) pooled, per kind, per speed")
        for c in ("method", "pooled", *registry.KINDS, *registry.SPEEDS, "banded frames"):
            t.add_column(c)
        for m in SHOWN:
            cells = [coverage(rows, m, mode)]
            cells += [coverage(rows, m, mode, lambda r, k=k: r["kind"] == k) for k in registry.KINDS]
            cells += [coverage(rows, m, mode, lambda r, s=s: r["speed"] == s) for s in registry.SPEEDS]
            t.add_row(m, *(f"{c:.2f} ({w:.2f})" for c, w, _ in cells), str(cells[0][2]))
        con.print(t)
        tables.append(t)
        cands = registry.AUTO_CANDIDATES
        auto = [r[f"auto-{mode}"]["rmse"] for r in rows]
        oracle = [min(r[f"{c}-{mode}"]["rmse"] for c in cands) for r in rows]
        gp = [r[f"gp-{mode}"]["rmse"] for r in rows]
        best_single = min(cands, key=lambda c: gm([r[f"{c}-{mode}"]["rmse"] for r in rows]))
        note(f"evidence {mode}: geometric-mean RMSE auto {gm(auto):.3f}, oracle {gm(oracle):.3f} (auto/oracle {gm(auto) / gm(oracle):.3f}), "
                  f"gp {gm(gp):.3f} (auto/gp {gm(auto) / gm(gp):.3f}); best single method {best_single} "
                  f"{gm([r[f'{best_single}-{mode}']['rmse'] for r in rows]):.3f}")
        src = [v["band"].get("gp") for r in rows for v in (r[f"validation-{mode}"] or [])]
        note(f"  bands from the log {src.count('log')}, from the reference {src.count('reference')} of {len(src)} intervals")
        c = ceiling(rows, mode)
        if c:
            note(f"  on the logs' own {c['stretches']} stretches, against the best candidate per stretch with hindsight: "
                      f"auto's rule (weights from the other stretches) {c['auto']:.3f}, the log's best single candidate "
                      f"with hindsight {c['single']:.3f}, auto's weights with hindsight {c['blend']:.3f}")
    _figure(rows, out / "coverage.png")
    publish.write("bands", tables[0].title, *publish.from_rich(tables[0]), notes=[f"- {n.strip()}" for n in notes],
                  more=[(t.title, *publish.from_rich(t)) for t in tables[1:]])


def ceiling(rows: list[dict], mode: str) -> dict | None:
    """How close any rule that knows only the log can come to the per-interval oracle, measured
    on the self-validation stretches (each method's errors against the tracked angle, as auto
    sees them): per stretch i, the geometric-mean RMSE of auto's combination weighted from the
    other stretches (what auto does), of the one candidate best over all the log's stretches and
    of the combination weighted from all of them (both with hindsight, i included), each
    against the best candidate on stretch i."""
    got = {"auto": [], "single": [], "blend": [], "oracle": []}
    rms = lambda x: float(np.sqrt(np.nanmean(np.square(x))))  # noqa: E731
    for r in rows:
        errs = {c: [np.asarray(x, float) for x in v] for c, v in r.get(f"stretches-{mode}", {}).items() if len(v) >= calibrate.MIN_STRETCHES}
        if len(errs) < 2 or len({len(v) for v in errs.values()}) != 1:
            continue
        n = len(next(iter(errs.values())))
        as_val = {c: [(e, None, None) for e in v] for c, v in errs.items()}  # calibrate._weights' (err, scale, dist)
        w_all = calibrate._weights(as_val, list(range(n)))
        best = min(errs, key=lambda c: np.nanmean(np.concatenate(errs[c]) ** 2))
        for i in range(n):
            w = calibrate._weights(as_val, [k for k in range(n) if k != i])
            got["auto"].append(rms(sum(w[c] * errs[c][i] for c in w)))
            got["blend"].append(rms(sum(w_all[c] * errs[c][i] for c in w_all)))
            got["single"].append(rms(errs[best][i]))
            got["oracle"].append(min(rms(errs[c][i]) for c in errs))
    if not got["oracle"]:
        return None
    o = gm(got["oracle"])
    return {"stretches": len(got["oracle"]), **{k: gm(got[k]) / o for k in ("auto", "single", "blend")}}


def _figure(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for ax, mode in zip(axes[1], registry.EVIDENCE):
        for k, m in enumerate(SHOWN):
            got = [r[f"levels-{mode}"].get(m) for r in rows if r.get(f"levels-{mode}", {}).get(m)]
            if not got:
                continue
            emp = [sum(g[i][0] for g in got) / max(sum(g[i][1] for g in got), 1) for i in range(len(LEVELS))]
            ax.plot(LEVELS, emp, "o-", ms=3, color=f"C{k}", label=m)
        ax.plot([0.45, 1], [0.45, 1], "k--", lw=1)
        ax.set_xlabel("nominal coverage")
        ax.set_title(f"evidence {mode}: reliability, pooled over {len(rows)} logs")
        ax.legend(fontsize=7)
    axes[1][0].set_ylabel("empirical coverage (IMU inside the band)")
    axes = axes[0]
    for ax, mode in zip(axes, registry.EVIDENCE):
        for x, m in enumerate(SHOWN):
            c, w, _ = coverage(rows, m, mode)
            ax.bar(x, c, color="tab:blue")
            ax.text(x, c + 0.01, f"{c:.2f}\n{w:.2f} deg", ha="center", fontsize=7)
            for k, kind in enumerate(registry.KINDS):
                ck = coverage(rows, m, mode, lambda r, kind=kind: r["kind"] == kind)[0]
                ax.plot(x - 0.3 + 0.2 * k, ck, "o", ms=3, color=f"C{k + 1}", label=kind if x == 0 else None)
        ax.axhline(0.9, color="k", lw=1, ls="--", label="nominal 0.9")
        ax.axhspan(0.85, 0.95, color="0.9", zorder=0)
        ax.set_xticks(range(len(SHOWN)), SHOWN, rotation=30, fontsize=8)
        ax.set_title(f"evidence {mode}: empirical coverage of the 90% band")
        ax.set_ylim(0.4, 1.05)
    axes[0].set_ylabel("share of interval frames holding the IMU")
    axes[0].legend(fontsize=7, loc="lower left")
    for ax in axes:
        ax.set_ylim(0.4, 1.05)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=int, default=48, help="48: every kind x speed x duration once")
    ap.add_argument("--seed", type=int, default=36000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--variant", action="store_true", help="the wander/light-drift scene (bench_evidence.VARIANT)")
    ap.add_argument("--camera", choices=["ideal", "realistic"], default="ideal", help="the sim's camera (docs/camera.md)")
    ap.add_argument("-o", "--out", default="logs/bench/bands")
    ap.add_argument("--report", action="store_true", help="only print the report of DIR/results.json")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.report:
        report(json.loads((out / "results.json").read_text()), out)
        return
    from rich.progress import track as progress

    with tempfile.TemporaryDirectory() as tmp:
        # log i: kind i % 4, duration i % 3 (every pair in 12 logs), speed (i // 12) % 4: 48 logs are the whole grid once
        jobs = [{"kind": registry.KINDS[i % 4], "duration": DURATIONS[i % 3], "speed": registry.SPEEDS[(i // 12) % 4], "seed": a.seed + i,
                 "tmp": tmp, "variant": a.variant, "camera": a.camera} for i in range(a.logs)]
        with ProcessPoolExecutor(a.jobs) as ex:
            rows = list(progress(ex.map(one, jobs), total=len(jobs), description="logs"))
    (out / "results.json").write_text(json.dumps(rows, indent=1))
    report(rows, out)


if __name__ == "__main__":
    main()
