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

Only the block is compared. Where the log holds the empty scene (the plate: --source sim, or an
import with --background), the template keeps the disc's pixels that differ from the plate
(the block, the marker, the hand holding it) and drops the floor: a static floor turned with
the template matches itself best unturned, so on a frame that shows more floor than block it
would pull every reading to the template's own yaw. Without a plate the whole disc is
compared, and then only where the disc is inside the frame. With the plate, the part of the
block outside the frame is not compared, so a block half out of the frame is read from the
part in view, if at least MIN_VISIBLE of it is.

A reading needs the render to explain the frame: at least MIN_INLIERS of the block within
TRUNCATE at the best yaw, and the best yaw's cost lower than every yaw CONTRAST_DEG away by
MIN_CONTRAST grey levels (a flat profile: the block is not in view). Its variance is measured
like every other kind of evidence (benchmarks/evidence_variance.py; evidence.VARIANCE).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dettools import vision
from dettools.repair.frames import crops

MARKER_PX = 40.0  # the comparison runs at the scale where the marker is this many pixels a side (at most full size)
SEARCH_DEG = 24.0  # candidate yaws: the expected yaw +- this
COARSE_DEG, FINE_DEG = 2.0, 0.5  # yaw steps, coarse then fine (+- COARSE_DEG round the best)
COARSE_EVERY = 4  # the coarse search compares one disc pixel in this many
SHIFT_PX = 8  # candidate shifts of the block's centre each way, full-resolution pixels (coarse: the ends and the middle; fine: the pixels round the best, at the template's scale)
TRUNCATE = 40.0  # grey levels: a pixel further than this from the render is not the block (it costs TRUNCATE)
MIN_INLIERS = 0.2  # share of the block (in the frame) the render must explain at the best yaw
DISC_SIDES = 1.5  # the disc's radius, marker sides: the block and its edges
CONTRAST_DEG = 6.0
MIN_CONTRAST = 0.6  # grey levels of mean cost between the best yaw and every yaw CONTRAST_DEG away
PLATE_DIFF = 30.0  # grey levels from the plate (scaled to the frame's brightness): the block, not the floor
FAST_PX = 4.0  # px a frame: a block moving faster than this as it was last seen goes on moving (partial.centre)
MIN_VISIBLE = 0.35  # share of the template's block that must be inside the frame


@dataclass
class Template:
    """The block's appearance at a known yaw, at `scale` of full size (where the marker is
    MARKER_PX a side): the marker's centre in it (px), its yaw (deg, on
    screen, vision.yaw's sense), and the disc (P, P) bool the comparison covers: DISC_SIDES
    marker sides round the marker's centre, the block and little of the static background
    (which would favour the template's own yaw); block (P, P, 4) float32: the colour (BGR) and,
    as a fourth channel, the weight of each pixel (1 on the block, 0 on the floor and outside
    the disc), so that both turn together."""

    centre: tuple[float, float]
    yaw: float
    disc: np.ndarray
    scale: float
    block: np.ndarray
    masked: bool = False  # the block told from the floor by the plate (else the whole disc)

    @classmethod
    def from_frame(cls, frame: np.ndarray, corners: np.ndarray, yaw: float, plate: np.ndarray | None = None) -> Template:
        """The template of a valid BGR frame whose marker ArUco found at `corners` (4, 2) px;
        plate: the empty scene (BGR, the frame's size), or None: the whole disc is the block."""
        side = float(vision.side(corners))
        scale = min(1.0, MARKER_PX / side)
        radius = DISC_SIDES * side * scale
        P = 2 * int(np.ceil(radius)) + 1  # odd: the marker's centre on a pixel
        c = (float(corners.mean(axis=0)[0] * scale), float(corners.mean(axis=0)[1] * scale))
        small = _small(frame, scale)
        patch = cv2.getRectSubPix(small, (P, P), c)
        yy, xx = np.mgrid[:P, :P] - (P - 1) / 2
        disc = xx**2 + yy**2 <= radius**2
        weight, masked = disc.astype(np.float32), False
        if plate is not None and plate.shape == frame.shape:
            empty = _small(plate, scale)
            empty *= float(np.median(small)) / max(float(np.median(empty)), 1.0)  # the room's light may have changed since
            fg = np.abs(patch - cv2.getRectSubPix(empty, (P, P), c)).max(axis=2) > PLATE_DIFF
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
            fg = cv2.dilate(cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, k), k).astype(bool) & disc
            if fg.sum() >= 0.2 * disc.sum():  # else the plate is not this scene's: the whole disc
                weight, masked = fg.astype(np.float32), True
        return cls(((P - 1) / 2, (P - 1) / 2), float(yaw), disc, scale, np.dstack([patch, weight]), masked)


def _small(frame: np.ndarray, scale: float) -> np.ndarray:
    return cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA).astype(np.float32)


def _costs(region: np.ndarray, inside: np.ndarray, tpl: Template, yaws: np.ndarray, shifts: np.ndarray, every: int = 1):
    """(cost (m, k) mean truncated difference over the block, inf where less than MIN_VISIBLE
    of it is inside the frame; inliers (m, k) share of it within TRUNCATE; visible (m, k) share
    of it inside the frame) of each yaw (m,) at each shift (k, 2) (px at the template's scale,
    from the region's centre); a pixel's difference is its largest over the colour channels (a
    green block on a red floor can have the floor's grey). region: the frame round the expected
    centre, (P + 2 S, P + 2 S, 3) with S the largest shift; inside (P + 2 S, P + 2 S): its
    pixels inside the frame. every: one disc pixel in `every` (the coarse search)."""
    P, R = tpl.block.shape[0], region.shape[0]
    S = (R - P) // 2
    at = np.flatnonzero(tpl.disc)[::every]  # the compared pixels, flat in the P x P template (|disc|,)
    rows, cols = np.divmod(at, P)
    # the same pixels of each shifted view, flat in the region (k, |disc|): the unshifted view's
    # place plus each shift's offset
    idx = ((S + rows) * R + (S + cols))[None, :] + (shifts[:, 1] * R + shifts[:, 0])[:, None]
    cost, inl, vis = (np.empty((len(yaws), len(shifts))) for _ in range(3))
    # (3, k, |disc|) uint8, channel-major and contiguous, so that the largest over the channels is
    # two elementwise maxima and every operation below runs on whole rows (np.take: fancy
    # indexing is far slower here). The region is rounded once, before it is cut into views.
    views = np.take(np.round(region).astype(np.uint8).transpose(2, 0, 1).reshape(3, -1), idx, axis=1)
    seen = np.take(inside.ravel(), idx)  # (k, |disc|) bool
    every_seen, seen_f = bool(seen.all()), seen.astype(np.float32)
    T = np.full(seen.shape, TRUNCATE, np.uint8)  # an array, not a scalar: numpy's minimum with a scalar is far slower
    hi, lo = np.empty_like(views), np.empty_like(views)
    for a, y in enumerate(yaws):
        # the render at yaw y and its weights, (4, |disc|), contiguous rows (a strided row makes
        # each broadcast below several times slower)
        r = np.ascontiguousarray(np.take(crops.rotate(tpl.block, tpl.centre, float(y) - tpl.yaw).reshape(-1, 4), at, axis=0).T)
        rc = np.round(r[:3]).astype(np.uint8)[:, None]
        np.maximum(views, rc, out=hi)
        np.subtract(hi, np.minimum(views, rc, out=lo), out=hi)  # |view - render| in uint8, (3, k, |disc|)
        diff = np.minimum(np.maximum(np.maximum(hi[0], hi[1]), hi[2]), T)  # (k, |disc|)
        near = diff < T
        if not every_seen:  # out of the frame: no cost, not an inlier
            diff *= seen
            near &= seen
        w = r[3]
        n = np.maximum(seen_f @ w, 1e-6)  # the block's weight inside the frame, (k,)
        cost[a], inl[a], vis[a] = diff.astype(np.float32) @ w / n, near @ w / n, n / max(float(w.sum()), 1e-6)
    cost[vis < MIN_VISIBLE] = np.inf
    return cost, inl, vis


def read(frame: np.ndarray, tpl: Template, centre, expected: float, footprint: np.ndarray | None = None) -> tuple[float, float, float] | None:
    """(the block's yaw on screen (deg), the render's mean cost there (grey levels), the share
    of the block inside the frame) in a BGR frame by render and compare (module docstring), or
    None where the frame does not show enough of it. centre: where the marker's centre should be (px, full resolution);
    expected: the yaw it should have (the line between the valid frames), the middle of the
    search. footprint (H, W) bool: the frame's pixels the camera recorded (a frame turned into
    the top-down view has a border it did not; None: all)."""
    P = tpl.block.shape[0]
    S = int(np.ceil(SHIFT_PX * tpl.scale))
    c = np.asarray(centre, float) * tpl.scale
    small = _small(frame, tpl.scale)
    fh, fw = small.shape[:2]
    R = P + 2 * S
    region = cv2.getRectSubPix(small, (R, R), (float(c[0]), float(c[1])))
    yy, xx = np.mgrid[:R, :R] - (R - 1) / 2
    inside = (xx + c[0] >= 0) & (xx + c[0] <= fw - 1) & (yy + c[1] >= 0) & (yy + c[1] <= fh - 1)
    if footprint is not None:
        inside &= cv2.getRectSubPix(_small(footprint.astype(np.float32), tpl.scale), (R, R), (float(c[0]), float(c[1]))) > 0.5
    if not inside.any() or (not tpl.masked and not inside.all()):  # without the plate, the floor would decide at the edge
        return None
    grid = np.unique(np.round(np.linspace(-S, S, 3)).astype(int))
    coarse = np.array([(x, y) for x in grid for y in grid])
    yaws = expected + np.arange(-SEARCH_DEG, SEARCH_DEG + 1e-9, COARSE_DEG)
    cost, _, _ = _costs(region, inside, tpl, yaws, coarse, every=COARSE_EVERY)
    profile = cost.min(axis=1)
    best = int(np.argmin(profile))
    if not np.isfinite(profile[best]):
        return None
    far = np.abs(yaws - yaws[best]) >= CONTRAST_DEG
    if not far.any() or profile[far].min() - profile[best] < MIN_CONTRAST:
        return None
    bx, by = coarse[int(np.argmin(cost[best]))]
    h = max(1, (S + 1) // 2)  # half the coarse grid's step
    fine_shifts = np.array([(x, y) for x in range(bx - h, bx + h + 1) for y in range(by - h, by + h + 1) if abs(x) <= S and abs(y) <= S])
    fine = yaws[best] + np.arange(-COARSE_DEG, COARSE_DEG + 1e-9, FINE_DEG)
    cost, inl, vis = _costs(region, inside, tpl, fine, fine_shifts)
    f = cost.min(axis=1)
    k = int(np.argmin(f))
    at = int(np.argmin(cost[k]))
    if not np.isfinite(f[k]) or inl[k, at] < MIN_INLIERS:
        return None
    y = float(fine[k])
    if 0 < k < len(f) - 1 and np.isfinite(f[k - 1]) and np.isfinite(f[k + 1]):  # the parabola through the minimum and its neighbours
        den = f[k - 1] - 2 * f[k] + f[k + 1]
        y += 0.5 * FINE_DEG * (f[k - 1] - f[k + 1]) / den if den > 0 else 0.0
    return y, float(f[k]), float(vis[k, at])


def centre(i: int, seen: dict[int, np.ndarray]) -> np.ndarray | None:
    """Where the marker's centre (px) should be on hidden frame i, from the frames `seen`
    {frame: centre (2,)} where it was read: the straight line between the nearest seen frames
    on either side (as crops.Window does for the frame repair), or the nearest one; None when
    there is none. But where the block moved more than FAST_PX a frame as it was last seen
    beside i (a shift carrying it out of the frame), it goes on at that speed from there."""
    if seen:
        j = min(seen, key=lambda k: abs(k - i))
        j2 = j - 1 if j < i else j + 1
        if j != i and j2 in seen and np.linalg.norm(seen[j] - seen[j2]) > FAST_PX:
            return seen[j] + (seen[j] - seen[j2]) * abs(i - j)
    left, right = [j for j in seen if j < i], [j for j in seen if j > i]
    if left and right:
        a, b = max(left), min(right)
        return seen[a] + (seen[b] - seen[a]) * (i - a) / (b - a)
    near = left or right
    return seen[min(near, key=lambda j: abs(j - i))] if near else None
