"""The simulated operator: the DET paper's target trajectories, a human who follows them
imperfectly, and an IMU on the block.

Paper: x_target = A sin(2 pi gamma t), A = 20 deg, t in frames (so gamma is cycles per frame:
gamma = 0.01 at 30 FPS is 0.3 Hz); speeds L1-L3 are gamma = 0.002, 0.01, 0.03 and L4 is a
random trajectory ("path points are randomly generated"; docs/paper-notes.md says how we read it).

Beside them (not in the paper), "human": what an operator's hand does when nobody shows it a
target: minimum-jerk moves between waypoints, each overshooting and corrected by a
second, short move, then a dwell; the block now and then lifted off the table and put down
(lift(): its apparent scale in the top-down view). The Human follower and its tremor act on it
as on the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.signal import lfilter

from dettools.errors import check

SPEEDS = {"L1": 0.002, "L2": 0.01, "L3": 0.03, "L4": None, "human": None}  # gamma per frame; L4 = random; human: moves
SIM_RATE = 600.0  # Hz: the human and the block are integrated at this rate, then sampled
PREROLL_S = 2.0  # the human starts following before frame 0, so frame 0 is already settled


@dataclass(frozen=True)
class OperatorConfig:
    trajectory: str = "sine"  # "sine", "random" or "human"
    gamma: float = 0.01  # cycles per frame (the paper's gamma), for "sine"
    amplitude_deg: float = 20.0  # the paper's A
    fps: float = 30.0
    # random trajectory (L4): a waypoint every 0.3-0.9 s, uniform in +-1.5 A
    waypoint_min_s: float = 0.3
    waypoint_max_s: float = 0.9

    def __post_init__(self):
        check(self.trajectory in ("sine", "random", "human"), "trajectory", "'sine', 'random' or 'human'", self.trajectory)
        check(0 < self.gamma < 0.5, "gamma", "in (0, 0.5) cycles per frame", self.gamma)
        check(0 < self.amplitude_deg <= 90, "amplitude_deg", "in (0, 90]", self.amplitude_deg)
        check(0 < self.fps <= 1000, "fps", "in (0, 1000]", self.fps)


def target(cfg: OperatorConfig, t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The target angle x_target (deg) at times t_s (s, t=0 at frame 0)."""
    if cfg.trajectory == "sine":
        return cfg.amplitude_deg * np.sin(2 * np.pi * cfg.gamma * (t_s * cfg.fps))
    if cfg.trajectory == "human":
        return human_moves(cfg.amplitude_deg, t_s, rng)
    t0, t1 = float(t_s.min()), float(t_s.max())
    knots = [t0 - 1.0]
    while knots[-1] < t1 + 1.0:
        knots.append(knots[-1] + rng.uniform(cfg.waypoint_min_s, cfg.waypoint_max_s))
    values = rng.uniform(-1.5, 1.5, len(knots)) * cfg.amplitude_deg
    values[0] = 0.0
    # PCHIP: smooth through the waypoints without overshooting them, as a hand moving between
    # shown targets would
    return PchipInterpolator(knots, values)(t_s)


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """The minimum-jerk profile 10 tau^3 - 15 tau^4 + 6 tau^5 on tau in [0, 1] (clipped): the
    path a reaching hand takes from 0 to 1 (Flash and Hogan 1985)."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau * tau)


def human_moves(amplitude: float, t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A hand's yaw (deg) at times t_s: from one waypoint (uniform in +-amplitude) to the next
    by a minimum-jerk move whose duration grows with its size (0.25 s + 1 s per 120 deg), aimed
    8-20% past it, then a correction back (0.15-0.3 s), then a dwell (0.2-1.2 s)."""
    t, x, t1 = float(t_s.min()), 0.0, float(t_s.max())
    segs = []  # (start s, duration s, from deg, to deg)
    while t < t1 + 1.0:
        goal = rng.uniform(-1, 1) * amplitude
        over = goal + (goal - x) * rng.uniform(0.08, 0.2)
        d, c = 0.25 + abs(over - x) / 120.0, rng.uniform(0.15, 0.3)
        segs += [(t, d, x, over), (t + d, c, over, goal)]
        t, x = t + d + c + rng.uniform(0.2, 1.2), goal
    out = np.zeros_like(t_s, dtype=float)
    for s, d, a, b in segs:  # each holds its end after it (the dwell) until the next begins
        after = t_s >= s
        out[after] = a + (b - a) * min_jerk((t_s[after] - s) / d)
    return out


def lift(seconds: float, fps: float, rng: np.random.Generator) -> np.ndarray:
    """(frames,) the block's apparent scale in the top-down view: 1 on the table; lifted every
    3-7 s, to 1.06-1.12 over 0.3 s (minimum jerk), held 0.4-1.2 s, put down over 0.3 s."""
    n = int(round(seconds * fps))
    t = np.arange(n) / fps
    out = np.ones(n)
    s = rng.uniform(1.0, 4.0)
    while s < seconds:
        h, hold = rng.uniform(0.06, 0.12), rng.uniform(0.4, 1.2)
        up = min_jerk((t - s) / 0.3) - min_jerk((t - s - 0.3 - hold) / 0.3)
        out += h * up
        s += 0.6 + hold + rng.uniform(3.0, 7.0)
    return out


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
