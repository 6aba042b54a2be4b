"""det live on small logs of known answer: a 100-frame 240 x 240 session with a 1 s occlusion at
40:70, played as if live (log:FILE) unpaced for the accuracy and paced with viewers connected."""

from __future__ import annotations

import json
import socket
import threading
import time

import cv2
import numpy as np
import pytest

from dettools import inject, topics, vision
from dettools.errors import ConfigError, DetError
from dettools.inject import InjectConfig
from dettools.live import OnlineConfig, run
from dettools.log import messages
from dettools.log.messages import decode_angle
from dettools.log.reader import LogReader
from dettools.report.scoring import scored_topics

S, E = 40, 70


@pytest.fixture(scope="module")
def occluded(sim_log, tmp_path_factory):
    out = tmp_path_factory.mktemp("live") / "occluded.mcap"
    inject.run(sim_log, out, InjectConfig("occlusion", S, E, seed=1))
    return out


@pytest.fixture(scope="module")
def unpaced(occluded, tmp_path_factory):
    out = tmp_path_factory.mktemp("live") / "live.mcap"
    res = run(OnlineConfig(source=f"log:{occluded}", lags=(15, 30), frames=True, serve=None, pace=False), out)
    return out, res


def _angles(r: LogReader, topic: str) -> dict:
    return {a.frame: a for a in (decode_angle(m.data) for _, _, m in r.messages([topic]))}


def test_online_fdd_finds_the_occlusion_as_it_happens(unpaced):
    out, res = unpaced
    (iv,) = res["intervals"]
    inter = min(iv.end_frame, E) - max(iv.start_frame, S)
    assert inter / (max(iv.end_frame, E) - min(iv.start_frame, S)) >= 0.8, iv
    with LogReader(out) as r:
        scores = [json.loads(m.data) for _, _, m in r.messages([topics.LIVE_FDD_SCORE])]
        assert len(scores) == 100 and r.count(topics.CAMERA_IMAGE) == 100
        assert sum(s["anomalous"] for s in scores[S:E]) >= 25 and sum(s["anomalous"] for s in scores[:S]) == 0
        assert [i.start_frame for i in r.intervals(topics.TRUTH_ANOMALY)] == [S]  # the played log's truth, for det report


def test_the_live_angle_fills_the_interval_better_than_a_trivial_fill_and_waiting_buys_more(unpaced):
    out, res = unpaced
    assert res["processed"] == res["frames"] == 100 and res["dropped"] == 0 and res["alignment"]["aligned"]
    with LogReader(out) as r:
        ft = r.frame_times()
        ti, ai = r.angles(topics.IMU_ANGLE)
        imu = np.interp(ft, ti, ai)
        got = {lag: _angles(r, topics.live_angle(lag)) for lag in (0, 15, 30)}
        for t in (topics.LIVE_ANGLE, topics.live_angle(30), topics.LIVE_FDD_SCORE):
            assert all(m.publish_time >= m.log_time for _, _, m in r.messages([t]))  # ready after the frame was captured
        assert all(m.log_time == ft[decode_angle(m.data).frame] for _, _, m in r.messages([topics.live_angle(30)]))  # about its frame
    inside = range(S, E)
    assert all(i in d for d in got.values() for i in inside)
    err = {lag: float(np.sqrt(np.mean([(d[i].angle_deg - imu[i]) ** 2 for i in inside]))) for lag, d in got.items()}
    live = got[0]
    held = float(np.sqrt(np.mean((live[S - 1].angle_deg - imu[S:E]) ** 2)))
    line = np.interp(np.arange(S, E), [S - 1, E], [live[S - 1].angle_deg, imu[E]])  # a line to the truth after the interval (an oracle's end)
    linear = float(np.sqrt(np.mean((line - imu[S:E]) ** 2)))
    assert err[0] < held, (err, held)  # the causal fill, from the frames up to each one
    assert err[30] < err[15] < err[0], err  # waiting buys accuracy
    assert err[30] < min(linear, 0.5 * err[0]), (err, linear)  # a lag as long as the interval: it is filled from both sides
    bands = [got[30][i] for i in inside]
    assert all(b.band == "filter" and b.low_deg < b.angle_deg < b.high_deg for b in bands)
    covered = np.mean([b.low_deg <= imu[b.frame] <= b.high_deg for b in bands])
    assert covered >= 0.5, covered  # the band is measured by bench_live; here it must hold the truth on most frames
    assert all(live[i].low_deg is None for i in range(S - 10, S) if i in live)  # a clean frame: the tracked angle, no band


def test_the_repaired_frames_show_the_block_at_the_live_angle_and_the_clean_frames_as_captured(unpaced):
    out, res = unpaced
    with LogReader(out) as r:
        cam = {m.sequence: m.data for _, _, m in r.messages([topics.CAMERA_IMAGE])}
        rep = [(m.sequence, m) for _, _, m in r.messages([topics.LIVE_REPAIRED_IMAGE])]
        anomalous = {s["frame"] for s in (json.loads(m.data) for _, _, m in r.messages([topics.LIVE_FDD_SCORE])) if s["anomalous"]}
        live = _angles(r, topics.LIVE_ANGLE)
        ft = r.frame_times()
        fit = res["alignment"]
    assert [i for i, _ in rep] == list(range(100)) and all(m.log_time == ft[i] and m.publish_time >= m.log_time for i, m in rep)
    assert all(m.data == cam[i] for i, m in rep if i not in anomalous)  # a clean frame as captured
    assert len(anomalous) >= 25 and res["repaired_drawn"] == len(anomalous) == res["repaired_read"]
    gray = lambda data: cv2.cvtColor(messages.decode_image(data), cv2.COLOR_BGR2GRAY)  # noqa: E731
    name, marker_id = vision.autodetect([gray(cam[0])])
    det = vision.make_detector(name)
    errs = []
    for i, m in rep:
        if i in anomalous:
            assert m.data != cam[i]
            got = vision.detect(det, gray(m.data), marker_id)
            assert got is not None, i  # the occluded block drawn whole again
            errs.append(fit["sign"] * got.angle_deg + fit["offset_deg"] - live[i].angle_deg)
    assert np.abs(errs).max() < 1.0, errs  # at the live angle, in the IMU's convention


def test_frames_the_camera_dropped_are_an_interval_of_no_frame_as_det_detect_writes(sim_log, tmp_path):
    from dettools import detect

    src = tmp_path / "dropped.mcap"
    inject.run(sim_log, src, InjectConfig("dropped", 50, 62, seed=1))
    res = run(OnlineConfig(source=f"log:{src}", serve=None, pace=False), tmp_path / "live.mcap")
    detect.run(src, tmp_path / "fdd.mcap", detect.DEFAULT)
    with LogReader(tmp_path / "fdd.mcap") as r:
        (offline,) = [iv for iv in r.intervals(topics.FDD_INTERVALS) if iv.kind == "dropped"]
    (live,) = [iv for iv in res["intervals"] if iv.kind == "dropped"]
    assert (live.start_frame, live.end_frame) == (offline.start_frame, offline.end_frame) and live.start_frame == 50
    assert live.detail["missing_frames"] == offline.detail["missing_frames"], (live, offline)
    with LogReader(tmp_path / "live.mcap") as r:
        assert r.count(topics.LIVE_ANGLE) == r.count(topics.CAMERA_IMAGE) == 88  # every frame the log has, once


def test_a_clean_session_has_no_interval(sim_log, tmp_path):
    res = run(OnlineConfig(source=f"log:{sim_log}", serve=None, pace=False), tmp_path / "clean.mcap")
    assert res["intervals"] == [] and res["processed"] == 100


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _viewer(port: int, got: dict, stop: threading.Event, reads: bool) -> None:
    """A Foxglove client (serve.watch): counts the messages of each topic (reads), or takes the
    first and then never reads again (a stalled viewer)."""
    from dettools.live.serve import watch

    def on_message(topic, _data):
        if not reads:
            stop.wait()
        got[topic] = got.get(topic, 0) + 1

    watch(port, on_message, stop)


def test_paced_with_the_hand_and_two_viewers_one_stalled(occluded, tmp_path):
    port, got, stop = _free_port(), {}, threading.Event()
    viewers = [threading.Thread(target=_viewer, args=(port, got, stop, reads), daemon=True) for reads in (True, False)]
    for v in viewers:
        v.start()
    try:
        res = run(OnlineConfig(source=f"log:{occluded}", replay=True, serve=f"127.0.0.1:{port}", seconds=3.0), tmp_path / "paced.mcap")
    finally:
        stop.set()
    # 3 s at 30 FPS (the clock's stamps; the occluded log has 100 frames): every frame recorded whatever the viewers do; the
    # chain keeps up (bench_live measures the drops over 10 minutes; here a loaded machine may stall it a moment)
    assert res["frames"] in (90, 91) and res["processed"] + res["dropped"] == res["frames"] and res["dropped"] <= 5
    assert min(got.get(t, 0) for t in (topics.LIVE_ANGLE, topics.CAMERA_IMAGE, topics.IMU_ANGLE)) > 10, got  # the reading viewer saw the session live
    with LogReader(tmp_path / "paced.mcap") as r:
        ch = r.channels()
        assert {topics.robot_angle("live"), topics.robot_state("live"), topics.robot_tf("live"), topics.robot_scene("live")} <= set(ch)
        lat = [(m.publish_time - m.log_time) / 1e6 for _, _, m in r.messages([topics.LIVE_ANGLE])]
        stats = [json.loads(m.data) for _, _, m in r.messages([topics.LIVE_STATS])]
    assert len(lat) > 20 and np.median(lat) < 500  # the bench measures the latency; here: live, not after the session
    assert stats and stats[-1]["viewers"] >= 1 and stats[-1]["dropped"] <= res["dropped"]


def test_report_scores_the_live_angles_beside_the_offline_ones():
    names = scored_topics([topics.LIVE_ANGLE, topics.live_angle(15), "/angle/gp", topics.robot_angle("live")])
    assert names == {"gp": "/angle/gp", "live": "/live/angle", "live+lag15": "/live/angle/lag15", "robot/live": "/robot/live/angle"}


def test_config_and_sources_say_what_they_expected(tmp_path):
    with pytest.raises(ConfigError, match="lags"):
        OnlineConfig(lags=(0,))
    with pytest.raises(ConfigError, match="source"):
        OnlineConfig(source="webcam")
    with pytest.raises(ConfigError, match="serve"):
        OnlineConfig(serve="localhost:99999")
    with pytest.raises(DetError, match="missing.mcap"):
        run(OnlineConfig(source=f"log:{tmp_path / 'missing.mcap'}", serve=None), tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists() and not list(tmp_path.glob("*.part"))


def test_after_the_session_process_adds_the_offline_topics_and_report_scores_live_beside_them(unpaced, tmp_path):
    from dettools import process
    from dettools.repair import RepairConfig
    from dettools.report import score

    out, _ = unpaced
    done = tmp_path / "processed.mcap"
    process.run(out, done, process.ProcessConfig(repair=RepairConfig(methods=("kalman",), stretches=0)))
    rows = score([done])["rows"]
    got = {r["method"]: r["rmse"] for r in rows if r.get("rmse") is not None}
    assert {"live", "live+lag15", "live+lag30", "kalman+evidence"} <= set(got), sorted(got)
    assert got["live+lag30"] < got["live"]  # what waiting buys, as the report shows it


def test_ctrl_c_ends_the_session_and_finishes_the_log(occluded, tmp_path):
    import signal
    import subprocess
    import sys

    out = tmp_path / "stopped.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "dettools", "live", "--source", f"log:{occluded}", "--no-serve", "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    part = out.with_name(out.name + ".part")
    for _ in range(400):  # until the session is under way
        if part.exists() and part.stat().st_size > 100_000:
            break
        time.sleep(0.02)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    with LogReader(out) as r:  # finished: summary and index, the frames up to the stop
        n = r.count(topics.CAMERA_IMAGE)
        assert 5 < n < 100 and r.count(topics.LIVE_FDD_SCORE) == n
    assert not part.exists()
