"""Self-validation on the log: how well each method fills an interval like this one, measured on
the log's own valid frames.

For each anomalous interval [S, E) of length L = E - S, stretches(): up to `count` stretches
[a, a + L) of frames outside every interval, each with at least MIN_CONTEXT valid frames on
both sides before the next interval or the log's end, spread over the log (longest(): a little
shorter where the log has no room for L). Each stretch is
hidden and, with evidence on, degraded by the anomaly kind the interval shows (kind_of: the
injector's kinds, inject.effect, seeded), so the methods see in it what they see in the real
interval: the readings ArUco still makes on the degraded frames ("raw"), and the restorations
and partial views of repair/evidence/readings.py on them. Every method then fills the stretch as it fills
the real interval (every other observation of the log unchanged; a frame method with a warp
prior is scored by its prior's fill, frames/video.py), and its error against the
log's own tracked angle on the hidden frames is kept: per frame (error, the method's spread,
the distance to its nearest observation). calibrate.py turns those into the bands; `auto`
picks per interval the method with the least RMSE over its stretches.

The stretches are assumed exchangeable with the real interval: the same length, the same kind
of damage, the same operator. docs/bands.md says where that fails.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np

from dettools import inject, topics, vision
from dettools.log import messages
from dettools.log.ahead import ahead_map
from dettools.log.reader import LogReader
from dettools.repair.bands.calibrate import MIN_STRETCHES
from dettools.repair.evidence import readings as evidence_
from dettools.track import Alignment
from dettools.turns import nearest_turn

MIN_CONTEXT = 5  # valid frames a stretch needs on each side
SHORTEST = 0.75  # where no stretch of an interval's length L fits, the longest down to this share of L
OUT_SHARE = 0.3  # a middle frame showing under this share of the reference's foreground: out of frame
GAIN_MATCH = 0.6  # share of pixels a global gain must explain for an interval to be lighting
# FDD reasons that name the injector's kind (detect.REASONS -> registry.INJECT_KINDS): the
# frozen rule's, and the image-quality rules' (grain: Gaussian noise; smoothed: blocking, the nearest of what each sees)
REASON_KIND = {"frozen": "frozen", "glare": "glare", "blur": "blur", "grain": "gaussian", "smoothed": "blocking", "shake": "shake"}
FG_DIFF = 30  # a pixel this far from the brightness-matched plate is foreground (as partial.PLATE_DIFF)
# kinds whose damage can move the block on the frame: a stretch of them is searched whole frame;
# the others leave it where the frame beside the stretch shows it, and are searched round it
MOVING = ("out-of-frame", "shake")
# the box round the block where a stretch's random damage is drawn: the square ArUco searches
# (vision.region: 2 marker sides and 48 px each way), which holds the partial view's disc and
# shifts (2 x (1.5 sides + 8 px)) and the frame repair's window (3 sides), and BOX_MARGIN px
# more each way for the block's motion over a stretch
BOX_MARGIN = 32


def stretches(inside: np.ndarray, ok: np.ndarray, length: int, count: int) -> list[tuple[int, int]]:
    """Up to `count` stretches [a, a + length) standing for an interval of `length` frames:
    wholly outside the intervals (inside (n,) bool), at least MIN_CONTEXT frames outside them
    on each side, and a tracked angle (ok (n,) bool) on at least 80% of their frames (the
    errors are scored there); evenly spread over the candidates."""
    n = len(inside)
    if length <= 0:
        return []
    free = np.concatenate([[0], np.cumsum(~inside)])  # free[b] - free[a]: frames outside in [a, b)
    have = np.concatenate([[0], np.cumsum(ok & ~inside)])
    cand = []
    for a in range(MIN_CONTEXT, n - length - MIN_CONTEXT + 1):
        lo, hi = a - MIN_CONTEXT, a + length + MIN_CONTEXT
        if free[hi] - free[lo] == hi - lo and have[a + length] - have[a] >= 0.8 * length:
            cand.append(a)
    if not cand or count <= 0:
        return []
    pick = sorted({cand[int(round(k))] for k in np.linspace(0, len(cand) - 1, min(count, len(cand)))})
    return [(a, a + length) for a in pick]


def longest(inside: np.ndarray, ok: np.ndarray, length: int, count: int) -> list[tuple[int, int]]:
    """stretches() of `length` frames, or where fewer than MIN_STRETCHES fit, of the longest
    length down to SHORTEST x `length` that has that many (else the longest that has any): a
    1.5 s interval in the middle of a 5 s log leaves 52 and 53 frames beside it, room for
    stretches of 42 frames with their context. The band is binned by the distance into the gap
    (calibrate.BINS), and a stretch a few frames shorter reaches the same bins."""
    want = min(count, MIN_STRETCHES)
    first = []
    for L in range(length, max(1, int(np.ceil(SHORTEST * length))) - 1, -1):
        got = stretches(inside, ok, L, count)
        if len(got) >= want:
            return got
        first = first or got
    return first


def kind_of(reason: str, middle: np.ndarray | None, ref: np.ndarray | None, plate: np.ndarray | None) -> str:
    """The injector's kind (registry.INJECT_KINDS) an interval shows, from FDD's reason (impulse
    noise and REASON_KIND's name theirs) and its middle
    frame against the valid frame beside it: impulse noise; a frame MIN_GAIN darker or brighter
    throughout (GAIN_MATCH of its pixels the reference's times one gain), lighting; a frame showing under OUT_SHARE of the foreground (what differs from the plate)
    the reference shows, out-of-frame; else an occlusion."""
    if reason == evidence_.NOISY_REASON:
        return "noise"
    if reason in REASON_KIND:
        return REASON_KIND[reason]
    if middle is None or ref is None:
        return "occlusion"
    g = max(float(middle.mean()), 1e-3) / max(float(ref.mean()), 1e-3)
    if abs(np.log(g)) > np.log(evidence_.MIN_GAIN):
        # a change of light scales the whole frame: the reference times the gain matches most
        # pixels; a large dark occluder changes the mean as much, but only where it is
        scaled = ref.astype(np.float32) * g
        if float((np.abs(middle.astype(np.float32) - scaled) <= np.maximum(8.0, 0.1 * scaled)).mean()) > GAIN_MATCH:
            return "lighting"
    if plate is not None and plate.shape == middle.shape:

        def share(img):
            p = evidence_.restore_gain(plate, img)
            return float((np.abs(img.astype(np.int16) - p).max(axis=2) > FG_DIFF).mean())

        if share(middle) < OUT_SHARE * max(share(ref), 1e-6):
            return "out-of-frame"
    return "occlusion"


@dataclass
class Stretch:
    """One self-validation stretch: the interval (index into Validation.intervals) it stands
    for, its frames [a, b), the kind it was degraded with, its evidence (evidence.Evidence over
    the log's frames, inside the stretch only; None with evidence off) and its degraded frames
    (frame -> serialized CompressedImage, for the frame repair's kept pixels)."""

    interval: int
    span: tuple[int, int]
    kind: str
    evidence: object | None = None
    jpeg: dict[int, bytes] = field(default_factory=dict)

    def observed(self, valid: np.ndarray) -> np.ndarray:
        """(n,) the valid frames with the stretch hidden."""
        v = valid.copy()
        v[self.span[0] : self.span[1]] = False
        return v


@dataclass
class Validation:
    """The self-validation of one log: its intervals [(S, E)], the kind each shows, the
    stretches, and per method the errors scored on them: errors[method][k] = (err, scale, dist),
    each (b - a,) for stretch k (NaN error where the log has no tracked angle). shared[j]: the interval whose
    stretches interval j takes (the first of the same length and kind: the same stretches, so
    they are degraded and filled once; None: each its own)."""

    intervals: list[tuple[int, int]]
    kinds: list[str]
    stretches: list[Stretch]
    errors: dict[str, dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]] = field(default_factory=dict)
    shared: list[int] | None = None

    def of(self, j: int) -> list[int]:
        """The stretches of interval j, by index."""
        j = j if self.shared is None else self.shared[j]
        return [k for k, s in enumerate(self.stretches) if s.interval == j]

    def record(self, method: str, k: int, err, scale, dist) -> None:
        self.errors.setdefault(method, {})[k] = (np.asarray(err, float), np.asarray(scale, float), np.asarray(dist, float))

    def pooled(self, method: str, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(err, scale, dist) of `method` over interval j's stretches, or None where it has none."""
        got = [self.errors.get(method, {}).get(k) for k in self.of(j)]
        got = [g for g in got if g is not None]
        if not got:
            return None
        return tuple(np.concatenate([g[x] for g in got]) for x in range(3))

    def rmse(self, method: str, j: int) -> float | None:
        p = self.pooled(method, j)
        if p is None or np.all(np.isnan(p[0])):
            return None
        return float(np.sqrt(np.nanmean(p[0] ** 2)))


def prepare(r: LogReader, angle: np.ndarray, valid: np.ndarray, count: int, evidence: bool, seed: int = 0) -> Validation:
    """The stretches of every interval of `r` (stretches), degraded and read as the interval's
    kind when `evidence` (one pass over the log for the frames they need). angle, valid: as
    angles.tracked gives them. seed: the degradations' (stretch k of the log takes seed + k)."""
    n = len(angle)
    # an interval with no frame in the log (past its end, or a damaged record whose end is not
    # after its start) has nothing to stand in for
    ivs = [iv for iv in r.intervals(topics.FDD_INTERVALS) if iv.start_frame < min(iv.end_frame, n)]
    spans = [(iv.start_frame, min(iv.end_frame, n)) for iv in ivs]
    inside = np.zeros(n, bool)
    for s, e in spans:
        inside[s:e] = True
    ok = ~np.isnan(angle)
    by_length = {L: longest(inside, ok, L, count) for L in {e - s for s, e in spans}}  # the stretches depend on the length alone
    plan = [(j, st) for j, (s, e) in enumerate(spans) for st in by_length[e - s]]
    fit = evidence_.track_fit(r)
    if not evidence or fit.get("dictionary_used") is None:
        shared = _shared(spans, ["" for _ in spans])
        return Validation(spans, ["" for _ in spans], [Stretch(j, st, "") for j, st in plan if shared[j] == j], shared=shared)
    # the frames to read: each interval's middle and the valid frame before it (its kind), each
    # stretch with the frames beside it (its evidence's context)
    want = {i for s, e in spans for i in ((s + e) // 2, s - 1 if s > 0 else e) if 0 <= i < n}
    want |= {i for _, (a, b) in plan for i in range(max(0, a - 1), min(n, b + 1))}
    data = r.frame_data(want)
    png = r.attachment(topics.ATTACHMENT_BACKGROUND)
    plate = None if png is None else cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    kinds = []
    for iv, (s, e) in zip(ivs, spans):
        ref = s - 1 if s > 0 else e
        img = lambda i: messages.decode_image(data[i]) if i in data else None  # noqa: E731
        kinds.append(kind_of(iv.kind, img((s + e) // 2), img(ref), plate))
    scene = _Scene(data, fit, vision.make_detector(fit["dictionary_used"]), plate, png, r.frame_times(), r.jpeg_quality())
    shared = _shared(spans, kinds)
    plan = [(j, st) for j, st in plan if shared[j] == j]
    # the stretches of one span together (intervals of one length but of other kinds share their
    # spans: stretches()), so its frames are decoded once for all of them; stretch k keeps seed + k
    out: list = [None] * len(plan)
    decoded: dict[int, np.ndarray] = {}
    for k in sorted(range(len(plan)), key=lambda k: (plan[k][1], k)):
        j, (a, b) = plan[k]
        decoded = {i: f for i, f in decoded.items() if a <= i < b}
        out[k] = _degrade(Stretch(j, (a, b), kinds[j]), scene, angle, valid, seed + k, decoded)
    return Validation(spans, kinds, out, shared=shared)


def _shared(spans: list[tuple[int, int]], kinds: list[str]) -> list[int]:
    """For each interval, the first interval of its length and kind: stretches() depends on the
    length alone, so those intervals have the same stretches, degraded by the same kind."""
    first: dict[tuple[int, str], int] = {}
    return [first.setdefault((e - s, k), j) for j, ((s, e), k) in enumerate(zip(spans, kinds))]


class _Scene(NamedTuple):
    """What degrading a stretch needs of the log: the frames read (frame -> serialized image),
    det track's fit, its detector, the empty-scene plate (decoded, and as the PNG), the frame
    times and the JPEG quality."""

    data: dict
    fit: dict
    detector: object
    plate: np.ndarray | None
    png: bytes | None
    times: np.ndarray
    quality: int


def _degrade(st: Stretch, scene: _Scene, angle: np.ndarray, valid: np.ndarray, seed: int, decoded: dict | None = None) -> Stretch:
    """Stretch st degraded by its kind (inject.effect at the injector's default strength), ArUco's
    readings on the degraded frames in det track's convention, and its evidence. decoded: the
    stretch's frames decoded by an earlier stretch of the same span, filled here (read-only:
    an effect draws on a copy)."""
    data, fit, detector, plate, png, times, quality = scene
    a, b = st.span
    if st.kind == "frozen":  # stale frames hold no evidence, as the real interval's hold none
        st.evidence = evidence_.collect([], [], angle, st.observed(valid), fit, {}, png)
        return st
    decode = _decoder(data, {} if decoded is None else decoded)
    first = decode(a)
    if first is None:
        return st
    al = Alignment.of(fit)
    try:
        fx = inject.effect(inject.InjectConfig(kind=st.kind, start_frame=a, end_frame=b, seed=seed), first.shape[:2], np.random.default_rng(seed), plate, first, al.lens)
    except ValueError:  # out-of-frame without a plate: the nearest kind the log can show
        fx = inject.effect(inject.InjectConfig(kind="occlusion", start_frame=a, end_frame=b, seed=seed), first.shape[:2], np.random.default_rng(seed))
    seen = np.where(st.observed(valid), angle, np.nan)
    line = np.interp(np.arange(len(angle)), np.flatnonzero(~np.isnan(seen)), seen[~np.isnan(seen)])
    raw = np.where(st.observed(valid), angle, np.nan)  # what det track would have read: the valid frames as they are ...
    jpeg = {i: data[i] for i in (a - 1, b) if i in data}
    # each frame decoded, and its degraded version encoded and read, on OpenCV's threads (the
    # cores); the effect itself in frame order, as it draws from its generator frame by frame
    workers = max(1, cv2.getNumThreads())

    def degraded():
        for i, img in ahead_map(lambda i: (i, decode(i)), [i for i in range(a, b) if i in data], workers):
            yield i, fx(img, (i - a + 0.5) / (b - a))

    # the marker on each frame collect() compares: ArUco's on the valid frames beside the
    # stretch and on the degraded frames (read here once, not again by collect)
    corners = np.full((len(angle), 4, 2), np.nan, np.float32)  # as ArUco gives them
    for i in jpeg:
        m = vision.detect(detector, messages.decode_gray(jpeg[i]), fit.get("marker_id_used"))
        corners[i] = np.nan if m is None else m.corners
    # each degraded frame searched round the marker beside the stretch, as det track searches
    # round the frame before (vision.detect); the whole frame too only where the damage may
    # have moved the block (MOVING). A random effect draws only in the box round the block
    # (inject.paper.boxed), which holds every square the readers look in.
    near = next((corners[i] for i in (a - 1, b) if i in jpeg and not np.isnan(corners[i, 0, 0])), None)
    local = near is not None and st.kind not in MOVING and fit.get("marker_id_used") is not None
    if local and hasattr(fx, "box"):
        fx.box = _box(near, first.shape)

    def read(item):
        i, bad = item
        enc = messages.encode_image(int(times[i]), bad, quality)
        gray = messages.decode_gray(enc)  # its luma, as track reads
        m = vision.detect_near(detector, gray, int(fit["marker_id_used"]), near, second=True) if local else vision.detect(detector, gray, fit.get("marker_id_used"), near)
        return i, enc, m
    for i, enc, m in ahead_map(read, degraded(), workers):
        st.jpeg[i] = jpeg[i] = enc
        if m is not None:  # ... and the degraded ones as ArUco reads them
            raw[i] = float(nearest_turn(al.angle(m.angle_deg, m.center), line[i]))
            corners[i] = m.corners
    st.evidence = evidence_.collect([st.span], [st.kind == "noise"], raw, st.observed(valid), fit, jpeg, png, corners, local)
    return st


def _decoder(data: dict, decoded: dict):
    """decode(i): frame i of `data` decoded (None: not there), kept in `decoded` read-only, so
    the stretches of one span decode it once and none draws on it."""

    def decode(i: int) -> np.ndarray | None:
        if i not in decoded:
            img = messages.decode_image(data[i]) if i in data else None
            if img is not None:
                img.flags.writeable = False
            decoded[i] = img
        return decoded[i]

    return decode


def _box(near: np.ndarray, shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) px: the square ArUco searches round the marker `near` (4, 2) and
    BOX_MARGIN px more each way, out to multiples of 16 px (the JPEG's blocks), inside the
    frame (the whole frame where the square is not smaller than it)."""
    H, W = shape[:2]
    sq = vision.region(near, shape)
    if sq is None:
        return 0, 0, W, H
    x0, y0, R = sq
    x0, y0, x1, y1 = x0 - BOX_MARGIN, y0 - BOX_MARGIN, x0 + R + BOX_MARGIN, y0 + R + BOX_MARGIN
    return max(0, x0 // 16 * 16), max(0, y0 // 16 * 16), min(W, -(-x1 // 16) * 16), min(H, -(-y1 // 16) * 16)


def observations(st: Stretch, series: np.ndarray, observed: np.ndarray, var: np.ndarray | None, valid: np.ndarray):
    """(series, observed, var) of the log with stretch st hidden and its evidence in: what a
    method fits to fill it (every other observation as for the real intervals)."""
    a, b = st.span
    s, o = series.copy(), observed.copy()
    v = np.zeros(len(s)) if var is None else var.copy()
    o[a:b] = False
    ev = st.evidence
    if ev is not None:
        acc = ev.accepted[a:b]
        o[a:b] = acc
        s[a:b] = np.where(acc, ev.angle[a:b], s[a:b])
        v[a:b] = np.where(acc, np.nan_to_num(ev.variance[a:b]), 0.0)
    return s, o, (v if var is not None or ev is not None else None)
