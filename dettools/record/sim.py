"""`det record --source sim`: the built-in simulated session (camera + IMU), seeded and reproducible.

The same configuration gives a byte-identical log: the clock is a fixed session epoch plus
simulated time (Foxglove wants Unix-epoch nanoseconds), and every random choice comes from
one numpy Generator seeded by `seed`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from dettools import topics
from dettools.errors import check
from dettools.log import messages
from dettools.log.writer import LogWriter, provenance
from dettools.record import SESSION_EPOCH_NS
from dettools.record.camera import MODELS, Camera, CameraConfig
from dettools.record.operator import SPEEDS, Human, ImuModel, OperatorConfig, block_angle, lift
from dettools.record.scene import Scene


@dataclass(frozen=True)
class SimConfig:
    speed: str = "L2"  # the paper's L1-L4: gamma 0.002, 0.01, 0.03 (sine), L4 random waypoints; "human" (operator.py)
    gamma: float | None = None  # overrides the speed's gamma (cycles per frame); implies a sine
    amplitude_deg: float = 20.0  # the paper's A
    seconds: float = 5.0  # the paper's clips: 5 s, T = 150 frames at 30 FPS
    fps: float = 30.0
    width: int = 720
    height: int = 720
    imu_rate_hz: float = 100.0
    imu_noise_deg: float = 0.15
    jpeg_quality: int = 90
    wander_px: float = 0.0  # the operator moves the block about (1 sigma, pixels of a 720 frame)
    light_drift: float = 0.0  # the room light changes by this fraction over the session
    camera: str = "ideal"  # camera.py: "ideal" (every earlier log's look) or "realistic"
    camera_effects: str = ""  # comma-separated camera.EFFECTS instead of the camera's own ("" = the camera's)
    seed: int = 0
    epoch_ns: int = SESSION_EPOCH_NS

    def __post_init__(self):
        check(self.speed in SPEEDS, "speed", f"one of {', '.join(SPEEDS)}", self.speed)
        check(self.gamma is None or 0 < self.gamma < 0.5, "gamma", "in (0, 0.5) cycles per frame", self.gamma)
        check(0 < self.seconds <= 24 * 3600, "seconds", "in (0, 86400]", self.seconds)
        check(self.seconds * self.fps >= 1, "seconds x fps", "at least one frame", self.seconds * self.fps)
        check(0 < self.fps <= 240, "fps", "in (0, 240]", self.fps)
        check(64 <= self.width <= 4096 and 64 <= self.height <= 4096, "width/height", "in [64, 4096] pixels", (self.width, self.height))
        check(1 <= self.jpeg_quality <= 100, "jpeg_quality", "in [1, 100]", self.jpeg_quality)
        check(self.seed >= 0, "seed", ">= 0", self.seed)
        check(0 <= self.wander_px <= 200, "wander_px", "in [0, 200] pixels", self.wander_px)
        check(-0.9 <= self.light_drift <= 2, "light_drift", "in [-0.9, 2]", self.light_drift)
        check(self.epoch_ns >= 0, "epoch_ns", ">= 0", self.epoch_ns)
        check(self.camera in MODELS, "camera", f"one of {', '.join(MODELS)}", self.camera)
        self.camera_config  # noqa: B018 (validates the effects)

    @property
    def camera_config(self) -> CameraConfig:
        effects = tuple(e.strip() for e in self.camera_effects.split(",") if e.strip()) or None
        return CameraConfig.of(self.camera, effects)

    @property
    def operator(self) -> OperatorConfig:
        if self.gamma is not None:
            return OperatorConfig("sine", self.gamma, self.amplitude_deg, self.fps)
        g = SPEEDS[self.speed]
        kind = "human" if self.speed == "human" else ("random" if g is None else "sine")
        return OperatorConfig(kind, g or 0.01, self.amplitude_deg, self.fps)

    @property
    def frames(self) -> int:
        return int(round(self.seconds * self.fps))


def simulate(cfg: SimConfig):
    """Draw a session: (scene, human, frame times s, block yaw at frames, centre offsets,
    flicker, IMU times s, IMU angles), all from cfg.seed."""
    return _simulate(cfg)[:8]


def _simulate(cfg: SimConfig):
    """simulate()'s eight, then the block's yaw at SIM_RATE (t_sim s, theta deg) for a camera
    that renders between frames, and its lift at frames (apparent scale, 1 on the table)."""
    rng = np.random.default_rng(cfg.seed)
    scene = Scene.draw(rng, cfg.width, cfg.height)
    human = Human.draw(rng)
    t_sim, theta = block_angle(cfg.operator, human, cfg.seconds, rng)
    tf = np.arange(cfg.frames) / cfg.fps
    theta_f = np.interp(tf, t_sim, theta)
    # the hand sways the block a little (OU, a few pixels) and the room light flickers (~1%)
    a = np.exp(-1.0 / (cfg.fps * 0.8))
    sway = np.zeros((cfg.frames, 2))
    for i in range(1, cfg.frames):
        sway[i] = a * sway[i - 1] + rng.normal(0, 3.0 * scene.scale * np.sqrt(1 - a * a), 2)
    flicker = 1 + 0.01 * np.sin(2 * np.pi * rng.uniform(0.3, 1.0) * tf + rng.uniform(0, 6.3)) + rng.normal(0, 0.003, cfg.frames)
    if cfg.wander_px:
        # the operator moves the block about, smoothly as a hand does: three slow sinusoids per
        # axis (periods 5-12 s, random phases; up to ~4 px/frame at 720 px), wander_px standard deviation in all
        per = rng.uniform(5.0, 12.0, (3, 2))
        ph = rng.uniform(0, 2 * np.pi, (3, 2))
        amp = cfg.wander_px * scene.scale * np.sqrt(2.0 / 3.0)
        sway = sway + (amp * np.sin(2 * np.pi * tf[:, None, None] / per[None] + ph[None])).sum(axis=1)
        # near the edges, not over them: the whole marker stays in view at any yaw
        room = np.array([cfg.width, cfg.height]) / 2 - 0.75 * scene.block_px
        sway = np.clip(sway, -room, room)
    flicker = flicker * (1 + cfg.light_drift * tf / max(cfg.seconds, 1e-9))
    imu = ImuModel(cfg.imu_rate_hz, cfg.imu_noise_deg)
    ti, ai = imu.sample(t_sim, theta, cfg.seconds, rng)
    # the human operator lifts the block now and then (its own generator: the paper's speeds draw as before)
    lifted = lift(cfg.seconds, cfg.fps, np.random.default_rng([cfg.seed, 0x11F7])) if cfg.operator.trajectory == "human" else np.ones(cfg.frames)
    return scene, human, tf, theta_f, sway, flicker, ti, ai, t_sim, theta, lifted


@dataclass
class Stream:
    """A simulated session as it is recorded: its session record, its background plate (PNG
    bytes), and `events`, an iterator over ("imu", t_ns, angle deg) and ("frame", i, t_ns, JPEG
    bytes) in log-time order (each frame rendered when it is reached)."""

    session: dict
    plate_png: bytes
    events: Iterator
    frames: int
    imu_samples: int


def stream(cfg: SimConfig, realtime: bool = False) -> Stream:
    """The session of cfg, drawn and ready to render (record_sim writes it; `det live` plays
    it). realtime: each frame is given when it is due, tf[i] - tf[0] after the first."""
    scene, human, tf, theta_f, sway, flicker, ti, ai, t_sim, theta, lifted = _simulate(cfg)
    cam_cfg = cfg.camera_config
    quality = cam_cfg.jpeg_quality if cam_cfg.has("compression") else cfg.jpeg_quality
    shoot = _camera(cfg, cam_cfg, scene, (tf, theta_f, sway, flicker, t_sim, theta, lifted))
    ns = lambda s: cfg.epoch_ns + int(round(s * 1e9))  # noqa: E731 (sim seconds -> log time)
    op = cfg.operator
    session = {
        "source": "sim",
        "speed": cfg.speed if cfg.gamma is None else "custom",
        "trajectory": op.trajectory,
        "gamma": op.gamma if op.trajectory == "sine" else "",
        "amplitude_deg": cfg.amplitude_deg,
        "seed": cfg.seed,
        "width": cfg.width,
        "height": cfg.height,
        "fps": cfg.fps,
        "frames": cfg.frames,
        "seconds": cfg.seconds,
        "imu_rate_hz": cfg.imu_rate_hz,
        "imu_noise_deg": cfg.imu_noise_deg,
        "jpeg_quality": quality,
        **cam_cfg.describe(cfg.width),
        "human.delay_s": round(human.delay_s, 4),
        "human.tau_s": round(human.tau_s, 4),
        "human.tremor_deg": round(human.tremor_deg, 4),
        **scene.describe(),
    }
    first = shoot(0)  # a realistic camera's plate takes its gains from its first frame
    ok, png = cv2.imencode(".png", shoot.plate())

    def events():
        start = time.monotonic()
        k = 0
        for i in range(cfg.frames):
            t_ns = ns(tf[i])
            # rendered ahead, then given when due: an ideal camera, no readout delay of its own
            # (the scene is known in advance; a real camera's frames are stamped on delivery)
            data = messages.encode_image(t_ns, first if i == 0 else shoot(i), quality)
            if realtime:  # frame i is due tf[i] - tf[0] seconds after the start
                time.sleep(max(0.0, start + (tf[i] - tf[0]) - time.monotonic()))
            while k < len(ti) and ns(ti[k]) < t_ns:  # interleave by time: the file is in log-time order
                yield "imu", ns(ti[k]), float(ai[k])
                k += 1
            yield "frame", i, t_ns, data
        for j in range(k, len(ti)):  # the samples after the last frame
            yield "imu", ns(ti[j]), float(ai[j])

    return Stream(session, png.tobytes(), events(), cfg.frames, int(len(ti)))


def record_sim(cfg: SimConfig, out: str | Path, force: bool = False, progress=None, realtime: bool = False, flush_s: float = 1.0) -> dict:
    """Write a simulated session to `out`. progress: optional callable(frames_done, frames_total).
    realtime: pace the frames at the camera's rate, as a live camera would (for crash tests
    and demos; the bytes are the same). flush_s: the crash-loss window (LogWriter). The log is
    OUT.part until it is finished; the session record and the background plate go first, so a
    log recovered after a crash has them."""
    with LogWriter(out, force=force, provenance=provenance("det record --source sim", asdict(cfg)), expected_bytes=cfg.frames * cfg.width * cfg.height // 8,
                   partial=True, flush_s=flush_s) as w:
        st = stream(cfg, realtime)
        w.add_metadata(topics.META_SESSION, st.session)
        w.add_pass(w.provenance)
        w.add_attachment(topics.ATTACHMENT_BACKGROUND, "image/png", st.plate_png, cfg.epoch_ns)
        for ev in st.events:
            if ev[0] == "imu":
                w.write_angle(topics.IMU_ANGLE, messages.Angle(ev[1], ev[2]))
                continue
            _, i, t_ns, data = ev
            w.write_image(topics.CAMERA_IMAGE, t_ns, data, frame=i)
            if progress:
                progress(i + 1, cfg.frames)
    return {"path": str(out), "frames": cfg.frames, "imu_samples": st.imu_samples, "seconds": cfg.seconds}


class _camera:
    """shoot(i) -> frame i (H, W, 3) uint8, in order; shoot.plate() -> the background plate.
    The ideal camera renders the scene at tf[i] with its cycled noise fields (the bytes every
    earlier log has); any other renders through camera.Camera, its exposure window centred
    on tf[i] (the frame's timestamp is its middle row's mid-exposure, so the IMU and the frame
    mean the same instant), the block's yaw and sway interpolated between frames."""

    def __init__(self, cfg, cam_cfg, scene, motion: tuple):
        # motion: simulate()'s frame times, yaw at frames, sway and flicker, the yaw at SIM_RATE (t_sim, theta), the lift at frames
        self.scene = scene
        self.tf, self.theta_f, self.sway, self.flicker, self.t_sim, self.theta, self.lift = motion
        self.cam = None if cam_cfg.ideal else Camera(cam_cfg, cfg.width, cfg.height, cfg.fps, cfg.seed)

    def _radiance(self, t: float) -> np.ndarray:
        """The unlit scene at time t (s): (H, W, 3) uint8, the block's yaw and sway between frames."""
        off = np.array([np.interp(t, self.tf, self.sway[:, 0]), np.interp(t, self.tf, self.sway[:, 1])])
        return self.scene.compose(float(np.interp(t, self.t_sim, self.theta)), off, float(np.interp(t, self.tf, self.lift)))

    def __call__(self, i: int) -> np.ndarray:
        if self.cam is None:
            return self.scene.render(float(self.theta_f[i]), self.sway[i], float(self.flicker[i]), noise=i, lift=float(self.lift[i]))
        offs = self.cam.offsets()
        # the room's light (its map and this frame's flicker) is the same over one exposure
        return self.cam.capture(self._radiance, float(self.tf[i]) - (offs[-1] + offs[0]) / 2, self.scene._light * np.float32(self.flicker[i]))

    def plate(self) -> np.ndarray:
        bg = self.scene.background()
        return bg if self.cam is None else self.cam.plate(self.scene._table.astype(np.float32) * self.scene._light)
