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

Through an interval the constant-acceleration model alone extrapolates a turning hand into
nonsense (a second of it is tens of degrees off; holding the last angle does better). So at an
interval's first frame the offline `gp` baseline (Matern or quasi-periodic, by marginal
likelihood) is fitted once on the last HISTORY clean measurements and predicts the next GP_AHEAD
frames; inside the interval each frame's GP mean enters a second filter as a pseudo-measurement
with the GP's predictive variance, before the frame's own reading (gated against it). An
estimate whose window has not yet seen the interval's end (lag 0, or an interval longer than the
lag) is that filter's; one whose window holds SEEN_END clean frames after it is the fixed-lag smoother's
over the first filter (the GP's errors are correlated over the interval, and a smoother that
took them as independent measurements would trust them over the real frames after it). Causal:
the GP sees only frames before the interval.

The band: the estimate -+ q sqrt(P_00 + TRACK_VARIANCE), the filter's own variance widened by the
tracked angle's error against the truth as the offline bands are, q calibrated on simulated
sessions (dettools/live/calibration.py); bench_live measures its coverage on fresh ones.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from dettools.repair.series.baselines import GRID_QR, TRACK_VARIANCE, loglik

HISTORY = 90  # clean measurements the interval's GP is fitted on (3 s at 30 FPS)
GP_AHEAD = 150  # frames the GP predicts from an interval's start (beyond: the filter alone)
MIN_HISTORY = 10  # clean measurements a GP needs
SEEN_END = 5  # clean frames after an estimate's frame in its window that let the smoother take it over from the GP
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
    `lag` frames back (None while fewer have come, or before the first measurement). skip(m):
    m frame periods went by with no frame (frames dropped before they reached the log): the
    filters predict over them and the GPs' times count them, but no frame index is used up.
    A frame's time is its tick (frame periods since the start), its index its place in the log."""

    def __init__(self, dt: float, lag: int = 0, warmup: int = WARMUP):
        self.dt, self.lag, self.warmup = dt, lag, warmup
        self.kf = self.kf_gp = None  # the filter on the measurements; the same with the GP's pseudo-measurements
        self.q, self.r = DEFAULT_QR
        self.history: list[tuple[float, float]] = []  # the warm-up's (z, extra var) per tick from the first measurement
        # per frame: (i, the filter's x (3,) and P (3, 3), the GP-aided filter's, z, clean and taken, its tick)
        self.window: deque = deque(maxlen=lag + 1)
        self.n = 0  # frames pushed: the next frame's index
        self.tick = 0  # frame periods since the start: the next frame's time, dropped frames counted
        self.measured = 0
        self.clean: deque = deque(maxlen=HISTORY)  # (tick, z) of the last clean measurements
        self.ahead: dict[int, tuple[float, float]] | None = None  # tick -> (GP mean, variance) inside the open interval
        # the last interval: the clean (tick, z) before it, its readings (tick, z, var), the clean
        # frames after it, and once SEEN_END of those have come, the GP on both sides: tick -> (mean, sd)
        self.gap: dict | None = None
        self.both: dict[int, tuple[float, float]] = {}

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

    def _step(self, kf, z: float, extra: float, gated: bool, prior: tuple[float, float] | None = None) -> bool:
        """One predict of `kf`, the GP's pseudo-measurement `prior` (mean, variance) where given,
        then the update by z: whether z was taken."""
        kf.predict()
        if prior is not None:
            kf.update(prior[0], R=np.array([[prior[1]]]))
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
        t, self.tick = self.tick, self.tick + 1
        if self.kf is None and np.isnan(z):
            self.window.append((i, None, None, None, None, z, clean, t))
            return self._out()
        if self.kf is None:
            self.kf, self.kf_gp = self._filter(z), self._filter(z)
        took = self._step(self.kf, z, extra, gated=not clean)
        self._step(self.kf_gp, z, extra, gated=not clean, prior=self._prior(t, clean))
        self._track_gap(t, z, extra, clean, took)
        if clean and took:
            self.clean.append((t, z))
        if took and self.measured < self.warmup:
            self.history.append((z, extra))
            self.measured += 1
            if self.measured == self.warmup:
                self._choose_noise()
        elif not took and self.measured < self.warmup:
            self.history.append((np.nan, 0.0))
        k, g = self.kf, self.kf_gp
        self.window.append((i, k.x.copy(), k.P.copy(), g.x.copy(), g.P.copy(), z, clean and took, t))
        return self._out()

    def skip(self, m: int) -> None:
        """m frame periods with no frame (class docstring): each filter predicts m times (the
        GP-aided one with its pseudo-measurements inside an interval), the warm-up counts them as
        steps without a measurement. The fixed-lag smoother's window holds frames only, so a
        window across a gap smooths as if it were not there."""
        for _ in range(m):
            t, self.tick = self.tick, self.tick + 1
            if self.kf is None:
                continue
            self._step(self.kf, np.nan, 0.0, gated=False)
            self._step(self.kf_gp, np.nan, 0.0, gated=False, prior=None if self.ahead is None else self.ahead.get(t))
            if self.measured < self.warmup:
                self.history.append((np.nan, 0.0))
    def _prior(self, t: int, clean: bool) -> tuple[float, float] | None:
        """The GP's (mean, variance) at tick t inside an interval (fitted at its first frame)."""
        if clean:
            self.ahead = None
            return None
        if self.ahead is None:
            self.ahead = {}
            if len(self.clean) >= MIN_HISTORY:
                from dettools.repair.series.baselines import gp

                f, z = (np.array(v, float) for v in zip(*self.clean))
                tq = np.arange(t, t + GP_AHEAD, dtype=float)
                mean, sd = gp(f * self.dt, z, tq * self.dt, return_std=True)
                self.ahead = {int(k): (float(m), float(v) ** 2 + 1e-6) for k, m, v in zip(tq, mean, sd)}
        return self.ahead.get(t)

    def _track_gap(self, t: int, z: float, extra: float, clean: bool, took: bool) -> None:
        """The last interval's frames (by tick t) and evidence, and its two-sided GP once SEEN_END clean
        frames follow it (fitted once: the estimates still due inside it take it)."""
        if not clean:
            if self.gap is None or self.gap["after"]:
                self.gap = {"before": list(self.clean), "inside": [], "frames": [], "after": []}
            self.gap["frames"].append(t)
            if took:
                self.gap["inside"].append((t, z, extra))
            return
        g = self.gap
        if g is None or not took or len(g["after"]) >= SEEN_END or self.lag < SEEN_END:
            return
        g["after"].append((t, z))
        if len(g["after"]) == SEEN_END and len(g["before"]) >= MIN_HISTORY:
            from dettools.repair.series.baselines import gp

            pts = [(f, v, 0.0) for f, v in g["before"]] + list(g["inside"]) + [(f, v, 0.0) for f, v in g["after"]]
            f, v, var = (np.array(c, float) for c in zip(*sorted(pts)))
            tq = np.array(g["frames"], float)
            mean, sd = gp(f * self.dt, v, tq * self.dt, var=var if var.any() else None, return_std=True)
            self.both = {int(k): (float(m), float(d)) for k, m, d in zip(tq, mean, sd)}

    def _choose_noise(self) -> None:
        """q, r of the warm-up's greatest likelihood; both filters re-run over the warm-up."""
        z = np.array([h[0] for h in self.history])
        extra = np.array([h[1] for h in self.history])
        first = z[~np.isnan(z)][0]
        self.q, self.r = GRID_QR[int(np.argmax(loglik(z, extra, self.dt, float(first), GRID_QR)))]
        self.kf = self._filter(first)
        states = []
        for v, e in zip(z, extra):
            self._step(self.kf, v, e, gated=False)
            states.append((self.kf.x.copy(), self.kf.P.copy()))
        self.kf_gp = self._filter(first)
        self.kf_gp.x, self.kf_gp.P = self.kf.x.copy(), self.kf.P.copy()
        keep = list(self.window)
        t_end = self.tick - 1  # the re-run's last state is this push's frame (its window entry is not in yet)
        for k, (j, x, _, _, _, v, c, t) in enumerate(keep):  # the window's states are the re-run's, tick by tick
            back = t_end - t + 1
            if x is not None and 1 <= back <= len(states):
                keep[k] = (j, *states[-back], *states[-back], v, c, t)
        self.window = deque(keep, maxlen=self.lag + 1)

    def _out(self) -> Estimate | None:
        """The Estimate of the window's oldest frame, once the window is full: the fixed-lag
        smoother's where a clean measurement after it is in the window (it has seen the
        interval's end: SEEN_END clean frames), else the GP-aided filter's (the interval is still open)."""
        if len(self.window) < self.lag + 1:
            return None
        i, x, P, xg, Pg, z, clean, t = self.window[0]
        if clean:
            return Estimate(i, z, 0.0, True)
        if x is None:
            return None
        if t in self.both:  # the interval's two-sided GP
            m, sd = self.both.pop(t)
            return Estimate(i, m, sd, False)
        seen_end = sum(w[6] for w in list(self.window)[1:]) >= SEEN_END
        if not seen_end:
            return Estimate(i, float(xg[0]), float(np.sqrt(max(Pg[0, 0], 0.0))), False)
        got = [(w[1], w[2]) for w in self.window if w[1] is not None]
        xs, ps = np.array([g[0] for g in got]), np.array([g[1] for g in got])
        xs, ps = self.kf.rts_smoother(xs, ps)[:2]
        return Estimate(i, float(xs[0][0]), float(np.sqrt(max(ps[0][0, 0], 0.0))), False)

    @staticmethod
    def band(e: Estimate, q: float) -> tuple[float, float]:
        """(low, high) deg of an Estimate of the filter: -+ q sqrt(sd^2 + TRACK_VARIANCE)."""
        h = q * float(np.sqrt(e.sd**2 + TRACK_VARIANCE))
        return e.angle - h, e.angle + h
