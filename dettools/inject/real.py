"""The anomalies real cameras and scenes have, beside the paper's four (docs/camera.md).
Each is a callable (frame BGR, p in (0, 1) across the interval) -> frame, with
detail() for the record, seeded by the rng it is built with:

- frozen: a stalled USB or network camera, the frame before the interval (S - 1) again;
- dropped: frames never delivered (a full USB buffer, a lost network packet): a gap in time;
- shadow: a soft-edged shadow of something off-frame sweeping over the block (a part of the
  frame darker, not the whole: the paper's lighting is global);
- glare: a specular highlight or a lamp in view, a bright blob over the block, saturating;
- hand: an occlusion by a hand, skin-coloured, with its own soft shadow beside it;
- blur: a motion-blur burst (a shaken or panned camera, a long exposure), a line kernel;
- gaussian: Gaussian sensor noise (a high gain in low light), not the paper's salt-and-pepper;
- blocking: a bandwidth drop, the frames re-encoded at a very low JPEG quality (8x8 blocks);
- shake: camera shake, the whole image translated and rotated frame by frame (which also turns
  the marker's apparent angle by the camera's roll).

The strength (InjectConfig.level, in (0, 1]) of each is in its class; the geometric ones follow
the paper kinds' envelope (in over the first 30% of the interval, out over the last).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from dettools.inject.paper import boxed, envelope

if TYPE_CHECKING:
    from dettools.inject import InjectConfig

FPS = 30.0  # the frame rate the shake's frequencies assume (the sim's; a real log's differs little)


class Frozen:
    """The frame before the interval, again (inject.run copies its JPEG bytes instead; this is
    the pixel form, for a caller that degrades decoded frames)."""

    def __init__(self, cfg: InjectConfig, last: np.ndarray | None):
        self.cfg, self.last = cfg, last

    def detail(self) -> dict:
        return {"repeated_frame": self.cfg.start_frame - 1}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        return self.last


class Dropped:
    """Frames S..E-1 left out of the log (inject.run skips them; nothing to draw)."""

    def __init__(self, cfg: InjectConfig):
        self.cfg = cfg

    def detail(self) -> dict:
        return {"dropped_frames": self.cfg.end_frame - self.cfg.start_frame, "recorded_frames": [self.cfg.start_frame, self.cfg.end_frame]}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        raise ValueError("dropped frames have no pixels to degrade")


def _sweep(shape, edge: int, offset: float, half_width: float, depth: float) -> np.ndarray:
    """(h, w) bool: the band of half-width `half_width` px about the line from frame edge `edge`
    (0 left, 1 top, 2 right, 3 bottom) towards the centre, offset sideways by `offset` px, from
    the edge to `depth` px into the frame."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    along = {0: xx, 1: yy, 2: w - 1 - xx, 3: h - 1 - yy}[edge]
    side = {0: yy - h / 2, 1: xx - w / 2, 2: yy - h / 2, 3: xx - w / 2}[edge] - offset
    return (along < depth) & (np.abs(side) < half_width)


class Shadow:
    """A shadow sweeping in from a frame edge over the block and out again: the pixels under it
    times (1 - level * mask), mask the band softened by a penumbra (Gaussian, PENUMBRA x the
    frame's short side). level: the shadow's depth (0.65: 35% of the light left under it)."""

    PENUMBRA = 0.03

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.shape, self.level = shape, cfg.level
        s = min(shape)
        self.edge = int(rng.integers(4))
        self.half = rng.uniform(0.28, 0.4) * s
        self.offset = rng.uniform(-0.1, 0.1) * s

    def detail(self) -> dict:
        return {"edge": ["left", "top", "right", "bottom"][self.edge], "depth": self.level, "half_width_px": round(self.half, 1)}

    def mask(self, p: float) -> np.ndarray:
        """(h, w) float32 in [0, 1]: how much of the shadow falls on each pixel at p."""
        h, w = self.shape
        span = (w if self.edge in (0, 2) else h) / 2
        band = _sweep(self.shape, self.edge, self.offset, self.half, envelope(p) * (span + 0.3 * min(h, w)))
        return cv2.GaussianBlur(band.astype(np.float32), (0, 0), self.PENUMBRA * min(h, w))

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        out = img.astype(np.float32) * (1 - self.level * self.mask(p))[..., None]
        return np.clip(np.round(out), 0, 255).astype(np.uint8)


class Glare:
    """A bright blob over the frame's centre (where the block works), drifting a little: each
    pixel plus GAIN x level x envelope(p) x a Gaussian of sigma SIGMA x the short side,
    clipped (the middle saturates to white)."""

    GAIN, SIGMA = 420.0, 0.16

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.shape, self.level = shape, cfg.level
        s = min(shape)
        self.centre = np.array([shape[1] / 2, shape[0] / 2]) + rng.uniform(-0.08, 0.08, 2) * s
        self.drift = rng.uniform(-0.06, 0.06, 2) * s

    def detail(self) -> dict:
        return {"gain": round(self.GAIN * self.level, 1), "sigma_px": round(self.SIGMA * min(self.shape), 1),
                "centre_px": [round(float(v), 1) for v in self.centre]}

    def blob(self, p: float) -> np.ndarray:
        """(h, w) float32: the added light at p, grey levels."""
        h, w = self.shape
        cx, cy = self.centre + self.drift * (p - 0.5)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        sig = self.SIGMA * min(h, w)
        return self.GAIN * self.level * envelope(p) * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sig * sig))

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        return np.clip(np.round(img.astype(np.float32) + self.blob(p)[..., None]), 0, 255).astype(np.uint8)


class Hand:
    """A hand reaching in from a frame edge over the block and out again: a palm and four
    fingers and a thumb in a skin colour, opaque, and beside it its shadow (the hand's mask
    shifted by SHADOW_SHIFT x the short side, softened, darkening by SHADOW_DEPTH)."""

    SHADOW_SHIFT, SHADOW_DEPTH = 0.05, 0.5

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.shape = shape
        s = min(shape)
        self.edge = int(rng.integers(4))
        self.size = rng.uniform(0.3, 0.38) * s  # palm to fingertip
        self.offset = rng.uniform(-0.1, 0.1) * s
        self.skin = tuple(float(c) for c in np.array([105, 140, 190]) + rng.uniform(-25, 25, 3))  # BGR
        a = rng.uniform(0, 2 * np.pi)
        self.shift = np.array([np.cos(a), np.sin(a)]) * self.SHADOW_SHIFT * s

    def detail(self) -> dict:
        return {"edge": ["left", "top", "right", "bottom"][self.edge], "skin_bgr": [round(c) for c in self.skin],
                "shadow_shift_px": [round(float(v), 1) for v in self.shift], "shadow_depth": self.SHADOW_DEPTH}

    def masks(self, p: float) -> tuple[np.ndarray, np.ndarray]:
        """((h, w) uint8 the hand, 0/255; (h, w) float32 its shadow in [0, 1]) at p."""
        h, w = self.shape
        d = np.array({0: (1, 0), 1: (0, 1), 2: (-1, 0), 3: (0, -1)}[self.edge], float)  # inward
        n = np.array([-d[1], d[0]])
        origin = np.array({0: (0, h / 2), 1: (w / 2, 0), 2: (w, h / 2), 3: (w / 2, h)}[self.edge]) + n * self.offset
        span = (w if self.edge in (0, 2) else h) / 2
        tip = origin + d * envelope(p) * (span + 0.1 * min(h, w))
        z = self.size
        palm = tip - d * 0.55 * z
        m = np.zeros((h, w), np.uint8)
        pt = lambda v: tuple(int(round(c)) for c in v)  # noqa: E731
        cv2.line(m, pt(palm - d * 2 * z), pt(palm), 255, int(0.45 * z), cv2.LINE_AA)  # the forearm, from outside the frame
        ang = float(np.degrees(np.arctan2(d[1], d[0])))
        cv2.ellipse(m, pt(palm), (int(0.32 * z), int(0.28 * z)), ang, 0, 360, 255, -1, cv2.LINE_AA)
        for k, length in zip((-1.5, -0.5, 0.5, 1.5), (0.5, 0.58, 0.55, 0.42)):  # the fingers
            base = palm + d * 0.2 * z + n * k * 0.13 * z
            cv2.line(m, pt(base), pt(base + d * length * z), 255, max(2, int(0.12 * z)), cv2.LINE_AA)
        thumb = palm + n * 0.25 * z
        cv2.line(m, pt(thumb), pt(thumb + (n * 0.7 + d * 0.5) * 0.4 * z), 255, max(2, int(0.11 * z)), cv2.LINE_AA)
        M = np.float32([[1, 0, self.shift[0]], [0, 1, self.shift[1]]])
        shadow = cv2.GaussianBlur(cv2.warpAffine(m, M, (w, h)).astype(np.float32) / 255, (0, 0), 0.02 * min(h, w))
        return m, shadow

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        hand, shadow = self.masks(p)
        out = img.astype(np.float32) * (1 - self.SHADOW_DEPTH * shadow)[..., None]
        a = (hand.astype(np.float32) / 255)[..., None]
        out = out * (1 - a) + np.array(self.skin, np.float32) * a
        return np.clip(np.round(out), 0, 255).astype(np.uint8)


class Blur:
    """A motion-blur burst: each frame convolved with a line kernel of length(p) = MAX x level x
    envelope(p) x the short side, at one angle (the camera's pan)."""

    MAX = 0.08

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.shape, self.level = shape, cfg.level
        self.angle = float(rng.uniform(0, 180))

    def detail(self) -> dict:
        return {"length_px": round(self.MAX * self.level * min(self.shape), 1), "angle_deg": round(self.angle, 1)}

    def length(self, p: float) -> int:
        return max(1, int(round(self.MAX * self.level * envelope(p) * min(self.shape))))

    def kernel(self, p: float) -> np.ndarray:
        """(L, L) float32 summing to 1: a line of L = length(p) px through the centre at self.angle."""
        n = self.length(p)
        k = np.zeros((n, n), np.float32)
        c = (n - 1) / 2
        t = np.radians(self.angle)
        for s in np.linspace(-c, c, 4 * n):
            k[int(round(c - s * np.sin(t))), int(round(c + s * np.cos(t)))] = 1
        return k / k.sum()

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        return cv2.filter2D(img, -1, self.kernel(p), borderType=cv2.BORDER_REFLECT)


class Gaussian:
    """Gaussian sensor noise of sigma SIGMA x level grey levels on every pixel and channel,
    for the whole interval (a gain change is abrupt). box: where it is drawn (paper.boxed)."""

    SIGMA = 40.0

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.sigma, self.rng = self.SIGMA * cfg.level, rng
        self.box = None

    def detail(self) -> dict:
        return {"sigma": round(self.sigma, 2)}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        out = img.astype(np.float32)
        sub = boxed(out, self.box)
        sub += self.rng.normal(0, self.sigma, sub.shape).astype(np.float32)
        return np.clip(np.round(out), 0, 255).astype(np.uint8)


class Blocking:
    """Compression blocking: each frame through a JPEG round trip at quality
    round(2 + 18 x (1 - level)) before the log's own encoding (level 0.8: quality 6)."""

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.quality = int(round(2 + 18 * (1 - cfg.level)))

    def detail(self) -> dict:
        return {"jpeg_quality": self.quality}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        return cv2.imdecode(buf, cv2.IMREAD_COLOR)


class Shake:
    """Camera shake: the image translated by (dx, dy) and rolled by r about its centre, each a
    sum of three sinusoids of 3-9 Hz with random phases, of RMS SHIFT x level x the short side
    (px) and ROLL x level (deg), over the whole interval."""

    SHIFT, ROLL = 0.02, 1.5

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.shape, self.frames = shape, cfg.end_frame - cfg.start_frame
        self.freq = rng.uniform(3, 9, (3, 3)) / FPS  # cycles per frame: (dx, dy, roll) x 3 components
        self.phase = rng.uniform(0, 2 * np.pi, (3, 3))
        self.rms = np.array([self.SHIFT * min(shape), self.SHIFT * min(shape), self.ROLL]) * cfg.level

    def detail(self) -> dict:
        return {"shift_rms_px": round(float(self.rms[0]), 1), "roll_rms_deg": round(float(self.rms[2]), 2)}

    def pose(self, p: float) -> np.ndarray:
        """(dx px, dy px, roll deg) at p."""
        i = p * self.frames
        # three unit sinusoids sum to an RMS of sqrt(3/2): scaled to self.rms
        return self.rms * np.sin(2 * np.pi * self.freq * i + self.phase).sum(axis=1) / np.sqrt(1.5)

    def matrix(self, p: float) -> np.ndarray:
        h, w = self.shape
        dx, dy, roll = self.pose(p)
        M = cv2.getRotationMatrix2D((w / 2, h / 2), float(roll), 1.0)
        M[:, 2] += (dx, dy)
        return M

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        h, w = img.shape[:2]
        return cv2.warpAffine(img, self.matrix(p), (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


# the classes of the kinds that need nothing of the log but the frame size
MAKERS = {"shadow": Shadow, "glare": Glare, "hand": Hand, "blur": Blur, "gaussian": Gaussian, "blocking": Blocking, "shake": Shake}
