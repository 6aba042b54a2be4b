"""From per-frame flags to intervals: the two-way merge, the missing-marker rule (k), the runs
[S, E), and each interval's reason. Pure functions over boolean arrays of length n (frames)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from dettools.detect.quality import Quality
from dettools.log import messages

# the paper's three in this order of precedence, then the image-quality rules' (quality.py)
REASONS = ("impulse-noise", "edge-intrusion", "roi-lost", "frozen", "glare", "blur", "grain", "smoothed", "shake", "dropped")
FROZEN = "frozen"  # reported before them: a stale frame shows nothing anomalous, it is the last one again
DROPPED = "dropped"  # frames the log does not have (gaps): an interval of no frame, its times the gap


class Flags(NamedTuple):
    """Per-frame flags (n,) bool, one array per reason, in REASONS' order."""

    noise: np.ndarray  # impulse noise
    edge: np.ndarray  # edge intrusion: D > P against the baseline
    lost: np.ndarray  # the marker lost for k frames (roi_lost)
    frozen: np.ndarray | None = None  # the frame before it again (frozen_frames); None: off
    quality: Quality | None = None  # glare, blur, grain, smoothed, shake (quality.flags); None: off

    def named(self) -> list[tuple[str, np.ndarray]]:
        """(reason, flags) of every rule but frozen, in REASONS' order of precedence."""
        out = list(zip(REASONS[:3], (self.noise, self.edge, self.lost)))
        return out + (list(zip(REASONS[4:], self.quality)) if self.quality is not None else [])

    def any(self) -> np.ndarray:
        out = np.zeros(len(self.noise), bool)
        for _, f in self.named():
            out = out | f
        return out if self.frozen is None else out | self.frozen


def frozen_frames(change: np.ndarray, limit: float, found: np.ndarray) -> np.ndarray:
    """(n,) bool: frames on which the marker was found (found (n,) bool) whose mean absolute
    grey change from the frame before (change, NaN at frame 0) is under `limit`. A live camera
    never delivers that, its sensor noise is new every frame; a stalled one delivers the last
    frame again, whose stale marker a tracker would read as the block stopped (off with limit
    0). Where the marker is not found a repeated picture misleads no one, and near-identical
    frames there are most often a view the sensor's noise does not reach rather than a stall
    (the empty table an out-of-frame shift shows, a saturated or black frame): their other
    rules name them (roi-lost, edge-intrusion), so a later stage still reads their evidence."""
    return (change < limit) & found if limit > 0 else np.zeros(len(change), bool)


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


def two_way(forward: np.ndarray, backward: np.ndarray, roi: np.ndarray, edge_run_max: int) -> np.ndarray:
    """Edge flags of the two passes merged: frames both flag ([S, E) when each pass opened its run
    at its own side of the anomaly), plus a run only one pass flags that reaches the log's edge
    on the side that pass has no frame before (the backward pass's at the start, the forward's at
    the end), is at most edge_run_max frames long and has a frame without the marker (roi False)."""
    n = len(forward)
    both = forward & backward
    for a, b in intervals(backward & ~forward, 0):
        if a == 0 and b <= edge_run_max and not roi[a:b].all():
            both[a:b] = True
    for a, b in intervals(forward & ~backward, 0):
        if b == n and n - a <= edge_run_max and not roi[a:b].all():
            both[a:b] = True
    return both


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


def anomalous_runs(flags: Flags, merge_gap: int, min_frames: int) -> list[tuple[int, int]]:
    """The anomalous intervals [S, E): runs of any flag, merged over merge_gap, of at least
    min_frames frames, or holding a frozen frame (one stale frame is a stale angle already)."""
    frozen = flags.frozen if flags.frozen is not None else np.zeros(len(flags.noise), bool)
    return [(a, b) for a, b in intervals(flags.any(), merge_gap) if b - a >= min_frames or frozen[a:b].any()]


def reason(flags: Flags, s: int, e: int) -> str:
    """What flagged [s, e): frozen if any frame is; else the first flag, ties in REASONS'
    order; roi-lost if nothing did."""
    if flags.frozen is not None and flags.frozen[s:e].any():
        return FROZEN
    named = flags.named()
    for i in range(s, e):
        for name, flag in named:
            if flag[i]:
                return name
    return REASONS[2]


def gaps(times: np.ndarray, ratio: float) -> list[messages.Interval]:
    """The dropped frames of a log of frame times (ns): where two frames are more than `ratio`
    frame periods apart, an interval [j, j) of no frame before frame j, from one period after
    frame j - 1 to frame j; detail: the frames missing (the gap in periods, less one). None with
    ratio 0. The period is the median step, so a log must have most of its frames."""
    if ratio <= 0 or len(times) < 3:
        return []
    period = int(np.median(np.diff(times)))
    if period <= 0:  # most frames share a time (a damaged log): no period to find a gap by
        return []
    out = []
    for j in np.flatnonzero(np.diff(times) > ratio * period) + 1:
        gap = int(times[j] - times[j - 1])
        out.append(messages.Interval(int(j), int(j), int(times[j - 1]) + period, int(times[j]), DROPPED,
                                     {"missing_frames": max(1, round(gap / period) - 1), "gap_ms": round(gap / 1e6, 2)}))
    return out


def to_intervals(runs: list[tuple[int, int]], times: np.ndarray, period: int, flags: Flags, d: np.ndarray,
                 roi: np.ndarray) -> list[messages.Interval]:
    """The Interval messages of `runs` over frame times (ns): E's time, or the last frame's
    plus a `period` for a run to the log's end; detail: D's maximum, frames without the
    marker, and whether a clip before (Clip_A) and after (Clip_B) exists."""
    n = len(times)
    return [
        messages.Interval(s, e, int(times[s]), int(times[e]) if e < n else int(times[-1]) + period, reason(flags, s, e),
                          {"d_max": int(d[s:e].max()), "roi_lost_frames": int(np.count_nonzero(~roi[s:e])),
                           "clip_a": s > 0, "clip_b": e < n})
        for s, e in runs
    ]
