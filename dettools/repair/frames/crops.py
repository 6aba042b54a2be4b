"""The block's window: where the learned repair looks, and how its output goes back into a frame.

The model never sees a whole 720 x 720 frame (it would not train on 2 CPU cores). It sees a
square crop around the marker, CROP_SIDES marker sides wide, resized to R x R pixels:

- on valid frames the crop is centred on the marker ArUco found;
- inside an anomalous interval (and on frames without a marker) the centre is interpolated
  linearly between the nearest valid frames on either side (constant past the log's ends).
  The interpolation error of the centre is the model's to absorb: over a 1.5 s gap of a hand
  wandering at up to 4 px/frame it stays under about half a marker side, and CROP_SIDES = 3
  leaves that much room around the marker's rotating footprint (1.9 sides).

A repaired frame is the crop pasted back, feathered, over a background made from the valid
frames on either side of the interval (each with its block inpainted away, so ArUco never sees
a stale marker there), cross-faded over the interval. Outside the crop the repair is therefore
only a plausible still scene: the angle comes from the marker, inside the crop.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

CROP_SIDES = 3.0  # crop side in marker sides (ArUco's detected side)
# frames each side of a gap whose valid yaws the warp prior's angle fill sees (repair and
# training alike): 5 s at 30 fps, the whole of a 5 s log, and a bound on a GP fit's cost
# (cubic in the samples) on a long one
PRIOR_SPAN = 150
FEATHER = 0.12  # fraction of the crop side over which the pasted crop fades into the background
# keep_observed: a restored pixel further than TRUST_GREY grey levels (any channel) from the
# generated one, in a blob at least TRUST_BLOB px across, is not the scene (an occluder, the
# block shifted away); thinner disagreement (edges a pixel apart, leftover impulses, read noise
# a gain amplified) is the observation's and kept
TRUST_GREY = 48
TRUST_BLOB = 9


@dataclass
class Window:
    """Crop geometry of one log: centre per frame (n, 2) px and the crop side px (one per log)."""

    centre: np.ndarray  # (n, 2) float, full-frame pixels
    side: float  # crop side, full-frame pixels

    @classmethod
    def from_markers(cls, centres: np.ndarray, sides: np.ndarray, valid: np.ndarray) -> Window:
        """centres (n, 2) and sides (n,) of the detected marker (NaN where not found); valid (n,)
        bool: frames to trust (marker found and outside every anomaly interval)."""
        ok = valid & ~np.isnan(centres[:, 0])
        if ok.sum() < 1:
            raise ValueError("no valid frame with the marker")
        idx = np.arange(len(centres))
        c = np.stack([np.interp(idx, idx[ok], centres[ok, k]) for k in (0, 1)], axis=1)
        return cls(c, float(CROP_SIDES * np.median(sides[ok])))

    def crop(self, frame: np.ndarray, i: int, R: int) -> np.ndarray:
        """(R, R, 3) uint8: the window of frame i (pixels past the frame's edge replicated)."""
        return crop_at(frame, self.centre[i], self.side, R)


def side_px(side: float) -> int:
    """A window side (float, full-frame pixels) as the whole pixels of its square, at least 2."""
    return max(2, int(round(side)))


def crop_at(frame: np.ndarray, centre, side: float, R: int) -> np.ndarray:
    """(R, R, 3) uint8: a side x side square of `frame` centred at `centre`, resized to R."""
    s = side_px(side)
    patch = cv2.getRectSubPix(frame, (s, s), (float(centre[0]), float(centre[1])))
    return cv2.resize(patch, (R, R), interpolation=cv2.INTER_AREA)


@functools.lru_cache(maxsize=8)
def feather_mask(size: int) -> np.ndarray:
    """(size, size) float32 in [0, 1]: 1 in the middle, a cosine fade over FEATHER of the side."""
    f = max(1, int(round(FEATHER * size)))
    ramp = np.ones(size, np.float32)
    x = (np.arange(f, dtype=np.float32) + 0.5) / f
    ramp[:f] = 0.5 - 0.5 * np.cos(np.pi * x)
    ramp[-f:] = ramp[:f][::-1]
    out = np.minimum(ramp[:, None], ramp[None, :])
    out.flags.writeable = False  # shared by every paste of that size (cached)
    return out


def paste(background: np.ndarray, crop: np.ndarray, centre, side: float) -> np.ndarray:
    """`background` with `crop` (R, R, 3) resized to side x side and feathered in at `centre`."""
    h, w = background.shape[:2]
    s = side_px(side)
    big = cv2.resize(crop, (s, s), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    alpha = feather_mask(s)
    # as getRectSubPix places a crop: its pixel j at centre - (s - 1) / 2 + j, a half pixel
    # rounded up (not to even, as round() does), so a crop pasted in a box of the frame lands
    # on the same pixels as in the whole frame
    x0 = int(np.floor(centre[0] - (s - 1) / 2 + 0.5))
    y0 = int(np.floor(centre[1] - (s - 1) / 2 + 0.5))
    # the part of the square inside the frame
    ax0, ay0, ax1, ay1 = max(0, -x0), max(0, -y0), min(s, w - x0), min(s, h - y0)
    out = background.copy()
    if ax1 <= ax0 or ay1 <= ay0:
        return out
    a = alpha[ay0:ay1, ax0:ax1, None]
    region = out[y0 + ay0 : y0 + ay1, x0 + ax0 : x0 + ax1].astype(np.float32)
    out[y0 + ay0 : y0 + ay1, x0 + ax0 : x0 + ax1] = np.clip(a * big[ay0:ay1, ax0:ax1] + (1 - a) * region, 0, 255).astype(np.uint8)
    return out


def around(centre, side: float, shape) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1): the box ArUco reads a repaired frame in, the pasted crop's square with
    a quarter of its side to spare each way, within the frame. ArUco's thresholds are in pixels,
    so it reads the marker there as it would in the whole frame, at a fraction of the cost."""
    h, w = shape[:2]
    r = 0.75 * side
    x0, y0 = max(0, int(np.floor(centre[0] - r))), max(0, int(np.floor(centre[1] - r)))
    x1, y1 = min(w, int(np.ceil(centre[0] + r)) + 1), min(h, int(np.ceil(centre[1] + r)) + 1)
    return x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)


def keep_observed(generated: np.ndarray, observed: np.ndarray, expected: np.ndarray | None = None) -> np.ndarray:
    """`generated` (h, w, 3) uint8 with the pixels of `observed` (the restored anomalous frame,
    the same box) wherever they show the scene: everywhere but the blobs where `observed`
    disagrees with `expected` (what the scene should look like there: the warp prior pasted
    in; None: `generated` itself) by TRUST_GREY in a blob TRUST_BLOB wide. The data consistency
    of DDNM and DDRM: the model fills only what the observation does not show."""
    d = cv2.absdiff(generated if expected is None else expected, observed)
    d = np.maximum(np.maximum(d[..., 0], d[..., 1]), d[..., 2])  # the largest over the channels (numpy's max(axis=2) is far slower)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (TRUST_BLOB, TRUST_BLOB))
    bad = cv2.dilate(cv2.morphologyEx((d > TRUST_GREY).astype(np.uint8), cv2.MORPH_OPEN, k), k)
    return np.where(bad[..., None] > 0, generated, observed)


def without_block(frame: np.ndarray, corners: np.ndarray | None, side: float) -> np.ndarray:
    """`frame` with the marker's surroundings (a disc of half the crop side round the marker's
    corners' centre) inpainted away, so a background made from it holds no stale marker."""
    if corners is None or np.isnan(corners).any():
        return frame
    mask = np.zeros(frame.shape[:2], np.uint8)
    c = corners.mean(axis=0)
    cv2.circle(mask, (int(round(c[0])), int(round(c[1]))), int(round(side / 2)), 255, -1)
    # inpaint at a quarter of the resolution: the fill is smooth anyway, and full-size Telea
    # inpainting costs far more (docs/repair.md, "Speed and the defaults")
    small = cv2.resize(frame, None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
    m_small = cv2.resize(mask, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
    filled = cv2.resize(cv2.inpaint(small, m_small, 3, cv2.INPAINT_TELEA), (frame.shape[1], frame.shape[0]), interpolation=cv2.INTER_LINEAR)
    out = frame.copy()
    out[mask > 0] = filled[mask > 0]
    return out


def rotate(crop: np.ndarray, centre, deg: float) -> np.ndarray:
    """`crop` turned `deg` counter-clockwise on screen (vision.yaw's sense) about `centre`
    (crop pixels); what comes in from outside is the edge replicated."""
    M = cv2.getRotationMatrix2D((float(centre[0]), float(centre[1])), float(deg), 1.0)
    return cv2.warpAffine(crop, M, (crop.shape[1], crop.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def in_crop(point, centre, side: float, R: int) -> np.ndarray:
    """A full-frame point in the coordinates of the R x R crop of side `side` at `centre`."""
    s = side_px(side)
    return (np.asarray(point, float) - np.asarray(centre, float)) * R / s + (R - 1) / 2


def warp(sources: list[tuple[np.ndarray, np.ndarray, float]], target: np.ndarray) -> np.ndarray:
    """The warp prior of a gap (diffusion.pipeline and diffusion.data): (g, R, R, 3) uint8. sources: the
    nearest valid crop before the gap and/or after it, each (crop (R, R, 3), its marker's centre
    in crop pixels, its yaw deg); target (g,): the yaw each gap frame should show. Each source is
    turned to every target; with two, they are blended by the frame's place in the gap."""
    g = len(target)
    turned = [np.stack([rotate(c, m, float(t) - y) for t in target]) for c, m, y in sources]
    if len(turned) == 1:
        return turned[0]
    # cv2 blends uint8 with rounding in one pass, far faster than numpy floats (docs/repair.md)
    w = np.arange(1, g + 1) / (g + 1)
    return np.stack([cv2.addWeighted(turned[0][j], 1 - w[j], turned[1][j], w[j], 0) for j in range(g)])
