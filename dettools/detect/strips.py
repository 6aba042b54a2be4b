"""The edge mask M as four strips, and what FDD reads from a frame there: the blurred pixels,
their local max and min over the shift tolerance, the impulse count, the own-block mask.

Pure functions over named arrays; only the strips are ever compared (Algorithm 1 blurs and
differences the whole frame, but counts only M's pixels).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from dettools import vision
from dettools.detect.config import FddConfig

Region = tuple[slice, slice]  # (rows, columns)


class Strip(NamedTuple):
    """One of M's strips: a padded region of the frame, M's part inside it, and that part's
    pixel coordinates in the frame (for the own-block disc)."""

    outer: Region  # the padded region, read from the frame (the blur and tolerance see past M)
    inner: Region  # M's part, inside `outer`
    ys: np.ndarray  # (h_i, 1) float32 frame rows of M's part
    xs: np.ndarray  # (1, w_i) float32 frame columns of M's part
    near: Region  # M's part and one pixel round it (inside `outer`): all a 3x3 median of M's pixels reads
    inner_near: Region  # M's part, inside `near`


class Geometry(NamedTuple):
    """Algorithm 1's sizes at one frame size (from FddConfig's, given at reference_side)."""

    border: int  # B, pixels
    pixels: float  # P, pixels
    impulse_pixels: float  # impulse pixels that make a noisy frame
    tol: int  # the shift tolerance, pixels
    strips: tuple[Strip, ...]


class Block(NamedTuple):
    """Where the marker (the operator's own block) is in a frame."""

    centre: np.ndarray  # (2,) float32, x and y
    side: float  # mean edge length, pixels


class StripView(NamedTuple):
    """One strip of one frame as the difference compares it."""

    px: np.ndarray  # (h_o, w_o[, 3]) float32, the blurred padded strip
    hi: np.ndarray  # px's max over the tolerance window (px itself without a tolerance)
    lo: np.ndarray  # px's min over the tolerance window
    keep: np.ndarray | None  # (h_i, w_i) bool, M's pixels that count (False near the block); None: all


class View(NamedTuple):
    """One frame as the difference compares it: its strips and its marker (None: not seen, or
    own_block off)."""

    strips: list[StripView]
    block: Block | None


def edge_mask(h: int, w: int, border: int) -> np.ndarray:
    """M: True within `border` pixels of the frame's edge. (H, W) bool."""
    m = np.ones((h, w), bool)
    m[border : h - border, border : w - border] = False
    return m


def band_strips(h: int, w: int, B: int, pad: int) -> list[tuple[Region, Region]]:
    """M as four strips (top, bottom, left, right), each as (its region padded by `pad` and
    clipped to the frame, M's part inside that region); each M pixel in exactly one."""
    out = []
    for y0, y1, x0, x1 in ((0, B, 0, w), (h - B, h, 0, w), (B, h - B, 0, B), (B, h - B, w - B, w)):
        if y1 <= y0 or x1 <= x0:
            continue
        py0, py1, px0, px1 = max(0, y0 - pad), min(h, y1 + pad), max(0, x0 - pad), min(w, x1 + pad)
        out.append(((slice(py0, py1), slice(px0, px1)), (slice(y0 - py0, y1 - py0), slice(x0 - px0, x1 - px0))))
    return out


def strips(h: int, w: int, B: int, pad: int) -> tuple[Strip, ...]:
    """band_strips with each strip's frame coordinates."""
    out = []
    for outer, inner in band_strips(h, w, B, pad):
        ys = np.arange(outer[0].start, outer[0].stop)[inner[0]]
        xs = np.arange(outer[1].start, outer[1].stop)[inner[1]]
        size = (outer[0].stop - outer[0].start, outer[1].stop - outer[1].start)
        near = tuple(slice(max(0, sl.start - 1), min(n, sl.stop + 1)) for sl, n in zip(inner, size))
        inner_near = tuple(slice(sl.start - nr.start, sl.stop - nr.start) for sl, nr in zip(inner, near))
        out.append(Strip(outer, inner, ys[:, None].astype(np.float32), xs[None, :].astype(np.float32), near, inner_near))
    return tuple(out)


def geometry(h: int, w: int, cfg: FddConfig) -> Geometry:
    """B, P, the impulse count and the tolerance at an h x w frame, and M's strips, padded by
    the tolerance and the blur's reach (3 sigma) so both see past the strip."""
    s = min(h, w) / cfg.reference_side
    B = max(1, int(round(cfg.border * s)))
    tol = int(round(cfg.tolerance_px * s))
    pad = tol + int(np.ceil(3 * cfg.blur_sigma)) + 1
    return Geometry(B, cfg.pixels * s * s, cfg.impulse_pixels * s * s, tol, strips(h, w, B, pad))


def cut(img: np.ndarray, strips_: tuple[Strip, ...]) -> list[np.ndarray]:
    """The padded strips of `img` (grey or BGR), as views into it."""
    return [img[s.outer] for s in strips_]


def blur(cuts: list[np.ndarray], sigma: float) -> list[np.ndarray]:
    """Padded strips (cut()) as float32, Gaussian-blurred (sigma 0: not)."""
    out = []
    for c in cuts:
        g = c.astype(np.float32)
        out.append(cv2.GaussianBlur(g, (0, 0), sigma) if sigma > 0 else g)
    return out


def impulse_count(gray: np.ndarray, strips_: tuple[Strip, ...], level: int) -> int:
    """M's pixels standing out of their 3x3 median by more than `level` grey levels
    (salt-and-pepper noise, which the blur would average away). The median is taken over M's
    part and the pixel round it (Strip.near), all a 3x3 median there reads: where M meets the
    frame's edge, that edge is replicated as over the whole strip."""
    n = 0
    for s in strips_:
        g = np.ascontiguousarray(gray[s.outer][s.near])
        n += int(np.count_nonzero((cv2.absdiff(g, cv2.medianBlur(g, 3)) > level)[s.inner_near]))
    return n


def block_of(corners: np.ndarray) -> Block | None:
    """The marker's centre and side from its corners (4, 2); None where they are NaN."""
    if np.isnan(corners[0, 0]):
        return None
    return Block(corners.mean(axis=0), float(vision.side(corners)))


def own_block_masks(strips_: tuple[Strip, ...], block: Block | None, sides: float) -> list[np.ndarray | None]:
    """Per strip, False on M's pixels within `sides` marker sides of the block's centre, or
    None where that disc misses the strip (or there is no block): the operator's own block
    turning in the edge strip is not an intrusion."""
    if block is None:
        return [None] * len(strips_)
    (cx, cy), r = block.centre, sides * block.side
    out = []
    for s in strips_:
        ys, xs = s.ys, s.xs
        if ys.size == 0 or xs.size == 0 or cy + r < ys[0, 0] or cy - r > ys[-1, 0] or cx + r < xs[0, 0] or cx - r > xs[0, -1]:
            out.append(None)
        else:
            out.append((ys - cy) ** 2 + (xs - cx) ** 2 > r * r)
    return out


def window(tol: int) -> np.ndarray | None:
    """The square (2 tol + 1) window the local max and min run over; None for no tolerance. A
    square: OpenCV dilates with a rectangle in separable passes, much faster than a disc."""
    return cv2.getStructuringElement(cv2.MORPH_RECT, (2 * tol + 1, 2 * tol + 1)) if tol > 0 else None


def view(px: list[np.ndarray], keep: list[np.ndarray | None], block: Block | None, kernel: np.ndarray | None) -> View:
    """A frame's View: each blurred strip with its local max and min over `kernel`."""
    if kernel is None:
        return View([StripView(a, a, a, k) for a, k in zip(px, keep)], block)
    return View([StripView(a, cv2.dilate(a, kernel), cv2.erode(a, kernel), k) for a, k in zip(px, keep)], block)


def widen(v: View, kernel: np.ndarray) -> View:
    """`v` with the local max and min over a wider `kernel`."""
    return view([s.px for s in v.strips], [s.keep for s in v.strips], v.block, kernel)
