"""Evidence inside the anomalous intervals: what each anomalous frame still shows of the marker.

FDD flags a frame as anomalous, but most such frames still carry the answer: an occluder or a
shift leaves the marker in view for part of the interval, salt-and-pepper noise and a dim frame
hide it only until the frame is restored. For every frame S..E-1 of every /fdd/intervals
interval, in order of their variance (lowest first):

1. raw: the angle `det track` already read on the frame (/angle/camera), if any;
2. median: the frame's impulses removed by a 5x5 then a 3x3 median, then ArUco;
3. gain: the frame scaled to the brightness of the last valid frame before the interval
   (an under-exposure is a gain; the read noise is not undone), then ArUco.

A restored reading is put in the IMU's convention with the sign and offset `det track` fitted
(its pass record), and on the turn nearest the straight line between the valid frames around
it. Each reading carries the variance of its kind, measured offline against the IMU on
calibration logs with injected anomalies (benchmarks/evidence_variance.py; docs/repair.md). A reading the trajectory
contradicts is rejected: further than REJECT_DEG from that straight line (a marker misread as
turned by 90 or 180 deg), or further than a few of its own standard deviations from the line
through the readings beside it. A rejected reading is kept in the record, never used.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.stats import theilslopes

from dettools import topics, vision
from dettools.log import messages
from dettools.log.reader import LogReader

SOURCES = ("raw", "median", "gain")
# Variance (deg^2) of a reading of each kind: the squared RMS error against the IMU of the
# readings of that kind on the calibration logs (benchmarks/evidence_variance.py; docs/repair.md).
# A raw reading in an interval FDD flagged for impulse noise is read through the noise: its own.
VARIANCE = {"raw": 0.027, "median": 0.61, "gain": 0.063}
NOISY_RAW_VARIANCE = 1.32
NOISY_REASON = "impulse-noise"  # the FDD reason (detect.REASONS) of such an interval
REJECT_DEG = 45.0  # further than this from the straight line between the valid frames: a misread
NEIGHBOURS = 3  # accepted readings on each side that a reading is checked against
K_SIGMA = 5.0  # ... further than K_SIGMA of its standard deviation (and 2 deg) from their line: rejected


@dataclass
class Evidence:
    """Per frame of the log (n,): inside an anomalous interval or not, the reading there (deg,
    IMU convention; NaN where none), its variance (deg^2), its kind (SOURCES, or "" where none
    was read), and whether it was rejected. Frames outside the intervals have no evidence."""

    inside: np.ndarray
    angle: np.ndarray
    variance: np.ndarray
    source: list[str]
    rejected: np.ndarray

    @property
    def accepted(self) -> np.ndarray:
        return ~np.isnan(self.angle) & ~self.rejected


def restore_median(img: np.ndarray) -> np.ndarray:
    """Salt-and-pepper impulses removed: a 5x5 then a 3x3 median (BGR or grey)."""
    return cv2.medianBlur(cv2.medianBlur(img, 5), 3)


def restore_gain(img: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """`img` scaled so its mean brightness is `ref`'s (an under- or over-exposed frame)."""
    m = float(img.mean())
    gain = float(ref.mean()) / m if m > 0 else 1.0
    return cv2.convertScaleAbs(img, alpha=gain)


def nearest_turn(yaw: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """`yaw` (deg) moved by whole turns to the value nearest `ref`."""
    return ref + (yaw - ref + 180.0) % 360.0 - 180.0


def reject(angle: np.ndarray, variance: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(n,) bool: readings the trajectory contradicts. line: the straight line between the valid
    frames around each reading (n,) deg. First the gross misreads (further than REJECT_DEG
    from it), then each reading against the straight line fitted (Theil-Sen, by frame)
    through up to NEIGHBOURS remaining readings on each side: the block turns smoothly, so a
    reading off its neighbours' line by more than K_SIGMA of its own deviation (and 2 deg) is
    a misread."""
    have = ~np.isnan(angle)
    out = have & (np.abs(angle - line) > REJECT_DEG)
    idx = np.flatnonzero(have & ~out)
    for k, i in enumerate(idx):
        near = np.concatenate([idx[max(0, k - NEIGHBOURS) : k], idx[k + 1 : k + 1 + NEIGHBOURS]])
        if near.size >= 2:
            slope, icept = theilslopes(angle[near], near.astype(float))[:2]  # robust to a misread among them
            out[i] = abs(angle[i] - (slope * i + icept)) > max(K_SIGMA * np.sqrt(variance[i]), 2.0)
    return out


def _track_fit(r: LogReader) -> dict:
    """The sign, offset, dictionary and marker id `det track` used on /camera/image."""
    for p in reversed(r.passes()):
        par = p.get(topics.PROV_PARAMETERS, {})
        if p.get(topics.PROV_TOOL) == "det track" and isinstance(par, dict) and par.get("image_topic") == topics.CAMERA_IMAGE:
            return par
    return {"sign": 1, "offset_deg": 0.0, "dictionary_used": None, "marker_id_used": None}


def _read(detector, marker_id, img: np.ndarray, ref: np.ndarray | None) -> tuple[float, str] | None:
    """The first restoration on which ArUco reads the marker: (yaw on screen, its kind)."""
    candidates = [("median", lambda: restore_median(img))]
    if ref is not None:
        candidates.append(("gain", lambda: restore_gain(img, ref)))
    for name, make in candidates:
        m = vision.detect(detector, cv2.cvtColor(make(), cv2.COLOR_BGR2GRAY), marker_id)
        if m is not None:
            return m.angle_deg, name
    return None


def gather(r: LogReader, angle: np.ndarray, valid: np.ndarray) -> Evidence:
    """The evidence of every anomalous frame of the log `r`. angle: the tracked angle (n,) deg
    (NaN where none), valid: the frames outside every interval with a tracked angle."""
    n = len(angle)
    ivs = [iv for iv in r.intervals(topics.FDD_INTERVALS) if iv.start_frame < n]
    spans = [(iv.start_frame, min(iv.end_frame, n)) for iv in ivs]
    inside, noisy = np.zeros(n, bool), np.zeros(n, bool)
    for iv, (s, e) in zip(ivs, spans):
        inside[s:e] = True
        noisy[s:e] |= iv.kind == NOISY_REASON
    ev = Evidence(inside, np.full(n, np.nan), np.full(n, np.nan), [""] * n, np.zeros(n, bool))
    if not spans or valid.sum() < 2:
        return ev
    line = np.interp(np.arange(n), np.flatnonzero(valid), angle[valid])
    raw = inside & ~np.isnan(angle)
    ev.angle[raw], ev.variance[raw] = angle[raw], np.where(noisy[raw], NOISY_RAW_VARIANCE, VARIANCE["raw"])
    for i in np.flatnonzero(raw):
        ev.source[i] = "raw"
    fit = _track_fit(r)
    if fit.get("dictionary_used") is not None:
        _restored(r, ev, inside & ~raw, fit, line, spans)
    ev.rejected = reject(ev.angle, ev.variance, line)
    return ev


def _restored(r: LogReader, ev: Evidence, todo: np.ndarray, fit: dict, line: np.ndarray, spans: list[tuple[int, int]]) -> None:
    """Fill `ev` on the frames `todo` with readings on their restorations (module docstring).
    The gain restoration's reference is the last valid frame before the interval (the first
    after it, for an interval at the log's start). One pass keeps the JPEG bytes of the frames
    needed (compressed: memory grows by a JPEG a frame), then each is decoded once."""
    n = len(todo)
    ref_of = {i: (s - 1 if s > 0 else e) for s, e in spans for i in range(s, e)}
    frames = np.flatnonzero(todo)
    want = set(frames.tolist()) | {ref_of[i] for i in frames if ref_of[i] < n}
    jpeg = {i: m.data for i, (_, _, m) in enumerate(r.messages([topics.CAMERA_IMAGE], log_time_order=True)) if i in want}
    detector = vision.make_detector(fit["dictionary_used"])
    refs: dict[int, np.ndarray | None] = {}  # reference frame -> decoded (None: none, or undecodable)
    for i in frames:
        img = messages.decode_image(jpeg[i]) if i in jpeg else None
        if img is None:
            continue
        j = ref_of[i]
        if j not in refs:
            refs[j] = messages.decode_image(jpeg[j]) if j in jpeg else None
        got = _read(detector, fit.get("marker_id_used"), img, refs[j])
        if got is not None:
            yaw, name = got
            a = fit.get("sign", 1) * yaw + fit.get("offset_deg", 0.0)
            ev.angle[i], ev.variance[i], ev.source[i] = float(nearest_turn(np.array(a), line[i])), VARIANCE[name], name
