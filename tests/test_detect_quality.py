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


def test_the_statistics_see_blur_noise_and_saturation():
    g = _scene()
    hf, sat = quality.stats(quality.quarter(g), g)
    blurred = cv2.GaussianBlur(g, (0, 0), 6)
    assert quality.stats(quality.quarter(blurred), blurred)[0] < 0.5 * hf
    noisy = np.clip(g + np.random.default_rng(1).normal(0, 20, g.shape), 0, 255).astype(np.uint8)
    assert quality.stats(quality.quarter(noisy), noisy)[0] > 1.3 * hf
    white = g.copy()
    white[:90, :120] = 255  # a sixteenth of the frame saturated
    assert abs(quality.stats(quality.quarter(white), white)[1] - sat - 1 / 16) < 0.01


def test_the_shift_is_the_frames_translation():
    g = _scene(shape=(480, 640))
    s = quality.Shift(limit=1.0)
    assert np.isnan(s(quality.quarter(g))[0])
    moved = np.roll(g, (8, -12), axis=(0, 1))  # 8 down, 12 left at full size: (3, 2) px at a quarter
    # the windowed tiles' phase correlation reads a shift of a few px some 20% short; the
    # thresholds were measured with it (docs/fdd.md)
    d, back = s(quality.quarter(moved))
    assert 0.7 * np.hypot(3, 2) < d < 1.05 * np.hypot(3, 2) and abs(back - d) < 1e-6  # a run opens: measured from the rest pose too
    d, back = s(quality.quarter(g))  # the jump back
    assert 0.7 * np.hypot(3, 2) < d and back < 0.3
    d, back = s(quality.quarter(g))
    assert d < 0.1 and np.isnan(back)
    assert quality.shake_limit(DEFAULT, (720, 1280)) == DEFAULT.shake_px / 4


def test_a_transient_change_is_flagged_a_lasting_one_not():
    hf = np.r_[np.full(40, 3.0), np.full(20, 1.5), np.full(40, 3.0)] + np.random.default_rng(0).normal(0, 0.03, 100)
    sat = np.full(100, 0.02)
    nan = np.full(100, np.nan)
    q = quality.flags(hf, sat, nan, nan, DEFAULT, 1.0)
    assert np.flatnonzero(q.blur).tolist() == list(range(40, 60)) and not q.grain.any() and not q.glare.any()
    # a new light level, 5 s into a 10 s log: the median on either side is that side's level
    lasting = np.r_[np.full(150, 3.0), np.full(150, 1.5)]
    q2 = quality.flags(lasting, np.full(300, 0.02), np.full(300, np.nan), np.full(300, np.nan), DEFAULT, 1.0)
    assert not q2.blur.any() and not q2.grain.any()
    glare = sat.copy()
    glare[30:45] += 0.05
    assert np.flatnonzero(quality.flags(np.full(100, 3.0), glare, nan, nan, DEFAULT, 1.0).glare).tolist() == list(range(30, 45))


def test_the_shake_runs_over_the_shaken_frames_not_the_jump_back():
    n = 40
    shift, back = np.full(n, 0.1), np.full(n, np.nan)
    shift[10:21], back[10:21] = 3.0, 4.0  # frames 10..19 shaken, frame 20 the jump back ...
    back[20] = 0.2  # ... where it lines up with frame 9 again
    q = quality.flags(np.full(n, 3.0), np.full(n, 0.02), shift, back, DEFAULT, 1.0)
    assert np.flatnonzero(q.shake).tolist() == list(range(10, 20))
    assert not quality.flags(np.full(n, 3.0), np.full(n, 0.02), shift, back, PAPER, 1.0).shake.any()  # off in the paper's preset


def test_the_quality_reasons_follow_the_papers():
    z = np.zeros(6, bool)
    q = quality.Quality(np.array([0, 0, 1, 1, 0, 0], bool), np.array([0, 1, 1, 0, 0, 0], bool), z, z)
    f = Flags(z, np.array([0, 0, 1, 0, 0, 0], bool), z, None, q)
    assert f.any().tolist() == [False, True, True, True, False, False]
    assert reason(f, 1, 4) == "blur"  # frame 1: blur alone
    assert reason(f, 2, 4) == "edge-intrusion"  # frame 2: the paper's rule first, then glare
    off = replace(DEFAULT, blur_drop=0, grain_rise=0, glare_share=0, shake_px=0)
    nan = np.full(6, np.nan)
    assert not any(a.any() for a in quality.flags(np.r_[3, 3, 1, 1, 3, 3.0], np.full(6, 0.5), nan, nan, off, 1.0))
