"""The causal fill of `det live`: the angle of frame t from the frames up to t + lag only.

A constant-acceleration Kalman filter, the offline `kalman` baseline's model (baselines._rts:
state (theta, omega, alpha), process noise q, measurement noise r), run forwards one frame at
a time with filterpy's KalmanFilter; with lag L > 0 a fixed-lag smoother: each frame the
Rauch-Tung-Striebel pass (filterpy's rts_smoother) over the last L + 1 filtered states gives
frame t - L its estimate from every measurement up to t (the RTS recursion from a window's end
needs only the filtered states inside it).

Measurements z_t: the tracked angle on a clean frame (variance r); on a frame FDD flags, ArUco's
reading where it still finds the marker (the `raw` evidence of repair/evidence/readings.py,
variance r + evidence_var), unless FDD says the frame is frozen (a stale picture: its marker is
the last frame's) or the reading fails the innovation gate (|z - prediction| over GATE standard
deviations: a misread through noise or an occluder's edge); none on the frames without either.
q and r maximise the likelihood of the first `warmup` measurements (the offline kalman's grid,
baselines.loglik); until then the grid's middle.

The band: the estimate -+ q sqrt(P_00 + TRACK_VARIANCE), the filter's own variance widened by the
tracked angle's error against the truth as the offline bands are, q calibrated on simulated
sessions (dettools/live/calibration.py); bench_live measures its coverage on fresh ones.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from dettools.repair.series.baselines import GRID_QR, TRACK_VARIANCE, loglik

GATE = 4.0  # standard deviations of the innovation a reading inside an interval may be off by
WARMUP = 30  # measurements the noise levels are chosen on (1 s at 30 FPS)
DEFAULT_QR = (1e3, 0.05)  # before the warm-up: the grid's middle


@dataclass
class Estimate:
    """Frame i's live angle (deg), its standard deviation (deg), and whether it is the tracked
    angle itself (a clean frame: no band) or the filter's."""

    i: int
    angle: float
    sd: float
    tracked: bool


class CausalFill:
    """Feed frame by frame with push(z, var, clean); each push gives the Estimate of the frame
    `lag` frames back (None while fewer have come, or before the first measurement)."""

    def __init__(self, dt: float, lag: int = 0, warmup: int = WARMUP):
        self.dt, self.lag, self.warmup = dt, lag, warmup
        self.kf = None
        self.q, self.r = DEFAULT_QR
        self.history: list[tuple[float, float]] = []  # the warm-up's (z, extra var) per frame
        self.window: deque = deque(maxlen=lag + 1)  # (i, filtered x (3,), P (3, 3), z, clean and taken) per frame
        self.n = 0
        self.measured = 0

    def _filter(self, y0: float):
        from filterpy.common import Q_discrete_white_noise
        from filterpy.kalman import KalmanFilter

        dt = self.dt
        kf = KalmanFilter(dim_x=3, dim_z=1)
        kf.F = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
        kf.H = np.array([[1.0, 0.0, 0.0]])
        kf.Q = Q_discrete_white_noise(3, dt, self.q)
        kf.R *= self.r
        kf.x = np.array([y0, 0.0, 0.0])
        kf.P = np.diag([max(self.r, 1.0), 1e3, 1e5])
        return kf

    def _step(self, z: float, extra: float, gated: bool) -> bool:
        """One predict (and update): whether the measurement was taken."""
        kf = self.kf
        kf.predict()
        if np.isnan(z):
            return False
        if gated:
            s = float(kf.P[0, 0]) + self.r + extra
            if abs(z - float(kf.x[0])) > GATE * np.sqrt(s):
                return False
        kf.update(z, R=None if extra == 0 else np.array([[self.r + extra]]))
        return True

    def push(self, z: float | None, extra: float = 0.0, clean: bool = True) -> Estimate | None:
        """Frame n's measurement z (deg, None: none), the variance it adds to r, and whether the
        frame is clean (its z the tracked angle, kept as the frame's angle)."""
        z = np.nan if z is None else float(z)
        i, self.n = self.n, self.n + 1
        if self.kf is None and np.isnan(z):
            self.window.append((i, None, None, z, clean))
            return self._out()
        if self.kf is None:
            self.kf = self._filter(z)
        took = self._step(z, extra, gated=not clean)
        if took and self.measured < self.warmup:
            self.history.append((z, extra))
            self.measured += 1
            if self.measured == self.warmup:
                self._choose_noise()
        elif not took and self.measured < self.warmup:
            self.history.append((np.nan, 0.0))
        self.window.append((i, self.kf.x.copy(), self.kf.P.copy(), z, clean and took))
        return self._out()

    def _choose_noise(self) -> None:
        """q, r of the warm-up's greatest likelihood; the filter re-run over the warm-up."""
        z = np.array([h[0] for h in self.history])
        extra = np.array([h[1] for h in self.history])
        first = z[~np.isnan(z)][0]
        self.q, self.r = GRID_QR[int(np.argmax(loglik(z, extra, self.dt, float(first), GRID_QR)))]
        self.kf = self._filter(first)
        states = []
        for v, e in zip(z, extra):
            self._step(v, e, gated=False)
            states.append((self.kf.x.copy(), self.kf.P.copy()))
        keep = list(self.window)
        for k, (j, x, _, v, c) in enumerate(keep):  # the window's states are the re-run's last ones
            back = len(keep) - k
            if x is not None and back <= len(states):
                keep[k] = (j, *states[-back], v, c)
        self.window = deque(keep, maxlen=self.lag + 1)

    def _out(self) -> Estimate | None:
        """The Estimate of the window's oldest frame, once the window is full."""
        if len(self.window) < self.lag + 1:
            return None
        i, x, P, z, clean = self.window[0]
        if clean:
            return Estimate(i, z, 0.0, True)
        if x is None:
            return None
        got = [(x_, P_) for _, x_, P_, _, _ in self.window if x_ is not None]
        if self.lag and len(got) > 1:
            xs, ps = np.array([g[0] for g in got]), np.array([g[1] for g in got])
            xs, ps = self.kf.rts_smoother(xs, ps)[:2]
            x, P = xs[0], ps[0]
        return Estimate(i, float(x[0]), float(np.sqrt(max(P[0, 0], 0.0))), False)

    @staticmethod
    def band(e: Estimate, q: float) -> tuple[float, float]:
        """(low, high) deg of an Estimate of the filter: -+ q sqrt(sd^2 + TRACK_VARIANCE)."""
        h = q * float(np.sqrt(e.sd**2 + TRACK_VARIANCE))
        return e.angle - h, e.angle + h
