"""The sim's realistic camera (record/camera.py): each effect alone on a synthetic scene of
known answer, and the camera in a recorded session."""

from __future__ import annotations

import numpy as np
import pytest

from dettools.errors import DetError
from dettools.log import LogReader
from dettools.record import camera as C
from dettools.record.sim import SimConfig, record_sim

W, H, FPS = 160, 120, 30.0


def bar(v_px_s: float, x0: float = 40.0, level: float = 200.0):
    """radiance(t): a 1 px bright vertical bar at x = x0 + v t on black."""

    def radiance(t: float) -> np.ndarray:
        img = np.zeros((H, W, 3), np.float32)
        img[:, int(round(x0 + v_px_s * t))] = level
        return img

    return radiance


def lit_columns(row: np.ndarray) -> np.ndarray:
    return np.flatnonzero(row[:, 1] > 2)


def test_blur_length_is_speed_times_exposure():
    v, exp = 1200.0, 1 / 60  # 20 px over the exposure
    cam = C.Camera(C.CameraConfig(effects=("blur",), exposure_s=exp, subframes=32), W, H, FPS, seed=0)
    img = cam.capture(bar(v), 0.0)
    cols = lit_columns(img[H // 2].astype(float))
    assert abs((cols.max() - cols.min()) - v * exp) <= 1.5
    assert (img[0] == img[-1]).all()  # a global shutter: every row the same


def test_rolling_shutter_skews_by_speed_times_readout():
    v, readout = 900.0, 1 / 30  # 30 px from the top row to the bottom one
    cam = C.Camera(C.CameraConfig(effects=("rolling-shutter",), readout_s=readout, subframes=64), W, H, FPS, seed=0)
    img = cam.capture(bar(v), 0.0)
    top, bottom = lit_columns(img[0].astype(float)).mean(), lit_columns(img[-1].astype(float)).mean()
    assert abs((bottom - top) - v * readout * (H - 1) / H) <= 1.5
    still = cam.capture(bar(0.0), 0.0)
    assert lit_columns(still[0].astype(float)).tolist() == lit_columns(still[-1].astype(float)).tolist()


def test_noise_variance_is_shot_plus_read():
    cfg = C.CameraConfig(effects=("noise",), gain_dn=0.2, read_dn=2.0)
    cam = C.Camera(cfg, W, H, FPS, seed=1)
    for level in (20.0, 120.0):
        frames = [cam.capture(lambda t, lv=level: np.full((H, W, 3), lv, np.float32), i / FPS).astype(float) for i in range(3)]
        var = np.var(frames[0])
        assert var == pytest.approx(0.2 * level + 4.0 + 1 / 12, rel=0.06)  # + the rounding's 1/12
        assert not np.array_equal(frames[0], frames[1])  # a fresh draw each frame


def test_auto_exposure_lags_a_light_step_by_its_time_constant():
    tau = 0.5
    cam = C.Camera(C.CameraConfig(effects=("exposure",), ae_tau_s=tau, wb_tau_s=10.0), W, H, FPS, seed=0)

    def room(t):  # grey, halved at t = 1 s
        return np.full((H, W, 3), 80.0 if t < 1.0 else 40.0, np.float32)

    means = [cam.capture(room, i / FPS).mean() for i in range(int(3 * FPS))]
    assert means[10] == pytest.approx(C.AE_TARGET, abs=1)  # converged before the step
    step = int(FPS)
    assert means[step] == pytest.approx(C.AE_TARGET / 2, abs=1)  # the step shows at once
    m = int(round(tau * FPS))  # tau later the gain has made up 1 - 1/e of it
    assert means[step + m] == pytest.approx(C.AE_TARGET * (1 - np.exp(-1) / 2), abs=1.5)
    assert means[-1] == pytest.approx(C.AE_TARGET, abs=2)


def test_lens_images_a_point_where_the_model_says():
    cfg = C.CameraConfig(effects=("lens",), tilt_deg=10.0, k1=-0.1)
    cam = C.Camera(cfg, W, H, FPS, seed=0)
    for p in ((30.0, 25.0), (80.0, 60.0), (130.0, 100.0)):
        def dot(t, p=p):
            img = np.zeros((H, W, 3), np.float32)
            y, x = np.mgrid[0:H, 0:W]
            img[..., 1] = 250 * np.exp(-((x - p[0]) ** 2 + (y - p[1]) ** 2) / 8.0)
            return img

        img = cam.capture(dot, 0.0)[..., 1].astype(float)
        y, x = np.mgrid[0:H, 0:W]
        w = np.where(img > 20, img, 0)
        got = np.array([(w * x).sum(), (w * y).sum()]) / w.sum()
        want = cfg.lens(W, H).to_camera(np.array([p]))[0]
        assert np.hypot(*(got - want)) < 1.0, (p, got, want)
    # the view is aimed at the same spot: the centre stays put, and no pixel falls outside the scene
    c = np.array([[(W - 1) / 2, (H - 1) / 2]])
    assert np.allclose(cfg.lens(W, H).to_camera(c), c, atol=1e-6)
    mx, my = cfg.lens(W, H).maps()
    assert mx.min() >= -0.5 and mx.max() <= W - 0.5 and my.min() >= -0.5 and my.max() <= H - 0.5


def test_bad_effect_is_a_clear_error():
    with pytest.raises(DetError, match="camera effects"):
        C.CameraConfig(effects=("fisheye",))
    with pytest.raises(DetError, match="camera"):
        SimConfig(camera="pinhole")


def test_realistic_session_is_seeded_and_says_its_camera(tmp_path):
    cfg = SimConfig(seconds=0.4, width=160, height=160, seed=4, camera="realistic")
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    record_sim(cfg, a)
    record_sim(cfg, b)
    record_sim(SimConfig(seconds=0.4, width=160, height=160, seed=4), c)
    assert a.read_bytes() == b.read_bytes()
    with LogReader(a) as r, LogReader(c) as ideal:
        s = r.session()
        assert s["camera"] == "realistic" and s["camera.effects"] == ",".join(C.EFFECTS)
        assert r.jpeg_quality() == 70 and ideal.jpeg_quality() == 90
        assert ideal.session()["camera"] == "ideal"
        fa, fc = [f for _, _, f in r.frames()], [f for _, _, f in ideal.frames()]
        assert len(fa) == len(fc) == 12 and not np.array_equal(fa[3], fc[3])
    only = SimConfig(seconds=0.2, width=160, height=160, seed=4, camera_effects="noise")
    assert only.camera_config.effects == ("noise",)


def test_the_camera_model_is_the_sims_only(tmp_path):
    from click.testing import CliRunner

    from dettools.cli import main

    res = CliRunner().invoke(main, ["record", "--source", "camera:/no/such.mp4", "--camera", "realistic", "-o", str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "--camera" in res.output and not (tmp_path / "x.mcap").exists()
