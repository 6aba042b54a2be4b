"""The learned repair pass's mechanics, with a tiny untrained model (its accuracy is measured
by benchmarks/bench_repair.py, not here): every frame written, the valid frames' JPEG bytes
untouched, the calibrated band inside the intervals, the same seed giving the same log."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from dettools import detect, inject, topics, track
from dettools.detect import DEFAULT
from dettools.errors import ConfigError, InputError
from dettools.inject import InjectConfig
from dettools.log import LogReader
from dettools.repair import RepairConfig, run
from dettools.repair.frames.diffusion import pipeline
from dettools.repair.frames.diffusion.checkpoint import save
from dettools.repair.frames.diffusion.nets import ModelConfig, RepairModel
from dettools.repair.frames.diffusion.pipeline import Sampling, WarpPrior, fill
from dettools.track import TrackConfig


def repair(src, methods, out, **options):
    """det repair, without the self-validation stretches unless asked (each repairs the gap again;
    tests/test_repair_calibrate.py tests them)."""
    return run(src, out, RepairConfig(methods=tuple(methods), **{"stretches": 0, **options}))


@pytest.fixture(scope="module")
def tracked(sim_log, tmp_path_factory):
    d = tmp_path_factory.mktemp("video")
    src, fdd, tr = d / "i.mcap", d / "f.mcap", d / "t.mcap"
    inject.run(sim_log, src, InjectConfig("occlusion", 60, 90, seed=1))
    detect.run(src, fdd, DEFAULT)
    track.run(fdd, tr, TrackConfig())
    return tr


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("model")
    out = {}
    for mode in ("diffusion", "regress"):
        p = d / f"{mode}.safetensors"
        save(RepairModel(ModelConfig(resolution=32, width=16, blocks=2, steps=10, context=4, mode=mode)), p)
        out[mode] = p
    return out


def _images(path, topic):
    with LogReader(path) as r:
        return [m.data for _, _, m in r.messages([topic], log_time_order=True)]


def test_every_frame_written_and_valid_frames_untouched(tracked, tiny, tmp_path):
    out = tmp_path / "r.mcap"
    (res,) = repair(tracked, ["diffusion"], out, model=tiny["diffusion"], samples=3, steps=3, stretches=3)
    assert res["frames_repaired"] >= 30 and res["samples"] == 3
    with LogReader(tracked) as r:
        intervals = [(iv.start_frame, iv.end_frame) for iv in r.intervals(topics.FDD_INTERVALS)]
    inside = {i for s, e in intervals for i in range(s, e)}

    orig = _images(tracked, topics.CAMERA_IMAGE)
    rep = _images(out, topics.repaired_image("diffusion"))
    assert len(rep) == len(orig) == 100
    assert all(rep[i] == orig[i] for i in range(100) if i not in inside)  # byte for byte
    assert any(rep[i] != orig[i] for i in inside)
    with LogReader(out) as r:
        t, a = r.angles(topics.angle("diffusion"))
        msgs = [m for _, _, m in r.messages([topics.angle("diffusion")])]
    assert np.isfinite(a).all()
    # inside the intervals every frame has an angle and its calibrated band (docs/bands.md),
    # saying where it was calibrated; frames where ArUco read no draw say so (samples 0)
    from dettools.log.messages import decode_angle

    got = [decode_angle(m.data) for m in msgs if decode_angle(m.data).frame in inside]
    assert {b.frame for b in got} == inside
    assert all(b.band in ("log", "reference") for b in got)
    # the band is centred on the angle (fill -+ h), and h is at least the tracked angle's own
    # error at the coverage (calibrate.Calibration.band: the floor the self-validation cannot see)
    from scipy.stats import norm

    from dettools.repair.bands.calibrate import TARGET_VARIANCE

    floor = norm.ppf(0.95) * np.sqrt(TARGET_VARIANCE)
    assert all(abs((b.low_deg + b.high_deg) / 2 - b.angle_deg) < 1e-6 and (b.high_deg - b.low_deg) / 2 >= floor - 1e-9 for b in got)
    assert all(b.samples is not None for b in got)
    outside = [decode_angle(m.data) for m in msgs if decode_angle(m.data).frame not in inside]
    assert all(b.low_deg is None and b.band is None for b in outside)


def test_same_seed_same_log_and_regress_is_one_sample(tracked, tiny, tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    repair(tracked, ["diffusion"], a, model=tiny["diffusion"], samples=2, steps=2, seed=7)
    repair(tracked, ["diffusion"], b, model=tiny["diffusion"], samples=2, steps=2, seed=7)
    assert _images(a, topics.repaired_image("diffusion")) == _images(b, topics.repaired_image("diffusion"))
    (res,) = repair(tracked, ["regress"], tmp_path / "g.mcap", model=tiny["regress"], samples=5)
    assert res["samples"] == 1


def test_the_device_setting_leaves_the_cpus_bytes_and_cuda_without_a_gpu_is_refused(tracked, tiny, tmp_path):
    from dettools.runtime import torch_device

    outs = {d: tmp_path / f"{d}.mcap" for d in ("auto", "cpu")}
    for d, out in outs.items():
        repair(tracked, ["diffusion"], out, model=tiny["diffusion"], samples=2, steps=2, seed=7, device=d)
    assert outs["auto"].read_bytes() == outs["cpu"].read_bytes()  # not in the log; the CPU's draws whatever the setting
    with pytest.raises(ConfigError, match="device"):
        RepairConfig(device="gpu")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="torch sees a CUDA GPU"):
            repair(tracked, ["diffusion"], tmp_path / "x.mcap", model=tiny["diffusion"], device="cuda")
        assert not (tmp_path / "x.mcap").exists() and torch_device("auto") == "cpu"


def test_learned_and_angle_methods_together_leave_one_file(tracked, tiny, tmp_path):
    out = tmp_path / "all.mcap"
    res = repair(tracked, ["regress", "spline"], out, model=tiny["regress"])
    assert [r["method"] for r in res] == ["regress", "spline"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["all.mcap"]  # no temporary left
    with LogReader(out) as r:
        assert {topics.angle("regress"), topics.angle("spline"), topics.repaired_image("regress")} <= set(r.channels())


def test_bad_model_and_wrong_kind(tracked, tiny, tmp_path):
    with pytest.raises(InputError, match="is a regress model, not diffusion"):
        repair(tracked, ["diffusion"], tmp_path / "x.mcap", model=tiny["regress"])
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a model")
    with pytest.raises(InputError, match="bad.safetensors"):
        repair(tracked, ["diffusion"], tmp_path / "y.mcap", model=bad)
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "y.mcap").exists()


@pytest.mark.parametrize("options,match", [
    ({"methods": ("diffusion", "diffusion")}, "each method once"),
    ({"methods": ("splines",)}, "`method` must be one of"),
    ({"methods": ()}, "at least one method"),
    ({"methods": ("diffusion", "regress"), "model": "m.safetensors"}, "`model` must be with exactly one learned method"),
    ({"methods": ("diffusion",), "samples": 0}, "`samples` must be >= 1"),
    ({"methods": ("diffusion",), "steps": 1001}, r"`steps` must be in \[1, 1000\]"),
    ({"methods": ("diffusion",), "prior": "cubic"}, "`prior` must be 'blend' or one of"),
    ({"methods": ("diffusion",), "strength": 0.0}, r"`strength` must be in \(0, 1\]"),
    ({"methods": ("diffusion",), "decode": "pixels"}, "`decode` must be residual or direct"),
])
def test_repair_config_checks_itself(options, match):
    with pytest.raises(ConfigError, match=match):
        RepairConfig(**options)


def test_repair_config_defaults_and_draws():
    import pickle

    cfg = RepairConfig(methods=["gp", "diffusion", "csdi"])
    assert cfg.methods == ("gp", "diffusion", "csdi") and cfg.frame_methods == ("diffusion",) and cfg.angle_methods == ("gp", "csdi")
    assert (cfg.draws("diffusion"), cfg.draws("csdi")) == (1, 8) and RepairConfig(samples=3).draws("csdi") == 3
    assert pickle.loads(pickle.dumps(cfg)) == cfg  # a batch worker receives it


@pytest.mark.node
def test_repaired_log_reads_in_mcap_core(tracked, tiny, tmp_path):
    """Fails, never skips, without Node.js (tests/test_node_reader.py's policy): leave it out by
    name with -m 'not node'."""
    from tests.test_node_reader import read_ts

    out = tmp_path / "r.mcap"
    repair(tracked, ["diffusion"], out, model=tiny["diffusion"], samples=2, steps=2)
    d = read_ts(out)
    ch = {c["topic"]: c for c in d["channels"]}
    img, ang = ch[topics.repaired_image("diffusion")], ch[topics.angle("diffusion")]
    assert img["schemaName"] == "foxglove.CompressedImage" and img["messageCount"] == img["decodedCount"] == 100
    assert ang["messageCount"] == ang["decodedCount"] > 0 and ang["metadata"]["tool"] == "det repair"


def test_aruco_reads_the_box_round_the_crop_as_it_reads_the_whole_frame(sim_log):
    # the repair reads each draw in the box round its pasted crop (crops.around), not the
    # whole frame; on real frames the two readings must agree
    from dettools import vision
    from dettools.repair.frames import crops
    from dettools.repair.frames.crops import around as _around
    from dettools.repair.frames.diffusion.pipeline import read_yaw as _yaw

    with LogReader(sim_log) as r:
        s = r.session()
        frames = [img for i, _, img in r.frames() if i % 7 == 0]
    det = vision.make_detector(s["scene.dictionary"])
    mid = int(s["scene.marker_id"])
    checked = 0
    for img in frames:
        m = vision.detect(det, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), mid)
        if m is None:
            continue
        side = crops.CROP_SIDES * float(vision.side(m.corners))
        x0, y0, x1, y1 = _around(m.center, side, img.shape)
        assert x1 - x0 < img.shape[1] or y1 - y0 < img.shape[0]  # a box, not the frame
        full, box = _yaw(det, img, mid), _yaw(det, img[y0:y1, x0:x1], mid)
        assert abs(full - box) < 0.01, (full, box)
        checked += 1
    assert checked >= 10


class _LossyModel:
    """A stand-in for the model: E averages 4x4 blocks, D repeats them (a lossy, linear round
    trip, as a real autoencoder blurs), and the 'denoiser' returns the prior's latents plus
    `shift` in the gap: it keeps the prior (shift 0) or changes it (see _lossy)."""

    def __init__(self, shift: float = 0.0, context: int = 2):
        from types import SimpleNamespace

        self.shift, self.cfg = shift, SimpleNamespace(context=context, mode="diffusion")
        self.device = torch.device("cpu")

    def encode(self, x):  # (T, 3, R, R) -> (T, 3, R/4, R/4)
        return torch.nn.functional.avg_pool2d(x, 4)

    def decode(self, z):  # (T, 3, R/4, R/4) -> (T, 3, R, R)
        return torch.nn.functional.interpolate(z, scale_factor=4, mode="nearest")


@pytest.fixture
def lossy(monkeypatch):
    """pipeline.fill with _LossyModel's sampling: the prior plus the model's shift in the gap."""

    def sample(model, z, gap, generator=None, steps=10, prior=None, strength=1.0):
        out = (z if prior is None else prior).clone()
        out[gap] += model.shift
        return out

    monkeypatch.setattr(pipeline, "sample_latents", sample)


def _clips(rng, R, K=2):
    return [rng.integers(0, 256, (R, R, 3), dtype=np.uint8) for _ in range(K)], [rng.integers(0, 256, (R, R, 3), dtype=np.uint8) for _ in range(K)]


def test_residual_decode_keeps_the_prior_where_the_model_does_and_adds_what_it_changes(lossy):
    rng = np.random.default_rng(0)
    R, g = 16, 3
    a, b = _clips(rng, R)
    warp = WarpPrior(rng.integers(40, 216, (g, R, R, 3), dtype=np.uint8))  # a sharp prior, unlike D's output
    gen = torch.Generator().manual_seed(0)
    direct = fill(_LossyModel(), a, b, g, Sampling(samples=2, residual=False), gen, warp)[0]
    kept = fill(_LossyModel(), a, b, g, Sampling(samples=2, residual=True), gen, warp)
    assert np.abs(direct.astype(int) - warp.crops).mean() > 10  # D's round trip blurs the prior...
    for sample in kept:  # ...the residual decode gives it back, every draw, where z keeps the prior
        sample = np.stack([sample[j] for j in range(len(sample))])
        assert np.abs(sample.astype(int) - warp.crops).max() <= 1
    changed = fill(_LossyModel(shift=0.1), a, b, g, Sampling(samples=1), gen, warp)[0]
    changed = np.stack([changed[j] for j in range(len(changed))])
    # the model's change, D(0.1) = 0.1 in [-1, 1], is 12.75 grey levels on top of the prior
    assert abs((changed.astype(int) - warp.crops).mean() - 12.75) < 1


def test_residual_decode_at_the_frames_resolution_adds_the_change_to_the_full_size_prior(lossy):
    """With warp.full (the prior cut at the frame's own resolution, P x P), the repaired crops
    are P x P: that prior exactly where the model keeps it, plus the change resized to P."""
    rng = np.random.default_rng(1)
    R, P, g = 16, 40, 3
    a, b = _clips(rng, R)
    full = rng.integers(40, 216, (g, P, P, 3), dtype=np.uint8)
    warp = WarpPrior(np.stack([cv2.resize(w, (R, R), interpolation=cv2.INTER_AREA) for w in full]), full)
    gen = torch.Generator().manual_seed(0)
    kept = fill(_LossyModel(), a, b, g, Sampling(samples=2), gen, warp)
    for sample in kept:
        sample = np.stack([sample[j] for j in range(len(sample))])
        assert sample.shape == (g, P, P, 3)
        assert np.abs(sample.astype(int) - full).max() <= 1
    changed = fill(_LossyModel(shift=0.1), a, b, g, Sampling(samples=1), gen, warp)[0]
    changed = np.stack([changed[j] for j in range(len(changed))])
    assert abs((changed.astype(int) - full).mean() - 12.75) < 0.5
    direct = fill(_LossyModel(), a, b, g, Sampling(samples=1, residual=False), gen, warp)[0]
    assert direct.shape == (g, R, R, 3)  # direct decoding is D(z) alone, at R


def test_a_gap_at_the_logs_start_takes_clip_b_for_both_sides(lossy):
    """No Clip_A: its K frames are Clip_B's first, repeated (the model has only seen two-sided gaps)."""
    seen = []

    class Spy(_LossyModel):
        def encode(self, x):
            seen.append(x.shape[0])
            return super().encode(x)

    rng = np.random.default_rng(2)
    _, b = _clips(rng, 16, K=2)
    (out,) = fill(Spy(), [], b, 3, Sampling(samples=1, residual=False), torch.Generator().manual_seed(0))
    assert seen == [4] and out.shape == (3, 16, 16, 3)  # 2 + 2 context crops encoded


def test_the_frame_repair_draws_the_evidence(sim_log_l4, tmp_path):
    """A 1 s lighting anomaly on the fast random trajectory: without the evidence the shipped
    model draws the GP's guess across the gap; with it, the GP fused with the angle read on the
    gain-restored frames. Valid frames are the log's either way."""
    inj, fdd, tr = tmp_path / "i.mcap", tmp_path / "f.mcap", tmp_path / "t.mcap"
    inject.run(sim_log_l4, inj, InjectConfig("lighting", 40, 70, seed=3))
    detect.run(inj, fdd, DEFAULT)
    track.run(fdd, tr, TrackConfig())
    out = {}
    for mode in ("none", "auto"):
        out[mode] = tmp_path / f"{mode}.mcap"
        (res,) = repair(tr, ["diffusion"], out[mode], evidence=mode)
        assert res["marker_read"] >= 0.9 * res["frames_repaired"]
    with LogReader(tr) as r:
        ti, ai = r.angles(topics.IMU_ANGLE)
    err = {}
    for mode, p in out.items():
        with LogReader(p) as r:
            t, a = r.angles(topics.angle("diffusion"))
        err[mode] = float(np.sqrt(np.mean((a[40:70] - np.interp(t[40:70], ti, ai)) ** 2)))
    assert err["auto"] < 1.5 and err["auto"] < 0.2 * err["none"], err  # 240 px frames: a small marker
    a, b = _images(out["none"], topics.repaired_image("diffusion")), _images(out["auto"], topics.repaired_image("diffusion"))
    assert a[:40] == b[:40] and a[70:] == b[70:]  # byte for byte outside the interval
