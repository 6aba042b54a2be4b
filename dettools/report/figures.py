"""Figures like the DET paper's Fig. 3: the angle over time around the anomaly, the injected
interval shaded, the IMU (ground truth) in black and one line per method, as PNG.

matplotlib (Agg backend, no display) draws them: a plotting library, not hand-drawn pixels.
Colours follow the paper's Fig. 3 where it names them: DET red, FFT orange, SPL green.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dettools import topics
from dettools.log.reader import LogReader
from dettools.report.scoring import ROBOT, scored_topics

STYLE = {  # method -> (label, colour, line width, dash)
    "imu": ("IMU (truth)", "black", 2.2, "-"),
    "diffusion": ("diffusion (DET; the Human)", "tab:red", 1.8, "-"),
    "fft": ("FFT", "tab:orange", 1.4, "-"),
    "spline": ("spline (SPL)", "tab:green", 1.4, "-"),
    "smoothing-spline": ("smoothing spline", "tab:olive", 1.1, "--"),
    "kalman": ("Kalman", "tab:purple", 1.1, "--"),
    "gp": ("GP", "tab:blue", 1.1, "--"),
    "regress": ("regress", "tab:brown", 1.1, ":"),
    "csdi": ("CSDI (1-D)", "tab:pink", 1.1, ":"),
    ROBOT + "diffusion": ("Robot (follows diffusion)", "tab:red", 1.4, "--"),
    ROBOT + "imu": ("GT-Robot (follows IMU)", "tab:gray", 1.4, "--"),
}
PAPER_METHODS = ["diffusion", "fft", "spline", "smoothing-spline", "kalman", "gp"]
ENTITY_METHODS = ["diffusion", ROBOT + "diffusion", ROBOT + "imu"]


def plot_log(ax, log: str | Path, methods: list[str], title: str | None = None, margin_s: float = 1.0) -> None:
    """One panel: `methods` (report method names) and the IMU on `log`, around its first
    injected interval (shaded), `margin_s` seconds either side; each method's calibrated band
    (docs/bands.md), where it has one, as a light fill of its colour."""
    with LogReader(log) as r:
        times = r.frame_times()
        t0 = times[0]
        truth = r.intervals(topics.TRUTH_ANOMALY)
        ti, ai = r.angles(topics.IMU_ANGLE)
        avail = scored_topics(r.channels())
        lines = [(m, r.angles(avail[m], bands=True)) for m in methods if m in avail]
    sec = lambda t: (np.asarray(t, float) - t0) / 1e9  # noqa: E731
    lo, hi = sec(times[0]), sec(times[-1])
    if truth:
        a, b = sec(truth[0].start_ns), sec(truth[0].end_ns)  # its times: dropped frames have no frame
        ax.axvspan(a, b, color="0.88", zorder=0, label=f"injected {truth[0].kind}")
        lo, hi = max(lo, a - margin_s), min(hi, b + margin_s)
    keep = lambda t: (sec(t) >= lo) & (sec(t) <= hi)  # noqa: E731
    label, colour, width, dash = STYLE["imu"]
    ax.plot(sec(ti)[keep(ti)], ai[keep(ti)], color=colour, lw=width, ls=dash, label=label, zorder=3)
    for m, (t, a, b_lo, b_hi) in lines:
        label, colour, width, dash = STYLE.get(m, (m, None, 1.0, "-"))
        (line,) = ax.plot(sec(t)[keep(t)], a[keep(t)], color=colour, lw=width, ls=dash, label=label, zorder=2)
        k = keep(t) & ~np.isnan(b_lo)
        if k.any():
            ax.fill_between(sec(t)[k], b_lo[k], b_hi[k], color=line.get_color(), alpha=0.15, lw=0, zorder=1)
    ax.set_xlim(lo, hi)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("angle (deg)")
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title, fontsize=10)


def panels(path: Path, logs: list[tuple[str, Path]], methods: list[str], title: str) -> Path:
    """One PNG with a panel per (title, log), side by side, one shared legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(logs)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows + 0.9), squeeze=False)
    for ax, (t, log) in zip(axes.flat, logs):
        plot_log(ax, log, methods, t)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.1 if rows == 1 else 0.06, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
