"""Injection of the four anomalies: only the interval changes, the truth is kept, the input is not touched."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dettools import inject, topics
from dettools.errors import ConfigError, InputError
from dettools.inject import InjectConfig
from dettools.log import LogReader
from dettools.record.scene import DICTIONARIES
from dettools.registry import KINDS
from tests.conftest import sha256


def _frames(path, topic=topics.CAMERA_IMAGE):
    with LogReader(path) as r:
        return [m.data for _, _, m in r.messages([topic], log_time_order=True)]


def _found(img, dictionary) -> bool:
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary]))
    _, ids, _ = det.detectMarkers(img)
    return ids is not None and len(ids) > 0


@pytest.fixture(scope="module")
def injected(sim_log, tmp_path_factory):
    d = tmp_path_factory.mktemp("inj")
    before = sha256(sim_log)
    out = {k: d / f"{k}.mcap" for k in KINDS}
    ivs = {k: inject.run(sim_log, out[k], InjectConfig(k, 60, 90, seed=3)) for k in KINDS}
    assert sha256(sim_log) == before  # a pass never modifies its input
    return out, ivs


@pytest.mark.parametrize("kind", KINDS)
def test_only_the_interval_changes_and_truth_is_kept(sim_log, injected, kind):
    out, ivs = injected
    clean = _frames(sim_log)
    got = _frames(out[kind])
    truth = _frames(out[kind], topics.TRUTH_CAMERA_IMAGE)
    assert truth == clean  # byte for byte
    assert len(got) == len(clean) == 100
    for i in range(100):
        assert (got[i] != clean[i]) == (60 <= i < 90), f"frame {i}"
    with LogReader(out[kind]) as r:
        (iv,) = r.intervals(topics.TRUTH_ANOMALY)
        assert (iv.start_frame, iv.end_frame, iv.kind) == (60, 90, kind)
        ft = r.frame_times()
        assert iv.start_ns == ft[60] and iv.end_ns == ft[90]
        _, a_in = LogReader(sim_log).angles(topics.IMU_ANGLE)
        _, a_out = r.angles(topics.IMU_ANGLE)
        np.testing.assert_array_equal(a_in, a_out)
        ch = r.channels()[topics.CAMERA_IMAGE]
        assert ch.metadata[topics.PROV_TOOL] == "det inject"
        assert ch.metadata[topics.PROV_INPUT_SHA256] == sha256(sim_log)
        assert [p["tool"] for p in r.passes()] == ["det record --source sim", "det inject"]


@pytest.mark.parametrize("kind", ["occlusion", "lighting", "out-of-frame"])
def test_marker_is_lost_mid_interval(sim_log, injected, kind):
    """Known answer: the marker is visible before, gone in the middle, back after."""
    out, _ = injected
    with LogReader(out[kind]) as r:
        dic = r.session()["scene.dictionary"]
        frames = {i: img for i, _, img in r.frames() if i in (59, 75, 90)}
    assert _found(frames[59], dic) and _found(frames[90], dic)
    assert not _found(frames[75], dic)


def test_noise_density_rises(injected):
    out, ivs = injected
    with LogReader(out["noise"]) as r, LogReader(out["noise"]) as t:
        imgs = {i: img for i, _, img in r.frames() if i in (60, 89)}
        clean = {i: img for i, _, img in t.frames(topics.TRUTH_CAMERA_IMAGE) if i in (60, 89)}

    def density(i):
        g = cv2.cvtColor(imgs[i], cv2.COLOR_BGR2GRAY).astype(int)
        c = cv2.cvtColor(clean[i], cv2.COLOR_BGR2GRAY).astype(int)
        return np.mean(np.abs(g - c) > 60)

    # salt on white and pepper on black pixels do not show, so less than the density is seen
    assert 0.04 < density(60) and density(89) > 3 * density(60)
    assert density(89) > 0.2


def test_out_of_frame_leaves_the_empty_table(sim_log, injected):
    out, _ = injected
    with LogReader(out["out-of-frame"]) as r:
        plate = cv2.imdecode(np.frombuffer(r.attachment(topics.ATTACHMENT_BACKGROUND), np.uint8), cv2.IMREAD_COLOR)
        img = next(img for i, _, img in r.frames() if i == 75)
    diff = np.abs(img.astype(int) - plate.astype(int)).max(axis=2)
    assert np.mean(diff > 40) < 0.01  # nothing but the table (and JPEG noise) is left


def test_second_injection_keeps_the_first_truth(sim_log, injected, tmp_path):
    out, _ = injected
    twice = tmp_path / "twice.mcap"
    inject.run(out["occlusion"], twice, InjectConfig("noise", 10, 20))
    assert _frames(twice, topics.TRUTH_CAMERA_IMAGE) == _frames(sim_log)
    with LogReader(twice) as r:
        assert [(i.kind, i.start_frame) for i in r.intervals(topics.TRUTH_ANOMALY)] == [("noise", 10), ("occlusion", 60)]  # in log-time order
    with pytest.raises(InputError, match=r"interval 80:95 overlaps the occlusion already injected at 60:90"):
        inject.run(out["occlusion"], tmp_path / "x.mcap", InjectConfig("noise", 80, 95))
    assert not (tmp_path / "x.mcap").exists()


def test_bad_intervals_and_missing_plate(sim_log, tmp_path):
    with pytest.raises(InputError, match=r"session.mcap: interval 90:120 is outside the clip \(frames 0:100\)"):
        inject.run(sim_log, tmp_path / "x.mcap", InjectConfig("noise", 90, 120))
    with pytest.raises(ConfigError, match="interval"):
        InjectConfig("noise", 50, 50)
    with pytest.raises(ConfigError, match="kind"):
        InjectConfig("rain")
    assert list(tmp_path.iterdir()) == []


def test_anomaly_at_the_end_of_the_clip(sim_log, tmp_path):
    iv = inject.run(sim_log, tmp_path / "end.mcap", InjectConfig("lighting", 95, 100))
    with LogReader(tmp_path / "end.mcap") as r:
        ft = r.frame_times()
    assert iv.end_frame == 100 and iv.end_ns == ft[-1] + round(1e9 / 30)


def test_out_of_frame_moves_through_the_lens():
    """Known answer: with a lens the foreground moves across the table (the top-down view), so a
    dot seen at q is seen, mid-slide, at to_camera(to_view(q) + off), the lens's own image of the
    moved dot; a shift of the recorded pixels would put it at q + off instead."""
    from dettools.inject.paper import OutOfFrame, envelope
    from dettools.lens import Lens

    h, w = 240, 320
    lens = Lens(tilt_deg=12.0, k1=-0.12, f_px=400.0, width=w, height=h)  # stronger than the sim's
    plate = np.full((h, w, 3), 100, np.uint8)
    first = plate.copy()
    q = np.array([250.0, 60.0])  # towards the corner, where the lens turns a shift most
    cv2.circle(first, (int(q[0]), int(q[1])), 6, (255, 255, 255), -1)
    fx = OutOfFrame(InjectConfig("out-of-frame", 0, 10, strength=0.6), (h, w), np.random.default_rng(0), plate, first, lens)
    p = 0.1  # early in the slide: the dot still in view
    off = fx.dir * fx.dist * envelope(p)
    out = fx(first, p)
    ys, xs = np.nonzero(np.abs(out.astype(int) - plate.astype(int)).max(axis=2) > 60)
    seen = np.array([xs.mean(), ys.mean()])
    want = lens.to_camera(lens.to_view(q[None]) + off)[0]
    assert np.linalg.norm(off) > 15  # a real move, not the dot standing still
    assert np.linalg.norm(seen - want) < 0.5
    assert np.linalg.norm(seen - (q + off)) > 10 * np.linalg.norm(seen - want)


@pytest.mark.parametrize("kind", ["lighting", "noise", "gaussian"])
def test_a_boxed_effect_draws_inside_its_box_alone(kind):
    """The self-validation draws a random effect only round the block (inject.paper.boxed):
    inside the box the frame is damaged as without one; outside, lighting is the frame scaled
    and rounded with no read noise, and noise and gaussian leave the frame as it was."""
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    cfg = inject.InjectConfig(kind=kind, start_frame=0, end_frame=10, seed=0)
    fx = inject.effect(cfg, img.shape[:2], np.random.default_rng(0))
    fx.box = (32, 16, 96, 80)
    out = fx(img, 0.5)
    outside = np.ones(img.shape[:2], bool)
    outside[16:80, 32:96] = False
    clean = np.clip(np.round(img.astype(np.float32) * cfg.level), 0, 255).astype(np.uint8) if kind == "lighting" else img
    assert np.abs(out[outside].astype(int) - clean[outside]).max() <= (1 if kind == "lighting" else 0)  # cv2's rounding of .5
    inside = out[16:80, 32:96].astype(int) - clean[16:80, 32:96]
    assert np.abs(inside).mean() > (0.5 if kind == "lighting" else 5.0)
    fx.box = None
    whole = fx(img, 0.5).astype(int) - clean
    assert np.abs(whole[outside]).mean() > (0.5 if kind == "lighting" else 5.0)
