"""The real cameras' and scenes' anomalies (dettools/inject/real.py), each against a known
answer on a synthetic frame: the shadow's mask, the glare's saturation, the hand and its
shadow, the blur's length, the noise's sigma, the blocking's quality, the shake's pose."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dettools import inject, registry
from dettools.inject import InjectConfig, real

SHAPE = (240, 320)


def _fx(kind: str, seed: int = 3, **kw):
    return inject.effect(InjectConfig(kind=kind, start_frame=30, end_frame=60, seed=seed, **kw), SHAPE, np.random.default_rng(seed))


def _flat(v: int = 200) -> np.ndarray:
    return np.full((*SHAPE, 3), v, np.uint8)


def test_every_real_kind_is_injectable_and_keeps_the_frame_size():
    for kind in registry.REAL_KINDS:
        if kind in ("frozen", "dropped"):  # the frame before again; no frame at all (tests/test_stream_faults.py)
            continue
        out = _fx(kind)(_flat(), 0.5)
        assert out.shape == (*SHAPE, 3) and out.dtype == np.uint8, kind


def test_the_shadow_darkens_exactly_its_mask():
    fx = _fx("shadow")
    m = fx.mask(0.5)
    out = fx(_flat(), 0.5).astype(float)
    assert np.abs(out[..., 0] - np.round(200 * (1 - fx.level * m))).max() <= 1
    h, w = SHAPE
    assert m[h // 2, w // 2] > 0.95  # over the block at the middle of the interval
    assert (m < 0.01).mean() > 0.2  # a partial shadow: much of the frame keeps its light
    assert fx(_flat(), 0.02).mean() > fx(_flat(), 0.5).mean()  # it sweeps in


def test_glare_saturates_its_centre_and_leaves_the_far_frame():
    fx = _fx("glare")
    out = fx(_flat(100), 0.5)
    cx, cy = np.round(fx.centre).astype(int)
    assert (out[cy - 5 : cy + 5, cx - 5 : cx + 5] == 255).all()
    far = np.unravel_index(np.argmin(fx.blob(0.5)), SHAPE)
    assert abs(int(out[far][0]) - 100) <= 2


def test_the_hand_is_skin_and_its_shadow_darkens_beside_it():
    fx = _fx("hand")
    hand, shadow = fx.masks(0.5)
    out = fx(_flat(), 0.5).astype(float)
    on = hand == 255
    assert on.sum() > 0.03 * hand.size
    assert np.abs(out[on] - np.array(fx.skin)).max() <= 1
    beside = (hand == 0) & (shadow > 0.6)
    assert beside.any()  # the shadow falls off the hand, shifted
    assert np.abs(out[beside][:, 0] - np.round(200 * (1 - fx.SHADOW_DEPTH * shadow[beside]))).max() <= 1


def test_the_blur_spreads_an_edge_over_its_length():
    fx = _fx("blur")
    fx.angle = 0.0  # horizontal, to measure along a row
    img = np.zeros((*SHAPE, 3), np.uint8)
    img[:, SHAPE[1] // 2 :] = 255
    out = fx(img, 0.5)
    row = out[SHAPE[0] // 2, :, 0].astype(int)
    ramp = int(((row > 0) & (row < 255)).sum())
    assert abs(ramp - (fx.length(0.5) - 1)) <= 1, (ramp, fx.length(0.5))
    assert fx.length(0.5) == round(real.Blur.MAX * min(SHAPE))


def test_gaussian_noise_has_its_sigma():
    fx = _fx("gaussian")
    out = fx(_flat(128), 0.5).astype(float)
    assert abs(out.std() - fx.sigma) < 0.05 * fx.sigma and abs(out.mean() - 128) < 0.5


def test_blocking_is_the_low_quality_round_trip():
    fx = _fx("blocking")
    assert fx.quality == 6
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 256, (*SHAPE, 3)).astype(np.uint8), (0, 0), 2)
    out = fx(img, 0.5)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 6])
    assert np.array_equal(out, cv2.imdecode(buf, cv2.IMREAD_COLOR))
    # the detail inside an 8x8 block is mostly gone
    inner = lambda a: a[:232, :312, 0].astype(float).reshape(29, 8, 39, 8).std(axis=(1, 3)).mean()  # noqa: E731
    assert inner(out) < 0.5 * inner(img)


def test_the_shake_moves_a_dot_by_its_pose():
    fx = _fx("shake")
    img = np.zeros((*SHAPE, 3), np.uint8)
    x0, y0 = 100, 80
    cv2.circle(img, (x0, y0), 3, (255, 255, 255), -1)
    for p in (0.2, 0.5, 0.8):
        out = fx(img, p)[..., 0].astype(float)
        ys, xs = np.nonzero(out > 0)
        cx, cy = (out[ys, xs] * xs).sum() / out[ys, xs].sum(), (out[ys, xs] * ys).sum() / out[ys, xs].sum()
        ex, ey = fx.matrix(p) @ np.array([x0, y0, 1.0])
        assert abs(cx - ex) < 0.3 and abs(cy - ey) < 0.3
    poses = np.array([fx.pose(i / 30) for i in range(30)])
    assert 0.5 < poses[:, 2].std() / fx.rms[2] < 1.5  # about its RMS roll


@pytest.mark.parametrize("kind", [k for k in registry.REAL_KINDS if k not in ("frozen", "dropped")])
def test_a_real_kind_is_seeded(kind):
    a, b = _fx(kind, seed=9), _fx(kind, seed=9)
    assert np.array_equal(a(_flat(120), 0.4), b(_flat(120), 0.4))
