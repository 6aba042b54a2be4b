"""Same input and parameters, same output: every pass run twice gives byte-identical logs
(passes carry no wall-clock time; sampling is seeded)."""

from __future__ import annotations

from dettools import detect, inject, repair, replay, track
from dettools.inject import InjectConfig
from dettools.log.recover import recover
from dettools.repair.config import RepairConfig
from dettools.replay import ReplayConfig
from dettools.track import TrackConfig
from tests.conftest import sha256


def test_every_pass_twice_gives_the_same_bytes(sim_log, tmp_path):
    def twice(step, src):
        a, b = tmp_path / f"{step.__name__}-a.mcap", tmp_path / f"{step.__name__}-b.mcap"
        step(src, a)
        step(src, b)
        assert sha256(a) == sha256(b), f"{step.__name__} is not deterministic"
        return a

    def injected(src, out):
        inject.run(src, out, InjectConfig(kind="noise", start_frame=40, end_frame=60, seed=3))

    def detected(src, out):
        detect.run(src, out, detect.DEFAULT)

    def tracked(src, out):
        track.run(src, out, TrackConfig())

    def repaired(src, out):
        repair.run(src, out, RepairConfig(methods=("spline", "fft", "smoothing-spline", "kalman", "gp", "csdi", "diffusion"), samples=2, seed=5, stretches=2))

    def replayed(src, out):
        replay.run(src, out, ReplayConfig(target="/angle/diffusion"))

    def recovered(src, out):
        recover(src, out)

    log = sim_log
    for step in (injected, detected, tracked, repaired, replayed, recovered):
        log = twice(step, log)
