"""The simulated operator: the DET paper's target trajectories, a human who follows them
imperfectly, and an IMU on the block.

Paper: x_target = A sin(2 pi gamma t), A = 20 deg, t in frames (so gamma is cycles per frame:
gamma = 0.01 at 30 FPS is 0.3 Hz); speeds L1-L3 are gamma = 0.002, 0.01, 0.03 and L4 is a
random trajectory ("path points are randomly generated"; docs/paper-notes.md says how we read it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.signal import lfilter

from dettools.errors import check

SPEEDS = {"L1": 0.002, "L2": 0.01, "L3": 0.03, "L4": None}  # gamma per frame; L4 = random
SIM_RATE = 600.0  # Hz: the human and the block are integrated at this rate, then sampled
PREROLL_S = 2.0  # the human starts following before frame 0, so frame 0 is already settled


@dataclass(frozen=True)
class OperatorConfig:
    trajectory: str = "sine"  # "sine" or "random"
    gamma: float = 0.01  # cycles per frame (the paper's gamma), for "sine"
    amplitude_deg: float = 20.0  # the paper's A
    fps: float = 30.0
    # random trajectory (L4): a waypoint every 0.3-0.9 s, uniform in +-1.5 A
    waypoint_min_s: float = 0.3
    waypoint_max_s: float = 0.9

    def __post_init__(self):
        check(self.trajectory in ("sine", "random"), "trajectory", "'sine' or 'random'", self.trajectory)
        check(0 < self.gamma < 0.5, "gamma", "in (0, 0.5) cycles per frame", self.gamma)
        check(0 < self.amplitude_deg <= 90, "amplitude_deg", "in (0, 90]", self.amplitude_deg)
        check(0 < self.fps <= 1000, "fps", "in (0, 1000]", self.fps)


def target(cfg: OperatorConfig, t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The target angle x_target (deg) at times t_s (s, t=0 at frame 0)."""
    if cfg.trajectory == "sine":
        return cfg.amplitude_deg * np.sin(2 * np.pi * cfg.gamma * (t_s * cfg.fps))
    t0, t1 = float(t_s.min()), float(t_s.max())
    knots = [t0 - 1.0]
    while knots[-1] < t1 + 1.0:
        knots.append(knots[-1] + rng.uniform(cfg.waypoint_min_s, cfg.waypoint_max_s))
    values = rng.uniform(-1.5, 1.5, len(knots)) * cfg.amplitude_deg
    values[0] = 0.0
    # PCHIP: smooth through the waypoints without overshooting them, as a hand moving between
    # shown targets would
    return PchipInterpolator(knots, values)(t_s)


@dataclass(frozen=True)
class Human:
    """How one operator follows the shown target: reaction delay, a second-order follower
    (time constant tau), and physiological tremor (an Ornstein-Uhlenbeck process)."""

    delay_s: float
    tau_s: float
    tremor_deg: float
    tremor_corr_s: float

    @staticmethod
    def draw(rng: np.random.Generator) -> "Human":
        return Human(
            delay_s=rng.uniform(0.08, 0.20),
            tau_s=rng.uniform(0.06, 0.16),
            tremor_deg=rng.uniform(0.2, 0.6),
            tremor_corr_s=rng.uniform(0.05, 0.2),
        )


def block_angle(cfg: OperatorConfig, human: Human, seconds: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(t_s, theta_deg) sampled at SIM_RATE from -PREROLL_S to seconds: the block's true yaw."""
    dt = 1.0 / SIM_RATE
    t = np.arange(-PREROLL_S, seconds + 0.5, dt)
    x = target(cfg, t - human.delay_s, rng)
    # critically damped second-order follower: theta'' = (x - theta)/tau^2 - 2 theta'/tau
    theta = np.empty_like(x)
    pos, vel = x[0], 0.0
    w = 1.0 / human.tau_s
    for i, xi in enumerate(x):
        acc = w * w * (xi - pos) - 2.0 * w * vel
        vel += acc * dt
        pos += vel * dt
        theta[i] = pos
    # tremor: OU noise with stationary std tremor_deg
    a = np.exp(-dt / human.tremor_corr_s)
    e = rng.normal(0.0, human.tremor_deg * np.sqrt(1 - a * a), t.size)
    tremor = lfilter([1.0], [1.0, -a], e)
    return t, theta + tremor


@dataclass(frozen=True)
class ImuModel:
    """A MEMS IMU's fused yaw: white noise, a slowly wandering bias, output quantisation."""

    rate_hz: float = 100.0
    noise_deg: float = 0.15  # white noise, 1 sigma
    bias_walk_deg_per_sqrt_s: float = 0.02
    resolution_deg: float = 0.01

    def __post_init__(self):
        check(0 < self.rate_hz <= 2000, "imu_rate_hz", "in (0, 2000]", self.rate_hz)
        check(self.noise_deg >= 0, "imu_noise_deg", ">= 0", self.noise_deg)

    def sample(self, t_s: np.ndarray, theta: np.ndarray, seconds: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(t_s, angle_deg) at rate_hz over [0, seconds), from the block's true yaw."""
        phase = rng.uniform(0, 1.0 / self.rate_hz)
        ts = np.arange(phase, seconds, 1.0 / self.rate_hz)
        true = np.interp(ts, t_s, theta)
        bias = np.cumsum(rng.normal(0, self.bias_walk_deg_per_sqrt_s * np.sqrt(1.0 / self.rate_hz), ts.size))
        meas = true + bias + rng.normal(0, self.noise_deg, ts.size)
        return ts, np.round(meas / self.resolution_deg) * self.resolution_deg
