"""The passes over a log's frames: per frame D, the impulse count, the marker, and the edge
flags, forwards and (running baseline) backwards in time. I/O is only the frames given."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from dettools.detect import quality
from dettools.detect import strips as st
from dettools.detect.baseline import FirstBaseline, RunningBaseline, StripDiff
from dettools.detect.config import FddConfig
from dettools.detect.flags import two_way
from dettools.log import messages

Progress = Callable[[int, int], None] | None
KEPT_BYTES = 64 << 20  # the strips the forward pass keeps for the backward one, at most (Kept)
RECENT = 64  # frames before a flagged one whose strips it keeps


def frame_px(xy: np.ndarray, scale: int) -> np.ndarray:
    """Points (..., 2) on a frame decoded at 1/scale of its side -> the full frame's pixels (a
    decoded pixel is the mean of a scale x scale block; pixel centres at integers)."""
    return xy * scale + (scale - 1) / 2


def decoded_px(xy: np.ndarray, scale: int) -> np.ndarray:
    """frame_px's inverse."""
    return (xy - (scale - 1) / 2) / scale


@dataclass
class Scores:
    """Per-frame FDD results, arrays of length n (frames)."""

    d: np.ndarray  # int, D of the forward pass
    d_back: np.ndarray  # int, D of the backward pass (running baseline only; else zeros)
    impulses: np.ndarray  # int, impulse pixels above the log's own level
    roi: np.ndarray  # bool, marker found
    corners: np.ndarray  # (n, 4, 2) float32, NaN where not found
    edge: np.ndarray  # bool, edge intrusion (both passes merged by two_way)
    noise: np.ndarray  # bool, impulse noise
    change: np.ndarray  # float, mean |grey change| from the frame before (a quarter-size grid), NaN at 0
    hf: np.ndarray  # float, fine detail (quality.stats)
    sigma: np.ndarray  # float, the sensor noise's sigma, grey levels (quality.stats)
    sat: np.ndarray  # float, saturated share (quality.stats)
    shift: np.ndarray  # float, px at the working size, from the frame before (quality.Shift), NaN at 0
    # int, D of each frame against the next frame that is not noisy, -1 where none: the backward
    # pass's D outside its runs, taken in the forward pass (Scorer.backward; d_next_of)
    d_next: np.ndarray | None = None
    # int, D of each frame that is not noisy against the last one before it, -1 where none (d_in
    # is per frame, and so stitches as the other rows do: dettools.log.spans)
    d_in: np.ndarray | None = None

    def rows(self) -> dict[str, np.ndarray]:
        """The forward pass's arrays by name (not d_back and d_next: the parent's, from these)."""
        return {k: v for k, v in vars(self).items() if k not in ("d_back", "d_next")}

    @classmethod
    def of_rows(cls, rows: dict[str, np.ndarray]) -> Scores:
        """rows() again, with d_back zero and d_next from d_in."""
        sc = cls(**rows, d_back=np.zeros(len(rows["d"]), np.int64))
        sc.d_next = d_next_of(sc.d_in, sc.noise)
        return sc


def d_next_of(d_in: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Scores.d_next from Scores.d_in: each frame that is not noisy takes the next one's d_in."""
    out = np.full(len(d_in), -1, np.int64)
    ok = np.flatnonzero(~noise)
    out[ok[:-1]] = d_in[ok[1:]]
    return out


class Kept:
    """The strips (Scorer.cut, copied) of the frames the backward pass will likely compare anew,
    kept by the forward pass so that pass decodes them only where they were not: each frame the
    forward pass flagged (in a run, or D over P), the frame after it (where a backward run
    opens) and the RECENT frames before it (a backward run compares the frames before an
    anomaly with its reference, the frame after it, until they match again; fewer where their
    strips would take more than a quarter of the budget), up to the budget (bytes; KEPT_BYTES, or
    a share of it for each of a log's spans: dettools.log.spans)."""

    def __init__(self, budget: int | None = None):
        self.budget = KEPT_BYTES if budget is None else budget
        self.strips: dict[int, list[np.ndarray]] = {}
        self.recent: deque[tuple[int, list[np.ndarray]]] = deque()  # copies of the last frames not kept
        self.bytes, self.flagged = 0, -2  # the last flagged frame

    @classmethod
    def of(cls, per_frame) -> Kept:
        """The strips span workers kept, per frame of the log (None: not kept), within KEPT_BYTES."""
        kept = cls()
        for i, cuts in enumerate(per_frame):
            if cuts is not None:
                kept._keep(i, cuts)
        return kept

    def per_frame(self, n: int) -> np.ndarray:
        """(n,) object: each frame's kept strips or None (of()'s input, a row of a spans.Part)."""
        out = np.empty(n, object)
        for i, cuts in self.strips.items():
            out[i] = cuts
        return out

    def _keep(self, i: int, cuts: list[np.ndarray]) -> None:
        size = sum(c.nbytes for c in cuts)
        if i not in self.strips and self.bytes + size <= self.budget:
            self.strips[i] = cuts
            self.bytes += size

    def offer(self, i: int, cuts: list[np.ndarray], flagged: bool) -> None:
        """Frame i's strips (not copied: views into its frame), and whether i is flagged."""
        if self.budget <= 0:
            return
        cuts = [c.copy() for c in cuts]
        if flagged or i == self.flagged + 1:
            for k, c in self.recent:
                self._keep(k, c)
            self.recent.clear()
            self._keep(i, cuts)
            self.flagged = i if flagged else self.flagged
        else:  # at most RECENT frames, and a quarter of the budget (a large frame's strips)
            self.recent.append((i, cuts))
            size = sum(c.nbytes for c in cuts)
            while len(self.recent) > max(1, min(RECENT, self.budget // 4 // max(1, size))):
                self.recent.popleft()

    def take(self, i: int) -> list[np.ndarray] | None:
        """Frame i's kept strips (given once), or None: not kept."""
        got = self.strips.pop(i, None)
        if got is not None:
            self.bytes -= sum(c.nbytes for c in got)
        return got


class Scorer:
    """FDD over one log's frames at one frame size (Algorithm 1's loop, lines 5-14).

    shape: the frames' size as decoded, at 1/scale of their side (detect.decode_scale);
    imp_ref: the log's own impulse count (sharp edges, JPEG), which noise is counted above. The
    marker corners it takes and gives are the full frame's pixels."""

    def __init__(self, cfg: FddConfig, shape: tuple[int, int], imp_ref: float = 0.0, scale: int = 1):
        self.cfg, self.shape, self.imp_ref, self.scale = cfg, shape, imp_ref, scale
        self.geo = st.geometry(*shape, cfg)
        self.diff = StripDiff([s.inner for s in self.geo.strips], cfg.threshold, self.geo.tol, cfg.own_block_jump)
        self.kept = Kept()  # the forward pass's strips for the backward one
        self.kept_share = 1  # a span worker's scorer keeps 1 / kept_share of KEPT_BYTES (dettools.log.spans)

    def baseline(self) -> FirstBaseline | RunningBaseline:
        """A fresh baseline for one pass over the frames."""
        if self.cfg.baseline == "first":
            return FirstBaseline(self.geo.pixels, self.diff)
        return RunningBaseline(self.geo.pixels, self.cfg.onset_ratio, self.cfg.recent_frames, self.diff, self.diff.beyond_shift)

    def cut(self, img: np.ndarray, gray: np.ndarray | None) -> list[np.ndarray]:
        """The padded strips D reads from a frame (colour or grey; st.cut). gray: None to
        convert here (only if needed)."""
        if not self.cfg.color:
            img = gray if gray is not None else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return st.cut(img, self.geo.strips)

    def view(self, cuts: list[np.ndarray], corners: np.ndarray) -> st.View:
        """The frame as D compares it: its blurred strips (cut()), the marker, and the mask of
        M's pixels near it."""
        cfg = self.cfg
        # the marker's place only with own_block on: off, every onset counts as a marker jump
        block = st.block_of(decoded_px(corners, self.scale)) if cfg.own_block else None
        keep = st.own_block_masks(self.geo.strips, block, cfg.own_block)
        return st.view(st.blur(cuts, cfg.blur_sigma), keep, block, self.diff.kernel)

    def impulses(self, gray: np.ndarray) -> int:
        """Impulse pixels in M above the log's own level (0 with impulse_level off). On a frame
        decoded at 1/s of its side each pixel is the mean of an s x s block, which spreads an
        impulse over it: the level is impulse_level / s there (docs/fdd.md, "The reduced decode")."""
        if not self.cfg.impulse_level:
            return 0
        level = max(1, round(self.cfg.impulse_level / self.scale))
        return max(0, st.impulse_count(gray, self.geo.strips, level) - int(self.imp_ref))

    def forward(self, scanned: Iterable, n: int, progress: Progress = None, states: list | None = None) -> Scores:
        """The forward pass over vision.scan's (i, message, BGR, grey, marker) for up to n
        frames (the arrays are cut to those given). states: given a list, the pass's state after
        each frame is appended to it (dettools.log.spans; the running baseline only)."""
        sc = Scores(np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, bool),
                    np.full((n, 4, 2), np.nan, np.float32), np.zeros(n, bool), np.zeros(n, bool), *(np.full(n, np.nan) for _ in range(5)))
        base = self.baseline()
        shift = quality.Shift()
        total = 2 * n if self.cfg.baseline == "running" else n
        prev = None  # the frame before, every 4th pixel of every 4th row of the full frame: (H/4, W/4) int16
        step = max(1, 4 // self.scale)  # that grid on the frame as decoded
        sc.d_in = np.full(n, -1, np.int64)
        last = None  # the View of the last frame that was not noisy
        self.kept = Kept(KEPT_BYTES // self.kept_share)
        m = 0
        for i, _, img, gray, marker in scanned:
            m = i + 1
            small = gray[::step, ::step].astype(np.int16)
            if prev is not None and prev.shape == small.shape:
                sc.change[i] = float(np.abs(small - prev).mean())
            prev = small
            q = quality.working(gray)
            sc.hf[i], sc.sigma[i], sc.sat[i] = quality.stats(q, gray, max(1, 2 // self.scale))
            sc.shift[i] = shift(q)
            sc.impulses[i] = self.impulses(gray)
            if marker is not None:
                sc.roi[i], sc.corners[i] = True, frame_px(marker.corners, self.scale)
            sc.noise[i] = bool(self.cfg.impulse_level) and sc.impulses[i] > self.geo.impulse_pixels
            cuts = self.cut(img, gray)
            v = self.view(cuts, sc.corners[i])
            sc.d[i], sc.edge[i] = base(v, bool(sc.noise[i]))
            if total > n and not sc.noise[i]:  # a backward pass follows (the running baseline)
                if last is not None:
                    sc.d_in[i] = self.diff(last, v)
                last = v
                self.kept.offer(i, cuts, bool(sc.edge[i]) or sc.d[i] > self.geo.pixels)
            if states is not None:  # the baseline's, and the marker the scan searches round next
                states.append(None if sc.noise[i] or base.state() is None else (base.state(), sc.corners[i].tobytes()))
            if progress:
                progress(i + 1, total)
        sc = Scores.of_rows({k: v[:m] for k, v in sc.rows().items()}) if m < n else sc
        sc.d_next = d_next_of(sc.d_in, sc.noise)
        return sc

    def backward(self, frames: Iterable, sc: Scores, progress: Progress = None) -> None:
        """The backward pass over (frame index, serialized image) latest first
        (LogReader.frame_messages(reverse=True)), on the forward pass's markers, noise flags and
        D against the next frame (sc.d_next); sc.edge becomes the two passes' merge (two_way).
        Outside a run the running baseline's D is a frame's against the next one that is not
        noisy, which the forward pass took; so a frame is decoded only where the baseline
        compares it otherwise (an onset's shift test, and D against a run's reference) and the
        forward pass did not keep its strips (Kept). The D and flags are those of the pass
        over every decoded frame (tests/test_detect.py)."""
        n = len(sc.d)
        back = np.zeros(n, bool)
        following = np.full(n, -1)  # the next frame after each that is not noisy
        j = -1
        for i in range(n - 1, -1, -1):
            following[i] = j
            if not sc.noise[i]:
                j = i
        data: dict[int, bytes] = {}
        views: dict[int, st.View] = {}

        def view(i: int) -> st.View:
            if i not in views:
                cuts = self.kept.take(i)
                if cuts is None:
                    cuts = self.cut(messages.decode_image(data[i], self.scale), None)
                views[i] = self.view(cuts, sc.corners[i])
            return views[i]

        def diff(i: int, k: int) -> int:
            return int(sc.d_next[i]) if k == following[i] else self.diff(view(i), view(k))

        base = RunningBaseline(self.geo.pixels, self.cfg.onset_ratio, self.cfg.recent_frames, diff,
                               lambda i, k, level: self.diff.beyond_shift(view(i), view(k), level))
        for j, (i, raw) in enumerate(frames):
            data[i] = raw
            sc.d_back[i], back[i] = base(i, bool(sc.noise[i]))
            keep = {i, base.prev, base.ref}
            for d in (data, views):
                for k in [k for k in d if k not in keep]:
                    del d[k]
            if progress:
                progress(n + j + 1, 2 * n)
        sc.edge = two_way(sc.edge, back, sc.roi, self.cfg.edge_run_max)
        self.kept = Kept()  # what the backward pass did not compare anew
