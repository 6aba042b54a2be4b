"""Image-quality rules (not in the paper; docs/fdd.md step 7): the anomalies that
leave the frame's border alone and the marker readable, or nearly, but the picture wrong: a
motion-blur burst, Gaussian sensor noise, JPEG blocking, glare, camera shake.

Per frame (stats(), Shift):
- hf, the mean |I - G_1 * I| of the grey frame at a working size (I minus its Gaussian blur of
  sigma 1 px): the fine detail, which blur and glare take away;
- noise, the sensor noise's sigma (grey levels) by Immerkaer's estimate (1996: the mean |I * N|
  of the Laplacian-difference kernel N, times sqrt(pi / 2) / 6) on every other pixel of every
  other row: Gaussian noise raises it, and heavy compression (and any denoiser) takes it away,
  while a live sensor's stays put;
- sat, the share of pixels at >= SATURATED grey levels: glare turns a patch white;
- shift, the camera's motion from the frame before: each of a 3x3 grid of tiles (working size)
  gives its windowed phase-correlation shift, and the shift is the per-component median of the
  nine (a shaken camera moves every tile alike, the hand one or two, and noise points each tile
  anywhere). A shake is the frames over the limit, with gaps of up to SHAKE_GAP frames closed
  (a shaking camera passes its rest pose); its last frame may be the jump back to rest.

hf, noise and sat are compared with their median over the frames around (quality_frames either
side, 2 s: the light drifts, the auto exposure follows), once more with the frames flagged the
first time left out of it: an anomaly shorter than the window does not pull the median its way,
and a lasting change (a new light level) is the median on its own side of the change, so it is
none.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import cv2
import numpy as np

SATURATED = 250  # grey levels of a saturated pixel
GRID = 3  # tiles per side for the shift
WORK = 180  # px, the short side of the working frame (working())
SHAKE_GAP = 4  # frames under the limit inside a shake that do not end it (a shaking camera passes its rest pose)
# Immerkaer's kernel: the difference of two Laplacians, blind to a plane and to a ramp of the image
NOISE_KERNEL = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


class Quality(NamedTuple):
    """Per-frame flags (n,) bool of the image-quality rules, in their order of precedence."""

    glare: np.ndarray  # sat over its reference by glare_share (first: glare takes the detail away too)
    blur: np.ndarray  # hf under (1 - blur_drop) x its reference
    grain: np.ndarray  # noise over (1 + grain_rise) x its reference: Gaussian noise
    smoothed: np.ndarray  # noise under (1 - smooth_drop) x its reference: JPEG blocking, a denoiser
    shake: np.ndarray  # the camera moved


def working(gray: np.ndarray) -> np.ndarray:
    """float32: the grey frame at the working size, its short side WORK px (a 720p frame's
    quarter; area averaging down, linear up), so the detail and the shift, and their limits,
    mean the same at every frame size (on a 160 px frame's quarter, 13 px tiles read noise as a
    shift of 0.65 px)."""
    h, w = gray.shape
    k = WORK / min(h, w)
    return cv2.resize(gray, (max(1, round(w * k)), max(1, round(h * k))), interpolation=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR).astype(np.float32)


def stats(q: np.ndarray, gray: np.ndarray, step: int = 2) -> tuple[float, float, float]:
    """(hf, noise, sat) of a frame: q its working() frame, gray the frame as decoded, whose
    noise is read on every `step`-th pixel of every `step`-th row (2 on a full-size decode, 1 on
    a half-size one: the same grid)."""
    hf = float(np.abs(q - cv2.GaussianBlur(q, (0, 0), 1.0)).mean())
    # I * N in int16 (|I * N| <= 16 x 255) and its L1 norm in double: exact, and 6x faster than in float32
    conv = cv2.filter2D(np.ascontiguousarray(gray[::step, ::step]), cv2.CV_16S, NOISE_KERNEL)[1:-1, 1:-1]
    noise = float(np.sqrt(np.pi / 2) / 6 * cv2.norm(conv, cv2.NORM_L1) / max(1, conv.size))
    return hf, noise, np.count_nonzero(gray >= SATURATED) / gray.size


class Shift:
    """Per frame (call with each working() frame in order): its shift from the frame before (px
    at the working size; NaN at the first frame)."""

    def __init__(self):
        self.prev, self.win = None, None

    def __call__(self, q: np.ndarray) -> float:
        prev, self.prev = self.prev, q
        if prev is None or prev.shape != q.shape:
            return float("nan")
        return self.shift(prev, q)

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


def flags(hf: np.ndarray, noise: np.ndarray, sat: np.ndarray, shift: np.ndarray, cfg, limit: float, known: np.ndarray | None = None) -> Quality:
    """The image-quality flags of a log: hf, noise, sat (n,) as stats() gives them, shift (n,)
    as Shift does, cfg an FddConfig (blur_drop, grain_rise, smooth_drop, glare_share, shake_px,
    quality_frames; each 0 = off), limit shake_limit(), known (n,) the frames FDD's other rules
    flagged (left out of every reference). Each statistic against its centred median
    reference, twice: the second time with every frame any rule flagged the first time left out
    too, so an anomaly that fills a good part of the window (a dark interval, whose noise and
    detail both drop) does not pull the references towards it."""
    R, n = cfg.quality_frames, len(hf)
    known = np.zeros(n, bool) if known is None else known
    rules = [(sat, cfg.glare_share, lambda v, r: v > r + cfg.glare_share), (hf, cfg.blur_drop, lambda v, r: v < (1 - cfg.blur_drop) * r),
             (noise, cfg.grain_rise, lambda v, r: v > (1 + cfg.grain_rise) * r), (noise, cfg.smooth_drop, lambda v, r: v < (1 - cfg.smooth_drop) * r)]
    drop = known
    for _ in range(2):
        got = []
        for x, on, bad in rules:
            ref = _reference(x, R, drop) if on else np.full(n, np.nan)
            with np.errstate(invalid="ignore"):
                got.append(~np.isnan(ref) & ~np.isnan(x) & bad(np.asarray(x, float), ref))
        drop = known | np.logical_or.reduce(got)
    shake = np.zeros(n, bool)
    if cfg.shake_px:
        shake = np.nan_to_num(shift) > limit
        on = np.flatnonzero(shake)
        for a, b in zip(on[:-1], on[1:]):
            if 1 < b - a <= SHAKE_GAP + 1:  # a few frames where the camera passed its rest pose
                shake[a:b] = True
    return Quality(*got, shake)


def shake_limit(cfg) -> float:
    """cfg.shake_px (px of a reference_side frame) at the working size."""
    return cfg.shake_px * WORK / cfg.reference_side
