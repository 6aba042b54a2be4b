"""Stage 7, report: the DET paper's metrics on every anomalous window of every log, per log and
aggregated (mean and standard deviation across logs), as rich tables, markdown, CSV and JSON.

Windows are the injected intervals (/truth/anomaly); the truth is the IMU resampled at the
frame times. Every /angle/<method> topic present is scored; /angle/camera (raw tracking, where
the marker was found) is scored too, as the "no repair" reference. Detection is scored when
/fdd/intervals is present: IoU, start and end error against each injected interval, and
intervals that match none; on a clean log (no /truth/anomaly) every detected interval is false.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from dettools import __version__, metrics, topics
from dettools.log.reader import LogReader


def _series(r: LogReader, topic: str, times: np.ndarray) -> np.ndarray:
    """An angle topic on the frame grid, (3, n): angle, band low, band high (NaN where none)."""
    t, *cols = r.angles(topic, bands=True)
    out = np.full((3, len(times)), np.nan)
    idx = np.searchsorted(times, t)
    ok = (idx < len(times)) & (times[np.minimum(idx, len(times) - 1)] == t)
    for k, c in enumerate(cols):
        out[k, idx[ok]] = c[ok]
    return out


def score_log(path: str | Path) -> tuple[list[dict], list[dict]]:
    """(metric rows, detection rows) for one log; a LookupError says why there is nothing."""
    rows, det = [], []
    with LogReader(path) as r:
        truth = r.intervals(topics.TRUTH_ANOMALY)
        has_fdd = topics.FDD_INTERVALS in r.channels()
        if not truth and has_fdd:  # a clean log: every detected interval is a false one
            found = r.intervals(topics.FDD_INTERVALS)
            det.append({"log": Path(path).name, "kind": "clean", "truth": "", "found": " ".join(f"{f.start_frame}:{f.end_frame}" for f in found),
                        "iou": None, "start_error": None, "end_error": None, "false_intervals": len(found)})
            return rows, det
        if not truth:
            raise LookupError(f"{path}: no {topics.TRUTH_ANOMALY} and no {topics.FDD_INTERVALS}, nothing to score")
        if topics.IMU_ANGLE not in r.channels():
            raise LookupError(f"{path}: no {topics.IMU_ANGLE} to score against")
        times = r.frame_times()
        ti, ai = r.angles(topics.IMU_ANGLE)
        x = np.interp(times, ti, ai)
        session = r.session()
        methods = sorted(t for t in r.channels() if t.startswith("/angle/"))
        series = {m[len("/angle/"):]: _series(r, m, times) for m in methods}
        for iv in truth:
            s, e = iv.start_frame, min(iv.end_frame, len(times))
            for name, (y, lo, hi) in series.items():
                win = y[s:e]
                ok = ~np.isnan(win)
                row = {"log": Path(path).name, "kind": iv.kind, "speed": session.get("speed", ""), "window": f"{s}:{e}",
                       "method": name, "frames": int(e - s), "covered": int(ok.sum())}
                if ok.sum() >= 2:
                    row["rmse"] = metrics.rmse(x[s:e][ok], win[ok])
                    row["ssi"] = metrics.ssi(x[s:e][ok], win[ok]) if ok.all() else None
                    row["ssi_cosine"] = metrics.ssi_cosine(x[s:e][ok], win[ok]) if ok.all() else None
                    around = y[max(s - 1, 0) : min(e + 1, len(y))]
                    row["esi"] = metrics.esi(y, s, e) if not np.isnan(around).any() else None
                banded = ~np.isnan(lo[s:e]) & ~np.isnan(hi[s:e])
                if banded.any():  # a sampled repair's 5-95% band: how often it holds the truth (nominal 90%)
                    xt = x[s:e][banded]
                    row["band_coverage"] = float(np.mean((lo[s:e][banded] <= xt) & (xt <= hi[s:e][banded])))
                    row["band_width"] = float(np.mean(hi[s:e][banded] - lo[s:e][banded]))
                rows.append(row)
        if topics.FDD_INTERVALS in r.channels():
            found = [(f.start_frame, f.end_frame) for f in r.intervals(topics.FDD_INTERVALS)]
            tr = [(t.start_frame, t.end_frame) for t in truth]
            for m, iv in zip(metrics.match_intervals(tr, found), truth):
                det.append({"log": Path(path).name, "kind": iv.kind, "truth": f"{m['truth'][0]}:{m['truth'][1]}",
                            "found": "" if m["found"] is None else f"{m['found'][0]}:{m['found'][1]}", "iou": m["iou"],
                            "start_error": m["start_error"], "end_error": m["end_error"], "false_intervals": metrics.false_intervals(tr, found)})
    return rows, det


def aggregate(rows: list[dict]) -> list[dict]:
    """Mean and standard deviation across logs, per (kind, method)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["kind"], row["method"]), []).append(row)
    out = []
    for (kind, method), rs in sorted(groups.items()):
        agg = {"kind": kind, "method": method, "logs": len(rs)}
        for k in ("rmse", "ssi", "esi"):
            v = np.array([r[k] for r in rs if r.get(k) is not None], float)
            agg[f"{k}_mean"] = float(v.mean()) if v.size else None
            agg[f"{k}_std"] = float(v.std(ddof=1)) if v.size > 1 else (0.0 if v.size else None)
            agg[f"{k}_n"] = int(v.size)
        out.append(agg)
    return out


def _fmt(m, s):
    return "-" if m is None else f"{m:.2f} ± {s:.2f}"


def report(logs: list[Path], out: Path | None, console=None) -> dict:
    """Score `logs`; print tables on `console`; write report.md, metrics.csv, metrics.json to `out`."""
    rows, det, skipped = [], [], []
    for p in logs:
        try:
            a, b = score_log(p)
        except LookupError as e:
            skipped.append(str(e))
            continue
        rows += a
        det += b
    agg = aggregate(rows)
    result = {"version": __version__, "logs": [str(p) for p in logs], "rows": rows, "aggregate": agg, "detection": det, "skipped": skipped}
    if console is not None and (rows or det):
        from rich.table import Table

        if len(logs) <= 5:  # per log; for more, the CSV has every row
            t = Table(title="per log")
            for c in ("log", "kind", "window", "method", "covered", "RMSE", "SSI", "ESI"):
                t.add_column(c)
            for row in rows:
                f = lambda k: "-" if row.get(k) is None else f"{row[k]:.2f}"  # noqa: E731
                t.add_row(row["log"], row["kind"], row["window"], row["method"], f"{row['covered']}/{row['frames']}", f("rmse"), f("ssi"), f("esi"))
            console.print(t)

        t = Table(title=f"RMSE (deg), SSI = 100(1 - cos), ESI on the injected windows, mean ± std over logs ({len(logs)} logs)")
        for c in ("kind", "method", "logs", "RMSE", "SSI", "ESI"):
            t.add_column(c, justify="left" if c in ("kind", "method") else "right")
        for a in agg:
            t.add_row(a["kind"], a["method"], str(a["logs"]), _fmt(a["rmse_mean"], a["rmse_std"]), _fmt(a["ssi_mean"], a["ssi_std"]), _fmt(a["esi_mean"], a["esi_std"]))
        console.print(t)
        if det:
            d = Table(title="FDD detection against the injected intervals")
            for c in ("log", "kind", "truth", "found", "IoU", "start err", "end err", "false"):
                d.add_column(c)
            for x in det:
                iou = "-" if x["iou"] is None else f"{x['iou']:.3f}"
                d.add_row(x["log"], x["kind"], x["truth"], x["found"], iou, str(x["start_error"]), str(x["end_error"]), str(x["false_intervals"]))
            console.print(d)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text(json.dumps(result, indent=1, default=str))
        with open(out / "metrics.csv", "w", newline="") as f:
            keys = ["log", "kind", "speed", "window", "method", "frames", "covered", "rmse", "ssi", "ssi_cosine", "esi"]
            w = csv.DictWriter(f, keys, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        lines = ["# dettools report", "", f"dettools {__version__}; logs: " + ", ".join(Path(p).name for p in logs), "",
                 "| kind | method | logs | RMSE (deg) | SSI | ESI |", "|---|---|---|---|---|---|"]
        lines += [f"| {a['kind']} | {a['method']} | {a['logs']} | {_fmt(a['rmse_mean'], a['rmse_std'])} | {_fmt(a['ssi_mean'], a['ssi_std'])} | {_fmt(a['esi_mean'], a['esi_std'])} |" for a in agg]
        if det:
            lines += ["", "| log | kind | truth | found | IoU | start err | end err | false |", "|---|---|---|---|---|---|---|---|"]
            lines += [f"| {x['log']} | {x['kind']} | {x['truth']} | {x['found']} | {'-' if x['iou'] is None else format(x['iou'], '.3f')} | {x['start_error']} | {x['end_error']} | {x['false_intervals']} |" for x in det]
        (out / "report.md").write_text("\n".join(lines) + "\n")
    return result
