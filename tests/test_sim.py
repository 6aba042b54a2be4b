"""The simulated session: trajectories, the operator, the IMU, the rendered marker."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dettools import topics
from dettools.errors import ConfigError
from dettools.log import LogReader
from dettools.record.operator import Human, ImuModel, OperatorConfig, block_angle, target
from dettools.record.scene import DICTIONARIES, Scene
from dettools.record.sim import SimConfig, record_sim, simulate
from tests.conftest import sha256


def test_sine_target_is_the_papers_formula_in_frames():
    cfg = OperatorConfig("sine", gamma=0.01, amplitude_deg=20, fps=30)
    # t in frames: frame 25 is a quarter period of gamma = 0.01 (100 frames per cycle)
    t_s = np.array([0, 25, 50, 75]) / 30
    np.testing.assert_allclose(target(cfg, t_s, np.random.default_rng(0)), [0, 20, 0, -20], atol=1e-9)


def test_random_target_moves_through_waypoints_within_bounds():
    cfg = OperatorConfig("random", amplitude_deg=20)
    x = target(cfg, np.linspace(0, 10, 3001), np.random.default_rng(1))
    assert np.abs(x).max() <= 30 + 1e-9  # PCHIP does not overshoot the +-1.5 A waypoints
    assert x.std() > 5  # it does move


def test_operator_lags_and_jitters():
    """The human follows the target late (reaction delay plus the follower's lag) and not exactly."""
    cfg = OperatorConfig("sine", gamma=0.01)
    human = Human(delay_s=0.15, tau_s=0.1, tremor_deg=0.4, tremor_corr_s=0.1)
    t, theta = block_angle(cfg, human, 10.0, np.random.default_rng(0))
    x = target(cfg, t, np.random.default_rng(0))
    keep = t > 0
    lags = np.arange(0, 400)  # samples at 600 Hz
    err = [np.mean((theta[keep][k:] - x[keep][: len(x[keep]) - k]) ** 2) for k in lags]
    lag_s = lags[int(np.argmin(err))] / 600
    # delay 0.15 s plus the critically damped follower's group delay (2 tau at low frequency)
    assert 0.25 < lag_s < 0.45
    assert 0.2 < np.sqrt(min(err)) < 2.0


def test_imu_rate_and_noise():
    t = np.linspace(-1, 11, 12001)
    theta = np.zeros_like(t)
    ts, a = ImuModel(rate_hz=100, noise_deg=0.15).sample(t, theta, 10.0, np.random.default_rng(0))
    assert len(ts) == 1000
    np.testing.assert_allclose(np.diff(ts), 0.01, atol=1e-9)
    assert 0.1 < np.std(np.diff(a)) / np.sqrt(2) < 0.2  # white noise dominates sample-to-sample


def test_config_validation_messages():
    with pytest.raises(ConfigError, match=r"`speed` must be one of L1, L2, L3, L4, human. Got 'L9'"):
        SimConfig(speed="L9")
    with pytest.raises(ConfigError, match="`jpeg_quality` must be in"):
        SimConfig(jpeg_quality=0)


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    cfg = SimConfig(seed=7, seconds=0.5, width=128, height=128)
    record_sim(cfg, tmp_path / "a.mcap")
    record_sim(cfg, tmp_path / "b.mcap")
    record_sim(SimConfig(seed=8, seconds=0.5, width=128, height=128), tmp_path / "c.mcap")
    assert sha256(tmp_path / "a.mcap") == sha256(tmp_path / "b.mcap")
    assert sha256(tmp_path / "a.mcap") != sha256(tmp_path / "c.mcap")


def test_session_log_contents(sim_log):
    with LogReader(sim_log) as r:
        assert r.count(topics.CAMERA_IMAGE) == 100
        ft = r.frame_times()
        np.testing.assert_allclose(np.diff(ft), 1e9 / 30, atol=1)
        t, a = r.angles(topics.IMU_ANGLE)
        assert abs(len(t) - 100 / 30 * 100) <= 1
        assert np.all(np.diff(t) > 0)
        assert 15 < a.max() < 25 and -25 < a.min() < -15  # A = 20 deg, with lag and tremor
        s = r.session()
        assert s["source"] == "sim" and s["gamma"] == "0.01" and s["width"] == "240"
        assert r.attachment(topics.ATTACHMENT_BACKGROUND) is not None
        _, _, img = next(r.frames())
        assert img.shape == (240, 240, 3)


def _marker_angle(img, dictionary):
    """Counter-clockwise (seen from above) angle of the marker's top edge, degrees, or None."""
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary]))
    corners, ids, _ = det.detectMarkers(img)
    if ids is None or len(ids) == 0:  # OpenCV 5 returns an empty array, 4 returned None
        return None
    c = corners[0][0]
    d = c[1] - c[0]
    return np.degrees(np.arctan2(-d[1], d[0]))  # image y grows downwards: flip it


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rendered_marker_shows_the_imu_angle(seed):
    """Known answer: ArUco on the rendered frame reads the block's yaw plus the glue offset, and
    the IMU (its noise aside) reports the same yaw."""
    cfg = SimConfig(seed=seed, seconds=2.0, speed="L3")
    scene, _, tf, theta, sway, flicker, ti, ai = simulate(cfg)
    errs = []
    for i in range(0, cfg.frames, 6):
        img = scene.render(float(theta[i]), sway[i], float(flicker[i]), noise=i)
        ang = _marker_angle(img, scene.dictionary)
        assert ang is not None, f"marker not found in frame {i}"
        imu = np.interp(tf[i], ti, ai)
        errs.append((ang - scene.marker_offset_deg - imu + 180) % 360 - 180)
    assert np.sqrt(np.mean(np.square(errs))) < 1.0


def test_scenes_vary_with_the_seed():
    looks = [Scene.draw(np.random.default_rng(s), 120, 120) for s in range(6)]
    assert len({s.marker_id for s in looks}) > 2
    assert len({s.block_bgr for s in looks}) == 6
    assert len({round(s.arm_from_deg) for s in looks}) > 2
