"""Camera-stream faults: a frozen stream injected, found by FDD, and never trusted
by a later stage."""

from __future__ import annotations

import numpy as np
import pytest

from dettools import detect, inject, topics
from dettools import track as track_stage
from dettools.detect.flags import Flags, anomalous_runs, frozen_frames, reason
from dettools.errors import DetError
from dettools.log import LogReader, messages
from dettools.record.sim import SimConfig, record_sim
from dettools.repair.evidence import readings as evidence
from dettools.repair.series.angles import tracked
from tests.conftest import SMALL


def test_frozen_repeats_the_last_good_frame_byte_for_byte(sim_log, tmp_path):
    out = tmp_path / "frozen.mcap"
    iv = inject.run(sim_log, out, inject.InjectConfig(kind="frozen", start_frame=40, end_frame=55))
    assert (iv.start_frame, iv.end_frame, iv.kind, iv.detail["repeated_frame"]) == (40, 55, "frozen", 39)
    with LogReader(out) as r:
        msgs = [m for _, _, m in r.messages([topics.CAMERA_IMAGE])]
        jpeg = [messages.image_jpeg(m.data) for m in msgs]
        assert all(jpeg[i] == jpeg[39] for i in range(40, 55))
        assert jpeg[38] != jpeg[39] and jpeg[55] != jpeg[39]
        # each repeat under its own time, as a driver stamps what it delivers
        assert [m.log_time for m in msgs] == sorted({m.log_time for m in msgs})
        assert [(t.start_frame, t.end_frame) for t in r.intervals(topics.TRUTH_ANOMALY)] == [(40, 55)]
    with pytest.raises(DetError, match="S >= 1"):
        inject.InjectConfig(kind="frozen", start_frame=0, end_frame=5)


def test_frozen_rule_on_flags():
    change = np.array([np.nan, 2.0, 1.5, 0.0, 0.0, 3.0, 0.01, 2.0])
    found = np.ones(8, bool)
    fz = frozen_frames(change, 0.15, found)
    assert fz.tolist() == [False, False, False, True, True, False, True, False]
    assert not frozen_frames(change, 0, found).any()
    # where the marker is not found a still picture is not a stall (the empty table out of frame)
    assert frozen_frames(change, 0.15, np.arange(8) != 4).tolist() == [False, False, False, True, False, False, True, False]
    none = np.zeros(8, bool)
    f = Flags(none, none, none, fz)
    # one stale frame is an interval although min_frames is 3; the reason names it
    assert anomalous_runs(f, 0, 3) == [(3, 5), (6, 7)]
    assert reason(f, 6, 7) == "frozen"
    assert anomalous_runs(Flags(none, none, none), 0, 3) == []


@pytest.mark.parametrize("camera", ["ideal", "realistic"])
def test_fdd_finds_a_frozen_stream_and_track_does_not_trust_it(tmp_path, camera):
    raw, inj, fdd, trk = (tmp_path / f"{x}.mcap" for x in ("raw", "inj", "fdd", "trk"))
    record_sim(SimConfig(speed="L3", seed=2, camera=camera, **SMALL), raw)
    detect.run(raw, tmp_path / "clean.mcap", detect.DEFAULT)
    with LogReader(tmp_path / "clean.mcap") as r:
        assert r.intervals(topics.FDD_INTERVALS) == []  # a live camera's frames always change
    inject.run(raw, inj, inject.InjectConfig(kind="frozen", start_frame=50, end_frame=80))
    found = detect.run(inj, fdd, detect.DEFAULT)
    assert [(iv.start_frame, iv.end_frame, iv.kind) for iv in found] == [(50, 80, "frozen")]
    assert detect.run(inj, tmp_path / "paper.mcap", detect.PAPER) == []  # the paper's rules cannot see it
    track_stage.run(fdd, trk, track_stage.TrackConfig())
    with LogReader(trk) as r:
        _, angle, valid = tracked(r, trk)
        assert not valid[50:80].any() and valid[45:50].all()
        ev = evidence.gather(r, angle, valid)
        assert not ev.accepted[50:80].any() and np.isnan(ev.angle[50:80]).all()


def test_one_repeated_frame_is_found(sim_log, tmp_path):
    inj, fdd = tmp_path / "inj.mcap", tmp_path / "fdd.mcap"
    inject.run(sim_log, inj, inject.InjectConfig(kind="frozen", start_frame=30, end_frame=31))
    found = detect.run(inj, fdd, detect.DEFAULT)
    assert [(iv.start_frame, iv.end_frame, iv.kind) for iv in found] == [(30, 31, "frozen")]


def test_the_repair_fills_a_frozen_interval_instead_of_the_stale_angle(tmp_path):
    from dettools import repair
    from dettools.repair.config import RepairConfig

    raw, inj, fdd, trk, rep = (tmp_path / f"{x}.mcap" for x in ("raw", "inj", "fdd", "trk", "rep"))
    record_sim(SimConfig(speed="L2", seed=1, seconds=8, width=240, height=240), raw)
    inject.run(raw, inj, inject.InjectConfig(kind="frozen", start_frame=100, end_frame=130))
    detect.run(inj, fdd, detect.DEFAULT)
    track_stage.run(fdd, trk, track_stage.TrackConfig())
    repair.run(trk, rep, RepairConfig(methods=("gp",)))
    with LogReader(rep) as r:
        ti, ai = r.angles(topics.IMU_ANGLE)
        times = r.frame_times()[100:130]
        truth = np.interp(times, ti, ai)

        def rmse(topic):
            t, a = r.angles(topic)
            return float(np.sqrt(np.mean((a[np.searchsorted(t, times)] - truth) ** 2)))

        stale, filled = rmse(topics.ANGLE_CAMERA), rmse(topics.angle("gp"))
        assert stale > 5 and filled < 0.1 * stale
        _, _, lo, hi = r.angles(topics.angle("gp"), bands=True)
        assert not np.isnan(lo[100:130]).any()  # the frozen interval has a calibrated band


def test_dropped_frames_leave_a_gap_in_time_that_fdd_finds_and_the_stages_survive(sim_log, tmp_path):
    from dettools import repair
    from dettools.repair.config import RepairConfig
    from dettools.report.scoring import score_log

    inj, fdd, trk, rep = (tmp_path / f"{x}.mcap" for x in ("inj", "fdd", "trk", "rep"))
    with LogReader(sim_log) as r:
        t_rec = r.frame_times()
    iv = inject.run(sim_log, inj, inject.InjectConfig(kind="dropped", start_frame=40, end_frame=52))
    # an interval of no frame in the log, [40, 40); its times the frames that were never delivered
    assert (iv.start_frame, iv.end_frame, iv.kind, iv.detail["dropped_frames"]) == (40, 40, "dropped", 12)
    assert (iv.start_ns, iv.end_ns) == (t_rec[40], t_rec[52])
    with LogReader(inj) as r:
        t = r.frame_times()
        assert len(t) == len(t_rec) - 12 and t[40] == t_rec[52] and t[39] == t_rec[39]
        assert r.count(topics.TRUTH_CAMERA_IMAGE) == len(t_rec)  # the truth keeps every frame
    found = detect.run(inj, fdd, detect.DEFAULT)
    assert [(f.start_frame, f.end_frame, f.kind, f.start_ns, f.end_ns, f.detail["missing_frames"]) for f in found] == [
        (40, 40, "dropped", t_rec[40], t_rec[52], 12)]
    assert detect.run(inj, tmp_path / "paper.mcap", detect.PAPER) == []  # the paper's rules cannot see a gap in time
    track_stage.run(fdd, trk, track_stage.TrackConfig())
    repair.run(trk, rep, RepairConfig(methods=("gp", "diffusion")))
    with LogReader(rep) as r:
        tg, ag = r.angles(topics.angle("gp"))
        ti, ai = r.angles(topics.IMU_ANGLE)
        assert r.count(topics.angle("diffusion")) == len(t)  # a frame method: one angle per frame the log has
    # the angle baselines fill the missing times too, in time order, close to the IMU there
    gap = ~np.isin(tg, t)  # the times that are no frame of the log: the missing frames' (to the ns of rounding)
    assert len(tg) == len(t) + 12 and np.all(np.diff(tg) > 0) and np.abs(tg[gap] - t_rec[40:52]).max() <= 2
    assert np.sqrt(np.mean((ag[gap] - np.interp(tg[gap], ti, ai)) ** 2)) < 3.0
    _, det = score_log(fdd)
    assert [(d["kind"], d["iou"], d["false_intervals"]) for d in det] == [("dropped", 1.0, 0)]
    # dropped frames come last: the log's frame indices after them are no longer the recording's
    with pytest.raises(DetError, match="dropped frames already"):
        inject.run(inj, tmp_path / "x.mcap", inject.InjectConfig(kind="occlusion", start_frame=10, end_frame=20))
    with pytest.raises(DetError, match="need a frame after them"):
        inject.run(sim_log, tmp_path / "y.mcap", inject.InjectConfig(kind="dropped", start_frame=90, end_frame=100))


def test_the_gap_rule_on_times():
    from dettools.detect.flags import gaps

    p = 33_333_333
    t = np.arange(20) * p
    assert gaps(t, 1.6) == []
    t2 = np.delete(t, [7])  # one frame missing
    (g,) = gaps(t2, 1.6)
    assert (g.start_frame, g.end_frame, g.start_ns, g.end_ns, g.detail["missing_frames"]) == (7, 7, 7 * p, 8 * p, 1)
    jitter = t + np.random.default_rng(0).uniform(-8e6, 8e6, 20).astype(np.int64)  # +-8 ms of jitter (steps up to 1.5 periods) is no gap
    assert np.diff(jitter).max() > 1.3 * p and gaps(jitter, 1.6) == [] and gaps(t2, 0) == []
