"""FDD frame by frame, as the frames arrive (`det live`): each frame decided when it comes, by
the rules that need no later frame (docs/live.md has the table).

Online, as offline (score.Scorer.forward, the same code per frame):
- impulse noise: the frame's impulse count over the level of the first WARMUP frames;
- edge intrusion: D > P against the running baseline, the forward pass only; a run opens at its
  onset and closes when the frames match the pre-anomaly reference again;
- the missing marker (k): a run of k frames without it; the interval starts at the run's first
  frame (backfill), though the frames before the k-th were decided valid-without-a-marker as
  they came (they have no tracked angle either way);
- frozen: the mean grey change from the frame before under frozen_diff, the marker found;
- image quality (glare, blur, grain, smoothed, shake): each statistic against the median of the
  last `quality_frames` frames decided clean (a trailing reference, where offline centres it).

Offline only: the backward pass (an anomaly's edge run merged two ways), the centred quality
reference, and min_frames applied before a frame is decided (a run shorter than min_frames is
anomalous while it lasts, and not written as an interval when it closes).

An interval closes when merge_gap + 1 frames in a row are clean: /live/fdd/intervals is written
then, with the offline schema and reasons.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from dettools.detect import quality
from dettools.detect.config import FddConfig
from dettools.detect.flags import REASONS
from dettools.detect.score import Scorer
from dettools.log import messages

WARMUP = 5  # frames whose median impulse count is the session's own level (offline: a few frames over the log's start)


@dataclass
class Decision:
    """What FDD decided about frame i: D, the impulse count, whether the marker was found and
    its corners (4, 2) px of the full frame, whether the frame is anomalous and why (the first
    rule in REASONS' order, "" when clean), and the interval this frame closed (or None)."""

    i: int
    d: int
    impulses: int
    roi: bool
    corners: np.ndarray
    anomalous: bool
    reason: str
    closed: messages.Interval | None = None


class OnlineFdd:
    """FDD over frames given one at a time: call with each frame's index, time (ns), BGR and
    grey images at 1/scale of the frame's side (shape), and the marker's corners (4, 2) in
    the full frame's pixels (None: not found)."""

    def __init__(self, cfg: FddConfig, shape: tuple[int, int], scale: int = 1):
        self.cfg, self.scale = cfg, scale
        self.scorer = Scorer(cfg, shape, 0.0, scale)
        self.base = self.scorer.baseline()
        self.shift = quality.Shift()
        self.limit = quality.shake_limit(cfg)
        self.warm: list[int] = []
        self.prev = None  # the frame before on every 4th pixel of every 4th row of the full frame
        self.lost = 0  # frames in a row without the marker
        self.refs = {k: deque(maxlen=max(1, cfg.quality_frames)) for k in ("hf", "sigma", "sat")}
        self.run: list | None = None  # the open run: [S, last anomalous frame, reasons seen, D max, frames without marker, times]
        self.clean = 0  # clean frames since the open run's last anomalous one
        self.times: dict[int, int] = {}  # the last frames' times (ns), for a run that starts k frames back

    def __call__(self, i: int, t_ns: int, img: np.ndarray, gray: np.ndarray, corners: np.ndarray | None) -> Decision:
        cfg, sc = self.cfg, self.scorer
        step = max(1, 4 // self.scale)
        small = gray[::step, ::step].astype(np.int16)
        change = float(np.abs(small - self.prev).mean()) if self.prev is not None and self.prev.shape == small.shape else np.nan
        self.prev = small
        q = quality.working(gray)
        hf, sigma, sat = quality.stats(q, gray, max(1, 2 // self.scale))
        shift = self.shift(q)
        raw = sc.impulses(gray) if cfg.impulse_level else 0
        if len(self.warm) < WARMUP:
            self.warm.append(raw)
            sc.imp_ref = float(np.median(self.warm))
        imp = max(0, raw - int(sc.imp_ref)) if cfg.impulse_level else 0
        roi = corners is not None
        corners = np.full((4, 2), np.nan, np.float32) if corners is None else np.asarray(corners, np.float32)
        noise = bool(cfg.impulse_level) and len(self.warm) >= WARMUP and imp > sc.geo.impulse_pixels
        d, edge = self.base(sc.view(sc.cut(img, gray), corners), noise)
        self.lost = 0 if roi else self.lost + 1
        flags = {"impulse-noise": noise, "edge-intrusion": bool(edge), "roi-lost": self.lost >= cfg.k,
                 "frozen": cfg.frozen_diff > 0 and roi and change < cfg.frozen_diff, **self._quality(hf, sigma, sat, shift)}
        reason = next((r for r in REASONS if flags.get(r)), "")
        if not reason:
            for k, v in (("hf", hf), ("sigma", sigma), ("sat", sat)):
                self.refs[k].append(v)
        closed = self._track_run(i, t_ns, reason, int(d), roi)
        return Decision(i, int(d), int(imp), roi, corners, bool(reason), reason, closed)

    def _quality(self, hf: float, sigma: float, sat: float, shift: float) -> dict[str, bool]:
        """The image-quality flags of one frame against the trailing references."""
        cfg = self.cfg
        ref = {k: float(np.median(v)) if len(v) >= min(10, self.refs[k].maxlen) else np.nan for k, v in self.refs.items()}
        ok = lambda k: np.isfinite(ref[k])  # noqa: E731
        return {"glare": bool(cfg.glare_share and ok("sat") and sat > ref["sat"] + cfg.glare_share),
                "blur": bool(cfg.blur_drop and ok("hf") and hf < (1 - cfg.blur_drop) * ref["hf"]),
                "grain": bool(cfg.grain_rise and ok("sigma") and sigma > (1 + cfg.grain_rise) * ref["sigma"]),
                "smoothed": bool(cfg.smooth_drop and ok("sigma") and sigma < (1 - cfg.smooth_drop) * ref["sigma"]),
                "shake": bool(cfg.shake_px and np.isfinite(shift) and shift > self.limit)}

    def _track_run(self, i: int, t_ns: int, reason: str, d: int, roi: bool) -> messages.Interval | None:
        """Open, extend or close the run of anomalous frames; the Interval closed at frame i."""
        cfg = self.cfg
        self.times[i] = t_ns
        self.times.pop(i - cfg.k - 2, None)
        if reason:
            if self.run is None:
                start = i - (self.lost - 1) if reason == "roi-lost" and cfg.backfill else i
                self.run = {"S": start, "last": i, "reasons": [], "d_max": d, "lost": 0, "t0": self.times.get(start, t_ns), "t_end": None}
            r = self.run
            r["last"], r["d_max"], r["lost"], r["t_end"] = i, max(r["d_max"], d), r["lost"] + (not roi), None
            r["reasons"].append(reason)
            self.clean = 0
            return None
        if self.run is None:
            return None
        self.clean += 1
        if self.clean == 1:
            self.run["t_end"] = t_ns  # E's time: the first clean frame after the run
        if self.clean <= cfg.merge_gap:
            return None
        r, self.run = self.run, None
        s, e = r["S"], r["last"] + 1
        if e - s < cfg.min_frames and "frozen" not in r["reasons"]:
            return None
        why = "frozen" if "frozen" in r["reasons"] else min(r["reasons"], key=REASONS.index)
        return messages.Interval(s, e, r["t0"], r["t_end"], why, {"d_max": r["d_max"], "roi_lost_frames": r["lost"], "clip_a": s > 0, "clip_b": True})

    @property
    def open_since(self) -> int | None:
        """The first frame of the open interval, or None."""
        return None if self.run is None else self.run["S"]
