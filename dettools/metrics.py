"""The DET paper's metrics and detection scores: pure functions, tested with hand-worked values.

Readings chosen where the paper is ambiguous (docs/metrics.md):
- SSI: the paper's formula is a cosine similarity of FFT magnitudes times 100 (higher = more
  alike), but its tables read "lower is better" with values of 0.1-8; we report
  SSI = 100 (1 - cosine), 0 for identical spectra, and keep the cosine as `ssi_cosine`.
- ESI: (1 - (alpha_S + alpha_E) / (2 pi)) x 100 with alpha the interior angle at each junction
  of the repaired segment; alpha depends on the units of the plot, so time is in frames and the
  angle in degrees (one frame = one degree), as the paper's figures are drawn.
"""

from __future__ import annotations

import numpy as np


def rmse(x: np.ndarray, x_hat: np.ndarray) -> float:
    """Root mean square error (deg) between ground truth x and estimate x_hat (same length)."""
    x, x_hat = np.asarray(x, float), np.asarray(x_hat, float)
    return float(np.sqrt(np.mean((x - x_hat) ** 2)))


def ssi_cosine(x: np.ndarray, x_hat: np.ndarray) -> float:
    """The paper's formula: 100 * cos(|F(x)|, |F(x_hat)|), 100 for identical magnitude spectra."""
    f, g = np.abs(np.fft.rfft(np.asarray(x, float))), np.abs(np.fft.rfft(np.asarray(x_hat, float)))
    nf, ng = np.linalg.norm(f), np.linalg.norm(g)
    if nf == 0 or ng == 0:
        return 100.0 if nf == ng else 0.0
    return float(np.dot(f, g) / (nf * ng) * 100)


def ssi(x: np.ndarray, x_hat: np.ndarray) -> float:
    """Frequency-domain shape dissimilarity as the paper's tables report it: 100 (1 - cosine)."""
    return 100.0 - ssi_cosine(x, x_hat)


def interior_angle(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Angle at vertex b between b->a and b->c, radians in [0, pi] (pi: a straight line)."""
    u, v = np.asarray(a, float) - b, np.asarray(c, float) - b
    # atan2 of cross and dot: exact near pi, where arccos of the cosine loses precision
    return float(np.arctan2(abs(u[0] * v[1] - u[1] * v[0]), np.dot(u, v)))


def esi(series: np.ndarray, start: int, end: int) -> float:
    """Endpoint Smoothness Index of the repaired segment series[start:end] within `series`
    (which holds valid data around it): alpha_S is the interior angle at the segment's first
    point between the last valid point before it and the segment's second point; alpha_E at its
    last point between the segment's last-but-one point and the first valid point after it.
    Time in frames, angle in degrees. 0 when both junctions continue in a straight line; a
    junction missing (segment at the log's edge, or one frame long) counts as straight."""
    y = np.asarray(series, float)
    n = len(y)

    def pt(i):
        return np.array([i, y[i]])

    a_s = interior_angle(pt(start - 1), pt(start), pt(start + 1)) if start >= 1 and start + 1 < n and end - start >= 2 else np.pi
    a_e = interior_angle(pt(end - 2), pt(end - 1), pt(end)) if end < n and end - 2 >= 0 and end - start >= 2 else np.pi
    return float((1 - (a_s + a_e) / (2 * np.pi)) * 100)


def interval_iou(a: tuple[int, int], b: tuple[int, int]) -> float:
    """Intersection over union of half-open frame intervals [s, e)."""
    inter = max(0, min(a[1], b[1]) - max(a[0], b[0]))
    union = (a[1] - a[0]) + (b[1] - b[0]) - inter
    return inter / union if union else 0.0


def slots(iv, t0: int, period: float) -> tuple[int, int]:
    """An Interval as [s, e) in frame slots of time from t0 (ns) at `period` (ns), rounded to
    whole slots: its frame range wherever the frames are evenly spaced, and the span of frames
    a log no longer has (dropped frames: an interval of no frame, its times the gap) where
    they are not."""
    return int(round((iv.start_ns - t0) / period)), int(round((iv.end_ns - t0) / period))


def match_intervals(truth: list[tuple[int, int]], found: list[tuple[int, int]]) -> list[dict]:
    """For each true interval, the found one with the highest IoU: iou, start and end error
    (found minus true, frames; None when nothing overlaps)."""
    out = []
    for t in truth:
        best = max(found, key=lambda f: interval_iou(t, f), default=None)
        iou = interval_iou(t, best) if best else 0.0
        out.append({"truth": t, "found": best if iou > 0 else None, "iou": iou,
                    "start_error": best[0] - t[0] if iou > 0 else None, "end_error": best[1] - t[1] if iou > 0 else None})
    return out


def false_intervals(truth: list[tuple[int, int]], found: list[tuple[int, int]]) -> int:
    """Found intervals that overlap no true interval."""
    return sum(1 for f in found if all(interval_iou(t, f) == 0 for t in truth))
