"""Image-quality rules (not in the paper; issue 19, docs/fdd.md step 7): the anomalies that
leave the frame's border alone and the marker readable, or nearly, but the picture wrong: a
motion-blur burst, Gaussian sensor noise or JPEG blocking, glare, camera shake.

Per frame, on the grey frame at a quarter of its size (stats()):
- hf, the mean |I - G_1 * I| (I minus its Gaussian blur of sigma 1 px): the fine detail, which
  blur takes away and noise or blocking adds;
- sat, the share of pixels at >= SATURATED grey levels: glare turns a patch white;
- shift, the median over a 3x3 grid of tiles of each tile's phase-correlation shift from the
  frame before (px at the quarter size): a shaken camera moves every tile, the hand one or two.

hf and sat are compared with the median over the last `recent` frames not flagged (a running
reference: the light drifts, the auto exposure follows), forwards and backwards in time, and a
frame is flagged where both passes flag it, so a lasting change (a new light level) is none.
A shake is a run of frames whose shift exceeds the threshold; its last frame is the jump back to
the rest pose, not a shaken frame, when that frame lines up with the frame before the run.
"""

from __future__ import annotations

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
        """The median over GRID x GRID tiles of the phase-correlation shift of b from a (px)."""
        h, w = a.shape
        th, tw = h // GRID, w // GRID
        if self.win is None:
            self.win = cv2.createHanningWindow((tw, th), cv2.CV_32F)
        out = []
        for y in range(GRID):
            for x in range(GRID):
                sl = np.s_[y * th : (y + 1) * th, x * tw : (x + 1) * tw]
                (dx, dy), _ = cv2.phaseCorrelate(a[sl], b[sl], self.win)
                out.append(np.hypot(dx, dy))
        return float(np.median(out))


def _one_way(x: np.ndarray, bad, recent: int) -> np.ndarray:
    """(n,) bool: bad(x_i, ref) over x in order, ref the median of the last `recent` values
    not flagged (none before `recent` clean frames are seen)."""
    out = np.zeros(len(x), bool)
    ref: list[float] = []
    for i, v in enumerate(x):
        if np.isnan(v):
            continue
        if len(ref) >= recent and bad(v, float(np.median(ref[-recent:]))):
            out[i] = True
        else:
            ref.append(float(v))
    return out


def _two_way(x: np.ndarray, bad, recent: int) -> np.ndarray:
    return _one_way(x, bad, recent) & _one_way(x[::-1], bad, recent)[::-1]


def flags(hf: np.ndarray, sat: np.ndarray, shift: np.ndarray, back: np.ndarray, cfg, limit: float) -> Quality:
    """The image-quality flags of a log: hf, sat (n,) as stats() gives them, shift and back
    (n,) as Shift(limit) does, cfg an FddConfig (blur_drop, grain_rise, glare_share, shake_px,
    quality_frames; each 0 = off), limit shake_limit()."""
    n, R = len(hf), cfg.quality_frames
    off = np.zeros(n, bool)
    blur = _two_way(hf, lambda v, r: v < (1 - cfg.blur_drop) * r, R) if cfg.blur_drop else off
    grain = _two_way(hf, lambda v, r: v > (1 + cfg.grain_rise) * r, R) if cfg.grain_rise else off
    glare = _two_way(sat, lambda v, r: v > r + cfg.glare_share, R) if cfg.glare_share else off
    shake = off.copy()
    if cfg.shake_px:
        shake = np.nan_to_num(shift) > limit
        i = 0
        while i < n:  # each run's last frame: the jump back, where it lines up with the frame before the run
            if shake[i]:
                j = i
                while j < n and shake[j]:
                    j += 1
                if j - i > 1 and back[j - 1] <= limit:
                    shake[j - 1] = False
                i = j
            else:
                i += 1
    return Quality(glare, blur, grain, shake)


def shake_limit(cfg, shape: tuple[int, int]) -> float:
    """cfg.shake_px (px of a reference_side frame) at the quarter size of a frame of `shape`."""
    return cfg.shake_px * min(shape) / cfg.reference_side / 4
