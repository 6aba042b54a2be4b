"""The DET paper's numbers (Tables I-III), to set ours beside, and the markdown table that does."""

from __future__ import annotations

from dettools.experiment.planning import EXPERIMENTS
from dettools.report import DIMENSIONS, ENTITIES, METRIC_LABEL, METRICS, group_label, markdown_table

# (RMSE deg, SSI, ESI) per cell, as printed in the paper.
PAPER = {
    "anomaly-types": {  # kind -> entity -> (RMSE, SSI, ESI)
        "occlusion": {"Human": (7.20, 2.66, 17.65), "Robot": (7.86, 3.69, 9.6), "GT-Robot": (7.29, 3.26, 11.17)},
        "lighting": {"Human": (5.05, 1.71, 29.90), "Robot": (7.15, 3.57, 10.72), "GT-Robot": (6.00, 2.31, 8.87)},
        "noise": {"Human": (5.83, 2.00, 38.96), "Robot": (7.37, 3.63, 6.89), "GT-Robot": (6.25, 2.76, 8.10)},
        "out-of-frame": {"Human": (7.50, 2.58, 16.94), "Robot": (10.47, 2.41, 12.35), "GT-Robot": (6.74, 2.56, 11.50)},
    },
    "speeds": {  # speed -> entity -> (RMSE, SSI, ESI); the paper has no GT-Robot column here
        "L1": {"Human": (1.18, 0.27, 21.70), "Robot": (1.19, 0.11, 7.37)},
        "L2": {"Human": (8.05, 1.94, 14.06), "Robot": (9.47, 2.33, 4.51)},
        "L3": {"Human": (13.41, 3.01, 18.83), "Robot": (15.57, 3.33, 1.01)},
        "L4": {"Human": (16.03, 7.36, 26.47), "Robot": (15.69, 7.80, 5.78)},
    },
    "durations": {  # duration -> method -> (RMSE, SSI, ESI); lighting change, random trajectory
        0.5: {"diffusion": (5.08, 2.05, 15.45), "fft": (21.73, 8.27, 47.22), "spline": (4.99, 1.39, 7.93)},
        1.0: {"diffusion": (11.01, 5.45, 10.30), "fft": (24.64, 6.40, 51.71), "spline": (15.97, 8.04, 5.36)},
        1.5: {"diffusion": (17.27, 6.57, 10.87), "fft": (21.80, 3.36, 42.60), "spline": (19.31, 6.97, 6.78)},
    },
}
PAPER_DURATION_METHODS = ["diffusion", "fft", "spline"]  # Table III's columns: DET, FFT, SPL


def _cell(s: dict | None, ref: tuple | None, i: int) -> str:
    """'ours (paper)' for metric i of a cell; ours alone where the paper has no number."""
    ours = "-" if not s or s["mean"] is None else f"{s['mean']:.2f}"
    return f"{ours} ({ref[i]:.2f})" if ref else ours


def _durations_table(result: dict) -> list[str]:
    """Table III: each method's metrics by duration."""
    paper, methods = PAPER["durations"], PAPER_DURATION_METHODS
    header = ["duration"] + [f"{m} {METRIC_LABEL[k]}" for k in METRICS for m in methods]
    body = []
    for g in result["tables"]["methods_by_duration"]:
        ref = paper.get(g["duration"], {})
        body.append([group_label("duration", g["duration"])] + [_cell(g.get(m, {}).get(k), ref.get(m), i) for i, k in enumerate(METRICS) for m in methods])
    return markdown_table(header, body)


def paper_comparison(name: str, result: dict) -> list[str]:
    """Markdown: the experiment's table, each cell 'ours (paper)'."""
    if name == "durations":
        return _durations_table(result)
    dim = EXPERIMENTS[name]["dim"]
    paper = PAPER[name]
    header = [DIMENSIONS[dim]] + [f"{e} {METRIC_LABEL[k]}" for e in ENTITIES for k in METRICS]
    body = []
    who = result["tables"].get("entities", ENTITIES)
    for g in result["tables"][f"entities_by_{dim}"]:
        ref = paper.get(g[dim], {})
        body.append([group_label(dim, g[dim])] + [_cell(g[who[e]][k], ref.get(e), i) for e in ENTITIES for i, k in enumerate(METRICS)])
    return markdown_table(header, body)
