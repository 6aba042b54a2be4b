"""Image-quality rules (not in the paper; issue 19, docs/fdd.md step 7): the anomalies that
leave the frame's border alone and the marker readable, or nearly, but the picture wrong: a
motion-blur burst, Gaussian sensor noise or JPEG blocking, glare, camera shake.

Per frame, on the grey frame at a quarter of its size (stats()):
- hf, the mean |I - G_1 * I| (I minus its Gaussian blur of sigma 1 px): the fine detail, which
  blur takes away and noise or blocking adds;
- sat, the share of pixels at >= SATURATED grey levels: glare turns a patch white;
- shift, the median over a 3x3 grid of tiles of each tile's phase-correlation shift from the
  frame before (per component; px at the quarter size): a shaken camera moves every tile, the
  hand one or two, and noise points each tile anywhere.

hf and sat are compared with their median over the frames around (quality_frames either side,
2 s: the light drifts, the auto exposure follows), once more with the frames flagged the first
time left out of it: an anomaly shorter than the window does not pull the median its way, and a
lasting change (a new light level) is the median on its own side of the change, so it is none.
A shake is a run of frames whose shift exceeds the threshold; its last frame is the jump back to
the rest pose, not a shaken frame, when that frame lines up with the frame before the run.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import cv2
import numpy as np

SATURATED = 250  # grey levels of a saturated pixel
GRID = 3  # tiles per side for the shift


class Quality(NamedTuple):
    """Per-frame flags (n,) bool of the image-quality rules."""

    glare: np.ndarray  # sat over its reference by glare_share (first: glare takes the detail away too)
    blur: np.ndarray  # hf under (1 - blur_drop) x its reference
    grain: np.ndarray  # hf over (1 + grain_rise) x its reference: noise, blocking
    shake: np.ndarray  # the camera moved


def quarter(gray: np.ndarray) -> np.ndarray:
    """(H/4, W/4) float32: the grey frame at a quarter size (area averaging)."""
    h, w = gray.shape
    return cv2.resize(gray, (max(1, w // 4), max(1, h // 4)), interpolation=cv2.INTER_AREA).astype(np.float32)


def stats(q: np.ndarray, gray: np.ndarray) -> tuple[float, float]:
    """(hf, sat) of a frame: q its quarter() frame, gray the full one."""
    return float(np.abs(q - cv2.GaussianBlur(q, (0, 0), 1.0)).mean()), float((gray >= SATURATED).mean())


class Shift:
    """Per frame (call with each quarter() frame in order): (its shift from the frame before,
    its shift from the frame before the run of frames over `limit` it is in, NaN outside one),
    px at the quarter size; NaN at the first frame."""

    def __init__(self, limit: float):
        self.limit, self.prev, self.rest, self.win = limit, None, None, None

    def __call__(self, q: np.ndarray) -> tuple[float, float]:
        prev, self.prev = self.prev, q
        if prev is None or prev.shape != q.shape:
            self.rest = None
            return float("nan"), float("nan")
        d = self.shift(prev, q)
        if d <= self.limit:
            self.rest = None
            return d, float("nan")
        if self.rest is None:  # a run opens: the frame before it is the rest pose
            self.rest = prev
        return d, self.shift(self.rest, q)

    def shift(self, a: np.ndarray, b: np.ndarray) -> float:
        """|the median over GRID x GRID tiles of the phase-correlation shift of b from a| (px),
        the median per component: a moved camera moves every tile alike, while tiles of noise
        or of a moving hand point anywhere and cancel."""
        h, w = a.shape
        th, tw = h // GRID, w // GRID
        if self.win is None:
            self.win = cv2.createHanningWindow((tw, th), cv2.CV_32F)
        out = []
        for y in range(GRID):
            for x in range(GRID):
                sl = np.s_[y * th : (y + 1) * th, x * tw : (x + 1) * tw]
                (dx, dy), _ = cv2.phaseCorrelate(a[sl], b[sl], self.win)
                out.append((dx, dy))
        return float(np.hypot(*np.median(np.array(out), axis=0)))


def _reference(x: np.ndarray, half: int, drop: np.ndarray) -> np.ndarray:
    """(n,) the median of x over frames [i - half, i + half], those in `drop` and NaN left out
    (NaN where none is left)."""
    v = np.where(drop, np.nan, np.asarray(x, float))
    win = np.lib.stride_tricks.sliding_window_view(np.pad(v, half, constant_values=np.nan), 2 * half + 1)
    out = np.full(len(v), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN window: no reference
        for a in range(0, len(v), 8192):  # (8192, 2 half + 1) at a time: flat memory on an hour-long log
            out[a : a + 8192] = np.nanmedian(win[a : a + 8192], axis=1)
    return out


def _flagged(x: np.ndarray, bad, half: int) -> np.ndarray:
    """(n,) bool: bad(x_i, ref_i) against the centred median reference, twice: the second time
    with the first's flagged frames left out of it, so an anomaly that fills a good part of
    the window does not pull its own reference towards it."""
    f = np.zeros(len(x), bool)
    for _ in range(2):
        ref = _reference(x, half, f)
        with np.errstate(invalid="ignore"):
            f = ~np.isnan(ref) & ~np.isnan(x) & bad(np.asarray(x, float), ref)
    return f


def flags(hf: np.ndarray, sat: np.ndarray, shift: np.ndarray, back: np.ndarray, cfg, limit: float) -> Quality:
    """The image-quality flags of a log: hf, sat (n,) as stats() gives them, shift and back
    (n,) as Shift(limit) does, cfg an FddConfig (blur_drop, grain_rise, glare_share, shake_px,
    quality_frames; each 0 = off), limit shake_limit()."""
    n, R = len(hf), cfg.quality_frames
    off = np.zeros(n, bool)
    blur = _flagged(hf, lambda v, r: v < (1 - cfg.blur_drop) * r, R) if cfg.blur_drop else off
    grain = _flagged(hf, lambda v, r: v > (1 + cfg.grain_rise) * r, R) if cfg.grain_rise else off
    glare = _flagged(sat, lambda v, r: v > r + cfg.glare_share, R) if cfg.glare_share else off
    shake = off.copy()
    if cfg.shake_px:
        shake = np.nan_to_num(shift) > limit
        edges = np.flatnonzero(np.diff(np.r_[0, shake.astype(np.int8), 0]))  # the runs [a, b) of shake
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a > 1 and back[b - 1] <= limit:  # the last frame is the jump back: it lines up with the frame before the run
                shake[b - 1] = False
    return Quality(glare, blur, grain, shake)


def shake_limit(cfg, shape: tuple[int, int]) -> float:
    """cfg.shake_px (px of a reference_side frame) at the quarter size of a frame of `shape`."""
    return cfg.shake_px * min(shape) / cfg.reference_side / 4
