"""The metrics against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from dettools import metrics


def test_rmse():
    x = np.array([1.0, 2.0, 3.0])
    assert metrics.rmse(x, x) == 0
    assert metrics.rmse(x, x + 2) == pytest.approx(2)
    assert metrics.rmse(x, x[::-1]) == pytest.approx(np.sqrt(8 / 3))  # errors 2, 0, 2
    assert metrics.rmse([0, 0], [3, 4]) == pytest.approx(np.sqrt(12.5))


def test_ssi_is_zero_for_identical_and_grows_with_difference():
    x = np.sin(np.linspace(0, 6, 30))
    assert metrics.ssi(x, x) == pytest.approx(0, abs=1e-9)
    assert metrics.ssi_cosine(x, x) == pytest.approx(100)
    assert metrics.ssi(x, 3 * x) == pytest.approx(0, abs=1e-9)  # magnitude spectra: scale-free
    # an impulse has a flat magnitude spectrum: |F| = (1, 1, 1) over rfft's 3 bins of 4 samples;
    # a constant has all of it in bin 0: (4, 0, 0). cosine = 4 / (sqrt(3) * 4) = 1 / sqrt(3)
    assert metrics.ssi_cosine([1, 0, 0, 0], [1, 1, 1, 1]) == pytest.approx(100 / np.sqrt(3))
    assert metrics.ssi([1, 0, 0, 0], [1, 1, 1, 1]) == pytest.approx(100 - 100 / np.sqrt(3))
    # two signals with disjoint spectra: cosine 0, SSI 100
    a = np.cos(2 * np.pi * np.arange(8) / 8 * 1)  # all energy in bin 1
    b = np.cos(2 * np.pi * np.arange(8) / 8 * 3)  # all energy in bin 3
    assert metrics.ssi(a, b) == pytest.approx(100)


def test_esi_straight_continuation_is_zero():
    y = 2.0 * np.arange(20)  # a straight line through both junctions
    assert metrics.esi(y, 5, 10) == pytest.approx(0, abs=1e-9)


def test_esi_hand_worked_corner():
    # flat before S = 5, then rising by 1 deg per frame: the interior angle at S (the first
    # repaired point, between the point before and the point after) is 135 deg; the end
    # junction continues straight (pi), so ESI = (1 - (3/4 pi + pi) / (2 pi)) * 100 = 12.5
    y = np.array([0, 0, 0, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7], float)
    assert metrics.esi(y, 5, 10) == pytest.approx(12.5)
    assert metrics.interior_angle([0, 0], [1, 0], [2, 0]) == pytest.approx(np.pi)
    assert metrics.interior_angle([0, 0], [1, 0], [1, 1]) == pytest.approx(np.pi / 2)


def test_intervals():
    assert metrics.interval_iou((0, 10), (5, 15)) == pytest.approx(1 / 3)
    assert metrics.interval_iou((0, 10), (10, 20)) == 0
    m = metrics.match_intervals([(60, 90)], [(10, 12), (62, 90)])
    assert m[0]["found"] == (62, 90) and m[0]["start_error"] == 2 and m[0]["end_error"] == 0
    assert m[0]["iou"] == pytest.approx(28 / 30)
    assert metrics.false_intervals([(60, 90)], [(10, 12), (62, 90)]) == 1
    assert metrics.match_intervals([(60, 90)], [])[0]["iou"] == 0


def test_slots_match_dropped_frames_by_their_gap():
    from dettools.log.messages import Interval

    period = 1e9 / 30
    # frames 60..89 recorded: [60, 90) in slots; times jitter by a tenth of a period
    shown = Interval(60, 90, int(60.1 * period), int(89.9 * period), "occlusion")
    assert metrics.slots(shown, 0, period) == (60, 90)
    # 15 frames dropped after frame 40: the log has no frame there, so [41, 41) in frames,
    # and the slots are the gap's times; t0 moves the origin
    gap = Interval(41, 41, int(1041 * period), int(1056 * period), "dropped")
    assert metrics.slots(gap, int(1000 * period), period) == (41, 56)
    assert metrics.match_intervals([(41, 56)], [metrics.slots(gap, int(1000 * period), period)])[0]["iou"] == 1.0
