"""Angle-space baselines: exactness where it is owed, accuracy on sinusoids, and the pass."""

from __future__ import annotations

import numpy as np
import pytest

from dettools import detect, inject, registry, repair, topics, track
from dettools.detect import DEFAULT
from dettools.errors import InputError
from dettools.inject import InjectConfig
from dettools.log import LogReader
from dettools.repair import RepairConfig
from dettools.repair.series import angles
from dettools.repair.series.baselines import METHODS
from dettools.track import TrackConfig

T = np.arange(150) / 30
GAP = (T >= 2) & (T < 3)


def rmse(est, truth) -> float:
    return float(np.sqrt(np.mean((np.asarray(est) - truth) ** 2)))


def repair_angles(src, methods, out, force=False):
    return angles.run(src, out, RepairConfig(methods=tuple(methods), evidence="none"), force=force)[0]  # the interval lost: known fills


def test_the_baselines_are_the_registrys_angle_methods():
    assert tuple(METHODS) == registry.ANGLE_METHODS


def test_linear_and_spline_are_exact_where_they_must_be():
    ramp = 3 * T - 1
    np.testing.assert_allclose(METHODS["linear"](T[~GAP], ramp[~GAP], T[GAP]), ramp[GAP], atol=1e-9)
    cubic = T**3 - 2 * T
    np.testing.assert_allclose(METHODS["spline"](T[~GAP], cubic[~GAP], T[GAP]), cubic[GAP], atol=1e-6)


@pytest.mark.parametrize("method,tol", [("smoothing-spline", 0.6), ("kalman", 0.6), ("gp", 0.6), ("linear", 0.6)])
def test_slow_sinusoid_with_noise(method, tol):
    """L1 (gamma = 0.002 per frame) with 0.5 deg noise and a 1 s gap. No constant fill passes:
    the best one (the gap's own mean of the truth) is 1.29 deg off."""
    truth = 20 * np.sin(2 * np.pi * 0.002 * np.arange(150))
    y = truth + np.random.default_rng(0).normal(0, 0.5, 150)
    assert rmse(METHODS[method](T[~GAP], y[~GAP], T[GAP]), truth[GAP]) < tol
    assert rmse(truth[GAP].mean(), truth[GAP]) > 2 * tol


def test_the_smoothing_spline_follows_a_fast_sine_that_scipys_own_smoothing_flattens():
    """1.5 Hz, 20 deg, 0.16 deg noise: scipy's GCV search (lam=None) stops near lambda 100 and
    flattens it (13.7 deg RMS off the samples themselves); the grid search finds the minimum."""
    from scipy.interpolate import make_smoothing_spline

    truth = 20 * np.sin(2 * np.pi * 1.5 * T)
    y = truth + np.random.default_rng(0).normal(0, 0.16, 150)
    assert rmse(make_smoothing_spline(T[~GAP], y[~GAP])(T[~GAP]), truth[~GAP]) > 10  # the failure this guards against
    assert rmse(METHODS["smoothing-spline"](T[~GAP], y[~GAP], T[~GAP]), truth[~GAP]) < 0.15


@pytest.mark.parametrize("method,noise,tol", [("linear", 0.5, 1.0), ("fft", 0.5, 1.0), ("fft-iterative", 0.5, 0.5), ("smoothing-spline", 0.5, 0.5),
                                              ("kalman", 0.5, 0.5), ("gp", 0.5, 0.5), ("spline", 0.0, 0.05)])
def test_one_cycle_sinusoid_is_filled_far_better_than_any_constant(method, noise, tol):
    """One cycle over the 5 s log (band-limited on the frame grid) and a 1 s gap: the best
    constant fill is 6.97 deg off. The interpolating spline passes through every noisy sample
    (and carries their noise's slope across the gap: 3.4 deg here), so it is checked noiseless."""
    truth = 20 * np.sin(2 * np.pi * np.arange(150) / 150)
    y = truth + np.random.default_rng(0).normal(0, noise, 150)
    assert rmse(METHODS[method](T[~GAP], y[~GAP], T[GAP]), truth[GAP]) < tol
    assert rmse(truth[GAP].mean(), truth[GAP]) > 5 * tol


def test_the_gp_fits_a_long_window_on_thinned_samples_and_conditions_on_all(monkeypatch):
    """A 10 s window of 0.9 Hz turns (L3) with 0.3 deg noise and a 1 s gap: 270 samples, over
    FIT_SAMPLES, so the hyperparameters come from every second one. The fill is as close to the
    truth as the whole fit's, and it conditions on every sample (it differs from a fill of the
    thinned samples alone); at FIT_SAMPLES samples or fewer nothing is thinned."""
    from dettools.repair.series import baselines

    t = np.arange(300) / 30
    truth = 20 * np.sin(2 * np.pi * 0.9 * t)
    y = truth + np.random.default_rng(3).normal(0, 0.3, 300)
    gap = (t >= 5) & (t < 6)
    thinned = baselines.gp(t[~gap], y[~gap], t[gap])
    assert rmse(thinned, truth[gap]) < 0.1
    assert np.max(np.abs(thinned - baselines.gp(t[~gap][::2], y[~gap][::2], t[gap]))) > 1e-3
    short = baselines.gp(T[~GAP], y[:150][~GAP], T[GAP])  # 120 samples
    monkeypatch.setattr(baselines, "FIT_SAMPLES", 10**6)
    assert rmse(thinned, truth[gap]) < 1.5 * rmse(baselines.gp(t[~gap], y[~gap], t[gap]), truth[gap])
    np.testing.assert_array_equal(short, baselines.gp(T[~GAP], y[:150][~GAP], T[GAP]))


def test_paper_fft_is_one_pass_and_iterating_helps_on_l2():
    """At gamma = 0.01 the single pass fills a 1 s gap near the mean (up to 25 deg off, as the
    paper's Table III has FFT at 22-25 deg); Gerchberg-Papoulis iterations recover the sine. Over
    14 gap positions across the sine (pooled RMSE): fft-iterative 3.65 deg, fft 16.1, the last
    valid angle held 15.7, the gap's own mean (an oracle: it knows the hidden truth) 7.9. A
    straight line across the gap does about as well as the iterations (4.1): the bound is not
    set against it."""
    truth = 20 * np.sin(2 * np.pi * 0.01 * np.arange(150))
    y = truth + np.random.default_rng(0).normal(0, 0.5, 150)
    sq = {"fft": [], "fft-iterative": [], "held": [], "mean": []}
    for s in range(30, 100, 5):
        gap = (np.arange(150) >= s) & (np.arange(150) < s + 30)
        for m in ("fft", "fft-iterative"):
            sq[m].append((METHODS[m](T[~gap], y[~gap], T[gap]) - truth[gap]) ** 2)
        sq["held"].append((y[s - 1] - truth[gap]) ** 2)
        sq["mean"].append((truth[gap].mean() - truth[gap]) ** 2)
    err = {m: float(np.sqrt(np.mean(np.concatenate(v)))) for m, v in sq.items()}
    assert err["fft"] > 10, err  # the one pass falls to the mean
    assert err["fft-iterative"] < 0.5 * min(err["fft"], err["held"], err["mean"]), err


def test_stronger_baselines_beat_the_papers_on_a_faster_sine():
    truth = 20 * np.sin(2 * np.pi * 0.01 * np.arange(150))
    y = truth + np.random.default_rng(1).normal(0, 0.5, 150)
    err = {m: np.sqrt(np.mean((f(T[~GAP], y[~GAP], T[GAP]) - truth[GAP]) ** 2)) for m, f in METHODS.items()}
    assert min(err["gp"], err["kalman"]) < min(err["spline"], err["fft"])


def test_repair_pass_fills_every_frame(sim_log, tmp_path):
    src, fdd, tr, out = (tmp_path / f"{n}.mcap" for n in ("i", "f", "t", "r"))
    inject.run(sim_log, src, InjectConfig("occlusion", 60, 90, seed=1))
    detect.run(src, fdd, DEFAULT)
    track.run(fdd, tr, TrackConfig())
    with pytest.raises(InputError, match="no /fdd/intervals: run `det detect` first"):
        repair_angles(src, ["gp"], tmp_path / "x.mcap")
    (res,) = repair_angles(tr, ["gp"], out)
    assert res["filled"] >= 30
    with LogReader(out) as r:
        t, a = r.angles(topics.angle("gp"))
        tc, ac = r.angles(topics.ANGLE_CAMERA)
        ti, ai = r.angles(topics.IMU_ANGLE)
    assert len(t) == 100 and np.isfinite(a).all()
    cam = dict(zip(tc.tolist(), ac.tolist()))
    outside = [i for i in range(100) if not 55 <= i < 95 and t[i] in cam]
    assert len(outside) >= 50 and all(a[i] == cam[t[i]] for i in outside)  # valid frames keep the tracked angle
    x = np.interp(t, ti, ai)
    assert rmse(a[60:90], x[60:90]) < 3.0
    assert rmse(x[60:90].mean(), x[60:90]) > 3.0  # no constant fill of the gap passes


def test_several_methods_in_one_pass_and_the_input_is_safe(sim_log, tmp_path):
    from dettools.errors import ConfigError, OutputError

    fdd, tr, out = tmp_path / "f.mcap", tmp_path / "t.mcap", tmp_path / "r.mcap"
    detect.run(sim_log, fdd, DEFAULT)  # a clean log: /fdd/intervals exists and is empty
    track.run(fdd, tr, TrackConfig())  # ... and survives the next pass
    with pytest.raises(OutputError, match="is the input file"):
        repair_angles(tr, ["linear", "spline"], tr, force=True)
    with pytest.raises(ConfigError, match="each method once"):
        repair_angles(tr, ["linear", "linear"], out)
    repair_angles(tr, ["linear", "spline"], out)
    with LogReader(out) as r:
        assert r.count(topics.FDD_INTERVALS) == 0 and topics.FDD_INTERVALS in r.channels()
        assert r.count(topics.angle("linear")) == r.count(topics.angle("spline")) == 100
        assert r.channels()[topics.angle("spline")].metadata["input"] == "t.mcap"


def test_period_is_found_finer_than_the_fft_grid_and_the_gp_continues_a_turn_past_one_period():
    """L3 (gamma = 0.03 per frame: a 1.11 s period) with a 1.5 s gap, longer than the period.
    An FFT of the 5 s grid has 0.2 Hz bins (periods 1.0 or 1.25 s); the Lomb-Scargle peak is
    within 1%, and the GP started there carries the turn across the gap."""
    from dettools.repair.series.baselines import period

    gap = (T >= 1.75) & (T < 3.25)
    truth = 20 * np.sin(2 * np.pi * 0.03 * np.arange(150))
    y = truth + np.random.default_rng(2).normal(0, 0.5, 150)
    assert abs(period(T[~gap], y[~gap]) - 1 / 0.9) < 0.01 / 0.9
    est = METHODS["gp"](T[~gap], y[~gap], T[gap])
    assert np.sqrt(np.mean((est - truth[gap]) ** 2)) < 1.0


def test_period_and_gp_take_repeated_and_unordered_times():
    """A sample spacing from the distinct times: repeated stamps are no zero step, and order
    does not matter (the fit is the same on the reversed samples). A 0.9 Hz sine over 3.3 s (three
    cycles, as the frequency grid resolves the peak to 1%): its period is 1/0.9 s."""
    from dettools.repair.series.baselines import period

    t = np.concatenate([[0.0, 0.0, 0.0, 0.0], T[1:100]])
    y = 20 * np.sin(2 * np.pi * 0.9 * t)
    assert abs(period(t, y) - 1 / 0.9) < 0.01 / 0.9
    assert period(t[::-1].copy(), y[::-1].copy()) == period(t, y)
    tq = np.array([2.1, 2.2])
    np.testing.assert_allclose(METHODS["gp"](t[::-1].copy(), y[::-1].copy(), tq), METHODS["gp"](t, y, tq), atol=1e-3)


def test_each_run_is_filled_from_the_observations_within_span_of_it():
    """A long series (1200 frames at 30 fps) with two gaps 600 frames apart: each is filled from
    the valid frames within angles.SPAN of it, so changing the series far from a gap (here the
    other gap's surroundings) leaves its fill exactly as it was, and a log of at most SPAN frames
    is filled from all of it, as one fit."""
    n = 1200
    times = (np.arange(n) * 1e9 / 30).astype(np.int64)
    y = 20 * np.sin(2 * np.pi * 0.4 * np.arange(n) / 30)
    valid = np.ones(n, bool)
    valid[300:330] = valid[900:930] = False
    runs = angles.windows(~valid, valid)
    assert [(lo, hi) for lo, hi, _ in runs] == [(300 - angles.SPAN, 330 + angles.SPAN), (900 - angles.SPAN, 930 + angles.SPAN)]
    for m in ("gp", "kalman", "fft"):
        out, _ = angles._baseline("x", m, times, y, valid)
        y2 = y.copy()
        y2[700:1200] += 15  # far from the first gap: beyond SPAN frames
        out2, _ = angles._baseline("x", m, times, y2, valid)
        assert np.array_equal(out[300:330], out2[300:330]), m
        assert not np.allclose(out[900:930], out2[900:930]), m
    # `only` fills just the run that meets it, and gives it as the whole fill does
    whole, _ = angles._baseline("x", "gp", times, y, valid)
    part, _ = angles._baseline("x", "gp", times, y, valid, only=(900, 901))
    assert np.array_equal(part[300:330], y[300:330])  # left as the series has it
    assert np.array_equal(part[900:930], whole[900:930])
    # a short log: one fit on every valid frame, the same as the baseline on all of them
    short, ok = times[:150], valid[:150].copy()
    ok[40:60] = False
    ok[100:110] = False
    assert len(angles.windows(~ok, ok)) == 1
    fill, _ = angles._baseline("x", "gp", short, y[:150], ok)
    ts = (short - short[0]) / 1e9
    assert np.array_equal(fill[~ok], METHODS["gp"](ts[ok], y[:150][ok], ts[~ok]))


def test_a_window_with_too_few_observations_widens():
    """A run whose SPAN frames each side hold fewer than MIN_VALID valid frames is filled from a
    wider window (doubling), not from nothing."""
    n = 1000
    valid = np.zeros(n, bool)
    valid[::200] = True  # five valid frames, 200 apart
    q = np.zeros(n, bool)
    q[500:510] = True
    [(lo, hi, idx)] = angles.windows(q, valid)
    assert valid[lo:hi].sum() >= angles.MIN_VALID and list(idx) == list(range(500, 510))


def test_a_log_with_nothing_to_repair_is_read_once_before_its_copy(sim_log, tmp_path, monkeypatch):
    """No interval: no stretch and no evidence to gather first, so the frame pass's scan is the
    one whole read before the copy (it gives the tracked angle its frame times and angles)."""
    fdd, tr = tmp_path / "f.mcap", tmp_path / "t.mcap"
    detect.run(sim_log, fdd, DEFAULT)
    track.run(fdd, tr, TrackConfig())
    reads, read_through = [], LogReader.read_through
    monkeypatch.setattr(LogReader, "read_through", lambda self, t: reads.append(list(t)) or read_through(self, t))
    for methods in (("gp", "diffusion"), ("diffusion",)):
        reads.clear()
        repair.run(tr, tmp_path / "r.mcap", RepairConfig(methods=methods), force=True)
        assert reads == [[topics.CAMERA_IMAGE, topics.marker(topics.CAMERA_IMAGE)]], methods  # the scan's
        with LogReader(tmp_path / "r.mcap") as r:
            assert r.count(topics.angle("diffusion")) == r.count(topics.ANGLE_CAMERA) > 0
