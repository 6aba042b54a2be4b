"""Stage 2, inject: the DET paper's four anomalies, made with OpenCV on an interval of frames.

The paper (section "Anomaly Type") describes them in a sentence each; what we build from each
sentence, with the choices the paper leaves open, is in docs/paper-notes.md:
- occlusion: "a moving polygon" intruding from a frame edge, covering the block, leaving again;
- lighting: "decreasing the brightness" (under-exposure), with the sensor's read noise on top;
- noise: salt-and-pepper noise added "gradually": its density rises over the interval;
- out-of-frame: the hand and the block "shifted out of the frame" (the paper used a green
  screen; we segment the foreground against the log's background plate).

Beside them (paper.py), the anomalies real cameras and scenes have (registry.REAL_KINDS,
real.py; docs/camera.md): a frozen stream (the last good frame, S - 1, delivered again with its
JPEG bytes unchanged under each new timestamp until the stream recovers at E), a partial shadow,
glare, a hand with its shadow, a motion-blur burst, Gaussian noise, compression blocking and
camera shake; and dropped frames: frames S..E-1 not delivered at all, the log's frame S the
recording's E. Its interval is one of no frame, [S, S) in the log's frames, its times the gap.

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
from dettools.inject import paper, real
from dettools.lens import Lens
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
# The real kinds' strengths are in their classes (real.py); frozen and dropped have none.
DEFAULT_STRENGTH = {"occlusion": 1.0, "lighting": 0.05, "noise": 0.5, "out-of-frame": 1.0, "frozen": 1.0, "dropped": 1.0,
                    "shadow": 0.65, "glare": 1.0, "hand": 1.0, "blur": 1.0, "gaussian": 0.6, "blocking": 0.8, "shake": 1.0}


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


def _interval_ns(frame_times: np.ndarray, s: int, e: int) -> tuple[int, int]:
    """Log times of frames s and e; e may be the frame count (one period after the last)."""
    end = int(frame_times[e]) if e < len(frame_times) else int(frame_times[-1]) + LogReader.frame_period_ns(frame_times)
    return int(frame_times[s]), end


def _check_interval(r: LogReader, s: int, e: int, n: int, kind: str) -> None:
    """[s, e) lies in the clip and overlaps no anomaly injected before; dropped frames come last
    (the log's frame indices after them are no longer the recording's) and need a frame after them."""
    if e > n:
        raise InputError(r.path, f"interval {s}:{e} is outside the clip (frames 0:{n})")
    if kind == "dropped" and e >= n:
        raise InputError(r.path, f"dropped frames {s}:{e} need a frame after them (the clip has frames 0:{n}): a gap is between two frames")
    for iv in r.intervals(topics.TRUTH_ANOMALY):
        if iv.kind == "dropped":
            raise InputError(r.path, f"has dropped frames already (at {iv.start_frame}): inject every other anomaly before them")
        if kind == "dropped" and iv.end_frame > s:
            raise InputError(r.path, f"the {iv.kind} at {iv.start_frame}:{iv.end_frame} would move: inject dropped frames after every other anomaly")
        if iv.start_frame < e and s < iv.end_frame:
            raise InputError(r.path, f"interval {s}:{e} overlaps the {iv.kind} already injected at {iv.start_frame}:{iv.end_frame}")


def run(src: str | Path, dest: str | Path, cfg: InjectConfig, *, force: bool = False, progress=None) -> messages.Interval:
    """Write `dest`: `src` with the anomaly `cfg` injected into /camera/image. Returns the interval."""
    with Pass(src, dest, "det inject", reads={topics.CAMERA_IMAGE: topics.SCHEMA_IMAGE}, force=force) as p:
        r = p.reader
        times = r.frame_times()
        n, s, e = len(times), cfg.start_frame, cfg.end_frame
        _check_interval(r, s, e, n, cfg.kind)
        quality = cfg.jpeg_quality or r.jpeg_quality()
        rng = np.random.default_rng(cfg.seed)
        effect = None
        with p.writer({**asdict(cfg), "strength": cfg.level, "jpeg_quality": quality}) as w:
            w.declare(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE)

            last = {}  # frozen: the JPEG of frame S - 1, repeated

            def on_frame(i, msg):
                nonlocal effect
                data = msg.data
                if cfg.kind == "dropped":
                    effect = effect or real.Dropped(cfg)
                    if s <= i < e:  # never delivered
                        if progress:
                            progress(i + 1, n)
                        return
                elif cfg.kind == "frozen":
                    if i == s - 1:
                        last["jpeg"] = messages.image_jpeg(data)
                        effect = real.Frozen(cfg, None)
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
            detail = {**effect.detail(), "seed": cfg.seed, "strength": cfg.level}
            # dropped: no frame of the log is in it (the log's frame s is the recording's e); its times are the gap
            iv = messages.Interval(s, s if cfg.kind == "dropped" else e, *_interval_ns(times, s, e), cfg.kind, detail)
            w.write_interval(topics.TRUTH_ANOMALY, iv)
    return iv


def effect(cfg: InjectConfig, shape: tuple[int, int], rng: np.random.Generator, plate: np.ndarray | None = None, first: np.ndarray | None = None, lens: Lens | None = None):
    """The anomaly of cfg as a callable (frame BGR, p in (0, 1) across the interval) -> frame.
    out-of-frame needs the empty-scene plate and a frame showing the foreground, frozen as
    `first` the frame before the interval (ValueError without them); it moves the foreground
    through the session's lens where it has one. Also what the repair's self-validation degrades its stretches with."""
    if cfg.kind == "occlusion":
        return paper.Occlusion(cfg, shape, rng)
    if cfg.kind == "lighting":
        return paper.Lighting(cfg, shape, rng)
    if cfg.kind == "noise":
        return paper.Noise(cfg, shape, rng)
    if cfg.kind == "dropped":
        return real.Dropped(cfg)
    if cfg.kind in real.MAKERS:
        return real.MAKERS[cfg.kind](cfg, shape, rng)
    if cfg.kind == "frozen":
        if first is None:
            raise ValueError("frozen needs the frame before the interval")
        return real.Frozen(cfg, first)
    if plate is None or first is None:
        raise ValueError("out-of-frame needs the empty-scene plate")
    return paper.OutOfFrame(cfg, shape, rng, plate, first, lens)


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
        return effect(cfg, shape, rng, plate, first, Lens.of_session(reader.session()))
    except ValueError as e:
        raise InputError(log, f"out-of-frame: {e}") from None
