"""Partial views: the yaw of a block that ArUco cannot decode, by render and compare.

An occluder that covers the marker but not the whole block, or a block half out of the frame,
still shows the block's edges and whatever of the marker is in view, and those turn with the
block. The reference is a valid frame beside the interval (S-1 or E), where the marker was read:
a disc round its marker (DISC_SIDES marker sides) is the block's appearance at a known yaw. For a hidden frame each candidate yaw is rendered by
turning that disc about the marker's centre (crops.rotate), shifted over a few pixels round
where the block should be, and compared with the frame by a truncated absolute difference: a
pixel further than TRUNCATE grey levels from the render costs TRUNCATE whatever the yaw, so an
occluder or the plate where the block left weighs the same on every candidate and only what
the frame still shows decides. The comparison runs on colour frames scaled so the marker is MARKER_PX a side,
coarse to fine, and the minimum is refined by a parabola through its neighbours.

A reading needs the disc inside the frame (a block half out of it leaves too little of
itself against the floor, which then favours the template's own yaw), and the render to
explain the frame: at least MIN_INLIERS of the disc within
TRUNCATE at the best yaw, and the best yaw's cost lower than every yaw CONTRAST_DEG away by
MIN_CONTRAST grey levels (a flat profile: the block is not in view). Its variance is measured
like every other kind of evidence (benchmarks/evidence_variance.py; evidence.VARIANCE).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dettools import vision
from dettools.repair import crops

MARKER_PX = 40.0  # the comparison runs at the scale where the marker is this many pixels a side (at most full size)
SEARCH_DEG = 24.0  # candidate yaws: the expected yaw +- this
COARSE_DEG, FINE_DEG = 2.0, 0.5  # yaw steps, coarse then fine (+- COARSE_DEG round the best)
COARSE_EVERY = 4  # the coarse search compares one disc pixel in this many
SHIFT_PX = 8  # candidate shifts of the block's centre each way, full-resolution pixels (coarse: the ends and the middle; fine: the pixels round the best, at the template's scale)
TRUNCATE = 40.0  # grey levels: a pixel further than this from the render is not the block (it costs TRUNCATE)
MIN_INLIERS = 0.2  # share of the disc the render must explain at the best yaw
DISC_SIDES = 1.5  # the disc's radius, marker sides: the block and its edges
CONTRAST_DEG = 6.0
MIN_CONTRAST = 0.6  # grey levels of mean cost between the best yaw and every yaw CONTRAST_DEG away


@dataclass
class Template:
    """The block's appearance at a known yaw: colour (P, P, 3) float32 at `scale` of full size
    (where the marker is MARKER_PX a side), the marker's centre in it (px), its yaw (deg, on
    screen, vision.yaw's sense), and the disc (P, P) bool the comparison covers: DISC_SIDES
    marker sides round the marker's centre, the block and little of the static background
    (which would favour the template's own yaw)."""

    image: np.ndarray
    centre: tuple[float, float]
    yaw: float
    disc: np.ndarray
    scale: float

    @classmethod
    def from_frame(cls, frame: np.ndarray, corners: np.ndarray, yaw: float) -> Template:
        """The template of a valid BGR frame whose marker ArUco found at `corners` (4, 2) px."""
        side = float(vision.side(corners))
        scale = min(1.0, MARKER_PX / side)
        radius = DISC_SIDES * side * scale
        P = 2 * int(np.ceil(radius)) + 1  # odd: the marker's centre on a pixel
        c = corners.mean(axis=0) * scale
        patch = cv2.getRectSubPix(_small(frame, scale), (P, P), (float(c[0]), float(c[1])))
        yy, xx = np.mgrid[:P, :P] - (P - 1) / 2
        return cls(patch, ((P - 1) / 2, (P - 1) / 2), float(yaw), xx**2 + yy**2 <= radius**2, scale)


def _small(frame: np.ndarray, scale: float) -> np.ndarray:
    return cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA).astype(np.float32)


def _costs(region: np.ndarray, tpl: Template, yaws: np.ndarray, shifts: np.ndarray, every: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(cost (m, k) mean truncated difference over the disc, inliers (m, k) share within
    TRUNCATE) of each yaw (m,) at each shift (k, 2) (px at the template's scale, from the region's centre); a
    pixel's difference is its largest over the colour channels (a green block on a red floor
    can have the floor's grey). region: the frame round the expected centre, (P + 2 S, P + 2 S, 3)
    with S the largest shift. every: one disc pixel in `every` (the coarse search)."""
    P = tpl.image.shape[0]
    S = (region.shape[0] - P) // 2
    d = np.zeros_like(tpl.disc)
    d.ravel()[np.flatnonzero(tpl.disc)[::every]] = True
    cost, inl = np.empty((len(yaws), len(shifts))), np.empty((len(yaws), len(shifts)))
    # (3, k, |disc|): channel-major, so the largest over the channels is two elementwise maxima
    views = np.ascontiguousarray(np.stack([region[S + dy : S + dy + P, S + dx : S + dx + P][d] for dx, dy in shifts]).transpose(2, 0, 1))
    for a, y in enumerate(yaws):
        r = crops.rotate(tpl.image, tpl.centre, float(y) - tpl.yaw)[d].T[:, None]  # the render at yaw y, (3, 1, |disc|)
        diff = np.abs(views - r)
        diff = np.maximum(np.maximum(diff[0], diff[1]), diff[2])  # (k, |disc|)
        cost[a], inl[a] = np.minimum(diff, TRUNCATE).mean(axis=1), (diff < TRUNCATE).mean(axis=1)
    return cost, inl


def read(frame: np.ndarray, tpl: Template, centre, expected: float) -> tuple[float, float] | None:
    """(the block's yaw on screen (deg), the render's mean cost there (grey levels)) in a BGR
    frame by render and compare (module docstring), or None where the frame does not show
    enough of it. centre: where the marker's centre should be (px, full resolution);
    expected: the yaw it should have (the line between the valid frames), the middle of the
    search."""
    P = tpl.image.shape[0]
    S = int(np.ceil(SHIFT_PX * tpl.scale))
    c = np.asarray(centre, float) * tpl.scale
    h, w = frame.shape[0] * tpl.scale, frame.shape[1] * tpl.scale
    if min(c[0], c[1], w - c[0], h - c[1]) < P / 2 + S:  # the disc leaves the frame: too little block against the floor
        return None
    region = cv2.getRectSubPix(_small(frame, tpl.scale), (P + 2 * S, P + 2 * S), (float(c[0]), float(c[1])))
    grid = np.unique(np.round(np.linspace(-S, S, 3)).astype(int))
    coarse = np.array([(x, y) for x in grid for y in grid])
    yaws = expected + np.arange(-SEARCH_DEG, SEARCH_DEG + 1e-9, COARSE_DEG)
    cost, _ = _costs(region, tpl, yaws, coarse, every=COARSE_EVERY)
    profile = cost.min(axis=1)
    best = int(np.argmin(profile))
    far = np.abs(yaws - yaws[best]) >= CONTRAST_DEG
    if not far.any() or profile[far].min() - profile[best] < MIN_CONTRAST:
        return None
    bx, by = coarse[int(np.argmin(cost[best]))]
    h = max(1, (S + 1) // 2)  # half the coarse grid's step
    fine_shifts = np.array([(x, y) for x in range(bx - h, bx + h + 1) for y in range(by - h, by + h + 1) if abs(x) <= S and abs(y) <= S])
    fine = yaws[best] + np.arange(-COARSE_DEG, COARSE_DEG + 1e-9, FINE_DEG)
    cost, inl = _costs(region, tpl, fine, fine_shifts)
    k = int(np.argmin(cost.min(axis=1)))
    if inl[k, int(np.argmin(cost[k]))] < MIN_INLIERS:
        return None
    f = cost.min(axis=1)
    y = float(fine[k])
    if 0 < k < len(f) - 1:  # the parabola through the minimum and its neighbours
        den = f[k - 1] - 2 * f[k] + f[k + 1]
        y += 0.5 * FINE_DEG * (f[k - 1] - f[k + 1]) / den if den > 0 else 0.0
    return y, float(f[k])


def centre(i: int, seen: dict[int, np.ndarray]) -> np.ndarray | None:
    """Where the marker's centre (px) should be on hidden frame i, from the frames `seen`
    {frame: centre (2,)} where it was read: the straight line between the nearest seen frames
    on either side (as crops.Window does for the frame repair), or the nearest one; None when
    there is none."""
    left, right = [j for j in seen if j < i], [j for j in seen if j > i]
    if left and right:
        a, b = max(left), min(right)
        return seen[a] + (seen[b] - seen[a]) * (i - a) / (b - a)
    near = left or right
    return seen[min(near, key=lambda j: abs(j - i))] if near else None
