"""Where `det live` takes its session from, each as a Source: its session record, its
background plate (PNG bytes or None) and `events()`, the captures in capture order: ("imu",
t_ns, angle deg) and ("frame", t_ns, JPEG bytes), t_ns the capture time in Unix-epoch
nanoseconds on one clock.

- sim: the built-in simulated session (record/sim.py), each frame rendered and given when it is
  due (paced at real time), stamped by the clock when it is given;
- camera:INDEX or camera:VIDEO_FILE, with --imu: record/sources.py's camera and IMU (a file
  plays at its own FPS), stamped on delivery as `det record` stamps them;
- log:FILE: a recorded log's /camera/image and /imu/angle played at their own times, as if
  live: each message is given when it is due and stamped then, the IMU shifted by the same
  amount as the frames (what tests and benchmarks use). Its session record, plate and injected
  truth (/truth/anomaly, by frame: what `det report` scores against) come with it, and with `pace=False` it plays as fast as it is read (the benchmarks' accuracy runs).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dettools import topics
from dettools.errors import ConfigError, InputError
from dettools.log.reader import LogReader
from dettools.record.sources import Clock


@dataclass
class Source:
    """One session's captures (module docstring)."""

    session: dict
    plate_png: bytes | None
    events: Iterator
    fps: float
    has_imu: bool
    close: object = None  # a callable that releases a device, or None
    truth: list = field(default_factory=list)  # a played log's /truth/anomaly (messages.Interval), by frame


def parse(spec: str) -> tuple[str, str]:
    """("sim" | "camera" | "log", its argument) of a --source spec; ConfigError if malformed."""
    if spec == "sim":
        return "sim", ""
    kind, _, arg = spec.partition(":")
    if kind in ("camera", "log") and arg:
        return kind, arg
    raise ConfigError("source", "sim, camera:INDEX, camera:VIDEO_FILE or log:FILE", spec)


def open_source(spec: str, *, sim=None, imu: str | None = None, pace: bool = True, camera: dict | None = None) -> Source:
    """The Source of a --source spec. sim: the SimConfig of `sim`; imu: the live IMU of a
    camera (record/sources.parse_imu's spec); camera: width, height and fps to request of one."""
    kind, arg = parse(spec)
    clock = Clock()
    if kind == "sim":
        return _sim(sim, clock, pace)
    if kind == "log":
        return _log(Path(arg), clock, pace)
    return _camera(spec, imu, clock, camera or {})


def _sim(cfg, clock: Clock, pace: bool) -> Source:
    """The sim session on the live clock: every capture at its session time from the live
    start (a frame stamped when it was due, as a camera stamps its exposure). Paced, the frames
    are rendered in a process of their own, as a camera works beside the computer that reads it
    (on this one's threads the renderer would hold the interpreter the chain needs)."""
    from dettools.record.sim import stream

    if not pace:
        st = stream(cfg)

        def events():
            live0 = clock.now_ns()
            for ev in st.events:
                yield _on_clock(ev, cfg.epoch_ns, live0)

        return Source({**st.session, "source": "sim (live)"}, st.plate_png, events(), float(cfg.fps), True)
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    q, go = ctx.Queue(maxsize=64), ctx.Event()
    proc = ctx.Process(target=_render, args=(cfg, q, go), daemon=True)
    proc.start()
    kind, session, plate = q.get()
    if kind == "error":
        raise session

    def events():
        go.set()  # the session starts when its captures are first asked for
        while (ev := q.get()) is not None:
            yield ev

    def close():
        proc.terminate()
        proc.join(5)

    return Source({**session, "source": "sim (live)"}, plate, events(), float(cfg.fps), True, close)


def _render(cfg, q, go) -> None:
    """The sim camera's process: its session and plate, then (once `go` is set) every capture
    on the live clock, paced, then None."""
    from dettools.record.sim import stream

    try:
        st = stream(cfg, realtime=True)
    except Exception as e:  # the parent raises it
        q.put(("error", e, None))
        return
    q.put(("session", st.session, st.plate_png))
    go.wait()
    clock = Clock()
    live0 = None
    for ev in st.events:
        live0 = clock.now_ns() if live0 is None else live0  # the session's t = 0: when the pacing starts
        q.put(_on_clock(ev, cfg.epoch_ns, live0))
    q.put(None)


def _on_clock(ev: tuple, epoch_ns: int, live0: int) -> tuple:
    """A sim stream's event (record/sim.stream) as a Source's capture: its session time moved
    from the session's epoch to the live clock's start live0."""
    return ("imu", ev[1] - epoch_ns + live0, ev[2]) if ev[0] == "imu" else ("frame", ev[2] - epoch_ns + live0, ev[3])


def _log(path: Path, clock: Clock, pace: bool) -> Source:
    r = LogReader(path)
    if topics.CAMERA_IMAGE not in r.channels():
        r.close()
        raise InputError(path, f"no {topics.CAMERA_IMAGE} to play")
    times = r.frame_times()
    if len(times) < 2:
        r.close()
        raise InputError(path, f"{topics.CAMERA_IMAGE} has {len(times)} frames: at least 2 are needed to play it")
    ti, ai = r.angles(topics.IMU_ANGLE) if topics.IMU_ANGLE in r.channels() else ([], [])
    fps = 1e9 / float(np.median(np.diff(times)))  # the camera's period: the median step, as det detect finds gaps by (not the mean, which a gap lengthens)
    truth = r.intervals(topics.TRUTH_ANOMALY) if topics.TRUTH_ANOMALY in r.channels() else []

    def events():
        start, t_first = time.monotonic(), int(times[0])
        live0 = clock.now_ns()
        k = 0
        for _, msg in r.frame_messages(topics.CAMERA_IMAGE):
            due = (msg.log_time - t_first) / 1e9
            if pace:
                time.sleep(max(0.0, start + due - time.monotonic()))
            while k < len(ti) and ti[k] < msg.log_time:
                yield "imu", int(ti[k]) - t_first + live0, float(ai[k])
                k += 1
            yield "frame", clock.now_ns() if pace else msg.log_time - t_first + live0, msg.data
        for j in range(k, len(ti)):
            yield "imu", int(ti[j]) - t_first + live0, float(ai[j])

    return Source({**r.session(), "played_from": path.name}, r.attachment(topics.ATTACHMENT_BACKGROUND), events(), float(fps), len(ti) > 0, r.close, truth)


def _camera(spec: str, imu_spec: str | None, clock: Clock, req: dict) -> Source:
    from dettools.log import messages
    from dettools.record.sources import CameraSource, parse_imu

    cam = CameraSource(spec, clock, req.get("width"), req.get("height"), req.get("fps"))
    imu = parse_imu(imu_spec, clock) if imu_spec else None
    cam.__enter__()
    if imu is not None:
        imu.__enter__()

    def events():
        while True:
            got = cam.read()
            if imu is not None:
                for t_ns, a in imu.read():
                    yield "imu", t_ns, a
            if got is None:
                return
            t_ns, frame = got
            yield "frame", t_ns, messages.encode_image(t_ns, frame, 90)

    def close():
        cam.__exit__(None, None, None)
        if imu is not None:
            imu.__exit__(None, None, None)

    return Source({"source": "camera (live)", "camera": spec, "imu": imu_spec or ""}, None, events(), float(cam.fps), imu is not None, close)
