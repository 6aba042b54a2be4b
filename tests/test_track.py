"""Tracking: the marker angle against the IMU, the sign and offset fit, frames without a marker."""

from __future__ import annotations

import numpy as np
import pytest

from dettools import detect, inject, topics, track
from dettools.detect import DEFAULT
from dettools.errors import InputError
from dettools.inject import InjectConfig
from dettools.log import LogReader
from dettools.track import TrackConfig, fit_sign_offset, output_topic


def test_fit_sign_offset_known_answer():
    yaw = np.linspace(-30, 30, 50)
    s, off, rms = fit_sign_offset(yaw, -yaw + 7.0)
    assert (s, round(off, 9), round(rms, 9)) == (-1, 7.0, 0.0)
    s, off, _ = fit_sign_offset(yaw, yaw - 3.0)
    assert (s, round(off, 9)) == (1, -3.0)


def test_output_topics():
    assert output_topic(topics.CAMERA_IMAGE) == topics.ANGLE_CAMERA
    assert output_topic("/camera/repaired/diffusion") == "/angle/diffusion"


@pytest.mark.parametrize("speed,seed", [("L4", 5), ("L3", 6)])
def test_tracking_matches_the_imu_on_clean_frames(tmp_path, speed, seed):
    """Known answer: on clean 720p sim frames the tracked angle is the IMU's within 1 deg RMS."""
    from dettools.record.sim import SimConfig, record_sim

    log, out = tmp_path / "s.mcap", tmp_path / "t.mcap"
    record_sim(SimConfig(speed=speed, seed=seed, seconds=2.0), log)
    fit = track.run(log, out, TrackConfig())
    assert fit["frames"] == 60 and fit["found"] >= 58
    with LogReader(out) as r:
        t, a = r.angles(topics.ANGLE_CAMERA)
        ti, ai = r.angles(topics.IMU_ANGLE)
        scene_offset = float(r.session()["scene.marker_offset_deg"])
    rmse = np.sqrt(np.mean((a - np.interp(t, ti, ai)) ** 2))
    assert rmse <= 1.0
    # the fitted offset undoes the marker's glue angle
    assert fit["offset_deg"] == pytest.approx(-scene_offset, abs=1.0) and fit["sign"] == 1


def test_frames_without_the_marker_have_no_message(sim_log, tmp_path):
    src, fdd, out = tmp_path / "i.mcap", tmp_path / "f.mcap", tmp_path / "t.mcap"
    inject.run(sim_log, src, InjectConfig("lighting", 60, 90))
    detect.run(src, fdd, DEFAULT)
    fit = track.run(fdd, out, TrackConfig())
    with LogReader(out) as r:
        _, _, m = next(r.messages([topics.ANGLE_CAMERA]))
        frames = [__import__("json").loads(m.data)["frame"] for _, _, m in r.messages([topics.ANGLE_CAMERA], log_time_order=True)]
    assert fit["found"] == len(frames) < 100
    assert not any(60 <= f < 90 for f in frames)  # at 5% light the marker is never read
    assert fit["fit_frames"] <= 70  # the fit used valid frames only


def test_no_marker_at_all_is_a_clear_error(blank_log, tmp_path):
    with pytest.raises(InputError, match="no ArUco marker found on /camera/image"):
        track.run(blank_log, tmp_path / "t.mcap", TrackConfig())
