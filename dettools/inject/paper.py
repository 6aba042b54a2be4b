"""The DET paper's four anomalies (section "Anomaly Type"), one class each: built from the
paper's sentence for each, with the choices it leaves open in docs/paper-notes.md. Each is a
callable (frame BGR, p in (0, 1) across the interval) -> frame, with detail() for the record."""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from dettools.inject import InjectConfig
    from dettools.lens import Lens


def envelope(p: float) -> float:
    """0 -> 1 -> 0 over the interval (p in (0, 1)): in over the first 30%, held, out over the last
    30%; it starts at 0.25, so the first anomalous frame is already visibly anomalous."""
    ramp = 0.3
    if p < ramp:
        return 0.25 + 0.75 * p / ramp
    if p > 1 - ramp:
        return 0.25 + 0.75 * (1 - p) / ramp
    return 1.0


class Occlusion:
    """A polygon (a board, a sleeve) entering across one frame edge towards the frame centre."""

    def __init__(self, cfg: InjectConfig, shape: tuple[int, int], rng: np.random.Generator):
        h, w = shape
        self.edge = int(rng.integers(4))  # 0 left, 1 top, 2 right, 3 bottom
        self.width = rng.uniform(0.3, 0.45) * min(h, w)
        self.color = tuple(float(c) for c in rng.uniform(15, 200, 3))
        if cfg.color is not None:
            self.color = tuple(float(c) for c in cfg.color)
        self.jag = rng.uniform(-0.15, 0.15, 6)  # irregular outline
        self.offset = rng.uniform(-0.12, 0.12) * min(h, w)  # off-centre path
        self.opacity = cfg.level
        self.h, self.w = h, w

    def detail(self) -> dict:
        return {"edge": ["left", "top", "right", "bottom"][self.edge], "color_bgr": [round(c) for c in self.color], "opacity": self.opacity}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        h, w = self.h, self.w
        inward = {0: (1, 0), 1: (0, 1), 2: (-1, 0), 3: (0, -1)}[self.edge]
        origin = {0: (0, h / 2), 1: (w / 2, 0), 2: (w, h / 2), 3: (w / 2, h)}[self.edge]
        d = np.array(inward, float)
        n = np.array([-d[1], d[0]])
        span = (w if self.edge in (0, 2) else h) / 2  # edge to centre
        depth = envelope(p) * (span + 0.15 * min(h, w))  # how far the tip reaches into the frame
        base = np.array(origin) + n * self.offset - d * 0.2 * min(h, w)  # root outside the frame
        tip = np.array(origin) + n * self.offset + d * depth
        hw = self.width / 2
        j = self.jag
        poly = np.array([
            base + n * hw,
            tip + n * hw * (0.8 + j[0]) - d * hw * (0.3 + j[1]),
            tip + n * hw * (0.2 + j[2]) + d * hw * (0.1 + j[3] / 2),
            tip - n * hw * (0.5 + j[4]),
            tip - n * hw * (0.9 + j[5]) - d * hw * 0.5,
            base - n * hw,
        ])
        layer = img.copy()
        cv2.fillPoly(layer, [np.round(poly).astype(np.int32)], self.color, cv2.LINE_AA)
        return cv2.addWeighted(layer, self.opacity, img, 1 - self.opacity, 0) if self.opacity < 1 else layer


def boxed(img: np.ndarray, box: tuple[int, int, int, int] | None) -> np.ndarray:
    """The view of `img` inside box (x0, y0, x1, y1) px, or all of it where box is None: where a
    random effect draws (the self-validation draws only round the block, where its readers look:
    repair/bands/validate.py; det inject the whole frame)."""
    if box is None:
        return img
    x0, y0, x1, y1 = box
    return img[y0:y1, x0:x1]


class Lighting:
    """Under-exposure: the frame scaled by `level`, plus the sensor's read noise (which does not
    get darker with the scene) and re-quantised. box: where the read noise is drawn (boxed)."""

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.level = cfg.level
        self.rng = rng
        self.box = None

    def detail(self) -> dict:
        return {"brightness": self.level, "read_noise_sigma": 2.0}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        if self.box is None:
            out = img.astype(np.float32) * self.level + self.rng.normal(0, 2.0, img.shape).astype(np.float32)
            return np.clip(np.round(out), 0, 255).astype(np.uint8)
        out = cv2.convertScaleAbs(img, alpha=self.level)  # outside the box, no noise: scaled and rounded at once
        x0, y0, x1, y1 = self.box
        noise = self.rng.standard_normal((y1 - y0, x1 - x0, img.shape[2]), np.float32)
        noise *= 2.0
        sub = img[y0:y1, x0:x1].astype(np.float32)
        sub *= self.level
        sub += noise  # in place, the same float32 sums as img * level + 2 noise
        out[y0:y1, x0:x1] = np.clip(np.round(sub, out=sub), 0, 255, out=sub)
        return out


class Noise:
    """Salt-and-pepper noise whose density rises linearly from 20% to 100% of `level`. box:
    where it is drawn (boxed)."""

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.level = cfg.level
        self.rng = rng
        self.box = None

    def detail(self) -> dict:
        return {"density_start": round(0.2 * self.level, 4), "density_end": self.level}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        density = self.level * (0.2 + 0.8 * p)
        out = img.copy()
        sub = boxed(out, self.box)
        u = self.rng.random(sub.shape[:2])
        sub[u < density / 2] = 0
        sub[(u >= density / 2) & (u < density)] = 255
        return out


class OutOfFrame:
    """The foreground (hand and block: what differs from the empty-scene plate) slides out of
    the frame towards the edge the arm comes from, stays out, and comes back.

    With a lens (the session's, dettools.lens) the slide is a move across the table, in the
    top-down view, and each frame is imaged through the lens again: a block moved towards the
    edge is seen with the edge's distortion and keystone, as a real camera sees a block that
    moves. A shift of the recorded pixels would carry the centre's distortion to the edge, which
    no camera shows, and the tracker's lens model would read the marker there wrongly."""

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator, plate: np.ndarray, first: np.ndarray, lens: Lens | None = None):
        h, w = shape
        self.plate = plate.astype(np.float32)
        self.lens = lens
        self._last: tuple = (None, None)  # (offset, its remap maps): _remap
        mask = self.mask(first)
        ys, xs = np.nonzero(mask > 0.5)
        if xs.size == 0:
            raise ValueError("no foreground against the background plate")
        if lens is not None:  # the foreground's footprint in the top-down view, where it moves
            self.view = lens.maps()  # (H, W) x2: each recorded pixel's place in the view
            xs, ys = self.view[0][ys, xs], self.view[1][ys, xs]
        # the arm's side: where the foreground touches the frame border
        border = np.zeros((h, w), bool)
        border[:3], border[-3:], border[:, :3], border[:, -3:] = True, True, True, True
        by, bx = np.nonzero(border & (mask > 0.5))
        if bx.size:
            d = np.array([bx.mean() - w / 2, by.mean() - h / 2])
        else:
            a = rng.uniform(0, 2 * np.pi)
            d = np.array([np.cos(a), np.sin(a)])
        d = d / (np.linalg.norm(d) + 1e-9)
        # distance along d that takes every foreground pixel past the frame
        ex = np.where(d[0] > 1e-6, (w - xs.min()) / max(d[0], 1e-6), np.where(d[0] < -1e-6, (xs.max() + 1) / max(-d[0], 1e-6), np.inf))
        ey = np.where(d[1] > 1e-6, (h - ys.min()) / max(d[1], 1e-6), np.where(d[1] < -1e-6, (ys.max() + 1) / max(-d[1], 1e-6), np.inf))
        self.dir, self.dist = d, float(min(ex, ey)) * cfg.level

    def detail(self) -> dict:
        return {"direction": [round(float(v), 3) for v in self.dir], "distance_px": round(self.dist, 1)}

    def _remap(self, off: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        """(map_x, map_y) (h, w) float32 of the move by `off` (px in the view) through the lens:
        to_camera of every pixel, about half a frame's cost, made again only where the offset
        changes (it holds over the middle of the interval: envelope)."""
        key = (float(off[0]), float(off[1]))
        if self._last[0] != key:
            vx, vy = self.view
            src = self.lens.to_camera(np.c_[vx.ravel() - off[0], vy.ravel() - off[1]]).astype(np.float32)
            self._last = (key, (src[:, 0].reshape(h, w), src[:, 1].reshape(h, w)))
        return self._last[1]

    def mask(self, img: np.ndarray) -> np.ndarray:
        d = np.abs(img.astype(np.float32) - self.plate)
        diff = np.maximum(np.maximum(d[..., 0], d[..., 1]), d[..., 2])  # the largest over the channels (numpy's max(axis=2) is far slower)
        m = (diff > 30).astype(np.uint8)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
        m = cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, k), cv2.MORPH_CLOSE, k, iterations=2)
        m = cv2.dilate(m, k, iterations=2)
        return cv2.GaussianBlur(m.astype(np.float32), (0, 0), 2.0)

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        h, w = img.shape[:2]
        off = self.dir * self.dist * envelope(p)
        if self.lens is None:  # dst(q) = src(q - off)
            M = np.float32([[1, 0, off[0]], [0, 1, off[1]]])
            m = cv2.warpAffine(self.mask(img), M, (w, h))[..., None]
            fg = cv2.warpAffine(img, M, (w, h)).astype(np.float32)
        else:  # dst(q) = src(to_camera(to_view(q) - off)): the move made in the view
            mx, my = self._remap(off, h, w)
            m = cv2.remap(self.mask(img), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)[..., None]
            fg = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(np.float32)
        return np.clip(fg * m + self.plate * (1 - m), 0, 255).astype(np.uint8)
