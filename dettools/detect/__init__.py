"""Stage 3, detect: Frame-Difference Detection (FDD), the DET paper's Algorithm 1, and the
choices it leaves open (docs/fdd.md).

Paper symbols: B border width of the edge mask M, T grey-level threshold, P pixel-count
threshold, D the count of mask pixels differing from the baseline by more than T, k the number
of consecutive frames without the region of interest (the ArUco marker) that makes an anomaly,
(S, E) an anomalous interval, Clip_A the frames before S and Clip_B the frames from E on.

    config.py    FddConfig (B, T, P, k, ...), the presets
    strips.py    M as four strips; a frame's blurred strips, local extremes, impulses, own block
    baseline.py  D between two frames; the first-frame and running baselines (the onset rule)
    flags.py     the two-way merge, the missing-marker, frozen-frame and dropped-frame rules, intervals [S, E), their reasons
    quality.py   the image-quality rules (not in the paper): glare, blur, grain, smoothed, shake
    score.py     the passes over the frames (forwards, backwards)
    here         run(): the log pass

Writes /fdd/intervals (dettools.Interval, kind = the reason), /fdd/score (per frame D, impulse
count, ROI found, anomalous: plottable), /fdd/annotations (the edge mask and the marker
outline, drawn by Foxglove on the camera image) and, where it decoded the full frames,
/camera/image/marker (dettools.Marker: the marker its scan read on each frame, which det track
reuses instead of decoding every frame again). By default FDD reads the frames decoded at half
their side (decode_scale 2; the full frame under 720 px: decode_scale()): its differences, the
marker's presence and the image statistics do not need the full frame, and the tracker, which
does, reads the marker itself (docs/fdd.md, "The reduced decode").
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from dettools import topics, vision
from dettools.detect import quality
from dettools.detect.config import DEFAULT, PAPER, PRESETS, FddConfig, with_options
from dettools.detect.flags import REASONS, Flags, anomalous_runs, frozen_frames, gaps, intervals, roi_lost, to_intervals, two_way
from dettools.detect.score import Kept, Progress, Scorer, Scores
from dettools.detect.strips import band_strips, edge_mask
from dettools.errors import LogError
from dettools.log import messages, spans
from dettools.log.ahead import ahead
from dettools.log.passes import Pass
from dettools.log.reader import LogReader
from dettools.log.writer import LogWriter

__all__ = ["DEFAULT", "PAPER", "PRESETS", "REASONS", "FddConfig", "Scores", "band_strips", "decode_scale_for", "edge_mask", "intervals",
           "roi_lost", "run", "score", "two_way", "with_options"]

RED, GREEN, YELLOW = (1.0, 0.2, 0.2, 1.0), (0.2, 1.0, 0.3, 1.0), (1.0, 1.0, 0.3, 0.6)  # RGBA


# the reduced decode only where the decoded frame's short side keeps at least this many pixels:
# below it ArUco loses a marker the full frame shows (a 240 px frame at half size loses it on 8%
# of the frames), which the missing-marker rule would read as an anomaly
MIN_DECODED_SIDE = 360


def decode_scale(r: LogReader, cfg: FddConfig) -> int:
    """The scale FDD decodes cfg.image_topic's frames at (decode_scale_for their short side)."""
    return decode_scale_for(min(r.sample_frames(cfg.image_topic, count=1)[0].shape[:2]), cfg.decode_scale)


def decode_scale_for(side: int, scale: int) -> int:
    """`scale`, halved until a frame of short side `side` px decoded at it keeps at least
    MIN_DECODED_SIDE px (or it is 1)."""
    s = scale
    while s > 1 and side / s < MIN_DECODED_SIDE:
        s //= 2
    return s


def score(r: LogReader, cfg: FddConfig, dictionary: str, marker_id: int | None, progress: Progress = None,
          jobs: int = 1, ray: str | None = None) -> tuple[Scorer, Scores, np.ndarray]:
    """FDD over the frames of cfg.image_topic, following the marker (dictionary, marker_id), each
    decoded at decode_scale(); and the frames' times (ns). With the running baseline the frames
    are read again backwards in time, decoding only the few that pass compares anew
    (Scorer.backward). jobs > 1: the forward pass over time spans of the log on that many
    processes (or Ray tasks, with ray: dettools.log.spans; the same scores), the backward one here."""
    scale = decode_scale(r, cfg)
    reference = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in r.sample_frames(cfg.image_topic, scale=scale)]
    scorer = Scorer(cfg, reference[0].shape[:2], scale=scale)
    if cfg.impulse_level:  # the log's own impulse level, from a few frames over its start
        scorer.imp_ref = float(np.median([scorer.impulses(g) for g in reference]))
    n = r.count(cfg.image_topic)
    plan = spans.plan(r, cfg.image_topic, jobs if cfg.baseline == "running" else 1)  # the first frame's baseline: one pass
    if len(plan) == 1:
        sc = _forward(r, scorer, dictionary, marker_id, progress)[0]
        times = r.frame_times(cfg.image_topic)  # read by the forward pass
    else:
        total = 2 * n if cfg.baseline == "running" else n
        scorer.kept_share = len(plan)  # the workers' kept strips together within the one pass's budget
        part = spans.run(_forward_span, (str(r.path.absolute()), scorer, dictionary, marker_id), plan, jobs, progress, total, ray)
        if len(part) != n:
            raise LogError(r.path, f"{cfg.image_topic} has {len(part)} frames in its messages against {n} in its summary")
        scorer.kept, scorer.kept_share = Kept.of(part.rows.pop("kept")), 1
        sc, times = Scores.of_rows(part.rows), part.times
    if cfg.baseline == "running":
        scorer.backward(((i, m.data) for i, m in r.frame_messages(cfg.image_topic, reverse=True)), sc, progress)
    return scorer, sc, times


def _forward(r: LogReader, scorer: Scorer, dictionary: str, marker_id: int | None, progress: Progress = None,
             span: spans.Span | None = None) -> tuple[Scores, list, list[int]]:
    """Scorer.forward over the frames of r, or of a span of them (then also the pass's state
    after each frame and the frames' times: a spans.Part's). The frames are read, decoded and
    their marker found in a thread of its own, a few frames ahead of the comparison; on the full
    frames ArUco reads each frame's luma, as det track does: their markers are kept."""
    topic, states, times = scorer.cfg.image_topic, None if span is None else [], []
    frames = r.frames(topic, scale=scorer.scale) if span is None else r.frames(topic, scale=scorer.scale, start_ns=span.read_from, end_ns=span.end_ns)

    def timed(frames):
        for i, m, img in frames:
            times.append(m.log_time)
            yield i, m, img

    scanned = ahead(vision.scan(timed(frames), vision.make_detector(dictionary), marker_id, luma=scorer.scale == 1))
    return scorer.forward(scanned, r.count(topic), progress, states), states, times


def _forward_span(k: int, path: str, scorer: Scorer, dictionary: str, marker_id: int | None, span: spans.Span) -> tuple[int, spans.Part]:
    """A worker's share of score(): the forward pass over one span (k: its number, given back)."""
    with LogReader(path) as r:
        sc, states, times = _forward(r, scorer, dictionary, marker_id, span=span)
    return k, spans.Part(np.array(times, np.int64), {**sc.rows(), "kept": scorer.kept.per_frame(len(times))}, states)


def _write(w: LogWriter, r: LogReader, scorer: Scorer, sc: Scores, anomalous: np.ndarray) -> None:
    """Copy the log forward with /fdd/score and /fdd/annotations beside each frame: M's inner
    edge (red on anomalous frames, else yellow) and the marker outline (green); and, where the
    scan read the full frames, its markers (<topic>/marker), which later passes reuse
    (vision.scan_messages); a reduced decode's corners are not as precise as the tracker's."""
    (h, w_), B, s = scorer.shape, scorer.geo.border, scorer.scale
    marker_topic = topics.marker(scorer.cfg.image_topic) if s == 1 else None
    # M's inner edge on the frame as decoded, in the full frame's pixels
    inner = np.array([[B, B], [w_ - B, B], [w_ - B, h - B], [B, h - B]], float) * s

    def on_frame(i, msg):
        t = msg.log_time
        if marker_topic:
            w.write(marker_topic, topics.SCHEMA_MARKER, messages.marker(t, i, sc.corners[i], msg.data), t, sequence=i)
        w.write(topics.FDD_SCORE, topics.SCHEMA_FDD_SCORE, messages.fdd_score(t, i, sc.d[i], sc.impulses[i], sc.roi[i], anomalous[i]), t, sequence=i)
        loops = [(inner, RED if anomalous[i] else YELLOW, 2.0)]
        if sc.roi[i]:
            loops.append((sc.corners[i], GREEN, 3.0))
        w.write(topics.FDD_ANNOTATIONS, topics.SCHEMA_ANNOTATIONS, messages.annotations(t, loops), t, sequence=i)

    w.copy_forward(r, on_frame, frame_topic=scorer.cfg.image_topic)


def run(src: str | Path, dest: str | Path, cfg: FddConfig, *, force: bool = False, progress: Progress = None,
        jobs: int = 1, ray: str | None = None) -> list[messages.Interval]:
    """Write `dest`: `src` plus /fdd/score, /fdd/annotations and /fdd/intervals. Returns the
    intervals found. progress(done, total) after each frame of each pass. jobs (ray): processes
    (Ray tasks) for the forward pass (score()); the same log whatever the number."""
    with Pass(src, dest, "det detect", reads={cfg.image_topic: topics.SCHEMA_IMAGE},
              adds={topics.FDD_INTERVALS: "detect on the log it came from"}, force=force) as p:
        r = p.reader
        dictionary, marker_id = vision.identify(r, cfg.image_topic, cfg.dictionary, cfg.marker_id, decode_scale(r, cfg))
        scorer, sc, times = score(r, cfg, dictionary, marker_id, progress, jobs, ray)
        # 1. a frame is anomalous for impulse noise, D > P or k frames without the ROI (lines 11-12),
        #    or (not in the paper) for being the frame before it again: frozen
        # 2. the anomalous runs [S, E), and 3. the intervals with their Clip_A / Clip_B (lines 15-17)
        #    or (not in the paper) for a change of the picture itself: glare, blur, grain, smoothed, shake
        base = Flags(sc.noise, sc.edge, roi_lost(sc.roi, cfg.k, cfg.backfill), frozen_frames(sc.change, cfg.frozen_diff, sc.roi))
        qual = quality.flags(sc.hf, sc.sigma, sc.sat, sc.shift, cfg, quality.shake_limit(cfg), known=base.any())
        flags = base._replace(quality=qual)
        runs = anomalous_runs(flags, cfg.merge_gap, cfg.min_frames)
        anomalous = np.zeros(len(times), bool)
        for s, e in runs:
            anomalous[s:e] = True
        found = to_intervals(runs, times, LogReader.frame_period_ns(times), flags, sc.d, sc.roi)
        # 4. (not in the paper) the frames the log does not have: gaps in its frame times
        found = sorted(found + gaps(times, cfg.gap_ratio), key=lambda iv: (iv.start_ns, iv.end_ns))
        params = {**asdict(cfg), "decode_scale_used": scorer.scale, "dictionary_used": dictionary, "marker_id_used": marker_id, "detector": vision.DETECTOR}
        with p.writer(params) as w:
            w.declare(topics.FDD_INTERVALS, topics.SCHEMA_INTERVAL)
            _write(w, r, scorer, sc, anomalous)
            for iv in found:
                w.write_interval(topics.FDD_INTERVALS, iv)
    return found
