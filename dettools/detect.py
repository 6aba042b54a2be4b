"""Stage 3, detect: Frame-Difference Detection (FDD), the DET paper's Algorithm 1, and the
choices it leaves open (docs/fdd.md).

Paper symbols: B border width of the edge mask M, T grey-level threshold, P pixel-count
threshold, D the count of mask pixels differing from the baseline by more than T, k the number
of consecutive frames without the region of interest (the ArUco marker) that makes an anomaly,
(S, E) an anomalous interval, Clip_A the frames before S and Clip_B the frames from E on.

Writes /fdd/intervals (dettools.Interval, kind = the reason), /fdd/score (per frame D, impulse
count, ROI found, anomalous: plottable) and /fdd/annotations (the edge mask and the marker
outline, drawn by Foxglove on the camera image).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from dettools import topics, vision
from dettools.errors import InputError, check
from dettools.log import messages
from dettools.log.reader import LogReader
from dettools.log.writer import LogWriter, provenance

REASONS = ("impulse-noise", "edge-intrusion", "roi-lost")  # reported in this order of precedence


@dataclass(frozen=True)
class FddConfig:
    """Sizes are in pixels of a 720 x 720 frame (the paper's) and scale with the frame: B with
    its side, P and impulse_pixels with its area."""

    border: int = 50  # B
    threshold: int = 10  # T, grey levels (paper: 100)
    pixels: int = 1000  # P
    k: int = 3  # consecutive frames without the marker
    blur_sigma: float = 1.5  # Gaussian blur before differencing (the paper gives no size)
    color: bool = True  # difference in colour (any channel); the paper differences grey levels
    baseline: str = "running"  # "first" (the paper's first frame) or "running" (see docs/fdd.md)
    tolerance_px: float = 8.0  # a change explained by a shift of at most this many pixels is no change
    backfill: bool = True  # a run of k missing-marker frames is anomalous from its first frame
    impulse_level: int = 0  # grey levels a pixel must stand out of its 3x3 median; 0 = off
    impulse_pixels: int = 1000
    merge_gap: int = 2  # valid frames between two runs at most this many: one interval
    min_frames: int = 3  # shorter intervals are dropped (a one- or two-frame blip at an edge)
    edge_run_max: int = 60  # frames: longest anomaly at the log's very start or end we accept
    onset_ratio: float = 3.0  # an abrupt change exceeds P + this many times the recent frame-to-frame D
    own_block: float = 2.0  # mask pixels within this many marker sides of the marker are not counted (0 = off)
    dictionary: str | None = None  # None: autodetect
    marker_id: int | None = None  # None: the one seen most often

    def __post_init__(self):
        check(1 <= self.border <= 360, "border", "in [1, 360] pixels (of a 720-pixel frame)", self.border)
        check(0 <= self.threshold <= 255, "threshold", "in [0, 255] grey levels", self.threshold)
        check(self.pixels >= 0, "pixels", ">= 0", self.pixels)
        check(self.k >= 1, "k", ">= 1 frames", self.k)
        check(self.blur_sigma >= 0, "blur_sigma", ">= 0", self.blur_sigma)
        check(self.baseline in ("first", "running"), "baseline", "'first' or 'running'", self.baseline)
        check(0 <= self.tolerance_px <= 50, "tolerance_px", "in [0, 50] pixels", self.tolerance_px)
        check(0 <= self.impulse_level <= 255, "impulse_level", "in [0, 255] (0 = off)", self.impulse_level)
        check(self.merge_gap >= 0, "merge_gap", ">= 0 frames", self.merge_gap)
        check(self.min_frames >= 1, "min_frames", ">= 1 frames", self.min_frames)
        check(self.edge_run_max >= 0, "edge_run_max", ">= 0 frames", self.edge_run_max)
        check(self.onset_ratio >= 0, "onset_ratio", ">= 0", self.onset_ratio)
        check(0 <= self.own_block <= 10, "own_block", "in [0, 10] marker sides (0 = off)", self.own_block)
        if self.dictionary is not None:
            try:
                vision.dictionary(self.dictionary)
            except ValueError:
                check(False, "dictionary", "an OpenCV ArUco dictionary name such as DICT_4X4_50", self.dictionary)


# The paper's values and reading: first-frame baseline, T = 100, the k-th missing frame flagged.
PAPER = FddConfig(border=50, threshold=100, pixels=1000, k=3, baseline="first", backfill=False, impulse_level=0, merge_gap=0, min_frames=1, tolerance_px=0, color=False, own_block=0)
DEFAULT = FddConfig(impulse_level=60)
PRESETS = {"default": DEFAULT, "paper": PAPER}


def edge_mask(h: int, w: int, border: int) -> np.ndarray:
    """M: True within `border` pixels of the frame's edge. (H, W) bool."""
    m = np.ones((h, w), bool)
    m[border : h - border, border : w - border] = False
    return m


def band_strips(h: int, w: int, B: int, pad: int) -> list[tuple[tuple[slice, slice], tuple[slice, slice]]]:
    """The edge mask M as four strips: (padded region of the frame, M's part inside it). The
    padding lets the blur and the shift tolerance see past the strip without the full frame."""
    out = []
    for y0, y1, x0, x1 in ((0, B, 0, w), (h - B, h, 0, w), (B, h - B, 0, B), (B, h - B, w - B, w)):
        if y1 <= y0 or x1 <= x0:
            continue
        py0, py1, px0, px1 = max(0, y0 - pad), min(h, y1 + pad), max(0, x0 - pad), min(w, x1 + pad)
        out.append(((slice(py0, py1), slice(px0, px1)), (slice(y0 - py0, y1 - py0), slice(x0 - px0, x1 - px0))))
    return out


@dataclass
class Scores:
    """Per-frame FDD results, arrays of length n (frames)."""

    d: np.ndarray  # int, the paper's D (the forward pass's)
    d_back: np.ndarray  # int, D of the backward pass (running baseline only; else zeros)
    impulses: np.ndarray  # int, impulse pixels above the log's own level
    roi: np.ndarray  # bool, marker found
    corners: np.ndarray  # (n, 4, 2) float, NaN where not found
    flag_edge: np.ndarray
    flag_noise: np.ndarray
    border_px: int  # B at this frame size
    dictionary: str | None
    marker_id: int | None


class _Pass:
    """Algorithm 1's frame difference over the frames in one direction of time.

    baseline "first" (the paper): D is the difference from the first frame.
    baseline "running" (ours, docs/fdd.md): an anomaly starts with an abrupt change, so a run
    opens when a frame differs from the one before it by more than P pixels, and stays open
    while frames differ from the last frame before the change (frozen: an anomaly never becomes
    the reference); smooth change (light drift, the operator's own arm near the edge) opens
    nothing. A pixel differs only if no reference pixel within `tolerance_px` is within T of
    it and no frame pixel within `tolerance_px` is within T of the reference pixel, so a hand
    that moved a few pixels does not count, an object that was not there does."""

    def __init__(self, cfg: FddConfig, inner: list, P: float, tol: int):
        self.cfg, self.inner, self.P = cfg, inner, P
        # a square window: OpenCV dilates with a rectangle in separable passes, 10x faster than a disc
        self.kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * tol + 1, 2 * tol + 1)) if tol > 0 else None
        # onsets only: twice the tolerance (see __call__)
        self.wide = cv2.getStructuringElement(cv2.MORPH_RECT, (4 * tol + 1, 4 * tol + 1)) if tol > 0 else None
        self.tol = tol
        self.first = self.prev = self.ref = None
        self.recent: list[int] = []  # frame-to-frame D of the last few frames outside runs

    def extend(self, g: list[np.ndarray], keep: tuple) -> tuple[list[tuple], tuple | None]:
        """Each strip with its local max and min over the tolerance window, computed once per
        frame, and the mask of its pixels away from the marker: ([(strip, max, min, keep)],
        (marker centre, side) or None). keep: (per-strip masks or None, (centre, side) or
        None), from score()."""
        masks, own = keep
        if self.kernel is None:
            return [(a, a, a, k) for a, k in zip(g, masks)], own
        return [(a, cv2.dilate(a, self.kernel), cv2.erode(a, self.kernel), k) for a, k in zip(g, masks)], own

    def jumped(self, g: tuple, prev: tuple) -> bool:
        """The marker moved by more than the tolerance since the previous frame, or is not seen
        in one of them: the wider shift then excuses nothing (the out-of-frame anomaly moves
        the hand and block out in steps of 15 px and more; a hand turning the block moves its
        centre a few pixels)."""
        a, b = g[1], prev[1]
        return a is None or b is None or float(np.linalg.norm(a[0] - b[0])) > self.tol

    def widen(self, g: tuple) -> tuple:
        """g (from extend) with the local max and min over twice the tolerance."""
        strips, own = g
        return [(a, cv2.dilate(a, self.wide), cv2.erode(a, self.wide), k) for a, _, _, k in strips], own

    def diff(self, g: tuple, base: tuple) -> int:
        """The paper's D: mask pixels of g differing from base by more than T (lines 6-9).
        g, base: from extend(): the blurred strips of the edge mask, each with the mask of
        pixels that count (False near the marker: its own block), and the marker."""
        T = self.cfg.threshold
        total = 0
        (g, own_g), (base, own_b) = g, base
        # the block is the operator's own only while it moves as a hand moves it: a marker
        # that jumped (the out-of-frame anomaly moves it a quarter of the way out in one frame)
        # does not excuse the change around it
        own = own_g is not None and own_b is not None and np.linalg.norm(own_g[0] - own_b[0]) <= 0.25 * own_g[1]
        for (a, hi_a, lo_a, keep_a), (b, hi_b, lo_b, keep_b), inner in zip(g, base, self.inner):
            if self.kernel is None:
                out = np.abs(a - b) > T
            else:
                # both ways: a flat object over a textured table is inside the table's local
                # range, but the table is not inside the object's
                out = (a > hi_b + T) | (a < lo_b - T) | (b > hi_a + T) | (b < lo_a - T)
            out = out[inner]
            if out.ndim == 3:  # colour: a pixel differs if any channel does
                out = out.any(axis=2)
            if own and keep_a is not None:
                out &= keep_a
            if own and keep_b is not None:
                out &= keep_b
            total += int(np.count_nonzero(out))
        return total

    def __call__(self, g: list[np.ndarray], noisy: bool, keep: tuple) -> tuple[int, bool]:
        """(D, flagged) for the next frame's blurred edge strips g; keep: as in extend()."""
        g = self.extend(g, keep)
        if self.cfg.baseline == "first":
            if self.first is None:
                self.first = g  # lines 1-2: the first frame is the baseline
            d = self.diff(g, self.first)
            return d, d > self.P
        if noisy:  # salt-and-pepper frames are flagged on their own; never a reference
            return 0, False
        if self.prev is None:
            self.prev = g
            return 0, False
        if self.ref is None:
            d = self.diff(g, self.prev)
            # abrupt: P pixels more than onset_ratio times what the scene was already changing
            # from frame to frame (an arm moving near the edge changes hundreds of pixels a
            # frame, and its change grows smoothly; in a still scene this is D > P). The mean,
            # not the median: a sleeve's edge crossing the shift tolerance gives D of 0, 500,
            # 0, 1000, 0, whose median is 0
            level = self.P + self.cfg.onset_ratio * np.mean(self.recent or [0])
            # and not a shift of up to twice the tolerance either: below the tolerance D is 0,
            # so an arm that speeds up past it (a forearm swinging with a fast turn of the
            # block) jumps from 0 to a thousand pixels in one frame; an object that was not
            # there, or light that changed, is not explained by any shift
            if d > level and (self.wide is None or self.jumped(g, self.prev) or self.diff(self.widen(g), self.widen(self.prev)) > level):
                self.ref = self.prev  # an abrupt change: compare with the frame before it
            self.recent = (self.recent + [d])[-5:]
        else:
            d = self.diff(g, self.ref)
            if d <= self.P:
                self.ref = None  # back to what it was: the run is over
        self.prev = g
        return d, self.ref is not None


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    return intervals(flags, 0)


def score(r: LogReader, topic: str, n: int, shape: tuple[int, int], cfg: FddConfig, reference: list[np.ndarray], progress=None) -> Scores:
    """Run FDD over the frames of `topic`. `reference`: a few frames spread over the start of
    the log, for the marker dictionary and the log's own impulse level.

    With the running baseline, the frame difference runs twice, forwards and backwards in time,
    and an edge flag needs both (docs/fdd.md): each pass sees the anomaly begin abruptly on its
    own side, S going forwards and E going backwards, and each may stay open past the other end
    (the scene has moved on since the reference frame); the intersection is [S, E)."""
    h, w = shape
    s = min(h, w) / 720.0
    B = max(1, int(round(cfg.border * s)))
    P = cfg.pixels * s * s
    P_imp = cfg.impulse_pixels * s * s
    tol = int(round(cfg.tolerance_px * s))
    strips = band_strips(h, w, B, tol + int(np.ceil(3 * cfg.blur_sigma)) + 1)
    inner = [i for _, i in strips]

    def blur(img):
        """Blurred float32 strips of the edge region (Algorithm 1 blurs the whole frame; only
        the strips are ever compared)."""
        out = []
        for outer, _ in strips:
            g = img[outer].astype(np.float32)
            out.append(cv2.GaussianBlur(g, (0, 0), cfg.blur_sigma) if cfg.blur_sigma > 0 else g)
        return out

    def impulses(gray):
        n = 0
        for outer, inner in strips:  # the edge strips only, padded for the 3x3 median
            g = gray[outer]
            n += int(np.count_nonzero((cv2.absdiff(g, cv2.medianBlur(g, 3)) > cfg.impulse_level)[inner]))
        return n

    # the strips' pixel coordinates, for the own-block disc
    grids = []
    for outer, inr in strips:
        ys = np.arange(outer[0].start, outer[0].stop)[inr[0]]
        xs = np.arange(outer[1].start, outer[1].stop)[inr[1]]
        grids.append((ys[:, None].astype(np.float32), xs[None, :].astype(np.float32)))

    def keep(c: np.ndarray) -> tuple[list, tuple | None]:
        """(per strip: False within own_block marker sides of the marker, or None; (centre,
        side) of the marker or None). c: its corners (4, 2), NaN if not found. The operator's
        own block turning in the edge strip is not an intrusion."""
        if not cfg.own_block or np.isnan(c[0, 0]):
            return [None] * len(strips), None
        centre = c.mean(axis=0)
        side = float(vision.side(c))
        r = cfg.own_block * side
        out = []
        for ys, xs in grids:
            if ys.size == 0 or xs.size == 0 or centre[1] + r < ys[0, 0] or centre[1] - r > ys[-1, 0] or centre[0] + r < xs[0, 0] or centre[0] - r > xs[0, -1]:
                out.append(None)  # the disc misses this strip
            else:
                out.append((ys - centre[1]) ** 2 + (xs - centre[0]) ** 2 > r * r)
        return out, (centre, side)

    ref_gray = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in reference]
    if cfg.dictionary is None:
        found = vision.autodetect(ref_gray)
        dictionary, marker_id = found if found else (vision.AUTODETECT[0], None)
        marker_id = cfg.marker_id if cfg.marker_id is not None else marker_id
    else:
        dictionary, marker_id = cfg.dictionary, cfg.marker_id
    detector = vision.make_detector(dictionary)
    # the log's own impulse level (sharp edges, JPEG): salt-and-pepper is counted above it
    imp_ref = float(np.median([impulses(g) for g in ref_gray])) if cfg.impulse_level else 0.0

    d = np.zeros(n, np.int64)
    d_back = np.zeros(n, np.int64)
    imp = np.zeros(n, np.int64)
    roi = np.zeros(n, bool)
    corners = np.full((n, 4, 2), np.nan, np.float32)
    two_way = cfg.baseline == "running"
    total = 2 * n if two_way else n
    fwd = _Pass(cfg, inner, P, tol)
    fe = np.zeros(n, bool)
    fb = np.zeros(n, bool)
    for i, _, img in r.frames(topic):
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if cfg.impulse_level:
            imp[i] = max(0, impulses(gray) - int(imp_ref))
        m = vision.detect(detector, gray, marker_id)  # line 10
        if m is not None:
            roi[i] = True
            corners[i] = m.corners
        d[i], fe[i] = fwd(blur(img if cfg.color else gray), imp[i] > P_imp if cfg.impulse_level else False, keep(corners[i]))
        if progress:
            progress(i + 1, total)
    fn = (imp > P_imp) if cfg.impulse_level else np.zeros(n, bool)
    if two_way:
        back = _Pass(cfg, inner, P, tol)
        for j, (i, _, img) in enumerate(r.frames(topic, reverse=True)):
            d_back[i], fb[i] = back(blur(img if cfg.color else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)), bool(fn[i]), keep(corners[i]))
            if progress:
                progress(n + j + 1, total)
        both = fe & fb
        # an anomaly at the very start has no abrupt start in forward time (and one at the very
        # end none in backward time): one pass sees it, as a run reaching the log's edge. Keep
        # such a run when it is short and the marker is lost in it; otherwise it is the other
        # side of a single abrupt change, which one pass alone cannot place.
        for a, b in _runs(fb & ~fe):
            if a == 0 and b <= cfg.edge_run_max and not roi[a:b].all():
                both[a:b] = True
        for a, b in _runs(fe & ~fb):
            if b == n and n - a <= cfg.edge_run_max and not roi[a:b].all():
                both[a:b] = True
        fe = both
    return Scores(d, d_back, imp, roi, corners, fe, fn, B, dictionary, marker_id)


def roi_lost(roi: np.ndarray, k: int, backfill: bool) -> np.ndarray:
    """Frames flagged for a missing marker: runs of at least k frames without it, from the
    run's first frame (backfill) or, as Algorithm 1 reads, from its k-th."""
    out = np.zeros(len(roi), bool)
    run = 0
    for i, ok in enumerate(roi):
        run = 0 if ok else run + 1
        if run >= k:
            out[i - (run - 1 if backfill else 0) : i + 1] = True
    return out


def intervals(flags: np.ndarray, merge_gap: int) -> list[tuple[int, int]]:
    """Half-open runs [S, E) of True in `flags`, merging runs separated by <= merge_gap frames."""
    runs = []
    i, n = 0, len(flags)
    while i < n:
        if flags[i]:
            j = i
            while j < n and flags[j]:
                j += 1
            if runs and i - runs[-1][1] <= merge_gap:
                runs[-1] = (runs[-1][0], j)
            else:
                runs.append((i, j))
            i = j
        else:
            i += 1
    return runs


def _reason(sc: Scores, lost: np.ndarray, s: int, e: int) -> str:
    """What flagged the interval first: impulse noise, edge intrusion, or the marker lost."""
    for i in range(s, e):
        for name, flag in zip(REASONS, (sc.flag_noise, sc.flag_edge, lost)):
            if flag[i]:
                return name
    return REASONS[2]


def detect(log: str | Path, cfg: FddConfig, out: str | Path, force: bool = False, image_topic: str = topics.CAMERA_IMAGE, progress=None) -> list[messages.Interval]:
    """Write `out`: `log` plus the FDD channels. Returns the intervals found."""
    with LogReader(log) as r:
        r.require(image_topic, topics.SCHEMA_IMAGE)
        if topics.FDD_INTERVALS in r.channels():
            raise InputError(log, f"already has {topics.FDD_INTERVALS}; detect on the log it came from")
        times = r.frame_times(image_topic)
        n = len(times)
        ref = r.sample_frames(image_topic)
        shape = ref[0].shape[:2]
        sc = score(r, image_topic, n, shape, cfg, ref, progress)
        lost = roi_lost(sc.roi, cfg.k, cfg.backfill)
        flags = sc.flag_edge | sc.flag_noise | lost
        runs = [(a, b) for a, b in intervals(flags, cfg.merge_gap) if b - a >= cfg.min_frames]
        anomalous = np.zeros(n, bool)
        for s, e in runs:
            anomalous[s:e] = True
        period = int(np.median(np.diff(times))) if n > 1 else 33_333_333
        found = [
            messages.Interval(s, e, int(times[s]), int(times[e]) if e < n else int(times[-1]) + period, _reason(sc, lost, s, e),
                              {"d_max": int(sc.d[s:e].max()), "roi_lost_frames": int(np.count_nonzero(~sc.roi[s:e])),
                               "clip_a": s > 0, "clip_b": e < n})
            for s, e in runs
        ]
        params = {**asdict(cfg), "image_topic": image_topic, "dictionary_used": sc.dictionary, "marker_id_used": sc.marker_id}
        prov = provenance("det detect", params, [log])
        h, w = shape
        B = sc.border_px
        inner = np.array([[B, B], [w - B, B], [w - B, h - B], [B, h - B]], float)
        with LogWriter(out, force=force, provenance=prov, inputs=[log], expected_bytes=Path(log).stat().st_size) as w_:
            w_.declare(topics.FDD_INTERVALS, topics.SCHEMA_INTERVAL)
            red, green, yellow = (1.0, 0.2, 0.2, 1.0), (0.2, 1.0, 0.3, 1.0), (1.0, 1.0, 0.3, 0.6)

            def on_frame(i, msg):
                t = msg.log_time
                w_.write(topics.FDD_SCORE, topics.SCHEMA_FDD_SCORE, messages.fdd_score(t, i, sc.d[i], sc.impulses[i], sc.roi[i], anomalous[i]), t, sequence=i)
                loops = [(inner, red if anomalous[i] else yellow, 2.0)]
                if sc.roi[i]:
                    loops.append((sc.corners[i], green, 3.0))
                w_.write(topics.FDD_ANNOTATIONS, topics.SCHEMA_ANNOTATIONS, messages.annotations(t, loops), t, sequence=i)

            w_.copy_forward(r, on_frame, frame_topic=image_topic)
            for iv in found:
                w_.write_interval(topics.FDD_INTERVALS, iv)
            w_.add_pass(prov)
    return found


def with_options(preset: str, **overrides) -> FddConfig:
    """A preset with the options a user gave (None = keep the preset's)."""
    base = PRESETS[preset]
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})
