"""Evidence inside the anomalous intervals (dettools/repair/evidence.py): restorations that make
the marker readable again, the rejection of readings the trajectory contradicts, and the angle
methods with `--evidence auto` against `none` on a log of known answer."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dettools import detect, inject, repair, topics, track, vision
from dettools.log import LogReader
from dettools.record.scene import DICTIONARIES
from dettools.repair.config import RepairConfig
from dettools.repair.evidence import VARIANCE, nearest_turn, reject, restore_gain, restore_median


def _marker_frame(angle_deg: float, size: int = 240) -> np.ndarray:
    """A 4x4 marker (id 3) turned by angle_deg on a grey table, BGR."""
    img = np.full((size, size, 3), 170, np.uint8)
    tag = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(DICTIONARIES["DICT_4X4_50"]), 3, 80)
    tag = cv2.copyMakeBorder(tag, 16, 16, 16, 16, cv2.BORDER_CONSTANT, value=255)
    M = cv2.getRotationMatrix2D((56, 56), angle_deg, 1.0)
    turned = cv2.warpAffine(cv2.cvtColor(tag, cv2.COLOR_GRAY2BGR), M, (112, 112), borderValue=(170, 170, 170))
    o = (size - 112) // 2
    img[o : o + 112, o : o + 112] = turned
    return img


def _read(img):
    m = vision.detect(vision.make_detector("DICT_4X4_50"), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), 3)
    return None if m is None else m.angle_deg


def test_the_median_restores_a_marker_that_impulses_hide():
    clean = _marker_frame(20.0)
    rng = np.random.default_rng(0)
    noisy = clean.copy()
    u = rng.random(clean.shape[:2])
    noisy[u < 0.15] = 0
    noisy[(u >= 0.15) & (u < 0.3)] = 255
    assert _read(noisy) is None  # 30% salt and pepper: ArUco reads nothing
    assert _read(restore_median(noisy)) == pytest.approx(20.0, abs=1.5)


def test_the_gain_restores_a_marker_that_darkness_hides():
    clean = _marker_frame(-35.0)
    dark = np.clip(clean.astype(np.float32) * 0.04 + np.random.default_rng(1).normal(0, 1.0, clean.shape), 0, 255).astype(np.uint8)
    assert _read(dark) is None
    assert _read(restore_gain(dark, clean)) == pytest.approx(-35.0, abs=1.5)


def test_a_reading_the_trajectory_contradicts_is_rejected():
    line = np.linspace(0.0, 10.0, 11)  # the straight line between the valid frames
    angle = line + np.array([0.1, -0.1, 0.0, 0.2, 90.0, 0.0, -0.2, 6.0, 0.1, 0.0, np.nan])
    var = np.full(11, VARIANCE["raw"])
    out = reject(angle, var, line)
    assert out[4]  # a marker misread by a quarter turn: gross
    assert out[7]  # 6 deg off its neighbours, 0.2 deg standard deviation
    assert not out[[0, 1, 2, 3, 5, 6, 8, 9, 10]].any()  # the consistent readings, and no reading, stay


def test_nearest_turn():
    assert nearest_turn(np.array([170.0, -170.0]), np.array([-175.0, 185.0])).tolist() == [-190.0, 190.0]


@pytest.fixture(scope="module")
def dark(sim_log, tmp_path_factory):
    """The conftest session with a 1 s lighting anomaly (frames 40:70) detected and tracked: the
    marker is read on none of the dark frames as they are."""
    d = tmp_path_factory.mktemp("evidence")
    inj, fdd, trk = d / "inj.mcap", d / "fdd.mcap", d / "trk.mcap"
    inject.run(sim_log, inj, inject.InjectConfig("lighting", 40, 70))
    detect.run(inj, fdd, detect.DEFAULT)
    track.run(fdd, trk, track.TrackConfig())
    return trk


def _rmse_inside(path, method, s=40, e=70):
    with LogReader(path) as r:
        t, a = r.angles(topics.angle(method))
        ti, ai = r.angles(topics.IMU_ANGLE)
    return float(np.sqrt(np.mean((a[s:e] - np.interp(t[s:e], ti, ai)) ** 2)))


def test_evidence_makes_the_angle_methods_read_the_dark_frames(dark, tmp_path):
    none, auto = tmp_path / "none.mcap", tmp_path / "auto.mcap"
    repair.run(dark, none, RepairConfig(methods=("spline", "gp")))
    res = repair.run(dark, auto, RepairConfig(methods=("spline", "gp"), evidence="auto"))
    assert res[0]["evidence"] >= 20  # most of the 30 dark frames read once restored
    for m in ("spline", "gp"):
        without, with_ = _rmse_inside(none, m), _rmse_inside(auto, m)
        assert with_ < 1.0 and with_ < 0.5 * without, (m, with_, without)
    with LogReader(auto) as r:
        msgs = [json.loads(m.data) for _, _, m in r.messages([topics.REPAIR_EVIDENCE])]
        assert r.passes()[-1]["parameters"]["evidence"] == "auto"
    assert [m["frame"] for m in msgs] == list(range(40, 70))  # one message per anomalous frame
    assert {m["source"] for m in msgs if m["used"]} <= {"gain", "median"} and sum(m["used"] for m in msgs) == res[0]["evidence"]


def test_evidence_leaves_valid_frames_and_clean_logs_unchanged(sim_log, dark, tmp_path):
    none, auto = tmp_path / "none.mcap", tmp_path / "auto.mcap"
    repair.run(dark, none, RepairConfig(methods=("linear",)))
    repair.run(dark, auto, RepairConfig(methods=("linear",), evidence="auto"))
    with LogReader(none) as a, LogReader(auto) as b:
        x, y = a.angles(topics.angle("linear"))[1], b.angles(topics.angle("linear"))[1]
    outside = np.ones(len(x), bool)
    outside[40:70] = False
    assert np.array_equal(x[outside], y[outside])  # the valid frames are the tracked angle either way
    clean_fdd, clean_trk = tmp_path / "c.fdd.mcap", tmp_path / "c.trk.mcap"
    detect.run(sim_log, clean_fdd, detect.DEFAULT)
    track.run(clean_fdd, clean_trk, track.TrackConfig())
    repair.run(clean_trk, tmp_path / "c-none.mcap", RepairConfig(methods=("gp",)))
    repair.run(clean_trk, tmp_path / "c-auto.mcap", RepairConfig(methods=("gp",), evidence="auto"))
    with LogReader(tmp_path / "c-none.mcap") as a, LogReader(tmp_path / "c-auto.mcap") as b:
        assert np.array_equal(a.angles(topics.angle("gp"))[1], b.angles(topics.angle("gp"))[1])
        assert b.count(topics.REPAIR_EVIDENCE) == 0  # no interval, no evidence
