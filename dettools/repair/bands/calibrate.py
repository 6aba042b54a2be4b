"""Calibrated bands: split conformal prediction on the self-validation errors (validate.py).

A method's error on a filled frame i is scored as r_i = |fill_i - y_i| / s_i, where y_i is the
log's own reading (a hidden valid frame of a self-validation stretch) and s_i the method's own
spread there (the GP's and the Kalman smoother's posterior standard deviation), or 1 for a
method without one: the others, the frame repair and csdi among them (one draw by default, and
the spread of several draws is too narrow to scale by: docs/bands.md). Scores are binned by how
far the frame is from the nearest frame the method observed (BINS, in frames: 0 is a frame
with an accepted evidence reading, which the method re-estimates), because a fill's error grows
with that distance whatever the method. Per bin the band's half-width in units of s is the
conformal quantile q = the ceil((m + 1) c)-th smallest of the bin's m scores, at coverage c;
the band of a real anomalous frame is fill +- q_b s, widened in quadrature by the tracked
angle's own error against the truth (TARGET_VARIANCE: the scores are against the tracked angle,
the band is a claim about the block's). Exchangeability is assumed between the
stretches and the real interval (docs/bands.md says where it fails).

A log that yields fewer than MIN_STRETCHES stretches for an interval (too short round it) takes
the reference calibration shipped with the package (REFERENCE, made by `det calibrate`), and
says so: the band's source is "reference", never an uncalibrated band.

`auto` (auto()) combines the candidates per interval with weights 1/MSE_c^2, MSE_c the
candidate's mean squared error over the interval's stretches (a forecast combination in the
manner of Bates and Granger, the weights squared so that a candidate clearly better on the log
dominates); its band is calibrated the same way, on the combination's errors on each stretch
with the weights fitted on the stretches that share no frame with it (leave one stretch out,
so the stretch that scores the band did not choose the weights). Where an interval has too few stretches for that,
auto is the single candidate of least RMSE there (on the reference where it has no stretch), with
that candidate's band. docs/bands.md has the study that chose the rule.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dettools.models import shipped
from dettools.repair.series.baselines import TRACK_VARIANCE

# The tracked angle's own error against the truth (deg^2): ArUco on a clean frame against the
# IMU (baselines.TRACK_VARIANCE). Self-validation scores a fill against the tracked angle, and a
# reading on a degraded frame shares most of that error with the tracked angle of the same frame
# (the same marker pixels), so the scores do not hold it.
TARGET_VARIANCE = TRACK_VARIANCE
BINS = (0, 1, 3, 6, 12, 24)  # lower edges, frames to the nearest observation; the last is open
MIN_BIN = 20  # scores a bin needs for its own quantile; a sparser bin joins its nearer neighbour
MIN_STRETCHES = 3  # self-validation stretches an interval needs to calibrate on its own log
REFERENCE = shipped("sim-calibration").with_suffix(".json")


@dataclass(frozen=True)
class Fill:
    """What a method's band on the log's own frames is made from, each (n,) over the log's
    frames: its fill (deg, NaN where it has none), the scale s_i of its scores (1 for a method
    without a spread), the distance to its nearest observed frame (distance()) and widen, deg
    added to each side of the band beyond what the scores give (None: nothing): a frame method
    scored by its warp prior's fill, whose angle departs from that prior by this much
    (frames/video.py)."""

    fill: np.ndarray
    scale: np.ndarray
    dist: np.ndarray
    widen: np.ndarray | None = None


def distance(observed: np.ndarray) -> np.ndarray:
    """(n,) frames from each frame to the nearest observed one (0 on one; n where none is)."""
    n = len(observed)
    idx = np.flatnonzero(observed)
    if idx.size == 0:
        return np.full(n, n)
    pos = np.searchsorted(idx, np.arange(n))
    left = np.abs(np.arange(n) - idx[np.clip(pos - 1, 0, idx.size - 1)])
    right = np.abs(idx[np.clip(pos, 0, idx.size - 1)] - np.arange(n))
    return np.minimum(left, right)


def bin_of(d: np.ndarray) -> np.ndarray:
    """The BINS index of each distance."""
    return np.searchsorted(np.asarray(BINS), np.asarray(d), side="right") - 1


@dataclass
class Calibration:
    """Per BINS bin, the scores (sorted, in units of the method's spread) that calibrate a
    method's band, and where they come from: "log" (its own self-validation) or "reference"."""

    scores: list[np.ndarray]
    source: str

    @classmethod
    def from_errors(cls, err: np.ndarray, scale: np.ndarray, dist: np.ndarray, source: str = "log") -> Calibration:
        """err, scale, dist: (m,) one per scored frame (the fill's error deg, the method's spread
        deg or 1, the distance in frames); NaN errors are dropped."""
        ok = ~np.isnan(err) & (scale > 0)
        r, b = np.abs(err[ok]) / scale[ok], bin_of(dist[ok])
        return cls([np.sort(r[b == k]) for k in range(len(BINS))], source)

    def quantile(self, coverage: float) -> np.ndarray:
        """(len(BINS),) the conformal half-width per bin in units of the spread: each bin's own
        where it has MIN_BIN scores, else pooled with its neighbours until it has; inf where all
        the scores together are too few for `coverage` (a band that cannot be claimed)."""
        q = np.full(len(BINS), np.inf)
        for k in range(len(BINS)):
            lo, hi = k, k
            pool = self.scores[k]
            while pool.size < MIN_BIN and (lo > 0 or hi < len(BINS) - 1):
                # widen towards the side with more scores, the nearer first
                left = self.scores[lo - 1].size if lo > 0 else -1
                right = self.scores[hi + 1].size if hi < len(BINS) - 1 else -1
                if right >= left:
                    hi += 1
                else:
                    lo -= 1
                pool = np.sort(np.concatenate(self.scores[lo : hi + 1]))
            m = pool.size
            rank = math.ceil((m + 1) * coverage)
            if 1 <= rank <= m:
                q[k] = pool[rank - 1]
        return q

    def band(self, fill: np.ndarray, scale: np.ndarray, dist: np.ndarray, coverage: float,
             target_var: float = TARGET_VARIANCE) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) deg of each frame: fill -+ sqrt((q_bin * scale)^2 + (z * sigma)^2), the
        conformal half-width about the tracked angle widened, in quadrature, by the tracked
        angle's own error against the truth (target_var = sigma^2 deg^2; z the Gaussian quantile
        of the coverage), which self-validation cannot see (TARGET_VARIANCE)."""
        from scipy.stats import norm

        z = float(norm.ppf(0.5 + coverage / 2))
        h = np.sqrt((self.quantile(coverage)[bin_of(dist)] * scale) ** 2 + z * z * target_var)
        return fill - h, fill + h

    def to_json(self, points: int = 200) -> dict:
        """The scores of each bin, thinned to at most `points` evenly spaced order statistics."""
        out = []
        for s in self.scores:
            keep = s if s.size <= points else s[np.linspace(0, s.size - 1, points).round().astype(int)]
            out.append({"n": int(s.size), "scores": [round(float(x), 4) for x in keep]})
        return {"bins": list(BINS), "per_bin": out}

    @classmethod
    def from_json(cls, d: dict) -> Calibration:
        # the thinned order statistics interpolated back to n, so MIN_BIN and the rank keep their meaning
        scores = []
        for b in d["per_bin"]:
            s, n = np.asarray(b["scores"], float), int(b["n"])
            scores.append(np.interp(np.arange(n), np.linspace(0, n - 1, s.size), s) if s.size > 1 else np.repeat(s, n))
        return cls(scores, "reference")


def reference(method: str, evidence: str, path: str | Path = REFERENCE) -> Calibration | None:
    """The shipped reference calibration of `method` with evidence `evidence`, or None where the
    reference has none (then the method writes no band, and says so)."""
    c = _reference_file(str(path)).get("calibrations", {}).get(evidence, {}).get(method)
    return None if c is None else Calibration.from_json(c)


@functools.lru_cache(maxsize=4)
def _reference_file(path: str) -> dict:
    """The reference JSON at `path` ({} where there is none), read once per process: every
    method and interval of a pass asks for it."""
    p = Path(path)
    return json.loads(p.read_text()) if p.exists() else {}


def reference_rmse(method: str, evidence: str, path: str | Path = REFERENCE) -> float | None:
    """The method's RMSE (deg) over the reference's stretches, or None where it has none."""
    return _reference_file(str(path)).get("rmse", {}).get(evidence, {}).get(method)


def calibration(val, method: str, j: int, evidence: str) -> Calibration | None:
    """The calibration of `method` on interval j of the self-validation `val`: its own
    stretches' errors where it has MIN_STRETCHES of them, else the shipped reference (None
    where that has no entry for the method)."""
    got = val.pooled(method, j) if len(val.of(j)) >= MIN_STRETCHES else None
    own = None if got is None else Calibration.from_errors(*got)
    if own is not None and np.isfinite(own.quantile(0.5)).all():
        return own
    return reference(method, evidence)


def bands(val, method: str, f: Fill, cfg) -> tuple[np.ndarray, np.ndarray, list]:
    """(low (n,), high (n,) deg, the band's source per frame: "log", "reference" or None) of
    `method`'s Fill `f` on every frame of val's intervals, at cfg.coverage; NaN and None
    elsewhere, and on an interval where no calibration claims the coverage."""
    fill, scale, dist = f.fill, f.scale, f.dist
    n = len(fill)
    lo, hi, src = np.full(n, np.nan), np.full(n, np.nan), [None] * n
    for j, (s, e) in enumerate(val.intervals):
        for cal in (calibration(val, method, j, cfg.evidence), reference(method, cfg.evidence)):
            if cal is None:
                continue
            lo_j, hi_j = cal.band(fill[s:e], scale[s:e], dist[s:e], cfg.coverage)
            if f.widen is not None:
                lo_j, hi_j = lo_j - f.widen[s:e], hi_j + f.widen[s:e]
            if np.isfinite(lo_j).all():
                lo[s:e], hi[s:e], src[s:e] = lo_j, hi_j, [cal.source] * (e - s)
                break
    return lo, hi, src


BLEND = "blend"  # what /angle/auto's `method` says on an interval it combines


def _mix(values: dict, w: dict) -> np.ndarray:
    """sum_c w_c v_c over the candidates with a finite value, the weights renormalised per
    element (NaN where none has one); values: {c: (m,)}, w: {c: weight}."""
    num = sum(w[c] * np.nan_to_num(values[c]) for c in w)
    den = sum(w[c] * np.isfinite(values[c]) for c in w)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1), np.nan)


def _weights(errs: dict, keep: list[int]) -> dict:
    """{c: 1/MSE_c^2, normalised} over the stretches `keep` (errs: {c: [(err, scale, dist) per stretch]})."""
    mse = {c: float(np.nanmean(np.concatenate([errs[c][i][0] for i in keep]) ** 2)) for c in errs}
    w = {c: 1.0 / max(m, 1e-9) ** 2 for c, m in mse.items() if np.isfinite(m)}
    tot = sum(w.values())
    return {c: v / tot for c, v in w.items()}


def blend(val, j: int, cands: list[str]) -> tuple[dict, Calibration] | None:
    """(the weights of auto's combination on interval j, its calibration from its
    leave-one-stretch-out errors), or None where interval j has under MIN_STRETCHES stretches
    that two or more candidates were scored on, or the scores cannot claim a band."""
    ks = val.of(j)
    errs = {c: [val.errors[c][k] for k in ks] for c in cands if ks and all(k in val.errors.get(c, {}) for k in ks)}
    if len(ks) < MIN_STRETCHES or len(errs) < 2:
        return None
    spans = [val.stretches[k].span for k in ks]
    err, dist = [], []
    for i, (a, b) in enumerate(spans):
        # the weights from the stretches sharing no frame with stretch i (stretches may overlap)
        keep = [x for x, (a2, b2) in enumerate(spans) if b2 <= a or a2 >= b]
        if not keep:
            return None
        w = _weights(errs, keep)
        err.append(_mix({c: errs[c][i][0] for c in w}, w))
        dist.append(np.min([errs[c][i][2] for c in w], axis=0))  # the nearest any candidate observed
    err, dist = np.concatenate(err), np.concatenate(dist)
    cal = Calibration.from_errors(err, np.ones_like(err), dist)
    if not np.isfinite(cal.quantile(0.5)).all():
        return None
    return _weights(errs, list(range(len(ks)))), cal


def auto(val, fills: dict[str, Fill], report: list, cfg, n: int, bands_: dict | None = None):
    """(auto's fill (n,), its band (low, high, source), the method per frame: BLEND or the
    candidate's name): on the frames nearest interval j, the combination of blend() where it has
    one (its weights added to report[j] as "weights", "chosen" BLEND), else the candidate
    report[j]["chosen"] names with its band (bands_: {method: bands()}, made here where not
    given). fills: {method: Fill} of every candidate this log has."""
    cands = [c for c in cfg.candidates if c in fills]
    fill, lo, hi = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    src, pick = [None] * n, [None] * n
    if not val.intervals or not cands:
        return fill, (lo, hi, src), pick
    centres = np.array([(s + e) / 2 for s, e in val.intervals])
    near = np.abs(np.arange(n)[:, None] - centres[None, :]).argmin(axis=1)  # only frames the tracker lost differ outside
    for j, (s, e) in enumerate(val.intervals):
        idx = np.flatnonzero(near == j)
        got = blend(val, j, cands)
        if got is not None:
            w, cal = got
            report[j].update(chosen=BLEND, chosen_by="log", weights={c: round(v, 4) for c, v in w.items()})
            fill[idx] = _mix({c: fills[c].fill[idx] for c in w}, w)
            d = np.min([fills[c].dist[s:e] for c in w], axis=0)
            lo_j, hi_j = cal.band(fill[s:e], np.ones(e - s), d, cfg.coverage)
            # a candidate scored by its prior departs from it: its share of the mix, on each side
            extra = _mix({c: np.where(np.isfinite(fills[c].fill[s:e]), 0.0 if fills[c].widen is None else fills[c].widen[s:e], np.nan) for c in w}, w)
            lo_j, hi_j = lo_j - np.nan_to_num(extra), hi_j + np.nan_to_num(extra)
            if np.isfinite(lo_j).all():
                lo[s:e], hi[s:e], src[s:e] = lo_j, hi_j, ["log"] * (e - s)
            for i in idx:
                pick[i] = BLEND
            continue
        c = report[j]["chosen"] if report[j]["chosen"] in cands else cands[0]
        b = bands_[c] if bands_ is not None and c in bands_ else bands(val, c, fills[c], cfg)
        fill[idx] = fills[c].fill[idx]
        lo[s:e], hi[s:e], src[s:e] = b[0][s:e], b[1][s:e], b[2][s:e]
        for i in idx:
            pick[i] = c
    return fill, (lo, hi, src), pick


def summary(val, bands_: dict, methods: list[str], cfg) -> list[dict]:
    """Per interval what the self-validation found: its kind, its stretches, each method's RMSE
    over them (deg) and where its band came from, and auto's choice: the candidate of least RMSE
    (where no stretch scored it, the least RMSE on the reference, "chosen_by": "reference")."""
    out = []
    for j, (s, e) in enumerate(val.intervals):
        rmse = {m: val.rmse(m, j) for m in methods}
        cands = [c for c in cfg.candidates if c in methods]
        scored = {c: rmse[c] for c in cands if rmse[c] is not None}
        by = "log" if scored else "reference"
        if not scored:
            scored = {c: r for c in cands if (r := reference_rmse(c, cfg.evidence)) is not None}
        chosen = min(scored, key=scored.get) if scored else (cands[0] if cands else None)
        out.append({"interval": [int(s), int(e)], "kind": val.kinds[j], "stretches": [list(map(int, val.stretches[k].span)) for k in val.of(j)],
                    "rmse_deg": {m: None if r is None else round(r, 4) for m, r in rmse.items()},
                    "band": {m: bands_[m][2][s] if s < len(bands_[m][2]) else None for m in methods}, "chosen": chosen, "chosen_by": by})
    return out
