"""Stage 2, inject: the DET paper's four anomalies, made with OpenCV on an interval of frames.

The paper (section "Anomaly Type") describes them in a sentence each; what we build from each
sentence, with the choices the paper leaves open, is in docs/paper-notes.md:
- occlusion: "a moving polygon" intruding from a frame edge, covering the block, leaving again;
- lighting: "decreasing the brightness" (under-exposure), with the sensor's read noise on top;
- noise: salt-and-pepper noise added "gradually": its density rises over the interval;
- out-of-frame: the hand and the block "shifted out of the frame" (the paper used a green
  screen; we segment the foreground against the log's background plate).

Beside them, the faults of real camera streams (registry.STREAM_KINDS; docs/camera.md):
- frozen: a stalled USB or network camera: the last good frame (S - 1) delivered again, its
  JPEG bytes unchanged, under each new timestamp, until the stream recovers at E.

The output log keeps every record of the input. The frames of /camera/image inside the interval
are replaced; the clean frames are kept unchanged on /truth/camera/image (once: a second
injection keeps the first truth), and the interval goes to /truth/anomaly as ground truth.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from dettools import topics
from dettools.errors import InputError, LogError, check
from dettools.log import messages
from dettools.log.passes import Pass
from dettools.log.reader import LogReader
from dettools.registry import INJECT_KINDS

# The paper's (S_A, E_A) for anomalies of 0.5, 1 and 1.5 s in a 150-frame clip at 30 FPS.
PAPER_INTERVALS = {0.5: (68, 83), 1.0: (60, 90), 1.5: (52, 97)}
# strength, per kind: occlusion opacity; lighting brightness factor (0.05 = 95% darker);
# noise final salt-and-pepper density; out-of-frame how far out (1 = fully out of frame).
# The lighting default is dark enough that ArUco loses the marker, as the paper says this anomaly
# does (docs/paper-notes.md has the measurement).
DEFAULT_STRENGTH = {"occlusion": 1.0, "lighting": 0.05, "noise": 0.5, "out-of-frame": 1.0, "frozen": 1.0}  # frozen: no strength


@dataclass(frozen=True)
class InjectConfig:
    kind: str
    start_frame: int = 60  # the paper's S_A, first anomalous frame
    end_frame: int = 90  # the paper's E_A, first valid frame after the anomaly
    strength: float | None = None  # None: DEFAULT_STRENGTH[kind]
    seed: int = 0  # shape, colour and direction of the anomaly
    jpeg_quality: int | None = None  # None: the session's quality, else 90
    color: tuple[int, int, int] | None = None  # occlusion: BGR of the polygon (None: drawn from seed)

    def __post_init__(self):
        check(self.kind in INJECT_KINDS, "kind", f"one of {', '.join(INJECT_KINDS)}", self.kind)
        check(self.kind != "frozen" or self.start_frame >= 1, "interval", "S >= 1 for frozen (frame S - 1 is the one repeated)", self.start_frame)
        check(0 <= self.start_frame < self.end_frame, "interval", "S:E with 0 <= S < E", f"{self.start_frame}:{self.end_frame}")
        s = self.strength
        check(s is None or 0 < s <= 1, "strength", "in (0, 1]", s)
        check(self.seed >= 0, "seed", ">= 0", self.seed)
        check(self.jpeg_quality is None or 1 <= self.jpeg_quality <= 100, "jpeg_quality", "in [1, 100]", self.jpeg_quality)
        check(self.color is None or (len(self.color) == 3 and all(0 <= c <= 255 for c in self.color)), "color", "three values in [0, 255] (B, G, R)", self.color)

    @property
    def level(self) -> float:
        return DEFAULT_STRENGTH[self.kind] if self.strength is None else self.strength


def _envelope(p: float) -> float:
    """0 -> 1 -> 0 over the interval (p in (0, 1)): in over the first 30%, held, out over the last
    30%; it starts at 0.25, so the first anomalous frame is already visibly anomalous."""
    ramp = 0.3
    if p < ramp:
        return 0.25 + 0.75 * p / ramp
    if p > 1 - ramp:
        return 0.25 + 0.75 * (1 - p) / ramp
    return 1.0


class _Occlusion:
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
        depth = _envelope(p) * (span + 0.15 * min(h, w))  # how far the tip reaches into the frame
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


class _Lighting:
    """Under-exposure: the frame scaled by `level`, plus the sensor's read noise (which does not
    get darker with the scene) and re-quantised."""

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.level = cfg.level
        self.rng = rng

    def detail(self) -> dict:
        return {"brightness": self.level, "read_noise_sigma": 2.0}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        out = img.astype(np.float32) * self.level + self.rng.normal(0, 2.0, img.shape).astype(np.float32)
        return np.clip(np.round(out), 0, 255).astype(np.uint8)


class _Noise:
    """Salt-and-pepper noise whose density rises linearly from 20% to 100% of `level`."""

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator):
        self.level = cfg.level
        self.rng = rng

    def detail(self) -> dict:
        return {"density_start": round(0.2 * self.level, 4), "density_end": self.level}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        density = self.level * (0.2 + 0.8 * p)
        u = self.rng.random(img.shape[:2])
        out = img.copy()
        out[u < density / 2] = 0
        out[(u >= density / 2) & (u < density)] = 255
        return out


class _OutOfFrame:
    """The foreground (hand and block: what differs from the empty-scene plate) slides out of
    the frame towards the edge the arm comes from, stays out, and comes back."""

    def __init__(self, cfg: InjectConfig, shape, rng: np.random.Generator, plate: np.ndarray, first: np.ndarray):
        h, w = shape
        self.plate = plate.astype(np.float32)
        mask = self.mask(first)
        ys, xs = np.nonzero(mask > 0.5)
        if xs.size == 0:
            raise ValueError("no foreground against the background plate")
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

    def mask(self, img: np.ndarray) -> np.ndarray:
        diff = np.abs(img.astype(np.float32) - self.plate).max(axis=2)
        m = (diff > 30).astype(np.uint8)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
        m = cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, k), cv2.MORPH_CLOSE, k, iterations=2)
        m = cv2.dilate(m, k, iterations=2)
        return cv2.GaussianBlur(m.astype(np.float32), (0, 0), 2.0)

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        h, w = img.shape[:2]
        off = self.dir * self.dist * _envelope(p)
        M = np.float32([[1, 0, off[0]], [0, 1, off[1]]])
        m = cv2.warpAffine(self.mask(img), M, (w, h))[..., None]
        fg = cv2.warpAffine(img, M, (w, h)).astype(np.float32)
        return np.clip(fg * m + self.plate * (1 - m), 0, 255).astype(np.uint8)


class _Frozen:
    """The frame before the interval, again (inject.run copies its JPEG bytes instead; this is
    the pixel form, for a caller that degrades decoded frames)."""

    def __init__(self, cfg: InjectConfig, last: np.ndarray | None):
        self.cfg, self.last = cfg, last

    def detail(self) -> dict:
        return {"repeated_frame": self.cfg.start_frame - 1}

    def __call__(self, img: np.ndarray, p: float) -> np.ndarray:
        return self.last


def _interval_ns(frame_times: np.ndarray, s: int, e: int) -> tuple[int, int]:
    """Log times of frames s and e; e may be the frame count (one period after the last)."""
    end = int(frame_times[e]) if e < len(frame_times) else int(frame_times[-1]) + LogReader.frame_period_ns(frame_times)
    return int(frame_times[s]), end


def _check_interval(r: LogReader, s: int, e: int, n: int) -> None:
    """[s, e) lies in the clip and overlaps no anomaly injected before."""
    if e > n:
        raise InputError(r.path, f"interval {s}:{e} is outside the clip (frames 0:{n})")
    for iv in r.intervals(topics.TRUTH_ANOMALY):
        if iv.start_frame < e and s < iv.end_frame:
            raise InputError(r.path, f"interval {s}:{e} overlaps the {iv.kind} already injected at {iv.start_frame}:{iv.end_frame}")


def run(src: str | Path, dest: str | Path, cfg: InjectConfig, *, force: bool = False, progress=None) -> messages.Interval:
    """Write `dest`: `src` with the anomaly `cfg` injected into /camera/image. Returns the interval."""
    with Pass(src, dest, "det inject", reads={topics.CAMERA_IMAGE: topics.SCHEMA_IMAGE}, force=force) as p:
        r = p.reader
        times = r.frame_times()
        n, s, e = len(times), cfg.start_frame, cfg.end_frame
        _check_interval(r, s, e, n)
        quality = cfg.jpeg_quality or r.jpeg_quality()
        rng = np.random.default_rng(cfg.seed)
        effect = None
        with p.writer({**asdict(cfg), "strength": cfg.level, "jpeg_quality": quality}) as w:
            w.declare(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE)

            last = {}  # frozen: the JPEG of frame S - 1, repeated

            def on_frame(i, msg):
                nonlocal effect
                data = msg.data
                if cfg.kind == "frozen":
                    if i == s - 1:
                        last["jpeg"] = messages.image_jpeg(data)
                        effect = _Frozen(cfg, None)
                    elif s <= i < e:
                        data = messages.image_message(msg.log_time, last["jpeg"])
                elif s <= i < e:
                    img = messages.decode_image(data)
                    if img is None:
                        raise LogError(src, f"{topics.CAMERA_IMAGE} frame {i} does not decode as an image")
                    if effect is None:
                        effect = _make_effect(cfg, img.shape[:2], rng, r, src)
                    data = messages.encode_image(msg.log_time, effect(img, (i - s + 0.5) / (e - s)), quality)
                w.write(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE, data, msg.log_time, sequence=msg.sequence, publish_time=msg.publish_time)
                if progress:
                    progress(i + 1, n)

            # the input's camera channel moves, byte for byte, to the truth topic (once: a second
            # injection keeps the first truth); the corrupted stream takes its place
            if topics.TRUTH_CAMERA_IMAGE in r.channels():
                w.copy_forward(r, on_frame, skip={topics.CAMERA_IMAGE})
            else:
                w.copy_forward(r, on_frame, rename={topics.CAMERA_IMAGE: topics.TRUTH_CAMERA_IMAGE})
            iv = messages.Interval(s, e, *_interval_ns(times, s, e), cfg.kind, {**effect.detail(), "seed": cfg.seed, "strength": cfg.level})
            w.write_interval(topics.TRUTH_ANOMALY, iv)
    return iv


def effect(cfg: InjectConfig, shape: tuple[int, int], rng: np.random.Generator, plate: np.ndarray | None = None, first: np.ndarray | None = None):
    """The anomaly of cfg as a callable (frame BGR, p in (0, 1) across the interval) -> frame.
    out-of-frame needs the empty-scene plate and a frame showing the foreground, frozen as
    `first` the frame before the interval (ValueError without them). Also what the repair's self-validation degrades its stretches with."""
    if cfg.kind == "occlusion":
        return _Occlusion(cfg, shape, rng)
    if cfg.kind == "lighting":
        return _Lighting(cfg, shape, rng)
    if cfg.kind == "noise":
        return _Noise(cfg, shape, rng)
    if cfg.kind == "frozen":
        if first is None:
            raise ValueError("frozen needs the frame before the interval")
        return _Frozen(cfg, first)
    if plate is None or first is None:
        raise ValueError("out-of-frame needs the empty-scene plate")
    return _OutOfFrame(cfg, shape, rng, plate, first)


def _make_effect(cfg: InjectConfig, shape, rng, reader: LogReader, log):
    if cfg.kind != "out-of-frame":
        return effect(cfg, shape, rng)
    png = reader.attachment(topics.ATTACHMENT_BACKGROUND)
    plate = None if png is None else cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    if plate is None:
        raise InputError(log, f"out-of-frame needs the empty-scene plate (attachment {topics.ATTACHMENT_BACKGROUND}); record with --source sim or import with --background IMAGE")
    if plate.shape[:2] != tuple(shape):
        raise InputError(log, f"background plate is {plate.shape[1]}x{plate.shape[0]}, frames are {shape[1]}x{shape[0]}")
    first = next(img for _, _, img in reader.frames())
    try:
        return effect(cfg, shape, rng, plate, first)
    except ValueError as e:
        raise InputError(log, f"out-of-frame: {e}") from None
