"""FDD's image-quality rules (dettools/detect/quality.py): the statistics on synthetic frames of
known answer (a blurred, a noisier, a saturated, a shifted frame), the two-way running
reference, the shake's run and its jump back, and the reasons the intervals take."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from dettools.detect import DEFAULT, PAPER, quality
from dettools.detect.flags import Flags, reason


def _scene(seed: int = 0, shape=(360, 480)) -> np.ndarray:
    """A textured grey frame (blurred noise: detail at every scale the rules look at)."""
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, shape).astype(np.uint8), (0, 0), 3)


def test_the_statistics_see_blur_noise_smoothing_and_saturation():
    g = _scene()
    hf, sigma, sat = quality.stats(quality.working(g), g)
    blurred = cv2.GaussianBlur(g, (0, 0), 6)
    assert quality.stats(quality.working(blurred), blurred)[0] < 0.5 * hf
    # the noise estimate reads a known sigma added to a smooth frame (Immerkaer: blind to the scene's ramps)
    smooth = cv2.GaussianBlur(g, (0, 0), 8)
    rng = np.random.default_rng(1)
    for sd in (5.0, 20.0):
        noisy = np.clip(smooth + rng.normal(0, sd, g.shape), 0, 255).astype(np.uint8)
        assert abs(quality.stats(quality.working(noisy), noisy)[1] - sd) < 0.15 * sd
    # JPEG at quality 6 takes the sensor's noise away
    noisy = np.clip(smooth + rng.normal(0, 5, g.shape), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", noisy, [cv2.IMWRITE_JPEG_QUALITY, 6])
    blocky = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    assert quality.stats(quality.working(blocky), blocky)[1] < 0.5 * quality.stats(quality.working(noisy), noisy)[1]
    white = g.copy()
    white[:90, :120] = 255  # a sixteenth of the frame saturated
    assert abs(quality.stats(quality.working(white), white)[2] - sat - 1 / 16) < 0.01


def test_the_shift_is_the_frames_translation():
    g = _scene(shape=(480, 640))
    s = quality.Shift()
    assert np.isnan(s(quality.working(g)))
    moved = np.roll(g, (8, -12), axis=(0, 1))  # 8 down, 12 left at 480 x 640: (3, 4.5) px at the working size (180 x 240)
    # the windowed tiles' phase correlation reads a shift of a few px some 20% short; the
    # limit was measured with it (docs/fdd.md)
    assert 0.7 * np.hypot(3, 4.5) < s(quality.working(moved)) < 1.05 * np.hypot(3, 4.5)
    assert 0.7 * np.hypot(3, 4.5) < s(quality.working(g))  # the jump back
    assert s(quality.working(g)) < 0.1
    assert quality.shake_limit(DEFAULT) == DEFAULT.shake_px / 4  # a 720p frame's quarter


def test_a_transient_change_is_flagged_a_lasting_one_not():
    rng = np.random.default_rng(0)
    hf = np.r_[np.full(40, 3.0), np.full(20, 1.5), np.full(40, 3.0)] + rng.normal(0, 0.03, 100)
    sigma, sat, nan = np.full(100, 2.0), np.full(100, 0.02), np.full(100, np.nan)
    q = quality.flags(hf, sigma, sat, nan, DEFAULT, 1.0)
    assert np.flatnonzero(q.blur).tolist() == list(range(40, 60)) and not (q.grain.any() or q.smoothed.any() or q.glare.any())
    # a new light level, 5 s into a 10 s log: the median on either side is that side's level
    lasting = np.r_[np.full(150, 3.0), np.full(150, 1.5)]
    q2 = quality.flags(lasting, np.full(300, 2.0), np.full(300, 0.02), np.full(300, np.nan), DEFAULT, 1.0)
    assert not q2.blur.any()
    glare = sat.copy()
    glare[30:45] += 0.1
    assert np.flatnonzero(quality.flags(np.full(100, 3.0), sigma, glare, nan, DEFAULT, 1.0).glare).tolist() == list(range(30, 45))
    noisy, smooth = sigma.copy(), sigma.copy()
    noisy[50:70], smooth[50:70] = 6.0, 0.5  # Gaussian noise; heavy compression
    assert np.flatnonzero(quality.flags(np.full(100, 3.0), noisy, sat, nan, DEFAULT, 1.0).grain).tolist() == list(range(50, 70))
    assert np.flatnonzero(quality.flags(np.full(100, 3.0), smooth, sat, nan, DEFAULT, 1.0).smoothed).tolist() == list(range(50, 70))


def test_the_shake_runs_over_the_shaken_frames_and_the_rest_poses_it_passes():
    n = 40
    shift = np.full(n, 0.1)
    shift[10:21] = 3.0
    shift[14:17] = 0.2  # three frames passing the rest pose: still the shake
    shift[30:33] = 3.0
    q = quality.flags(np.full(n, 3.0), np.full(n, 2.0), np.full(n, 0.02), shift, DEFAULT, 1.0)
    assert np.flatnonzero(q.shake).tolist() == list(range(10, 21)) + [30, 31, 32]
    assert not quality.flags(np.full(n, 3.0), np.full(n, 2.0), np.full(n, 0.02), shift, PAPER, 1.0).shake.any()  # off in the paper's preset


def test_the_quality_reasons_follow_the_papers():
    z = np.zeros(6, bool)
    q = quality.Quality(np.array([0, 0, 1, 1, 0, 0], bool), np.array([0, 1, 1, 0, 0, 0], bool), z, z, z)
    f = Flags(z, np.array([0, 0, 1, 0, 0, 0], bool), z, None, q)
    assert f.any().tolist() == [False, True, True, True, False, False]
    assert reason(f, 1, 4) == "blur"  # frame 1: blur alone
    assert reason(f, 2, 4) == "edge-intrusion"  # frame 2: the paper's rule first, then glare
    off = replace(DEFAULT, blur_drop=0, grain_rise=0, smooth_drop=0, glare_share=0, shake_px=0)
    assert not any(a.any() for a in quality.flags(np.r_[3, 3, 1, 1, 3, 3.0], np.r_[2, 2, 9, 0.1, 2, 2.0], np.full(6, 0.5), np.full(6, 9.0), off, 1.0))
