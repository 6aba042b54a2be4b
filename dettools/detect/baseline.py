"""Algorithm 1's frame difference D and the two baselines it is taken against.

`changed_pixels` is the paper's D (lines 6-9) over the Views of dettools.detect.strips.
`FirstBaseline` is the paper's: D against the first frame. `RunningBaseline` is the default:
a run opens at an abrupt change (`onset_level`) and stays open while frames differ from the last
frame before it (docs/fdd.md, "What the defaults do instead"). The baselines take D as a
function, so they run as well over hand-made numbers as over frames.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import numpy as np

from dettools.detect.strips import Block, StripView, View, widen, window

F = TypeVar("F")  # a frame as the baseline sees it: a View, or anything D is defined on


def strip_changed(a: StripView, b: StripView, T: int, tolerant: bool) -> np.ndarray:
    """Pixels of the padded strip where a and b differ by more than T. With a tolerance, both
    ways: a is outside b's local range and b outside a's (a flat object over a textured table
    is inside the table's range, the table is not inside the object's). (h_o, w_o[, 3]) bool."""
    if not tolerant:
        return np.abs(a.px - b.px) > T
    return (a.px > b.hi + T) | (a.px < b.lo - T) | (b.px > a.hi + T) | (b.px < a.lo - T)


def own_excused(a: Block | None, b: Block | None, jump: float) -> bool:
    """The block near the marker is the operator's own in both frames: seen in both, and moved
    by at most `jump` of its side between them (the out-of-frame anomaly jumps it further)."""
    return a is not None and b is not None and np.linalg.norm(a.centre - b.centre) <= jump * a.side


def changed_masks(g: View, base: View, inners: Sequence[tuple[slice, slice]], T: int, tolerant: bool) -> list[np.ndarray]:
    """Per strip, M's pixels where g and base differ by more than T (any colour channel),
    (h_i, w_i) bool. Symmetric in g and base (strip_changed is)."""
    out = []
    for a, b, inner in zip(g.strips, base.strips, inners):
        m = strip_changed(a, b, T, tolerant)[inner]
        if m.ndim == 3:  # any channel: an OR of the channel planes (numpy's any(axis=2) is ~10x slower)
            m = functools.reduce(np.logical_or, [m[..., c] for c in range(m.shape[2])])
        out.append(m)
    return out


def count_changed(masks: list[np.ndarray], g: View, base: View, jump: float) -> int:
    """D from changed_masks: their pixels, not counting those near an own block (own_excused;
    the union of both frames' discs)."""
    own = own_excused(g.block, base.block, jump)
    total = 0
    for m, a, b in zip(masks, g.strips, base.strips):
        if own and a.keep is not None:
            m = m & a.keep
        if own and b.keep is not None:
            m = m & b.keep
        total += int(np.count_nonzero(m))
    return total


def changed_pixels(g: View, base: View, inners: Sequence[tuple[slice, slice]], T: int, tolerant: bool, jump: float) -> int:
    """D: pixels of M differing between frame g and base by more than T (any colour channel),
    not counting those near an own block (own_excused; the union of both frames' discs)."""
    return count_changed(changed_masks(g, base, inners, T, tolerant), g, base, jump)


def marker_jumped(a: Block | None, b: Block | None, tol: int) -> bool:
    """The marker moved by more than the tolerance between two frames, or is missing in one."""
    return a is None or b is None or float(np.linalg.norm(a.centre - b.centre)) > tol


def onset_level(P: float, ratio: float, recent: Sequence[int]) -> float:
    """The D an abrupt change must exceed: P beyond `ratio` times the mean recent
    frame-to-frame D (P in a still scene)."""
    return P + ratio * np.mean(recent or [0])


class StripDiff:
    """D over Views of one log's strips, and the shift test of the onset rule."""

    def __init__(self, inners: Sequence[tuple[slice, slice]], T: int, tol: int, jump: float):
        self.inners, self.T, self.tol, self.jump = list(inners), T, tol, jump
        self.kernel = window(tol)  # the local max and min of every View
        self.wide = window(2 * tol)  # twice the tolerance, for onsets only
        self._last: tuple[View, View, list[np.ndarray]] | None = None  # the last pair compared, and its changed_masks

    def __call__(self, g: View, base: View) -> int:
        """D(g, base). The masks of the last pair are kept: D the other way round (the backward
        pass's D, Scorer.forward) costs only the count."""
        last = self._last
        if last is not None and ((last[0] is g and last[1] is base) or (last[0] is base and last[1] is g)):
            masks = last[2]
        else:
            masks = changed_masks(g, base, self.inners, self.T, self.kernel is not None)
            self._last = (g, base, masks)
        return count_changed(masks, g, base, self.jump)

    def beyond_shift(self, g: View, prev: View, level: float) -> bool:
        """An onset candidate is not a shift of up to twice the tolerance: the marker jumped, or
        D with the wider window still exceeds `level`. Without a tolerance, always."""
        if self.wide is None or marker_jumped(g.block, prev.block, self.tol):
            return True
        return changed_pixels(widen(g, self.wide), widen(prev, self.wide), self.inners, self.T, True, self.jump) > level


class FirstBaseline(Generic[F]):
    """Algorithm 1 as written: D against the first frame (lines 1-2), anomalous when D > P."""

    def __init__(self, P: float, diff: Callable[[F, F], int]):
        self.P, self.diff, self.first = P, diff, None

    def __call__(self, g: F, noisy: bool = False) -> tuple[int, bool]:
        """(D, flagged) for the next frame; `noisy` changes nothing here."""
        if self.first is None:
            self.first = g
        d = self.diff(g, self.first)
        return d, d > self.P


class RunningBaseline(Generic[F]):
    """The running baseline over frames in one direction of time.

    Outside a run, D is against the frame before; a run opens when D exceeds onset_level over
    the last `window` such D and `beyond_shift(g, prev, level)` agrees, and its reference is
    frozen at the frame before the change. Inside a run, D is against that reference; the run
    closes when D <= P. Noisy frames are skipped: never flagged here, never a reference."""

    def __init__(self, P: float, ratio: float, window_: int, diff: Callable[[F, F], int],
                 beyond_shift: Callable[[F, F, float], bool] | None = None):
        self.P, self.ratio, self.window, self.diff = P, ratio, window_, diff
        self.beyond_shift = beyond_shift
        self.prev: F | None = None
        self.ref: F | None = None
        self.recent: list[int] = []  # frame-to-frame D of the last `window` frames outside runs

    def state(self) -> tuple[int, ...] | None:
        """What the rest of the pass depends on besides the last frame: None inside a run (its
        reference), else the recent D (dettools.log.spans compares it between two runs)."""
        return None if self.ref is not None else tuple(self.recent)

    def __call__(self, g: F, noisy: bool = False) -> tuple[int, bool]:
        """(D, in a run) for the next frame."""
        if noisy:
            return 0, False
        if self.prev is None:
            self.prev = g
            return 0, False
        if self.ref is None:
            d = self.diff(g, self.prev)
            level = onset_level(self.P, self.ratio, self.recent)
            if d > level and (self.beyond_shift is None or self.beyond_shift(g, self.prev, level)):
                self.ref = self.prev
            self.recent = (self.recent + [d])[-self.window :]
        else:
            d = self.diff(g, self.ref)
            if d <= self.P:
                self.ref = None
        self.prev = g
        return d, self.ref is not None
