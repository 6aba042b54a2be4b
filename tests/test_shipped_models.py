"""The shipped models (dettools/models/) against a known answer, through `det`: a seeded sim
session with a 1 s lighting anomaly at known frames, detected, tracked, repaired by the three
learned methods and replayed on the robot by the shipped policy.

Each model must beat what a trivial answer scores on the same log: a repaired angle closer to
the IMU inside the interval than a straight line across it, the last valid angle held, or the
interval's own mean of the IMU, and a replay closer to the IMU than a hand that stays still.
The bounds sit between the two (the trivial answers' RMSE is computed here and checked to fail
them), so a model that drew nothing useful cannot pass."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from dettools import registry, topics
from dettools.cli import main
from dettools.log.reader import LogReader

S, E = 40, 70  # the anomaly: frames 40..69 of a 120-frame session (1 s at 30 FPS)
LEARNED = registry.LEARNED_METHODS
# the learned methods (about 1.5-2.1 deg here); a straight line across the interval scores
# about 2.6, its own mean of the IMU 7.7, the last valid angle held 14
REPAIR_BOUND_DEG = 2.4
REPLAY_BOUND_DEG = 3.0  # the shipped policy; a still hand scores about 12 here


def det(*args: str) -> str:
    res = CliRunner().invoke(main, list(args), catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return res.stdout


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """(tracked and repaired log, replayed log, repair's stdout, replay's stdout)."""
    d = tmp_path_factory.mktemp("shipped")
    raw, inj, fdd, trk, rep, rob = (str(d / f"{n}.mcap") for n in ("raw", "inj", "fdd", "trk", "rep", "rob"))
    det("record", "--source", "sim", "--speed", "L2", "--seed", "3", "--seconds", "4", "--width", "240", "--height", "240", "-o", raw)
    det("inject", raw, "--kind", "lighting", "--interval", f"{S}:{E}", "-o", inj)
    det("detect", inj, "-o", fdd)
    det("track", fdd, "-o", trk)
    repaired = det("repair", trk, *(a for m in LEARNED for a in ("--method", m)), "--stretches", "0", "-o", rep)  # the models, not the bands
    replayed = det("replay", rep, "--target", topics.IMU_ANGLE, "-o", rob)
    return rep, rob, repaired, replayed


def _rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2)))


def _imu_at_frames(r: LogReader) -> tuple[np.ndarray, np.ndarray]:
    ft = r.frame_times()
    ti, ai = r.angles(topics.IMU_ANGLE)
    return ft, np.interp(ft, ti, ai)


def test_the_known_interval_is_detected(pipeline):
    rep, _, _, _ = pipeline
    with LogReader(rep) as r:
        found = [(iv.start_frame, iv.end_frame) for iv in r.intervals(topics.FDD_INTERVALS)]
        assert r.count(topics.CAMERA_IMAGE) == 120
    assert found == [(S, E)]  # what the repair fills is the injected interval, no more


@pytest.mark.parametrize("method", LEARNED)
def test_the_learned_repair_follows_the_imu_where_a_held_angle_does_not(pipeline, method):
    rep, _, stdout, _ = pipeline
    assert f"{method}: " in stdout
    with LogReader(rep) as r:
        ft, imu = _imu_at_frames(r)
        tc, ac = r.angles(topics.ANGLE_CAMERA)
        t, a = r.angles(topics.angle(method))
    assert len(t) == len(ft) and np.array_equal(t, ft)  # one angle per frame, the gap filled
    assert np.isfinite(a).all()
    inside = slice(S, E)
    before, after = tc < ft[S], tc >= ft[E - 1]
    trivial = {  # the trivial fills, each of which must fail the bound
        "held": np.full(E - S, ac[before][-1]),  # the last valid tracked angle, held
        "linear": np.interp(ft[inside], [tc[before][-1], tc[after][0]], [ac[before][-1], ac[after][0]]),  # a line across the interval
        "mean": np.full(E - S, imu[inside].mean()),  # the interval's own mean (an oracle)
    }
    scores = {k: _rmse(v, imu[inside]) for k, v in trivial.items()}
    got = _rmse(a[inside], imu[inside])
    assert min(scores.values()) > REPAIR_BOUND_DEG, f"the log no longer tells a model from a trivial fill ({scores})"
    assert got < REPAIR_BOUND_DEG, f"{method}: RMSE {got:.2f} deg against the IMU in {S}:{E} (the trivial fills: {scores})"


@pytest.mark.parametrize("method", ("diffusion", "regress"))
def test_the_frame_models_write_a_repaired_frame_for_every_gap_frame(pipeline, method):
    rep, _, _, _ = pipeline
    with LogReader(rep) as r:
        n = r.count(topics.repaired_image(method))
    assert n == 120  # the whole video, the gap's frames replaced


def test_the_shipped_policy_follows_the_imu_where_a_still_hand_does_not(pipeline):
    _, rob, _, stdout = pipeline
    with LogReader(rob) as r:
        ft, imu = _imu_at_frames(r)
        t, a = r.angles(topics.robot_angle("imu"))
    assert np.array_equal(t, ft) and np.isfinite(a).all()
    got = _rmse(a, imu)
    still = min(_rmse(np.full_like(imu, c), imu) for c in (imu[0], np.median(imu), imu.mean()))
    assert still > REPLAY_BOUND_DEG, f"the log no longer tells a policy from a still hand ({still:.2f} deg)"
    assert got < REPLAY_BOUND_DEG, f"the policy's RMSE is {got:.2f} deg (a still hand: {still:.2f})"
    assert f"RMSE {got:.2f} deg" in stdout  # what `det replay` prints is what the log holds
