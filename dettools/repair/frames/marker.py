"""What the frame repair knows of a log's marker (MarkerState) and the angle its repaired frames read
(draw_angles): the pipeline's (diffusion/pipeline.py) first and last steps, without torch, so a pass with
nothing to repair (video.py) loads no model and imports no torch."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dettools import vision
from dettools.repair.frames import crops as crops_
from dettools.repair.series.baselines import fill as fill_with
from dettools.track import Alignment
from dettools.turns import nearest_turn

MIN_VALID = 5  # valid yaws a warp prior's angle fill needs (as the angle baselines do)


@dataclass
class MarkerState:
    """What the pipeline knows of a log's marker, frame by frame (n frames).

    corners (n, 4, 2) px, NaN where ArUco found no marker; valid (n,) bool, outside every
    anomalous interval; times (n,) ns. Derived: window (crops.Window), okv (found and valid),
    yaw_valid (n,) deg, the valid frames' yaws as one continuous turn, centres (n, 2) px, the
    marker's (the window's where ArUco found none), tsec (n,) s."""

    corners: np.ndarray
    valid: np.ndarray
    times: np.ndarray
    detector: object
    marker_id: int | None

    def __post_init__(self):
        self.ok = ~np.isnan(self.corners[:, 0, 0])
        # ValueError where the marker is never found on a valid frame
        self.window = crops_.Window.from_markers(self.corners.mean(axis=1), vision.side(self.corners), self.valid)
        self.okv = self.ok & self.valid
        self.yaw_valid = vision.unwrap(vision.yaw(self.corners), self.okv)
        # the marker's centre where ArUco found it, the window's (interpolated) elsewhere
        self.centres = np.where(np.isnan(self.corners[:, 0, :1]), self.window.centre, self.corners.mean(axis=1))
        self.tsec = (np.asarray(self.times, np.float64) - self.times[0]) / 1e9

    def __len__(self) -> int:
        return len(self.corners)

    def context(self, s: int, e: int, K: int) -> tuple[range, range]:
        """The frames of Clip_A (up to K before s) and of Clip_B (up to K from e)."""
        return range(max(0, s - K), s), range(e, min(len(self), e + K))


def prior_yaw(tr: MarkerState, evidence: tuple[np.ndarray, np.ndarray] | None, method: str, s: int, e: int, K: int) -> np.ndarray | None:
    """(e - s,) deg: the screen yaw the warp prior turns gap s..e-1's crops to (the pipeline's
    warp_prior): the angle baseline `method` (baselines.METHODS) filled from the valid yaws within
    crops.PRIOR_SPAN frames of the gap and the readings `evidence` inside it ((yaw on screen (n,)
    deg, variance (n,) deg^2), NaN where none; each on the turn nearest the straight line between
    the valid yaws). None where the pipeline has no warp prior: no valid frame with the marker
    in the K frames of context on either side, or fewer than MIN_VALID valid yaws near the gap."""
    ctx = [i for i in [*range(max(0, s - K), s), *range(e, min(len(tr), e + K))] if tr.okv[i]]
    near = tr.okv.copy()  # the valid yaws within PRIOR_SPAN frames of the gap
    near[: max(0, s - crops_.PRIOR_SPAN)] = False
    near[e + crops_.PRIOR_SPAN :] = False
    if not ctx or tr.okv.sum() < MIN_VALID or near.sum() < MIN_VALID:
        return None
    t, y, v = tr.tsec[near], tr.yaw_valid[near], np.zeros(int(near.sum()))
    if evidence is not None:
        got = s + np.flatnonzero(~np.isnan(evidence[0][s:e]))
        line = np.interp(tr.tsec[got], t, y)
        t, y = np.concatenate([t, tr.tsec[got]]), np.concatenate([y, nearest_turn(evidence[0][got], line)])
        v = np.concatenate([v, evidence[1][got]])
        order = np.argsort(t, kind="stable")
        t, y, v = t[order], y[order], v[order]
    return fill_with(method, t, y, tr.tsec[s:e], v)


@dataclass
class FrameAngle:
    """One frame's angle on /angle/<frame method>: angle (deg, the IMU's convention); its band
    low, high (deg, None where it has none) and where the band came from (band: "log" or
    "reference"), set by the pass after the self-validation; count: the draws ArUco read on a
    repaired frame (0: none, the angle interpolated; None on a frame of the log's own, or a
    repair of one draw)."""

    angle: float
    count: int | None = None
    low: float | None = None
    high: float | None = None
    band: str | None = None


def draw_angles(yaw: np.ndarray, yaw_s: dict, fit: dict, centres: np.ndarray, pasted: np.ndarray) -> list[FrameAngle | None]:
    """Per frame None or its FrameAngle (no band yet) in the IMU's convention (fit: track.align's
    sign, offset_deg and lens, track.Alignment; centres (n, 2): the marker's centre on each of
    the log's own frames, MarkerState.centres; pasted (n, 2): where a repaired frame's crop is pasted,
    the window's centre). yaw (n,): ArUco's yaw on the log's own frames; yaw_s {frame: (N,)}:
    each draw's yaw on the repaired frames. Each draw's yaw is unwrapped into the valid frames'
    series before the median over the draws is taken; a repaired frame where ArUco read no draw
    gets the interpolation of the angles on either side, with count 0 (docs/repair.md)."""
    n, al = len(centres), Alignment.of(fit)
    outside = np.ones(n, bool)
    outside[list(yaw_s)] = False
    base = vision.unwrap(yaw, outside)
    ok = ~np.isnan(base)
    out: list = [None] * n
    for i, a in zip(np.flatnonzero(ok), al.angle(base[ok], centres[ok])):
        out[i] = FrameAngle(float(a))
    if not yaw_s:
        return out
    ref = np.interp(np.arange(n), np.flatnonzero(ok), base[ok]) if ok.any() else np.zeros(n)
    for i, ys in yaw_s.items():
        got = ys[~np.isnan(ys)]
        if got.size == 0:
            continue
        got = nearest_turn(got, ref[i])  # the turn nearest the valid series
        a = al.angle(got, pasted[i])
        # the median over the draws; the band comes from the self-validation (bands/), not their spread
        out[i] = FrameAngle(float(a[0])) if got.size == 1 and len(ys) == 1 else FrameAngle(float(np.median(a)), int(got.size))
    have = np.array([a is not None for a in out])
    if have.any():
        vals = np.array([a.angle if a is not None else np.nan for a in out])
        for i in yaw_s:
            if out[i] is None:
                out[i] = FrameAngle(float(np.interp(i, np.flatnonzero(have), vals[have])), 0)
    return out
