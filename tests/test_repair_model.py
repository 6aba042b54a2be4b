"""The learned repair's pieces: crop geometry, the model's shapes, safetensors save and load,
training (every phase, resuming, the clock budget, the crop store)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dettools.errors import InputError
from dettools.repair.config import CsdiTrainConfig, TrainConfig
from dettools.repair.frames import crops
from dettools.repair.frames.diffusion.checkpoint import load, save
from dettools.repair.frames.diffusion.nets import ModelConfig, RepairModel, blend_prior
from dettools.repair.frames.diffusion.pipeline import sample_latents
from dettools.repair.frames.diffusion.train import train


def test_window_interpolates_the_centre_across_a_gap():
    n = 10
    centres = np.stack([np.arange(n) * 10.0, np.full(n, 50.0)], axis=1)
    valid = np.ones(n, bool)
    valid[3:7] = False
    centres[3:7] = np.nan  # not seen (or not trusted) inside the gap
    w = crops.Window.from_markers(centres, np.full(n, 20.0), valid)
    assert np.allclose(w.centre[:, 0], np.arange(n) * 10.0)  # linear between 20 and 70
    assert w.side == pytest.approx(crops.CROP_SIDES * 20.0)


def test_crop_then_paste_puts_the_crop_back_where_it_came_from():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (200, 240, 3), dtype=np.uint8)
    c = crops.crop_at(frame, (119.5, 99.5), 64, 64)  # same size, pixel-aligned: no resampling
    assert np.array_equal(c, frame[68:132, 88:152])
    blank = np.zeros_like(frame)
    out = crops.paste(blank, c, (119.5, 99.5), 64)
    inner = slice(68 + 10, 132 - 10), slice(88 + 10, 152 - 10)  # past the feathered rim
    assert np.array_equal(out[inner], frame[inner])
    assert out[:60].max() == 0 and out[:, :80].max() == 0  # nothing outside the square


def test_paste_clips_at_the_frame_edge():
    frame = np.zeros((100, 100, 3), np.uint8)
    out = crops.paste(frame, np.full((32, 32, 3), 200, np.uint8), (5.0, 5.0), 32)
    assert out.shape == frame.shape and out[5, 5, 0] > 150


@pytest.mark.parametrize("centre", [(64.0, 50.0), (64.5, 50.5), (63.3, 49.7)])
def test_a_crop_pasted_in_a_box_lands_where_it_does_in_the_whole_frame(centre):
    # the self-validation composes its draws in the box ArUco reads (pipeline.around), the
    # written frame on the whole frame: the same pixels, half-pixel placements (an even side
    # at an integer centre) included, wherever the box starts
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    crop = rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)
    whole = crops.paste(frame, crop, centre, 40)
    for x0, y0 in ((13, 7), (14, 8)):  # an odd and an even offset
        box = crops.paste(frame[y0:110, x0:150], crop, (centre[0] - x0, centre[1] - y0), 40)
        assert np.array_equal(box, whole[y0:110, x0:150])


@pytest.mark.parametrize("turn", [-40.0, 25.0])
def test_rotate_turns_a_marker_by_the_asked_yaw_about_its_centre(turn):
    import cv2

    from dettools import vision

    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    frame = np.full((240, 320, 3), 255, np.uint8)
    frame[60:140, 150:230] = cv2.cvtColor(cv2.aruco.generateImageMarker(d, 7, 80), cv2.COLOR_GRAY2BGR)
    det = vision.make_detector("DICT_4X4_50")
    m0 = vision.detect(det, cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), 7)
    centre, side = m0.center + (3.0, -2.0), 3 * 80.0  # the window is never exactly on the marker
    c = crops.crop_at(frame, centre, side, 128)
    turned = crops.rotate(c, crops.in_crop(m0.center, centre, side, 128), turn)
    m1 = vision.detect(det, cv2.cvtColor(turned, cv2.COLOR_BGR2GRAY), 7)
    assert abs((m1.angle_deg - m0.angle_deg - turn + 180) % 360 - 180) < 1.0
    assert np.allclose(m1.center, crops.in_crop(m0.center, centre, side, 128), atol=1.0)  # turned in place


def test_feather_mask_is_one_inside_and_fades_to_the_rim():
    m = crops.feather_mask(50)
    assert m[25, 25] == 1.0 and m[0, 0] < 0.05 and np.all(np.diff(m[25, :25]) >= 0)


def test_blend_prior_is_linear_between_the_gap_ends():
    z = torch.zeros(1, 6, 1, 1, 1)
    z[0, 0] = 0.0
    z[0, 5] = 5.0
    z[0, 1:5] = 99.0  # gap values are ignored
    gap = torch.tensor([[False, True, True, True, True, False]])
    p = blend_prior(z, gap)
    assert torch.allclose(p.flatten(), torch.arange(6.0))


@pytest.mark.parametrize("mode", ["diffusion", "regress"])
def test_sample_keeps_context_and_fills_the_gap(mode):
    torch.manual_seed(0)
    m = RepairModel(ModelConfig(resolution=32, latent_channels=4, width=16, blocks=2, steps=10, mode=mode))
    z = torch.randn(2, 9, 4, 4, 4)
    gap = torch.zeros(2, 9, dtype=torch.bool)
    gap[:, 3:6] = True
    out = sample_latents(m, z, gap, generator=torch.Generator().manual_seed(1), steps=5)
    assert out.shape == z.shape
    assert torch.equal(out[~gap], z[~gap])
    assert torch.isfinite(out).all()


def test_save_load_round_trip_and_bad_files(tmp_path):
    m = RepairModel(ModelConfig(resolution=32, width=16, blocks=2, steps=10, latent_scale=2.5))
    p = tmp_path / "m.safetensors"
    save(m, p, extra={"command": "det train ..."})
    m2, extra, _ = load(p)
    assert m2.cfg == m.cfg and extra["command"] == "det train ..."
    for k, v in m.state_dict().items():
        assert torch.equal(v, m2.state_dict()[k])
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(InputError, match="bad.safetensors"):
        load(bad)
    # wrong shapes: a model saved with another width under this config
    other = RepairModel(ModelConfig(resolution=32, width=32, blocks=2, steps=10))
    save(other, p)
    import json

    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(p), framework="pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
        meta = f.metadata()
    meta["dettools.model"] = json.dumps({**json.loads(meta["dettools.model"]), "width": 16})
    save_file(tensors, str(p), metadata=meta)
    with pytest.raises(InputError, match="shape"):
        load(p)
    with pytest.raises(InputError, match="no such model"):
        load(tmp_path / "missing.safetensors")


def test_csdi_trains_saves_loads_and_fills_only_the_gaps(sim_log, tmp_path):
    from dettools.log.writer import file_sha256
    from dettools.repair.series.csdi.checkpoint import load_csdi
    from dettools.repair.series.csdi.net import CsdiConfig
    from dettools.repair.series.csdi.pipeline import fill
    from dettools.repair.series.csdi.train import train as train_csdi

    p = tmp_path / "csdi.safetensors"
    train_csdi([sim_log], p, CsdiTrainConfig(steps=3, batch=4), net=CsdiConfig(width=16, blocks=2, context=8, max_gap=10, steps=10), command="det train ...")
    model, meta = load_csdi(p)
    assert meta["steps"] == 3 and model.cfg.context == 8
    assert meta["command"] == "det train ..." and meta["data_sha256"] == [file_sha256(sim_log)]
    angle = np.linspace(-20, 20, 60)
    valid = np.ones(60, bool)
    valid[25:35] = False
    med = fill(model, np.where(valid, angle, np.nan), valid, samples=5, generator=torch.Generator().manual_seed(0), steps=4)
    assert np.array_equal(med[valid], angle[valid]) and np.isfinite(med[~valid]).all()  # the gap filled, nothing else touched
    with pytest.raises(InputError, match="not a dettools csdi model"):
        save(RepairModel(ModelConfig(resolution=32, width=16, blocks=2, steps=10)), tmp_path / "frame.safetensors")
        load_csdi(tmp_path / "frame.safetensors")


def test_train_writes_a_model_and_resumes_after_a_crash(sim_log, tmp_path):
    out = tmp_path / "m.safetensors"
    tiny = ModelConfig(resolution=32, width=16, blocks=2, steps=10, context=4, max_gap=6)
    cfg = TrainConfig(ae_steps=2, steps=3, ae_batch=2, batch=1, checkpoint_every=1, prior="spline", prior_pool=2)

    def crash(phase, done, total, loss):
        if phase == "diffusion" and done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train([sim_log], out, cfg, model=tiny, progress=crash)
    ckpt = tmp_path / "m.safetensors.ckpt"
    assert ckpt.exists() and not out.exists()
    seen = []
    train([sim_log], out, cfg, model=tiny, command="det train x", progress=lambda p, d, t, l: seen.append((p, d)), log=lambda m: seen.append(m))
    assert any("resuming" in str(s) for s in seen)
    assert ("diffusion", 3) in seen and ("autoencoder", 1) not in seen  # picked up where it stopped
    model, extra, _ = load(out)
    assert not ckpt.exists() and extra["logs"] == [str(sim_log)] and model.cfg.latent_scale > 0
    from dettools.log.writer import file_sha256

    # the header names the data beside the command: the sha256 of each training log
    assert extra["command"] == "det train x" and extra["data_sha256"] == [file_sha256(sim_log)]
    assert extra["train"]["prior"] == "spline"


class _Clock:
    """A stand-in for the time module: every reading is `tick` seconds after the last."""

    def __init__(self, tick: float):
        self.now, self.tick = 0.0, tick

    def time(self) -> float:
        self.now += self.tick
        return self.now


def test_train_stops_at_its_wall_clock_budget(sim_log, tmp_path, monkeypatch):
    """With --minutes the autoencoder stops at ae_share of the budget and the denoiser at all of
    it, before their step counts; on a clock that reads 0.5 s later each time it is asked, so
    the stop does not depend on how fast this machine is."""
    from dettools.repair.frames.diffusion import train as train_mod

    monkeypatch.setattr(train_mod, "time", _Clock(0.5))
    tiny = ModelConfig(resolution=32, width=16, blocks=2, steps=10, context=4, max_gap=6)
    cfg = TrainConfig(ae_steps=10**6, steps=10**6, ae_batch=2, batch=1, prior="blend", minutes=0.1)  # 6 s
    meta = train([sim_log], tmp_path / "m.safetensors", cfg, model=tiny)
    assert 0 < meta["ae_steps"] < 10**6 and 0 < meta["denoiser_steps"] < 10**6  # stopped by the clock, not the step counts
    assert (tmp_path / "m.safetensors").exists()


def test_crop_store_gives_the_crops_of_the_scaled_frames(sim_log, tmp_path):
    # The training set lives on disk (train.Clips): each crop cut from the stored squares must
    # be the crop of the whole frame scaled, wherever the jitter puts its centre.
    import cv2

    from dettools import vision
    from dettools.log import LogReader
    from dettools.repair.frames import crops as crops_
    from dettools.repair.frames.diffusion.data import Clips

    clips = Clips([sim_log], 128, tmp_path / "store", jitter=0.1)
    assert (tmp_path / "store" / "0.u8").stat().st_size == clips.frames(0) * clips.P**2 * 3
    with LogReader(sim_log) as r:
        frames = [img for _, _, img in r.frames()]
    rng = np.random.default_rng(1)
    side = None
    checked = 0
    for i in rng.choice(len(frames), 12, replace=False):
        c = clips.centres[0][i]
        if np.isnan(c[0]):
            continue
        if side is None:  # the store's scale, from the log's own marker sides
            with LogReader(sim_log) as r:
                from dettools.track import TrackConfig, markers

                _, corners, _, _ = markers(r, "/camera/image", TrackConfig())
            side = np.nanmedian(vision.side(corners))
        small = cv2.resize(frames[i], None, fx=128 / (crops_.CROP_SIDES * side), fy=128 / (crops_.CROP_SIDES * side), interpolation=cv2.INTER_AREA)
        for _ in range(3):
            centre = c + rng.uniform(-0.1, 0.1, 2) * 128
            want = cv2.getRectSubPix(small, (128, 128), (float(centre[0]), float(centre[1])))
            got = clips.crop(0, int(i), centre)
            assert np.abs(got.astype(int) - want.astype(int)).max() <= 1
            checked += 1
    assert checked >= 18


def test_training_leaves_no_store_behind(sim_log, tmp_path):
    out = tmp_path / "m.safetensors"
    train([sim_log], out, TrainConfig(ae_steps=2, steps=2, prior="blend", checkpoint_every=1000), model=ModelConfig(), log=lambda *a: None)
    assert out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.safetensors"]


def test_warp_prior_shows_the_marker_at_the_asked_yaw(sim_log, tmp_path):
    # Known answer: turn the crops beside a gap to the yaw ArUco reads on the gap's own frames;
    # ArUco must read that yaw back off the warp.
    import cv2

    from dettools import vision
    from dettools.log import LogReader
    from dettools.repair.frames.diffusion.data import Clips

    clips = Clips([sim_log], 128, tmp_path / "store")
    with LogReader(sim_log) as r:
        s = r.session()
    det = vision.make_detector(s["scene.dictionary"])
    yaw = clips.yaws[0]
    s0, e0 = 40, 55
    assert not np.isnan(yaw[s0 - 1 : e0 + 1]).any()
    truth = yaw[s0:e0]
    warp = clips.warp_prior(0, s0, e0, lambda t, y, tq: truth)
    got = [vision.detect(det, cv2.cvtColor(w, cv2.COLOR_BGR2GRAY), int(s["scene.marker_id"])) for w in warp]
    assert sum(m is not None for m in got) >= len(got) - 1
    err = [abs((m.angle_deg - t + 180) % 360 - 180) for m, t in zip(got, truth) if m is not None]
    assert np.median(err) < 1.5, err


def test_training_refuses_a_store_the_disk_cannot_hold(sim_log, tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    from dettools.errors import OutputError

    Usage = namedtuple("Usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(10**9, 10**9 - 10**6, 10**6))
    out = tmp_path / "m.safetensors"
    with pytest.raises(OutputError, match="needs .* GB of disk"):
        train([sim_log], out, TrainConfig(ae_steps=1, steps=1, prior="blend"), log=lambda *a: None)
    assert list(tmp_path.iterdir()) == []  # no model, no store, no checkpoint


def test_decoder_steps_train_d_alone(sim_log, tmp_path):
    # --decoder-steps after a trained model: only D may change, so its denoiser stays valid
    base = tmp_path / "base.safetensors"
    save(RepairModel(ModelConfig(resolution=32, width=16, blocks=2, steps=10, context=4, max_gap=6, latent_scale=1.7)), base)
    out = tmp_path / "sharper.safetensors"
    meta = train([sim_log], out, TrainConfig(ae_steps=0, steps=0, decoder_steps=3, prior="blend", init=base, keep_denoiser=True), log=lambda *a: None)
    assert meta["decoder_steps"] == 3
    a, _, _ = load(base)
    b, _, _ = load(out)
    assert b.cfg == a.cfg  # the latent scale too: E did not change
    for part, same in (("E", True), ("denoiser", True), ("D", False)):
        sa, sb = getattr(a, part).state_dict(), getattr(b, part).state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa) is same, part


def test_the_shipped_models_load_without_the_newer_header_fields():
    """Models written before the header recorded the data's sha256 load as they are."""
    from dettools.models import shipped
    from dettools.repair.series.csdi.checkpoint import load_csdi

    for mode in ("diffusion", "regress"):
        model, extra, _ = load(shipped(f"sim-{mode}"))
        assert model.cfg.mode == mode and "command" in extra
    net, extra = load_csdi(shipped("sim-csdi"))
    assert net.cfg.context >= 1 and "command" in extra


def test_keep_denoiser_needs_init():
    from dettools.errors import ConfigError

    with pytest.raises(ConfigError, match="`keep_denoiser` must be with init"):
        TrainConfig(keep_denoiser=True)


def test_the_device_setting_is_not_in_the_model_and_leaves_the_cpus_weights(sim_log, tmp_path):
    """det train --device: auto and cpu train the same weights on a machine without a GPU (the
    noise and timesteps drawn on the CPU's generator whatever the device; the header differs in
    its timings alone), the header records no device, and cuda where torch sees none is refused
    before anything is read."""
    from dettools.errors import ConfigError

    tiny = ModelConfig(resolution=32, width=16, blocks=2, steps=10, context=4, max_gap=6)
    files = []
    for device in ("cpu", "auto"):
        out = tmp_path / f"{device}.safetensors"
        train([sim_log], out, TrainConfig(ae_steps=2, steps=2, ae_batch=2, batch=1, prior="blend", device=device), model=tiny, command="det train x")
        files.append(out)
    (a, meta, _), (b, _, _) = load(files[0]), load(files[1])
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in a.state_dict().items())
    assert "device" not in meta["train"] and meta["train"]["prior"] == "blend"
    if not torch.cuda.is_available():
        for make in (TrainConfig, CsdiTrainConfig):
            with pytest.raises(ConfigError, match="cuda"):
                make(device="cuda")


def test_the_recorded_command_leaves_out_the_device_and_its_value(monkeypatch):
    from dettools.cli_util import command_line

    monkeypatch.setattr("sys.argv", ["det", "train", "--logs", "a b", "--device", "cuda", "--device=cpu", "--force", "-o", "m"])
    assert command_line(skip="--force", skip_valued=("--device",)) == "det train --logs 'a b' -o m"
