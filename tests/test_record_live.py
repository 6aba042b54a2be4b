"""The live capture path: a small video file stands in for the camera, a pty for a serial IMU,
a loopback socket for a UDP IMU, and a CSV file for a logger's recording.

No assertion depends on how busy the machine is: the stamps are checked for their order and for
the pacing's lower bounds (a frame of the file is never delivered before its time, a CSV row never
before its own), never for an upper bound on how late they come."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from dettools import topics
from dettools.errors import ConfigError, InputError
from dettools.log.reader import LogReader
from dettools.record.live import LiveConfig, record_live
from dettools.record.sources import Clock, parse_camera, parse_imu, parse_line

FRAMES, W, H, FPS = 40, 64, 48, 40.0  # a 1 s clip


def _video(path: Path, frames: int = FRAMES, fps: float = FPS) -> Path:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (W, H))
    assert vw.isOpened()
    for i in range(frames):
        vw.write(np.full((H, W, 3), (i * 6) % 256, np.uint8))
    vw.release()
    return path


@pytest.fixture
def video(tmp_path) -> Path:
    return _video(tmp_path / "clip.avi")


# What the IMU sends: good lines in both forms, ignored lines, and four bad ones.
LINES = [
    b"# yaw from the test\n",
    b"10.5\n",
    b"\n",
    b"12.0,11.25\r\n",  # device time 12.0 s, angle 11.25
    b"garbage\n",
    b"-3\n",
    b"nan\n",
    b"1,2,3\n",
    b"\xff\xfe\n",  # not UTF-8
    b"0.125\n",
]
ANGLES = [10.5, 11.25, -3.0, 0.125]
BAD = 4


def _record(video: Path, out: Path, imu: str | None, send, seconds=None) -> tuple[dict, int, int]:
    """record_live with `send` run on a thread once the first frame is in (however long that
    takes); (summary, wall start ns, wall end ns)."""
    first = threading.Event()
    sender = threading.Thread(target=lambda: first.wait() and send(), daemon=True)
    sender.start()
    t0 = time.time_ns()
    summary = record_live(LiveConfig(f"camera:{video}", imu, seconds=seconds), out, progress=lambda n: first.set())
    t1 = time.time_ns()
    sender.join(5)
    return summary, t0, t1


def _check_log(out: Path, summary: dict, t0: int, t1: int, frames: int, angles: list[float], bad: int) -> None:
    with LogReader(out) as r:  # opens only a finished, indexed file
        ft = r.frame_times()
        assert len(ft) == frames == summary["frames"] == r.count(topics.CAMERA_IMAGE)
        assert np.all(np.diff(ft) > 0) and t0 <= ft[0] and ft[-1] <= t1
        if angles:
            t, a = r.angles(topics.IMU_ANGLE)
            np.testing.assert_array_equal(a, angles)
            assert np.all(np.diff(t) >= 0) and t0 <= t[0] and t[-1] <= t1
        else:
            assert topics.IMU_ANGLE not in r.channels()
        s = r.session()
        # file order is log-time order (IMU samples interleaved before the frame after them)
        times = [m.log_time for _, _, m in r.messages()]
        assert times == sorted(times)
    assert s["source"] == "camera" and s["frames"] == str(frames)
    assert s["width"] == str(W) and s["height"] == str(H)
    assert s["imu_samples"] == str(len(angles)) and s["imu_bad_lines"] == str(bad)
    assert summary["imu_samples"] == len(angles) and summary["imu_bad_lines"] == bad
    assert s["start_time"].startswith(time.strftime("%Y-", time.gmtime()))
    assert not list(out.parent.glob(".*.tmp"))


def test_video_and_serial_pty(video, tmp_path):
    master, slave = os.openpty()
    try:

        def send():
            for line in LINES:
                os.write(master, line)
                time.sleep(0.01)

        out = tmp_path / "serial.mcap"
        summary, t0, t1 = _record(video, out, f"serial:{os.ttyname(slave)}@57600", send)
    finally:
        os.close(master)
        os.close(slave)
    assert summary["stopped_by"] == "end of video"
    _check_log(out, summary, t0, t1, FRAMES, ANGLES, BAD)
    _check_paced(out, summary)


def _check_paced(out: Path, summary: dict) -> None:
    """The file's frames went out on its schedule, frame i no sooner than i / FPS after the first
    (late ones, on a busy machine, at once); the summary's rate is the stamps' own."""
    with LogReader(out) as r:
        ft = r.frame_times()
    since = (ft - ft[0]) / 1e9
    period = 1 / FPS
    assert np.all(since >= (np.arange(len(ft)) - 1) * period), since  # never early (a period of slack for the first stamp's own delay)
    assert summary["fps"] == pytest.approx((len(ft) - 1) / since[-1])


def test_video_and_udp(video, tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # a port that is free now
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]

    def send():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            # several lines in one datagram; the last line of a datagram needs no newline
            for datagram in (b"".join(LINES[:5]), b"".join(LINES[5:9]), LINES[9].rstrip()):
                tx.sendto(datagram, ("127.0.0.1", port))
                time.sleep(0.02)

    out = tmp_path / "udp.mcap"
    summary, t0, t1 = _record(video, out, f"udp:{port}", send)
    _check_log(out, summary, t0, t1, FRAMES, ANGLES, BAD)
    _check_paced(out, summary)


def test_csv_replay_is_paced_and_seconds_stop(tmp_path):
    video = _video(tmp_path / "clip.avi", frames=3 * FRAMES)  # 3 s: the CSV's 0.35 s ends well before the stop
    csv = tmp_path / "imu.csv"
    rows = [f"{0.05 * i:.2f},{i * 1.5}" for i in range(8)]  # 8 samples over 0.35 s
    csv.write_text("timestamp_s,angle_deg\n" + "\n".join(rows[:4] + ["oops,1", "2.5"] + rows[4:]) + "\n")
    out = tmp_path / "csv.mcap"
    seconds = 1.5
    summary, t0, t1 = _record(video, out, f"csv:{csv}", lambda: None, seconds=seconds)
    assert summary["stopped_by"] == "seconds"  # the file is paced: its 120 frames take 3 s, longer than the stop
    frames = summary["frames"]
    assert 0 < frames <= seconds * FPS + 2  # no frame stamped at or after the stop (fewer if the machine is busy)
    # "2.5" has no time column: a CSV row must have both
    _check_log(out, summary, t0, t1, frames, [i * 1.5 for i in range(8)], 2)
    with LogReader(out) as r:
        ft = r.frame_times()
        t, _ = r.angles(topics.IMU_ANGLE)
    assert ft[-1] - ft[0] < seconds * 1e9
    since = (t - t[0]) / 1e9
    due = np.array([0.05 * i for i in range(8)])
    assert np.all(since >= due - 0.05), since  # replayed at the pace of its timestamps, never early: not at once


def test_camera_only(video, tmp_path):
    out = tmp_path / "cam.mcap"
    summary, t0, t1 = _record(video, out, None, lambda: None)
    _check_log(out, summary, t0, t1, FRAMES, [], 0)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_finishes_the_log(tmp_path, sig):
    video = _video(tmp_path / "long.avi", frames=400)  # 10 s: far longer than the test waits
    out = tmp_path / "interrupted.mcap"
    code = (
        "from dettools.record.live import LiveConfig, record_live\n"
        "s = record_live(LiveConfig(%r), %r, progress=lambda n: n == 5 and print('recording', flush=True))\n"
        "print(s['frames'], s['stopped_by'], flush=True)\n" % (f"camera:{video}", str(out))
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "recording", p.stderr.read()
        p.send_signal(sig)
        stdout, stderr = p.communicate(timeout=300)  # a guard against a hang, not a speed check
    finally:
        p.kill()
    assert p.returncode == 0, stderr
    frames, stopped_by = stdout.split()
    assert stopped_by == sig.name and 5 <= int(frames) < 400
    with LogReader(out) as r:
        assert r.count(topics.CAMERA_IMAGE) == int(frames)
        assert r.session()["stopped_by"] == sig.name


def test_missing_camera_file(tmp_path):
    out = tmp_path / "x.mcap"
    missing = tmp_path / "nope.avi"
    with pytest.raises(InputError, match=f"{missing}: cannot open camera"):
        record_live(LiveConfig(f"camera:{missing}"), out)
    assert not out.exists() and not list(tmp_path.glob(".*.tmp"))


def test_not_a_video(tmp_path):
    bogus = tmp_path / "notes.avi"
    bogus.write_text("not a video")
    with pytest.raises(InputError, match="not a video OpenCV can read"):
        record_live(LiveConfig(f"camera:{bogus}"), tmp_path / "x.mcap")


def test_camera_with_no_frame_leaves_nothing(tmp_path):
    empty = _video(tmp_path / "empty.avi", frames=0)  # opens, but yields no frame
    out = tmp_path / "x.mcap"
    with pytest.raises(InputError, match=r"empty\.avi: the camera gave no frame"):
        record_live(LiveConfig(f"camera:{empty}"), out)
    assert not out.exists() and not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize("spec", ["bogus:x", "serial:", "serial:/dev/ttyS0@fast", "udp:port", "udp:70000", "csv:"])
def test_bad_imu_spec(spec):
    with pytest.raises(ConfigError, match=rf"`imu` must be serial:PORT\[@BAUD\], udp:\[HOST:\]PORT or csv:FILE. Got '{spec}'"):
        LiveConfig("camera:0", imu=spec)


@pytest.mark.parametrize("spec", ["cam:0", "camera:", "0"])
def test_bad_camera_spec(spec):
    with pytest.raises(ConfigError, match="`source` must be camera:INDEX or camera:VIDEO_FILE"):
        LiveConfig(spec)


def test_config_ranges():
    with pytest.raises(ConfigError, match="`seconds` must be > 0"):
        LiveConfig(seconds=0)
    with pytest.raises(ConfigError, match="`jpeg_quality` must be in"):
        LiveConfig(jpeg_quality=101)


def test_specs_parse():
    assert parse_camera("camera:0") == 0
    assert parse_camera("camera:video.avi") == Path("video.avi")
    clock = Clock()
    s = parse_imu("serial:/dev/ttyUSB0", clock)
    assert (s.port, s.baud) == ("/dev/ttyUSB0", 115200)
    assert parse_imu("serial:/dev/ttyUSB0@921600", clock).baud == 921600
    u = parse_imu("udp:9000", clock)
    assert (u.host, u.port) == ("127.0.0.1", 9000)
    u = parse_imu("udp:0.0.0.0:9001", clock)
    assert (u.host, u.port) == ("0.0.0.0", 9001)


def test_imu_devices_that_do_not_open(tmp_path):
    clock = Clock()
    with pytest.raises(InputError, match="serial:/dev/no-such-tty: cannot open serial port"):
        parse_imu("serial:/dev/no-such-tty", clock).connect()
    with pytest.raises(InputError, match="nope.csv: cannot read IMU CSV"):
        parse_imu(f"csv:{tmp_path / 'nope.csv'}", clock).connect()
    (tmp_path / "h.csv").write_text("t,yaw\n0,1\n")
    with pytest.raises(InputError, match="must start with the header 'timestamp_s,angle_deg'"):
        parse_imu(f"csv:{tmp_path / 'h.csv'}", clock).connect()
    with parse_imu("udp:0", clock) as held:  # a port in use
        with pytest.raises(InputError, match=f"cannot listen on UDP 127.0.0.1:{held.port}"):
            parse_imu(f"udp:{held.port}", clock).connect()


def test_parse_line():
    assert parse_line(b"12.5\n") == (None, 12.5)
    assert parse_line("1.0, -2.0\r\n") == (1.0, -2.0)
    assert parse_line(b"   ") is None and parse_line("# hello") is None
    for bad in (b"abc", b"nan", b"inf", b"1,2,3", b"1,", b"\xff"):
        with pytest.raises(ValueError):
            parse_line(bad)


def test_clock_is_epoch_and_monotonic():
    """The clock reads the wall clock once, then advances with the monotonic clock: bracketed by
    readings of both taken around it, with no tolerance to tune."""
    w0, m0 = time.time_ns(), time.monotonic_ns()
    c = Clock()
    m1, w1 = time.monotonic_ns(), time.time_ns()
    assert w0 - m1 <= c.epoch_ns <= w1 - m0  # the wall clock at creation, less the monotonic reading then
    reads = []
    for _ in range(1000):
        before = time.monotonic_ns()
        reads.append(c.now_ns())
        assert c.epoch_ns + before <= reads[-1] <= c.epoch_ns + time.monotonic_ns()
    assert reads == sorted(reads)  # never backwards


def test_unplugged_serial_imu_ends_the_recording_cleanly(tmp_path):
    video = _video(tmp_path / "long.avi", frames=400)  # 10 s: the unplug comes long before its end
    master, slave = os.openpty()
    closed = []

    def send():
        os.write(master, b"1.0\n2.0\n")
        time.sleep(0.2)
        os.close(master)  # the far end goes away, as an unplugged USB adapter does
        closed.append(True)

    out = tmp_path / "unplugged.mcap"
    try:
        summary, t0, t1 = _record(video, out, f"serial:{os.ttyname(slave)}", send)
    finally:
        os.close(slave)
        if not closed:
            os.close(master)
    assert summary["stopped_by"].startswith("imu failed:")
    assert 0 < summary["frames"] < 400
    _check_log(out, summary, t0, t1, summary["frames"], [1.0, 2.0], 0)
