"""Evidence inside the anomalous intervals: what each anomalous frame still shows of the marker.

FDD flags a frame as anomalous, but most such frames still carry the answer: an occluder or a
shift leaves the marker in view for part of the interval, salt-and-pepper noise and a dim frame
hide it only until the frame is restored, and an occluder that hides the marker often leaves
the block's edges in view. For every frame S..E-1 of every /fdd/intervals interval, the first
of these that reads it:

1. raw: the angle `det track` already read on the frame (/angle/camera), if any;
2. gain: on a frame MIN_GAIN darker or brighter than the last valid frame before the
   interval, the frame scaled to that frame's brightness (an under-exposure is a gain; the
   read noise is not undone), then ArUco;
3. partial: the block's yaw by render and compare against frame S-1 or E (partial.py), where
   ArUco cannot decode the marker but the block is in view; edge: the same where part of the
   block is outside the frame (read from the part in view: a larger variance).

In an interval FDD flagged for impulse noise, every frame (one ArUco read through the noise
too) is first restored by a 5x5 then a 3x3 median, then read by the first of:

1. median-partial: the partial view of the restored frame (the whole block compared, not
   only the marker's cells, which the median erodes);
2. median: ArUco on the restored frame;
3. raw: ArUco through the noise, as `det track` read it.

A reading is put in the IMU's convention with the sign and offset `det track` fitted (its
pass record), and on the turn nearest the straight line between the valid frames around it.
Each carries the variance of its kind, measured offline against the IMU on calibration logs
with injected anomalies (benchmarks/evidence_variance.py; docs/repair.md). A reading the
trajectory contradicts is rejected: further than REJECT_DEG from that straight line (a marker
misread as turned by 90 or 180 deg), or further than a few of its own standard deviations from
the line through the observations beside it. A rejected reading is kept in the record, never
used. A frame none of them reads has no evidence: every method fills it as without.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from dettools import topics, vision
from dettools.log import messages
from dettools.log.reader import LogReader
from dettools.repair.evidence import partial
from dettools.repair.series.baselines import TRACK_VARIANCE
from dettools.track import Alignment
from dettools.turns import nearest_turn

SOURCES = ("raw", "median", "gain", "partial", "edge", "median-partial")
# Variance (deg^2) of a reading of each kind: the squared RMS error against the IMU of the
# readings of that kind on the calibration logs (benchmarks/evidence_variance.py; docs/repair.md).
# A raw reading in an interval FDD flagged for impulse noise is read through the noise: its own.
VARIANCE = {"raw": TRACK_VARIANCE, "median": 0.61, "gain": 0.061, "partial": 0.155, "edge": 0.47, "median-partial": 0.036}
NOISY_RAW_VARIANCE = 1.37
NOISY_REASON = "impulse-noise"  # the FDD reason (detect.REASONS) of such an interval
FROZEN_REASON = "frozen"  # an interval of stale frames (the last good one repeated): it holds no evidence
MIN_GAIN = 1.25  # a frame this much darker or brighter than its reference is gain-restored
REJECT_DEG = 45.0  # further than this from the straight line between the valid frames: a misread
NEIGHBOURS = 4  # frames on each side whose observations a reading is checked against
K_SIGMA = 5.0  # ... further than K_SIGMA of its standard deviation (and 2 deg) from their line: rejected


@dataclass
class Evidence:
    """Per frame of the log (n,): inside an anomalous interval or not, the reading there (deg,
    IMU convention; NaN where none), its variance (deg^2), its kind (SOURCES, or "" where none
    was read), and whether it was rejected; noisy: inside an interval FDD flagged for impulse
    noise; reference: the valid frame a gain restoration is scaled to (-1 outside the
    intervals); centre (n, 2) px: where the marker was taken to be when a restored or partial
    reading was turned into an angle (track.Alignment; NaN elsewhere: a raw reading's is the
    tracked marker's own), so the reading turns back into a screen yaw at the same place.
    Frames outside the intervals have no evidence."""

    inside: np.ndarray
    angle: np.ndarray
    variance: np.ndarray
    source: list[str]
    rejected: np.ndarray
    noisy: np.ndarray
    reference: np.ndarray
    centre: np.ndarray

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


def reject(angle: np.ndarray, variance: np.ndarray, line: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """(n,) bool: readings the trajectory contradicts. line: the straight line between the valid
    frames around each reading (n,) deg; valid: the valid frames' tracked angles (n,) deg, NaN
    elsewhere (None: none). First the gross misreads (further than REJECT_DEG from the line),
    then each reading against the straight line fitted (Theil-Sen, by frame) through the other
    observations within NEIGHBOURS frames of it, valid frames and remaining readings alike:
    the block turns smoothly, so a reading off its neighbours' line by more than K_SIGMA of its
    own deviation (and 2 deg) is a misread. Only near neighbours: a line drawn across the
    hidden middle of an interval says nothing about a reading at its end."""
    from scipy.stats import theilslopes  # here: a log with nothing to repair needs no scipy (baselines.py)

    have = ~np.isnan(angle)
    out = have & (np.abs(angle - line) > REJECT_DEG)
    obs = np.full(len(angle), np.nan) if valid is None else valid.astype(float).copy()
    obs[have & ~out] = angle[have & ~out]
    for i in np.flatnonzero(have & ~out):
        near = np.arange(max(0, i - NEIGHBOURS), min(len(obs), i + NEIGHBOURS + 1))
        near = near[(near != i) & ~np.isnan(obs[near])]
        if near.size >= 2:
            slope, icept = theilslopes(obs[near], near.astype(float))[:2]  # robust to a misread among them
            out[i] = abs(angle[i] - (slope * i + icept)) > max(K_SIGMA * np.sqrt(variance[i]), 2.0)
    return out


def track_fit(r: LogReader) -> dict:
    """The sign, offset, dictionary and marker id `det track` used on /camera/image."""
    for p in reversed(r.passes()):
        par = p.get(topics.PROV_PARAMETERS, {})
        if p.get(topics.PROV_TOOL) == "det track" and isinstance(par, dict) and par.get("image_topic") == topics.CAMERA_IMAGE:
            return par
    return {"sign": 1, "offset_deg": 0.0, "dictionary_used": None, "marker_id_used": None}


def read_restored(detector, marker_id, img: np.ndarray, ref: np.ndarray | None, noisy: bool,
                  median: np.ndarray | None = None, near: np.ndarray | None = None, local: bool = False) -> tuple[float, str, np.ndarray] | None:
    """The first restoration that applies on which ArUco reads the marker: (yaw on screen, its
    kind, the marker's centre (2,) px). The median only in an interval FDD flagged for impulse noise, the gain only on a
    frame whose brightness is off the reference's by more than MIN_GAIN either way: elsewhere
    neither has anything to undo. median: the frame's median restoration, if already made;
    near: the marker's corners (4, 2) on the nearest frame it was read on, searched round first
    as det track searches round the frame before (vision.detect): a gain amplifies the sensor's
    noise into contours that make a whole-frame search ten times slower. local: only there
    (vision.detect_near, both tries), on frames whose damage leaves the block where it was."""
    candidates = [("median", lambda: restore_median(img) if median is None else median)] if noisy else []
    if ref is not None and abs(np.log(max(float(ref.mean()), 1e-3) / max(float(img.mean()), 1e-3))) > np.log(MIN_GAIN):
        candidates.append(("gain", lambda: restore_gain(img, ref)))
    for name, make in candidates:
        gray = cv2.cvtColor(make(), cv2.COLOR_BGR2GRAY)
        if local and near is not None and marker_id is not None:
            m = vision.detect_near(detector, gray, marker_id, near, second=True)
        else:
            m = vision.detect(detector, gray, marker_id, near)
        if m is not None:
            return m.angle_deg, name, m.center
    return None


def gather(r: LogReader, angle: np.ndarray, valid: np.ndarray, jpeg: dict[int, bytes] | None = None, corners: np.ndarray | None = None) -> Evidence:
    """The evidence of every anomalous frame of the log `r`. angle: the tracked angle (n,) deg
    (NaN where none), valid: the frames outside every interval with a tracked angle. A pass
    that has already read the log may hand over what it holds, so it is not read again: jpeg,
    the JPEG bytes of every interval's frames and of the frames beside them; corners (n, 4, 2)
    px, the marker found on each frame (NaN where none)."""
    n = len(angle)
    # a frozen interval's frames are an earlier frame again: what they show is not their time's
    ivs = [iv for iv in r.intervals(topics.FDD_INTERVALS) if iv.start_frame < min(iv.end_frame, n) and iv.kind != FROZEN_REASON]  # dropped frames: no frame
    spans = [(iv.start_frame, min(iv.end_frame, n)) for iv in ivs]
    noisy = [iv.kind == NOISY_REASON for iv in ivs]
    fit = track_fit(r)
    if jpeg is None and fit.get("dictionary_used") is not None and spans and valid.sum() >= 2:
        want = {i for s, e in spans for i in range(max(0, s - 1), min(n, e + 1))}  # compressed: memory grows by a JPEG a frame
        jpeg = r.frame_data(want)
    return collect(spans, noisy, angle, valid, fit, jpeg or {}, r.attachment(topics.ATTACHMENT_BACKGROUND), corners)


def collect(spans: list[tuple[int, int]], noisy_spans: list[bool], angle: np.ndarray, valid: np.ndarray, fit: dict, jpeg: dict[int, bytes],  # noqa: PLR0913 (a stretch's too)
            plate_png: bytes | None = None, corners: np.ndarray | None = None, local: bool = False) -> Evidence:
    """The evidence of the frames of `spans` [(S, E)] (gather's work, on any frames: the log's
    intervals, or a self-validation stretch degraded on purpose, repair/bands/validate.py). noisy_spans:
    per span, whether it is read as impulse noise; angle: the angle `det track` read on each
    frame (n,) deg, NaN where none (its "raw" readings inside the spans); valid (n,) the frames
    the spans' readings are checked against; fit: det track's sign, offset and marker
    (track_fit); jpeg: the spans' frames and the frames beside them; plate_png: the empty-scene
    plate or None; corners: as gather's; local: the restored frames' marker searched for only
    round where it was last read (read_restored: a self-validation stretch whose damage leaves
    the block in place)."""
    n = len(angle)
    inside, noisy, reference = np.zeros(n, bool), np.zeros(n, bool), np.full(n, -1)
    for (s, e), z in zip(spans, noisy_spans):
        inside[s:e] = True
        noisy[s:e] |= z
        reference[s:e] = s - 1 if s > 0 else e
    ev = Evidence(inside, np.full(n, np.nan), np.full(n, np.nan), [""] * n, np.zeros(n, bool), noisy, reference, np.full((n, 2), np.nan))
    if not spans or valid.sum() < 2:
        return ev
    line = np.interp(np.arange(n), np.flatnonzero(valid), angle[valid])
    raw = inside & ~np.isnan(angle)
    ev.angle[raw], ev.variance[raw] = angle[raw], np.where(noisy[raw], NOISY_RAW_VARIANCE, VARIANCE["raw"])
    for i in np.flatnonzero(raw):
        ev.source[i] = "raw"
    todo = inside & (~raw | noisy)  # a raw reading through impulse noise is read again, restored
    if fit.get("dictionary_used") is not None and todo.any():
        detector = vision.make_detector(fit["dictionary_used"])
        frames = _Frames(jpeg, detector, fit.get("marker_id_used"), corners, plate_png, local)
        for s, e in spans:
            if todo[s:e].any():
                _interval(ev, todo, frames, fit, line, (s, e))
    ev.rejected = reject(ev.angle, ev.variance, line, np.where(valid, angle, np.nan))
    return ev


class _Frames:
    """The intervals' frames, decoded when first asked for (None: not in the log or not
    decodable), the marker on each: found by the caller's scan (corners) or by ArUco here, and
    the log's empty-scene plate (None where it has none), decoded when first asked for."""

    def __init__(self, jpeg: dict, detector, marker_id, corners: np.ndarray | None, plate_png: bytes | None, local: bool = False):
        self.jpeg, self.detector, self.marker_id, self.corners, self.local = jpeg, detector, marker_id, corners, local
        self.cache: dict[int, np.ndarray | None] = {}
        self.plate_png, self._plate = plate_png, None

    def plate(self) -> np.ndarray | None:
        if self.plate_png is not None:  # a PNG attachment, decoded once (None: it does not decode)
            self._plate, self.plate_png = cv2.imdecode(np.frombuffer(self.plate_png, np.uint8), cv2.IMREAD_COLOR), None
        return self._plate

    def image(self, i: int) -> np.ndarray | None:
        if i not in self.cache:
            self.cache[i] = messages.decode_image(self.jpeg[i]) if i in self.jpeg else None
        return self.cache[i]

    def marker(self, i: int) -> vision.Marker | None:
        if self.corners is not None:
            c = self.corners[i] if 0 <= i < len(self.corners) else None
            return None if c is None or np.isnan(c).any() else vision.Marker(-1 if self.marker_id is None else self.marker_id, c)
        gray = messages.decode_gray(self.jpeg[i]) if i in self.jpeg else None  # the frame's luma, as det track reads it
        return None if gray is None else vision.detect(self.detector, gray, self.marker_id)


def _interval(ev: Evidence, todo: np.ndarray, frames: _Frames, fit: dict, line: np.ndarray, span: tuple[int, int]) -> None:
    """The readings of one interval's frames `todo` (module docstring): the restorations, then
    the partial views, whose templates are frames S-1 and E where the marker is read and whose
    block centre on a hidden frame comes from the frames the marker is read on (partial.centre)."""
    s, e = span
    seen = {i: m for i in range(s - 1, e + 1) if (not (s <= i < e) or ev.source[i] == "raw") and (m := frames.marker(i)) is not None}
    al = Alignment.of(fit)
    top = _TopDown(al)
    plate = frames.plate()
    templates = {j: partial.Template.from_frame(top.image(frames.image(j)), top.points(seen[j].corners), float(vision.yaw(top.points(seen[j].corners))),
                                                None if plate is None else top.image(plate))
                 for j in (s - 1, e) if j in seen and frames.image(j) is not None}
    centres = {j: top.points(m.corners).mean(axis=0) for j, m in seen.items()}  # in the partial views' frame (_TopDown)

    def read(i: int):
        img = frames.image(i)
        if img is None:
            return None
        near = seen[min(seen, key=lambda j: abs(j - i))].corners if seen else None  # where the marker was last read
        if ev.noisy[i]:  # the impulses removed, the whole block compared first: the best reading through noise
            med = restore_median(img)
            return (_partial(top.image(med), i, centres, templates, top, line[i], "median-partial")
                    or _angle(al, read_restored(frames.detector, frames.marker_id, img, None, True, med, near, frames.local)))
        return (_angle(al, read_restored(frames.detector, frames.marker_id, img, frames.image(int(ev.reference[i])), False, near=near, local=frames.local))
                or _partial(top.image(img), i, centres, templates, top, line[i]))

    # each frame's reading depends on nothing another frame's gives (OpenCV and numpy let go of
    # the GIL): read them on OpenCV's threads (every core; cores / jobs in a batch), in order
    hidden = [i for i in range(s, e) if todo[i]]
    with ThreadPoolExecutor(max(1, min(cv2.getNumThreads(), len(hidden)))) as pool:
        for i, got in zip(hidden, pool.map(read, hidden)):
            if got is not None:
                angle, name, where = got
                ev.angle[i], ev.variance[i], ev.source[i] = float(nearest_turn(angle, line[i])), VARIANCE[name], name
                ev.centre[i] = where


def _angle(al: Alignment, got: tuple | None) -> tuple | None:
    """read_restored's (screen yaw, source, where) as (angle in the IMU's convention, source, where)."""
    return None if got is None else (float(al.angle(got[0], got[2])), got[1], got[2])


class _TopDown:
    """Where the partial views compare: the recorded frames as they are where the log names no
    lens, else the top-down view through its lens (Lens.view_maps). Through a lens a block
    sliding to the frame's edge is bent and keystoned there, so the template taken beside the
    interval matches it turned by a few degrees; in the view it keeps its shape, and its yaw
    there is the yaw from above (angle = sign * yaw + offset)."""

    def __init__(self, al: Alignment):
        self.lens = al.lens
        self.flat = al if al.lens is None else Alignment(al.sign, al.offset_deg)
        self.footprint = None if al.lens is None else al.lens.footprint

    def image(self, img: np.ndarray) -> np.ndarray:
        if self.lens is None:
            return img
        return cv2.remap(img, *self.lens.view_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def points(self, pts: np.ndarray) -> np.ndarray:
        return pts if self.lens is None else self.lens.to_view(np.asarray(pts, float).reshape(-1, 2)).reshape(np.shape(pts))

    def camera(self, pt: np.ndarray) -> np.ndarray:
        return pt if self.lens is None else self.lens.to_camera(np.asarray(pt, float)[None])[0]


def _partial(img: np.ndarray, i: int, centres: dict, templates: dict, top: _TopDown, line: float, name: str = "partial"):
    """(angle in the IMU's convention, source, where on the recorded frame) of hidden frame i
    by its partial view (partial.py), as the source `name`, or None: img and `centres` {frame:
    the marker's centre} in the partial views' frame (_TopDown), against the nearer template
    (frame S-1 or E), round where the block should be (partial.centre), at the yaw `line` (deg,
    the angle between the valid frames) the search starts from."""
    c = partial.centre(i, centres)
    if not templates or c is None:
        return None
    got = partial.read(img, templates[min(templates, key=lambda j: abs(j - i))], c, float(top.flat.yaw(line, c)), top.footprint)
    if got is None:
        return None
    # a block partly out of the frame: "edge", its own, larger variance
    return float(top.flat.angle(got[0], c)), (name if got[2] > 0.99 else "edge"), top.camera(c)
