"""The human-like operator (record/operator.py): minimum-jerk moves with overshoot,
correction and dwells, and the block lifted off the table, each against a known answer."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dettools import vision
from dettools.record.operator import OperatorConfig, human_moves, lift, min_jerk, target
from dettools.record.scene import Scene
from dettools.record.sim import SimConfig, _simulate


def test_min_jerk_profile():
    tau = np.linspace(0, 1, 1001)
    x = min_jerk(tau)
    assert x[0] == 0 and x[-1] == 1 and x[500] == pytest.approx(0.5)
    v = np.gradient(x, tau)
    assert abs(v[0]) < 1e-2 and abs(v[-1]) < 1e-2 and v.max() == pytest.approx(1.875, rel=1e-3)  # peak speed 15/8


def test_moves_overshoot_then_settle_on_each_waypoint():
    t = np.arange(0, 20, 1 / 600)
    x = human_moves(20.0, t, np.random.default_rng(3))
    assert np.abs(x).max() <= 20 * 1.25
    # dwells: most of the time the hand is nearly still
    v = np.abs(np.gradient(x, t))
    assert np.mean(v < 2.0) > 0.3
    # each dwell sits past no overshoot: the value held is reached from beyond it
    still = np.flatnonzero(v < 1e-6)
    runs = np.split(still, np.flatnonzero(np.diff(still) > 1) + 1)
    checked = 0
    for run in runs[1:]:
        if len(run) < 60:
            continue
        goal, before = x[run[0]], x[max(0, run[0] - 120) : run[0]]
        start = x[max(0, run[0] - 600)]
        if abs(goal - start) > 5:  # a real move: it went past the goal and came back
            assert (np.max(before) > goal + 0.05) if goal > start else (np.min(before) < goal - 0.05)
            checked += 1
    assert checked >= 3
    cfg = OperatorConfig("human", 0.01, 20.0, 30.0)
    assert np.allclose(target(cfg, t[:100], np.random.default_rng(3)), human_moves(20.0, t[:100], np.random.default_rng(3)))


def test_lift_raises_and_puts_down():
    s = lift(20.0, 30.0, np.random.default_rng(1))
    assert s.min() == pytest.approx(1.0) and 1.06 <= s.max() <= 1.12 + 1e-9
    assert s[0] == 1.0 and (s > 1.01).any() and (s[(s > 1.01).argmax() :] <= 1.001).any()


def test_a_lifted_block_is_seen_larger_by_its_lift():
    rng = np.random.default_rng(2)
    scene = Scene.draw(rng, 360, 360)
    det = vision.make_detector(scene.dictionary)

    def side(lift_):
        g = cv2.cvtColor(scene.render(10.0, lift=lift_), cv2.COLOR_BGR2GRAY)
        m = vision.detect(det, g, scene.marker_id)
        c = m.corners
        return np.mean([np.linalg.norm(c[i] - c[(i + 1) % 4]) for i in range(4)]), m.angle_deg

    (s1, a1), (s2, a2) = side(1.0), side(1.1)
    assert s2 / s1 == pytest.approx(1.1, abs=0.01)
    assert a2 == pytest.approx(a1, abs=0.3)  # lifting does not turn it


def test_only_the_human_operator_lifts():
    assert (_simulate(SimConfig(speed="L4", seconds=2, width=64, height=64))[-1] == 1).all()
    human = _simulate(SimConfig(speed="human", seconds=12, width=64, height=64, seed=1))
    assert human[-1].max() > 1.05
