"""Stage 7, report: the DET paper's metrics on every anomalous window of every log, per log and
aggregated (mean and standard deviation across logs), as the paper's tables, in rich tables,
markdown, CSV and JSON; figures like its Fig. 3 in figures.py.

Windows are the injected intervals (/truth/anomaly); the truth is the IMU resampled at the
frame times. Scored: every /angle/<method> topic (method <method>), /angle/camera (raw
tracking where the marker was found: the "no repair" reference), and every robot replay
/robot/<name>/angle (method robot/<name>). Detection is scored when /fdd/intervals is present:
IoU, start and end error against each injected interval, and intervals that match none; on a
clean log (no /truth/anomaly) every detected interval is false.

The paper's tables are pivots of the same rows (`tables`):
- Table I / II form, "entities": Human (the diffusion repair's angle), Robot (the hand driven
  by it, robot/diffusion) and GT-Robot (the hand driven by the IMU, robot/imu), grouped by
  anomaly type (Table I) or speed (Table II);
- Table III form, "methods": every method side by side, grouped by anomaly duration.
Every table is computed for every grouping (kind, speed, duration); the report shows the
groupings along which the logs differ.
"""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import numpy as np

from dettools import __version__, metrics, topics
from dettools.errors import DetError
from dettools.inject import KINDS
from dettools.log.reader import LogReader
from dettools.log.writer import file_sha256

ROBOT = "robot/"  # method-name prefix of a robot replay's angle
# The paper's three entities (Table I): its Human is the reconstructed operator, i.e. the angle
# read on the diffusion repair; Robot follows that angle; GT-Robot follows the IMU.
ENTITIES = {"Human": "diffusion", "Robot": ROBOT + "diffusion", "GT-Robot": ROBOT + "imu"}
# Table III's columns first (Ours, FFT, SPL), then the stronger baselines and learned references.
METHOD_ORDER = ["diffusion", "fft", "spline", "smoothing-spline", "kalman", "gp", "regress", "csdi", "linear", "fft-iterative", "camera"]
METRICS = ("rmse", "ssi", "esi")
METRIC_LABEL = {"rmse": "RMSE (deg)", "ssi": "SSI", "esi": "ESI"}
DIMENSIONS = {"kind": "anomaly type", "speed": "speed", "duration": "duration (s)"}
CSV_KEYS = ["log", "kind", "speed", "duration", "window", "method", "frames", "covered", "rmse", "ssi", "ssi_cosine", "esi", "band_coverage", "band_width"]


def _series(r: LogReader, topic: str, times: np.ndarray) -> np.ndarray:
    """An angle topic on the frame grid, (3, n): angle, band low, band high (NaN where none)."""
    t, *cols = r.angles(topic, bands=True)
    out = np.full((3, len(times)), np.nan)
    idx = np.searchsorted(times, t)
    ok = (idx < len(times)) & (times[np.minimum(idx, len(times) - 1)] == t)
    for k, c in enumerate(cols):
        out[k, idx[ok]] = c[ok]
    return out


def scored_topics(channels) -> dict[str, str]:
    """method name -> angle topic, for every topic a report scores."""
    out = {t[len("/angle/"):]: t for t in channels if t.startswith("/angle/")}
    for t in channels:
        parts = t.split("/")
        if len(parts) == 4 and parts[1] == "robot" and parts[3] == "angle":
            out[ROBOT + parts[2]] = t
    return dict(sorted(out.items()))


def _duration(frames: int, fps: float) -> float:
    return round(frames / fps, 2)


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
        fps = (len(times) - 1) / ((times[-1] - times[0]) / 1e9) if len(times) > 1 else 30.0
        ti, ai = r.angles(topics.IMU_ANGLE)
        x = np.interp(times, ti, ai)
        session = r.session()
        series = {name: _series(r, t, times) for name, t in scored_topics(r.channels()).items()}
        for iv in truth:
            s, e = iv.start_frame, min(iv.end_frame, len(times))
            for name, (y, lo, hi) in series.items():
                win = y[s:e]
                ok = ~np.isnan(win)
                row = {"log": Path(path).name, "kind": iv.kind, "speed": session.get("speed", ""), "duration": _duration(e - s, fps),
                       "window": f"{s}:{e}", "method": name, "frames": int(e - s), "covered": int(ok.sum())}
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
        if has_fdd:
            found = [(f.start_frame, f.end_frame) for f in r.intervals(topics.FDD_INTERVALS)]
            tr = [(t.start_frame, t.end_frame) for t in truth]
            for m, iv in zip(metrics.match_intervals(tr, found), truth):
                det.append({"log": Path(path).name, "kind": iv.kind, "speed": session.get("speed", ""),
                            "duration": _duration(iv.end_frame - iv.start_frame, fps), "truth": f"{m['truth'][0]}:{m['truth'][1]}",
                            "found": "" if m["found"] is None else f"{m['found'][0]}:{m['found'][1]}", "iou": m["iou"],
                            "start_error": m["start_error"], "end_error": m["end_error"], "false_intervals": metrics.false_intervals(tr, found)})
    return rows, det


# --- aggregation -----------------------------------------------------------------------------
def stats(values) -> dict:
    """Mean and sample standard deviation across logs (std 0 for one log), and the count."""
    v = np.array([x for x in values if x is not None], float)
    if not v.size:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def _group_key(dim: str):
    if dim == "kind":  # the paper's order of the anomalies; "clean" and unknown kinds after them
        return lambda v: (KINDS.index(v) if v in KINDS else len(KINDS), str(v))
    return lambda v: (str(type(v)), v)


def method_order(methods) -> list[str]:
    known = [m for m in METHOD_ORDER if m in methods]
    return known + sorted(m for m in set(methods) - set(known) if not m.startswith(ROBOT)) + sorted(m for m in set(methods) if m.startswith(ROBOT))


def pivot(rows: list[dict], dim: str, methods: list[str]) -> list[dict]:
    """One entry per value of `dim`: {dim: value, "logs": n, method: {metric: stats}}."""
    out = []
    for g in sorted({r[dim] for r in rows}, key=_group_key(dim)):
        rs = [r for r in rows if r[dim] == g]
        entry = {dim: g, "logs": len({r["log"] for r in rs})}
        for m in methods:
            mr = [r for r in rs if r["method"] == m]
            entry[m] = {k: stats(r.get(k) for r in mr) for k in METRICS}
        out.append(entry)
    return out


def aggregate(rows: list[dict]) -> list[dict]:
    """Mean and standard deviation across logs, per (kind, speed, duration, method)."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["kind"], row["speed"], row["duration"], row["method"]), []).append(row)
    out = []
    for (kind, speed, duration, method), rs in sorted(groups.items(), key=lambda kv: (_group_key("kind")(kv[0][0]), kv[0][1], kv[0][2], kv[0][3])):
        agg = {"kind": kind, "speed": speed, "duration": duration, "method": method, "logs": len(rs)}
        for k in METRICS + ("band_coverage",):
            s = stats(r.get(k) for r in rs)
            agg[f"{k}_mean"], agg[f"{k}_std"], agg[f"{k}_n"] = s["mean"], s["std"], s["n"]
        out.append(agg)
    return out


def tables(rows: list[dict]) -> dict:
    """The paper's tables as pivots, for every grouping: entities_by_<dim> (Table I/II form,
    only where a log has a robot replay) and methods_by_<dim> (Table III form)."""
    present = {r["method"] for r in rows}
    out = {}
    for dim in DIMENSIONS:
        if any(m.startswith(ROBOT) for m in present):
            out[f"entities_by_{dim}"] = pivot(rows, dim, list(ENTITIES.values()))
        out[f"methods_by_{dim}"] = pivot(rows, dim, [m for m in method_order(present) if not m.startswith(ROBOT)])
    return out


def shown_dimensions(rows: list[dict]) -> list[str]:
    """The groupings the logs differ along (anomaly type alone when they differ in none)."""
    dims = [d for d in DIMENSIONS if len({r[d] for r in rows}) > 1]
    return dims or ["kind"]


def detection_summary(det: list[dict]) -> list[dict]:
    """FDD against the injected intervals, per anomaly type: IoU, mean |start|/|end| error, false intervals."""
    out = []
    for kind in sorted({d["kind"] for d in det}, key=_group_key("kind")):
        ds = [d for d in det if d["kind"] == kind]
        out.append({"kind": kind, "logs": len(ds), "iou": stats(d["iou"] for d in ds),
                    "start_error": stats(abs(d["start_error"]) if d["start_error"] is not None else None for d in ds),
                    "end_error": stats(abs(d["end_error"]) if d["end_error"] is not None else None for d in ds),
                    "missed": sum(1 for d in ds if d["kind"] != "clean" and not d["found"]),
                    "false_intervals": sum(d["false_intervals"] for d in ds)})
    return out


# --- provenance ------------------------------------------------------------------------------
def code_version() -> dict:
    """The dettools version and, when it runs from a git checkout, the commit (and whether the
    tree had uncommitted changes): what a number in a report came from."""
    here = Path(__file__).resolve().parent
    info = {"dettools": __version__, "commit": None, "dirty": None}
    try:
        run = lambda *a: subprocess.run(["git", *a], cwd=here, capture_output=True, text=True, timeout=10)  # noqa: E731
        head = run("rev-parse", "HEAD")
        if head.returncode == 0:
            info["commit"] = head.stdout.strip()
            # the package's own files only: regenerated reports elsewhere in the tree do not make the code dirty
            info["dirty"] = bool(run("status", "--porcelain", "--untracked-files=no", "--", str(here.parent)).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def log_provenance(path: Path) -> dict:
    """A log's name, size, sha256, session and the chain of passes that made it."""
    with LogReader(path) as r:
        session, passes = r.session(), r.passes()
    return {"log": path.name, "path": str(path), "bytes": path.stat().st_size, "sha256": file_sha256(path), "session": session,
            "passes": [{"tool": p.get(topics.PROV_TOOL), "parameters": p.get(topics.PROV_PARAMETERS)} for p in passes]}


# --- rendering -------------------------------------------------------------------------------
def fmt(s: dict | None) -> str:
    return "-" if not s or s["mean"] is None else f"{s['mean']:.2f} ± {s['std']:.2f}"


def _group_label(dim: str, g) -> str:
    return f"{g:g} s" if dim == "duration" else (str(g) or "-")


def table_blocks(result: dict) -> list[tuple[str, list[str], list[list[str]]]]:
    """(title, header, rows) of every table report.md shows, in order, in the paper's forms
    (the console shows the same numbers with methods as rows: print_tables)."""
    t, blocks = result["tables"], []
    for dim in result["dimensions"]:
        ent = t.get(f"entities_by_{dim}")
        if ent:
            header = [DIMENSIONS[dim], "logs"] + [f"{e} {METRIC_LABEL[k]}" for e in ENTITIES for k in METRICS]
            body = [[_group_label(dim, g[dim]), str(g["logs"])] + [fmt(g[m][k]) for m in ENTITIES.values() for k in METRICS] for g in ent]
            form = {"kind": "Table I", "speed": "Table II"}.get(dim, "Table I/II")
            blocks.append((f"{form} form: Human / Robot / GT-Robot by {DIMENSIONS[dim]}", header, body))
        meth = t[f"methods_by_{dim}"]
        methods = [m for m in meth[0] if m not in (dim, "logs")] if meth else []
        for k in METRICS:
            header = [DIMENSIONS[dim], "logs"] + methods
            body = [[_group_label(dim, g[dim]), str(g["logs"])] + [fmt(g[m][k]) for m in methods] for g in meth]
            blocks.append((f"Table III form: {METRIC_LABEL[k]} of every method by {DIMENSIONS[dim]}", header, body))
    if result["detection_summary"]:
        blocks.append(detection_block(result))
    return blocks


def detection_block(result: dict) -> tuple[str, list[str], list[list[str]]]:
    header = ["anomaly type", "logs", "IoU", "|start error| (frames)", "|end error| (frames)", "missed", "false intervals"]
    body = [[d["kind"], str(d["logs"]), fmt(d["iou"]), fmt(d["start_error"]), fmt(d["end_error"]), str(d["missed"]), str(d["false_intervals"])]
            for d in result["detection_summary"]]
    return "FDD detection against the injected intervals", header, body


def markdown_table(header: list[str], body: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(row) + " |" for row in body]


def markdown(result: dict, title: str = "dettools report", figures: list[tuple[str, str]] = (), preamble: list[str] = ()) -> str:
    """report.md: the tables, the figures (caption, relative path), then where it all came from."""
    v = result["code"]
    commit = (v["commit"] or "not a git checkout") + (" (with uncommitted changes)" if v["dirty"] else "")
    lines = [f"# {title}", "", *preamble]
    lines += [f"Mean ± standard deviation across logs; RMSE in degrees against the IMU on the injected window; SSI = 100 (1 - cosine) and ESI "
              f"as in docs/metrics.md (lower is better for both). camera is the raw tracking (no repair), scored on the frames where ArUco still read "
              f"the marker (metrics.csv: covered). {len(result['logs'])} logs.", ""]
    for name, header, body in table_blocks(result):
        lines += [f"### {name}", "", *markdown_table(header, body), ""]
    for caption, rel in figures:
        lines += [f"![{caption}]({rel})", "", f"*{caption}*", ""]
    lines += ["## Where these numbers come from", "", f"- dettools {v['dettools']}, commit {commit}"]
    if result.get("command"):
        lines.append(f"- command: `{result['command']}`")
    if result.get("parameters"):
        lines.append(f"- parameters: `{json.dumps(result['parameters'], sort_keys=True)}`")
    lines += ["- `det report` on the logs below reproduces every table (metrics.json `tables`); metrics.csv has every row, "
              "metrics.json every number and each log's full pass parameters.", ""]
    if result["skipped"]:
        lines += ["Skipped:", "", *[f"- {s}" for s in result["skipped"]], ""]
    lines += markdown_table(["log", "sha256", "session", "passes"],
                            [[p["log"], p["sha256"][:12], " ".join(f"{k}={p['session'][k]}" for k in ("speed", "seed") if k in p["session"]),
                              " → ".join(_pass_label(q) for q in p["passes"])] for p in result["provenance"]])
    return "\n".join(lines) + "\n"


def _pass_label(p: dict) -> str:
    """A pass in one short phrase: the tool and the parameters that tell passes apart."""
    params = p["parameters"] if isinstance(p["parameters"], dict) else {}
    tool = (p["tool"] or "?").replace("det ", "")
    keep = {"inject": ("kind", "start_frame", "end_frame", "seed"), "repair": ("method", "methods"), "replay": ("target", "controller")}
    for name, keys in keep.items():
        if tool.startswith(name):
            return tool + "(" + ", ".join(f"{k}={params[k]}" for k in keys if k in params) + ")"
    return tool


def _score_one(path: Path) -> tuple[list[dict], list[dict], dict | None, str | None]:
    """(rows, detection, provenance, None) for one log, or ([], [], None, why it was skipped)."""
    try:
        rows, det = score_log(path)
        return rows, det, log_provenance(Path(path)), None
    except (LookupError, DetError) as e:  # nothing to score, or a log that cannot be read: the others go on
        return [], [], None, str(e)


def _score_indexed(i: int, path: str):
    return i, _score_one(Path(path))


def score(logs: list[Path], progress=None, jobs: int = 1, ray: str | None = None) -> dict:
    """Every number of a report over `logs`: rows, aggregate, tables, detection, provenance.
    jobs > 1 scores logs in that many processes, ray (auto or an address) as Ray tasks; the
    result is the same, in the logs' order."""
    from dettools.batch import imap

    rows, det, skipped, prov = [], [], [], []
    results: list = [None] * len(logs)
    for k, (i, r) in enumerate(imap(_score_indexed, [(i, str(p)) for i, p in enumerate(logs)], jobs, ray)):
        results[i] = r
        if progress:
            progress(k + 1, len(logs))
    for a, b, p, why in results:
        if why:
            skipped.append(why)
            continue
        rows += a
        det += b
        prov.append(p)
    return {"code": code_version(), "logs": [str(p) for p in logs], "rows": rows, "aggregate": aggregate(rows), "tables": tables(rows),
            "dimensions": shown_dimensions(rows) if rows else [], "detection": det, "detection_summary": detection_summary(det),
            "skipped": skipped, "provenance": prov}


def print_tables(result: dict, console) -> None:
    from rich.table import Table

    if len(result["logs"]) <= 5 and result["rows"]:  # per log; for more, the CSV has every row
        t = Table(title="per log")
        for c in ("log", "kind", "window", "method", "covered", "RMSE", "SSI", "ESI"):
            t.add_column(c)
        for row in result["rows"]:
            f = lambda k: "-" if row.get(k) is None else f"{row[k]:.2f}"  # noqa: E731
            t.add_row(row["log"], row["kind"], row["window"], row["method"], f"{row['covered']}/{row['frames']}", f("rmse"), f("ssi"), f("esi"))
        console.print(t)
    # Across logs: methods as rows, so the table fits a terminal (report.md has the paper's forms).
    label = {m: f"{m} ({e})" for e, m in ENTITIES.items()}
    for dim in result["dimensions"]:
        stats_of: dict[str, dict] = {}
        groups = []
        for form in ("methods", "entities"):
            for g in result["tables"].get(f"{form}_by_{dim}", []):
                if form == "methods":
                    groups.append((g[dim], g["logs"]))
                for m, v in g.items():
                    if m not in (dim, "logs"):
                        stats_of.setdefault(m, {})[g[dim]] = v
        names = [m for m in stats_of if not m.startswith(ROBOT)] + [m for m in stats_of if m.startswith(ROBOT)]
        n = len(result["provenance"])
        where = f" ({n} log{'' if n == 1 else 's'}, mean ± std)"
        if len(groups) == 1:
            g = groups[0][0]
            t = Table(title=f"{DIMENSIONS[dim]} {_group_label(dim, g)}{where}")
            for c in ("method", *[METRIC_LABEL[k] for k in METRICS]):
                t.add_column(c, justify="left" if c == "method" else "right")
            for m in names:
                t.add_row(label.get(m, m), *[fmt(stats_of[m][g][k]) for k in METRICS])
            console.print(t)
            continue
        for k in METRICS:
            t = Table(title=f"{METRIC_LABEL[k]} by {DIMENSIONS[dim]}{where}")
            t.add_column("method")
            for g, n in groups:
                t.add_column(f"{_group_label(dim, g)} ({n})", justify="right")
            for m in names:
                t.add_row(label.get(m, m), *[fmt(stats_of[m][g][k]) for g, _ in groups])
            console.print(t)
    if result["detection_summary"]:
        name, header, body = detection_block(result)
        t = Table(title=name)
        for c in header:
            t.add_column(c, justify="right" if c not in header[:1] else "left")
        for row in body:
            t.add_row(*row)
        console.print(t)


def write(result: dict, out: Path, title: str = "dettools report", figures: list[tuple[str, str]] = (), preamble: list[str] = ()) -> None:
    """report.md, metrics.csv, detection.csv and metrics.json into the folder `out`."""
    out.mkdir(parents=True, exist_ok=True)
    _atomic(out / "metrics.json", json.dumps(result, indent=1, default=str))
    _atomic(out / "metrics.csv", _csv(result["rows"], CSV_KEYS))
    if result["detection"]:
        _atomic(out / "detection.csv", _csv(result["detection"], ["log", "kind", "speed", "duration", "truth", "found", "iou", "start_error", "end_error", "false_intervals"]))
    _atomic(out / "report.md", markdown(result, title, figures, preamble))


def _csv(rows: list[dict], keys: list[str]) -> str:
    import io

    f = io.StringIO()
    w = csv.DictWriter(f, keys, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return f.getvalue()


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def report(logs: list[Path], out: Path | None, console=None, command: str | None = None, progress=None, jobs: int = 1, ray: str | None = None) -> dict:
    """Score `logs`; print the tables on `console`; write the report files to `out`."""
    result = score(logs, progress, jobs, ray)
    result["command"] = command
    if console is not None and (result["rows"] or result["detection"]):
        print_tables(result, console)
    if out is not None:
        write(result, out)
    return result
