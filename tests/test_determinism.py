"""Same input and parameters, same output: every pass run twice gives byte-identical logs
(passes carry no wall-clock time; sampling is seeded)."""

from __future__ import annotations

from dettools.detect import DEFAULT, detect
from dettools.inject import InjectConfig, inject
from dettools.log.recover import recover
from dettools.repair import repair
from dettools.replay import ReplayConfig, replay
from dettools.track import TrackConfig, track
from tests.conftest import sha256


def test_every_pass_twice_gives_the_same_bytes(sim_log, tmp_path):
    def twice(step, src):
        a, b = tmp_path / f"{step.__name__}-a.mcap", tmp_path / f"{step.__name__}-b.mcap"
        step(src, a)
        step(src, b)
        assert sha256(a) == sha256(b), f"{step.__name__} is not deterministic"
        return a

    def injected(src, out):
        inject(src, InjectConfig(kind="noise", start_frame=40, end_frame=60, seed=3), out)

    def detected(src, out):
        detect(src, DEFAULT, out)

    def tracked(src, out):
        track(src, TrackConfig(), out)

    def repaired(src, out):
        repair(src, ["spline", "fft", "smoothing-spline", "kalman", "gp", "csdi", "diffusion"], out, samples=2, seed=5)

    def replayed(src, out):
        replay(src, ReplayConfig(target="/angle/diffusion"), out)

    def recovered(src, out):
        recover(src, out)

    log = sim_log
    for step in (injected, detected, tracked, repaired, replayed, recovered):
        log = twice(step, log)
