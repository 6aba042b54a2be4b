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

FULL = detect.with_options("default", decode_scale=1)  # detect reading the full frames: it writes their markers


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


def _marker_seen(lens, yaw_deg: float, centre) -> np.ndarray:
    """A 140 px marker's corners (4, 2) at `yaw_deg` seen from above at `centre`, as `lens` records them."""
    a = np.radians(yaw_deg)
    u, v = np.array([np.cos(a), -np.sin(a)]), np.array([np.sin(a), np.cos(a)])  # top edge, down the side
    top = np.array(centre) + 70 * np.array([-u - v, u - v, u + v, -u + v])  # clockwise on screen from the top-left
    return lens.to_camera(top)


@pytest.mark.parametrize("yaw,centre", [(45.0, (360, 360)), (-30.0, (200, 520)), (10.0, (560, 180))])
def test_alignment_reads_the_yaw_from_above_through_the_lens(yaw, centre):
    """Known answer: a marker at a known yaw on the table, recorded through the realistic lens
    (6 deg tilt, barrel distortion): its screen yaw is off by the foreshortening, the yaw from
    above is back within 0.02 deg, and Alignment.yaw inverts Alignment.angle."""
    from dettools import vision
    from dettools.record.camera import CameraConfig

    lens = CameraConfig.of("realistic").lens(720, 720)
    seen = _marker_seen(lens, yaw, centre)
    screen = float(vision.yaw(seen))
    al = track.Alignment(sign=-1, offset_deg=12.0, lens=lens, side_px=float(vision.side(seen)))
    got = float(al.angle(screen, seen.mean(axis=0)))
    assert got == pytest.approx(-yaw + 12.0, abs=0.02)
    if yaw == 45.0:  # at 45 deg the foreshortening is largest: what the lens model corrects
        assert abs(screen - yaw) > 0.1
    assert float(al.yaw(got, seen.mean(axis=0))) == pytest.approx(screen, abs=1e-5)
    # no lens: the screen yaw as it is
    assert float(track.Alignment(1, 0.0).angle(screen, seen.mean(axis=0))) == screen


def test_the_fit_records_the_lens_of_a_realistic_session(tmp_path):
    from dettools.lens import Lens
    from dettools.record.sim import SimConfig, record_sim

    for camera in ("realistic", "ideal"):
        log, out = tmp_path / f"{camera}.mcap", tmp_path / f"{camera}-t.mcap"
        record_sim(SimConfig(seed=3, seconds=1.0, width=320, height=320, camera=camera), log)
        fit = track.run(log, out, TrackConfig())
        with LogReader(log) as r:
            want = Lens.of_session(r.session())
        assert (fit["lens"] is None) == (camera == "ideal") == (want is None)
        if want is not None:
            assert Lens.of_session(fit["lens"]) == want


def test_alignment_inverts_at_the_steepest_tilt_and_keeps_nan():
    from dettools.lens import Lens

    al = track.Alignment(1, 0.0, Lens(30.0, -0.1, 500.0, 720, 720), 140.0)  # the steepest tilt the sim allows
    yaw = np.array([-170.0, -45.0, 0.0, 45.0, 179.0, np.nan])
    at = np.array([[80, 80], [640, 90], [360, 360], [100, 650], [650, 650], [300, 300]], float)
    back = al.yaw(al.angle(yaw, at), at)
    assert np.allclose(back[:5], yaw[:5], atol=1e-5) and np.isnan(back[5])


def _decodes(monkeypatch) -> list:
    """Counts the frames decoded from here on (messages.decode_image and decode_gray calls)."""
    from dettools.log import messages

    calls, real, real_gray = [], messages.decode_image, messages.decode_gray
    monkeypatch.setattr(messages, "decode_image", lambda data, scale=1: calls.append(1) or real(data, scale))
    monkeypatch.setattr(messages, "decode_gray", lambda data: calls.append(1) or real_gray(data))
    return calls


def test_track_reuses_the_markers_detect_read_and_gives_the_same_angles(sim_log, tmp_path, monkeypatch):
    """After det detect on the full frames, det track decodes no frame (detect's scan is on
    /camera/image/marker, and the marker it follows is the one detect followed, so it samples
    none to identify it), and writes the same bytes as a scan of its own."""
    from dettools import vision
    from dettools.log import messages

    src, fdd = tmp_path / "i.mcap", tmp_path / "f.mcap"
    inject.run(sim_log, src, InjectConfig("occlusion", 60, 90))
    detect.run(src, fdd, FULL)
    with LogReader(fdd) as r:
        cache = [messages.decode_marker(m.data) for _, _, m in r.messages([topics.marker(topics.CAMERA_IMAGE)])]
    assert len(cache) == 100 and sum(c is not None for _, c, _ in cache) >= 60

    calls = _decodes(monkeypatch)
    fit = track.run(fdd, tmp_path / "cached.mcap", TrackConfig())
    cached_decodes = len(calls)
    monkeypatch.setattr(vision, "_marker_scan_matches", lambda *a: False)  # as if detect had not read the log
    calls.clear()
    track.run(fdd, tmp_path / "own.mcap", TrackConfig())
    assert cached_decodes == 0 and 100 <= len(calls)

    def angles(p):
        with LogReader(p) as r:
            return [m.data for _, _, m in r.messages([topics.ANGLE_CAMERA], log_time_order=True)]

    assert angles(tmp_path / "cached.mcap") == angles(tmp_path / "own.mcap") and len(angles(tmp_path / "own.mcap")) == fit["found"]


def test_a_frame_changed_after_detect_is_read_again(sim_log, tmp_path, monkeypatch):
    """inject after detect: the injected frames' CRCs differ from what detect read, so track
    reads those frames itself, and sees the occlusion detect never saw."""
    fdd, src = tmp_path / "f.mcap", tmp_path / "i.mcap"
    detect.run(sim_log, fdd, FULL)
    inject.run(fdd, src, InjectConfig("lighting", 60, 90))  # carries detect's (now stale) markers forward
    calls = _decodes(monkeypatch)
    fit = track.run(src, tmp_path / "t.mcap", TrackConfig())
    assert len(calls) == 30  # the 30 injected frames (the marker is the one detect followed: no samples)
    with LogReader(tmp_path / "t.mcap") as r:
        frames = [__import__("json").loads(m.data)["frame"] for _, _, m in r.messages([topics.ANGLE_CAMERA], log_time_order=True)]
    assert not any(60 <= f < 90 for f in frames) and fit["found"] == len(frames)


def test_detect_at_half_size_writes_no_markers_and_track_writes_its_own(sim_log_720, tmp_path, monkeypatch):
    """Detect's default half-size decode on a 720 px log: its corners are not the tracker's, so
    it writes none (no /camera/image/marker), and track decodes every frame itself; track then
    writes the markers it read, which a later scan (det repair's) takes without decoding."""
    from dettools import vision

    fdd, trk = tmp_path / "f.mcap", tmp_path / "t.mcap"
    detect.run(sim_log_720, fdd, DEFAULT)
    with LogReader(fdd) as r:
        assert topics.marker(topics.CAMERA_IMAGE) not in r.channels() and r.count(topics.CAMERA_IMAGE) == 80
    calls = _decodes(monkeypatch)
    fit = track.run(fdd, trk, TrackConfig())
    assert len(calls) >= 80
    calls.clear()
    with LogReader(trk) as r:
        got = [c for _, _, c in vision.scan_messages(r, topics.CAMERA_IMAGE, vision.make_detector(fit["dictionary"]), fit["marker_id"])]
    assert len(calls) == 0 and sum(c is not None for c in got) == fit["found"] >= 70


def test_a_later_pass_follows_the_marker_detect_named_and_only_a_real_one():
    """vision.followed: the (dictionary, id) in /fdd/intervals' parameters for the same image
    topic; None (autodetect, as before detect) for another topic, an unknown dictionary, a
    marker id that is not an integer, or parameters that are not JSON."""
    import json
    from types import SimpleNamespace

    from dettools import vision

    class Log:  # the channels of a log, and LogReader's reading of their parameters
        channel_parameters = LogReader.channel_parameters

        def __init__(self, chans):
            self.chans = chans

        def channels(self):
            return self.chans

    def log(params):
        meta = {topics.PROV_PARAMETERS: params if isinstance(params, str) else json.dumps(params)}
        return Log({topics.FDD_INTERVALS: SimpleNamespace(metadata=meta)})

    good = {"image_topic": topics.CAMERA_IMAGE, "dictionary_used": "DICT_5X5_50", "marker_id_used": 25}
    assert vision.followed(log(good), topics.CAMERA_IMAGE) == ("DICT_5X5_50", 25)
    assert vision.identify(log(good), topics.CAMERA_IMAGE, marker_id=7) == ("DICT_5X5_50", 7)
    assert vision.followed(log({**good, "marker_id_used": None}), topics.CAMERA_IMAGE) == ("DICT_5X5_50", None)
    assert vision.followed(log(good), "/other/image") is None
    assert vision.followed(log({**good, "dictionary_used": "DICT_NOPE"}), topics.CAMERA_IMAGE) is None
    assert vision.followed(log({**good, "marker_id_used": "25"}), topics.CAMERA_IMAGE) is None
    assert vision.followed(log("{not json"), topics.CAMERA_IMAGE) is None
    assert vision.followed(log("[1, 2]"), topics.CAMERA_IMAGE) is None
    assert vision.followed(Log({}), topics.CAMERA_IMAGE) is None
