"""Aggregation across logs: mean and sample standard deviation of the per-window rows, and the
DET paper's tables as pivots of the same rows (`tables`):

- Table I / II form, "entities": Human (the diffusion repair's angle), Robot (the hand driven by
  it, robot/diffusion) and GT-Robot (the hand driven by the IMU, robot/imu), grouped by anomaly
  type (Table I) or speed (Table II);
- Table III form, "methods": every method side by side, grouped by anomaly duration.

Every table is computed for every grouping (kind, speed, duration); a report shows the groupings
along which the logs differ (`shown_dimensions`).
"""

from __future__ import annotations

import numpy as np

from dettools.registry import AUTO, KINDS, METHODS
from dettools.report.scoring import EVIDENCE, ROBOT

# The paper's three entities (Table I): its Human is the reconstructed operator, i.e. the angle
# read on the diffusion repair; Robot follows that angle; GT-Robot follows the IMU.
ENTITIES = {"Human": "diffusion", "Robot": ROBOT + "diffusion", "GT-Robot": ROBOT + "imu"}
# The order methods are shown in: Table III's columns (Ours, FFT, SPL), then the stronger
# baselines and the learned references in the registry's order, then the weakest baselines and
# the raw tracking. Every method of the registry has its place.
TABLE_III_METHODS = ("diffusion", "fft", "spline")
_WEAK_METHODS = ("linear", "fft-iterative")
METHOD_ORDER = [*TABLE_III_METHODS, *(m for m in METHODS if m not in TABLE_III_METHODS + _WEAK_METHODS), AUTO, *_WEAK_METHODS, "camera"]
METRICS = ("rmse", "ssi", "esi")
DIMENSIONS = {"kind": "anomaly type", "speed": "speed", "duration": "duration (s)"}


def stats(values) -> dict:
    """Mean and sample standard deviation across logs (std 0 for one log), and the count."""
    v = np.array([x for x in values if x is not None], float)
    if not v.size:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "n": int(v.size)}


def group_key(dim: str):
    """The sort key of a grouping's values: anomaly types in the paper's order ("clean" and
    unknown kinds after them), other groupings by value."""
    if dim == "kind":
        return lambda v: (KINDS.index(v) if v in KINDS else len(KINDS), str(v))
    return lambda v: (str(type(v)), v)


def method_order(methods) -> list[str]:
    """`methods` in METHOD_ORDER, each followed by its +evidence repair, unknown ones after
    them (sorted), robot replays last."""
    known = [x for m in METHOD_ORDER for x in (m, m + EVIDENCE) if x in methods]
    rest = sorted(m for m in set(methods) - set(known) if not m.startswith(ROBOT))
    return known + rest + sorted(m for m in set(methods) if m.startswith(ROBOT))


def pivot(rows: list[dict], dim: str, methods: list[str]) -> list[dict]:
    """One entry per value of `dim`: {dim: value, "logs": n, method: {metric: stats}}."""
    out = []
    for g in sorted({r[dim] for r in rows}, key=group_key(dim)):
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
    kind_key = group_key("kind")
    out = []
    for (kind, speed, duration, method), rs in sorted(groups.items(), key=lambda kv: (kind_key(kv[0][0]), *kv[0][1:])):
        agg = {"kind": kind, "speed": speed, "duration": duration, "method": method, "logs": len(rs)}
        for k in METRICS + ("band_coverage",):
            s = stats(r.get(k) for r in rs)
            agg[f"{k}_mean"], agg[f"{k}_std"], agg[f"{k}_n"] = s["mean"], s["std"], s["n"]
        out.append(agg)
    return out


def entities(present) -> dict[str, str]:
    """The paper's three entities among the methods `present`: Human is the diffusion repair
    in the paper's protocol or, where only the repair with the evidence is there (the default),
    that one; the robot followed whichever of them the log's /angle/diffusion is."""
    human = ENTITIES["Human"]
    if human not in present and human + EVIDENCE in present:
        human += EVIDENCE
    return {**ENTITIES, "Human": human}


def tables(rows: list[dict]) -> dict:
    """The paper's tables as pivots, for every grouping: entities_by_<dim> (Table I/II form,
    only where a log has a robot replay; "entities" says which method each entity is) and
    methods_by_<dim> (Table III form)."""
    present = {r["method"] for r in rows}
    out = {}
    ent = entities(present)
    for dim in DIMENSIONS:
        if any(m.startswith(ROBOT) for m in present):
            out["entities"] = ent
            out[f"entities_by_{dim}"] = pivot(rows, dim, list(ent.values()))
        out[f"methods_by_{dim}"] = pivot(rows, dim, [m for m in method_order(present) if not m.startswith(ROBOT)])
    return out


def shown_dimensions(rows: list[dict]) -> list[str]:
    """The groupings the logs differ along (anomaly type alone when they differ in none)."""
    dims = [d for d in DIMENSIONS if len({r[d] for r in rows}) > 1]
    return dims or ["kind"]


def detection_summary(det: list[dict]) -> list[dict]:
    """FDD against the injected intervals, per anomaly type: IoU, mean |start|/|end| error, false intervals."""
    out = []
    for kind in sorted({d["kind"] for d in det}, key=group_key("kind")):
        ds = [d for d in det if d["kind"] == kind]
        out.append({"kind": kind, "logs": len(ds), "iou": stats(d["iou"] for d in ds),
                    "start_error": stats(abs(d["start_error"]) if d["start_error"] is not None else None for d in ds),
                    "end_error": stats(abs(d["end_error"]) if d["end_error"] is not None else None for d in ds),
                    "missed": sum(1 for d in ds if d["kind"] != "clean" and not d["found"]),
                    "false_intervals": sum(d["false_intervals"] for d in ds)})
    return out


def bands_summary(rows: list[dict]) -> list[dict]:
    """Per method with a band: the windows and frames banded, the share of them whose band held
    the truth (pooled over frames) and the band's mean width (deg)."""
    out = []
    for m in method_order({r["method"] for r in rows if r.get("banded")}):
        rs = [r for r in rows if r["method"] == m and r.get("banded")]
        f = sum(r["banded"] for r in rs)
        out.append({"method": m, "windows": len(rs), "frames": f, "coverage": sum(r["band_coverage"] * r["banded"] for r in rs) / f,
                    "width": sum(r["band_width"] * r["banded"] for r in rs) / f})
    return out


def summarize(rows: list[dict], det: list[dict]) -> dict:
    """Every number across logs from the per-window rows and the detection rows: the rows
    themselves, the aggregate, the paper's tables, the groupings shown, the detection summary."""
    return {"rows": rows, "aggregate": aggregate(rows), "tables": tables(rows), "dimensions": shown_dimensions(rows) if rows else [],
            "detection": det, "detection_summary": detection_summary(det), "bands": bands_summary(rows)}
