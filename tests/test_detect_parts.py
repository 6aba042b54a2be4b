"""FDD's pure pieces (dettools.detect.strips, baseline, flags, config) on hand-made arrays with
answers worked out by hand in the comments."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

from dettools.detect import DEFAULT, PAPER, FddConfig
from dettools.detect import strips as st
from dettools.detect.baseline import (
    FirstBaseline,
    RunningBaseline,
    StripDiff,
    changed_pixels,
    marker_jumped,
    onset_level,
    own_excused,
    strip_changed,
)
from dettools.detect.flags import Flags, anomalous_runs, reason, to_intervals, two_way
from dettools.errors import ConfigError


def b(s: str) -> np.ndarray:
    """A flag array from a string of 0s and 1s."""
    return np.array([c == "1" for c in s], bool)


# --- config -------------------------------------------------------------------------------------
def test_defaults_are_the_constants_detect_always_used():
    d = asdict(DEFAULT)
    assert (d["recent_frames"], d["own_block_jump"], d["reference_side"]) == (5, 0.25, 720.0)
    assert (d["border"], d["threshold"], d["pixels"], d["k"], d["tolerance_px"], d["impulse_level"]) == (50, 10, 1000, 3, 8.0, 60)
    assert (PAPER.threshold, PAPER.baseline, PAPER.tolerance_px, PAPER.own_block, PAPER.color) == (100, "first", 0, 0, False)


@pytest.mark.parametrize("field, value, match", [
    ("recent_frames", 0, "`recent_frames` must be >= 1 frames. Got 0"),
    ("own_block_jump", -0.1, "`own_block_jump` must be >= 0 marker sides"),
    ("reference_side", 0.0, "`reference_side` must be > 0 pixels"),
    ("border", 361, r"`border` must be in \[1, 360\] pixels \(of a 720-pixel frame\)"),
    ("image_topic", "", "`image_topic` must be a topic name"),
])
def test_config_rejects(field, value, match):
    with pytest.raises(ConfigError, match=match):
        FddConfig(**{field: value})


def test_border_bound_follows_the_reference_side():
    assert FddConfig(border=400, reference_side=1000.0).border == 400


# --- strips -------------------------------------------------------------------------------------
def test_geometry_scales_from_the_reference_side():
    g = st.geometry(360, 480, DEFAULT)  # s = 360 / 720 = 0.5 (the shorter side)
    assert (g.border, g.pixels, g.impulse_pixels, g.tol) == (25, 250.0, 250.0, 4)
    # padded by tol + ceil(3 sigma) + 1 = 4 + 5 + 1 = 10: the top strip reads rows 0..35
    assert len(g.strips) == 4 and g.strips[0].outer == (slice(0, 35), slice(0, 480))
    assert st.geometry(360, 360, FddConfig(reference_side=360.0)).border == 50  # s = 1


def test_strip_coordinates_are_the_frame_pixels_of_the_mask():
    for s in st.strips(40, 50, 5, 3):
        mask = np.zeros((40, 50), bool)
        mask[np.ix_(s.ys[:, 0].astype(int), s.xs[0].astype(int))] = True
        region = np.zeros((40, 50), bool)
        sub = region[s.outer].copy()
        sub[s.inner] = True
        region[s.outer] = sub
        assert (mask == region).all()


def test_impulse_count_counts_salt_in_the_mask_only():
    gray = np.zeros((40, 40), np.uint8)
    gray[1, 1] = 255  # in M (B = 5): 255 above its 3x3 median 0
    gray[20, 20] = 255  # the frame's middle: not M
    gray[1:4, 20:23] = 255  # in M, a 3x3 block
    sts = st.strips(40, 40, 5, 2)
    # (1, 1) counts; of the block, the pixels whose 3x3 window holds at most 4 of its 9 pixels (its
    # 4 corners: 4 of 9 in the window, median 0) and none of the others (6 or 9 of 9)
    assert st.impulse_count(gray, sts, 60) == 1 + 4
    assert st.impulse_count(gray, sts, 255) == 0  # nothing stands out by more than 255


def test_impulse_count_reads_the_median_of_the_mask_and_its_rim_as_over_the_whole_frame():
    """The 3x3 median taken over M's part and the pixel round it (Strip.near) gives M's pixels
    the median of the whole frame, the frame's edge replicated as there."""
    import cv2

    rng = np.random.default_rng(0)
    for _ in range(5):
        gray = rng.integers(0, 256, (60, 80), dtype=np.uint8)
        gray[rng.random(gray.shape) < 0.1] = 255
        sts = st.strips(60, 80, 7, 4)
        whole = np.zeros(gray.shape, bool)
        for s in sts:
            whole[s.outer][s.inner] = True
        expected = np.count_nonzero((cv2.absdiff(gray, cv2.medianBlur(gray, 3)) > 60) & whole)
        assert st.impulse_count(gray, sts, 60) == expected > 0


def test_own_block_mask_is_a_disc_around_the_marker():
    sts = st.strips(40, 40, 5, 0)  # top, bottom, left (rows 5..34, columns 0..4), right
    block = st.block_of(np.array([[0, 18], [4, 18], [4, 22], [0, 22]], np.float32))
    assert block.side == 4.0 and block.centre.tolist() == [2.0, 20.0]
    top, bottom, left, right = st.own_block_masks(sts, block, 0.5)  # r = 2 pixels
    assert top is None and bottom is None and right is None  # the disc misses them
    # pixels within 2 of (x 2, y 20): 5 + 3 + 3 + 1 + 1 = 13 lattice points, all in the left strip
    assert left.shape == (30, 5) and np.count_nonzero(~left) == 13 and not left[20 - 5, 2]
    assert st.block_of(np.full((4, 2), np.nan, np.float32)) is None
    assert st.own_block_masks(sts, None, 2.0) == [None] * 4


# --- D ------------------------------------------------------------------------------------------
def _view(px: np.ndarray, tol: int, keep=None, block=None) -> st.View:
    return st.view([px.astype(np.float32)], [keep], block, st.window(tol))


def test_strip_change_without_tolerance_is_the_paper_threshold():
    a, c = _view(np.array([[0.0, 20.0, 10.0]]), 0), _view(np.array([[5.0, 0.0, 21.0]]), 0)
    assert strip_changed(a.strips[0], c.strips[0], 10, False).tolist() == [[False, True, True]]


def test_tolerance_excuses_a_shift_both_ways_but_not_a_flat_object():
    table = np.tile([0.0, 100.0, 0.0, 100.0, 0.0, 100.0, 0.0], (3, 1))
    shifted = np.roll(table, 1, axis=1)
    board = np.full_like(table, 50.0)  # inside the table's local range [0, 100] everywhere
    t, s, f = _view(table, 1), _view(shifted, 1), _view(board, 1)
    assert not strip_changed(s.strips[0], t.strips[0], 10, True).any()
    # one way only (the board inside the table's range) it would be no change; the table is
    # outside the board's range [50, 50] by 50 > T at every pixel
    assert ((f.strips[0].px > t.strips[0].hi + 10) | (f.strips[0].px < t.strips[0].lo - 10)).sum() == 0
    assert strip_changed(f.strips[0], t.strips[0], 10, True).all()


def test_own_block_excuse_and_the_jump_that_voids_it():
    inner = [(slice(0, 2), slice(0, 4))]
    keep = np.array([[True, True, False, False]] * 2)  # the right half is near the block
    here, near, far = (st.Block(np.array(c, np.float32), 4.0) for c in ([10, 10], [10, 11], [10, 12]))
    a = _view(np.zeros((2, 4)), 0, keep, here)
    assert own_excused(here, near, 0.25) and not own_excused(here, far, 0.25)  # 1 <= 0.25 * 4 < 2
    assert not own_excused(here, None, 0.25)
    assert changed_pixels(a, _view(np.full((2, 4), 99.0), 0, keep, near), inner, 10, False, 0.25) == 4
    assert changed_pixels(a, _view(np.full((2, 4), 99.0), 0, keep, far), inner, 10, False, 0.25) == 8


def test_colour_pixel_differs_if_any_channel_does():
    other = np.zeros((2, 4, 3))
    other[0, 0, 1] = other[1, 3, 2] = 99.0
    assert changed_pixels(_view(np.zeros((2, 4, 3)), 0), _view(other, 0), [(slice(0, 2), slice(0, 4))], 10, False, 0.25) == 2


def test_a_shift_within_twice_the_tolerance_is_no_onset_unless_the_marker_jumped():
    edge, moved = np.zeros((3, 12)), np.zeros((3, 12))
    edge[:, 6:], moved[:, 4:] = 100.0, 100.0  # an arm's edge moved 2 px: past a tolerance of 1
    d = StripDiff([(slice(0, 3), slice(0, 12))], 10, 1, 0.25)
    still = st.Block(np.array([50, 50], np.float32), 10.0)
    g, prev = (st.view([x.astype(np.float32)], [None], still, d.kernel) for x in (moved, edge))
    assert d(g, prev) == 6  # columns 4 and 5 of 3 rows: no pixel within 1 px matches
    assert not d.beyond_shift(g, prev, 0.5)  # a shift of up to 2 px explains it
    assert d.beyond_shift(g._replace(block=None), prev, 0.5)  # the marker lost: nothing is excused
    assert StripDiff(d.inners, 10, 0, 0.25).beyond_shift(g, prev, 0.5)  # no tolerance: no shift test


def test_marker_jumped():
    a, c = st.Block(np.array([0, 0], np.float32), 4.0), st.Block(np.array([3, 4], np.float32), 4.0)  # 5 px apart
    assert not marker_jumped(a, c, 5) and marker_jumped(a, c, 4) and marker_jumped(a, None, 99)


# --- the onset rule and the baselines -----------------------------------------------------------
def test_onset_level_is_P_beyond_the_recent_mean():
    assert onset_level(100.0, 3.0, []) == 100.0  # a still scene: the paper's D > P
    # a sleeve's edge flickering across the tolerance: mean 300 (its median, 0, would excuse nothing)
    assert onset_level(100.0, 3.0, [0, 500, 0, 1000, 0]) == 1000.0


def diff(a, c):
    """D between two 'frames' that are plain numbers."""
    return abs(a - c)


def test_running_baseline_opens_at_a_step_and_closes_when_back():
    base = RunningBaseline(100.0, 3.0, 5, diff)
    out = [base(x) for x in [0, 0, 0, 500, 500, 500, 0, 0]]
    # the step opens a run against frame 2 (0), held while frames differ from it by more than P
    assert out == [(0, False), (0, False), (0, False), (500, True), (500, True), (500, True), (0, False), (0, False)]
    assert base.recent == [0, 0, 500, 0]  # frame-to-frame D outside runs only


def test_running_baseline_ignores_smooth_change_the_first_frame_does_not():
    drift = [0, 60, 120, 180, 240, 300]  # 60 a frame, below P = 100 each time
    assert [base_f for _, base_f in map(RunningBaseline(100.0, 3.0, 5, diff), drift)] == [False] * 6
    first = FirstBaseline(100.0, diff)
    assert [first(x) for x in drift] == [(0, False), (60, False), (120, True), (180, True), (240, True), (300, True)]


def test_running_baseline_in_a_busy_scene_needs_a_jump_beyond_the_recent_change():
    busy = [0, 100, 200, 300, 400, 500]  # D = 100 a frame: the level is 100 + 3 * 100 = 400
    calm = RunningBaseline(100.0, 3.0, 5, diff)
    assert [calm(x)[1] for x in busy + [850]] == [False] * 7  # D = 350 < 400
    assert calm.recent == [100, 100, 100, 100, 350]  # the last 5
    jump = RunningBaseline(100.0, 3.0, 5, diff)
    assert [jump(x)[1] for x in busy + [1000]] == [False] * 6 + [True]  # D = 500 > 400
    short = RunningBaseline(100.0, 3.0, 2, diff)
    for x in busy + [850]:
        short(x)
    assert short.recent == [100, 350]


def test_running_baseline_skips_noisy_frames_and_asks_the_shift_test():
    base = RunningBaseline(100.0, 3.0, 5, diff)
    assert [base(x, noisy) for x, noisy in [(0, False), (999, True), (0, False)]] == [(0, False), (0, False), (0, False)]
    asked = []
    veto = RunningBaseline(100.0, 3.0, 5, diff, lambda g, prev, level: asked.append((g, prev, level)) or False)
    assert [veto(x)[1] for x in [0, 500, 500]] == [False, False, False]
    assert asked == [(500, 0, 100.0)]  # only where D exceeded the level; D = 0 after it


# --- flags to intervals -------------------------------------------------------------------------
def test_two_way_keeps_the_intersection():
    # an anomaly at [2, 5): forwards the run opens at S = 2 and stays open past E (the scene
    # moved on), backwards it opens at E - 1 = 4 and stays open before S
    fwd, back, roi = b("0011111100"), b("0111100000"), b("1111111111")
    assert two_way(fwd, back, roi, 60).tolist() == b("0011100000").tolist()
    # one stray abrupt change at frame 5: forwards [5, 8), backwards [2, 5); nothing in common
    assert not two_way(b("0000011100"), b("0011100000"), roi, 60).any()


def test_two_way_keeps_a_short_edge_run_without_the_marker():
    none = b("0000000000")
    start, lost_in_it = b("1110000000"), b("1011111111")
    # at the log's start only the backward pass can open a run (no frame before it forwards)
    assert two_way(none, start, lost_in_it, 60).tolist() == start.tolist()
    assert not two_way(none, start, b("1111111111"), 60).any()  # the marker seen throughout: dropped
    assert not two_way(none, start, lost_in_it, 2).any()  # longer than edge_run_max
    assert not two_way(start, none, lost_in_it, 60).any()  # forwards only, at the start: dropped
    end = b("0000000111")
    assert two_way(end, none, b("1111111101"), 60).tolist() == end.tolist()
    assert not two_way(none, end, b("1111111101"), 60).any()  # backwards only, at the end: dropped


def test_runs_merge_drop_short_ones_and_name_the_first_reason():
    f = Flags(noise=b("0000000000011"), edge=b("0110000000010"), lost=b("0011100001000"))
    # any: 0111100001011 -> [1, 5), [9, 10), [11, 13); merge_gap 1 joins the last two
    assert anomalous_runs(f, 0, 1) == [(1, 5), (9, 10), (11, 13)]
    assert anomalous_runs(f, 1, 1) == [(1, 5), (9, 13)]
    assert anomalous_runs(f, 0, 3) == [(1, 5)]
    assert reason(f, 1, 5) == "edge-intrusion" and reason(f, 3, 5) == "roi-lost"
    assert reason(f, 11, 13) == "impulse-noise"  # frame 11: noise and edge, noise first
    assert reason(f, 5, 9) == "roi-lost"  # nothing flagged: the fallback


def test_to_intervals_times_and_detail():
    times = np.array([0, 10, 20, 30, 40], np.int64)
    f = Flags(b("00000"), b("01100"), b("00011"))
    d, roi = np.array([0, 7, 9, 0, 0]), b("11100")
    a, c = to_intervals([(1, 3), (3, 5)], times, 10, f, d, roi)
    assert (a.start_frame, a.end_frame, a.start_ns, a.end_ns, a.kind) == (1, 3, 10, 30, "edge-intrusion")
    assert a.detail == {"d_max": 9, "roi_lost_frames": 0, "clip_a": True, "clip_b": True}
    # a run to the log's end ends one period after its last frame; no Clip_B after it
    assert (c.end_ns, c.kind, c.detail["roi_lost_frames"], c.detail["clip_b"]) == (50, "roi-lost", 2, False)
