"""`det record --source camera:...`: a live session from a camera and, optionally, an IMU.

    det record --source camera:0 --imu serial:/dev/ttyUSB0 -o logs/s1.mcap
    det record --source camera:0 --imu udp:9000 --seconds 10 -o logs/s2.mcap
    det record --source camera:clip.mp4 --imu csv:imu.csv -o logs/rerecorded.mcap

Both streams are stamped on one Clock (sources.py), so they share a time base, in Unix-epoch
nanoseconds. The recording stops at --seconds, at the end of a video file, on Ctrl-C or on
SIGTERM, and in each case the log is finished: summary and index written, renamed into place.
A second Ctrl-C abandons the recording and leaves nothing at the output path. Until it is
finished the log is OUT.part, flushed to disk every `flush_s` of log time: after a crash or a
SIGKILL, `det recover OUT.part -o OUT` gets back everything but the last window.
"""

from __future__ import annotations

import shutil
import signal
import threading
from collections import deque
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from dettools import topics
from dettools.errors import InputError, check
from dettools.log import messages
from dettools.log.writer import LogWriter, provenance
from dettools.record.sources import CameraSource, Clock, parse_camera, parse_imu

_NS = 1_000_000_000
_MIN_FREE = 64 << 20  # a live recording stops (and is finished) when the disk has less than this left


@dataclass(frozen=True)
class LiveConfig:
    source: str = "camera:0"  # camera:INDEX (a device) or camera:VIDEO_FILE (played at its FPS)
    imu: str | None = None  # serial:PORT[@BAUD], udp:[HOST:]PORT or csv:FILE; None: camera only
    seconds: float | None = None  # None: until Ctrl-C, SIGTERM or the end of a video file
    jpeg_quality: int = 90
    width: int | None = None  # requests to a camera device (None: its default); a file plays as it is
    height: int | None = None
    fps: float | None = None
    flush_s: float = 1.0  # a crash (even SIGKILL) loses at most this much of the recording

    def __post_init__(self):
        parse_camera(self.source)  # raises ConfigError for a malformed spec
        if self.imu is not None:
            parse_imu(self.imu, Clock())  # the spec only: nothing is opened until connect()
        check(self.seconds is None or self.seconds > 0, "seconds", "> 0 (or None: until Ctrl-C)", self.seconds)
        check(1 <= self.jpeg_quality <= 100, "jpeg_quality", "in [1, 100]", self.jpeg_quality)
        for name in ("width", "height"):
            v = getattr(self, name)
            check(v is None or 16 <= v <= 8192, name, "in [16, 8192] pixels (or None)", v)
        check(self.fps is None or 0 < self.fps <= 1000, "fps", "in (0, 1000] (or None)", self.fps)
        check(0 < self.flush_s <= 3600, "flush_s", "in (0, 3600] seconds", self.flush_s)


@contextmanager
def stop_on_signals(stop: list[str]):
    """Turn the first Ctrl-C (SIGINT) and SIGTERM into a request to stop, appended to `stop`,
    so the loop ends between two writes and the log can be finished. An exception raised in
    the middle of a write could leave the MCAP writer half-way through a record. A second
    Ctrl-C raises KeyboardInterrupt as usual: the way out if a device hangs."""
    if threading.current_thread() is not threading.main_thread():  # only it may set handlers
        yield
        return

    def handler(signum, _frame):
        stop.append(signal.Signals(signum).name)
        signal.signal(signal.SIGINT, signal.default_int_handler)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)  # None: set outside Python


class _Recording:
    """The state of one live recording: the writer, the frame and IMU counts, the IMU samples
    not yet written. Only the recording thread writes; the IMU's reader thread only fills its
    own queue, which read() drains."""

    def __init__(self, cfg: LiveConfig, w: LogWriter, camera: CameraSource, imu):
        self.cfg, self.w, self.camera, self.imu = cfg, w, camera, imu
        self.frames = self.imu_samples = 0
        self.first_ns = self.last_ns = 0
        self.shape = (0, 0)
        self.pending: deque[tuple[int, float]] = deque()  # IMU samples not yet written, oldest first

    def session(self, **extra) -> None:
        """A session record: what is known now (the last one written is the log's)."""
        c = self.cfg
        self.w.add_metadata(topics.META_SESSION, {"source": "camera", "camera": c.source, "imu": c.imu or "", **extra})

    def write_imu(self, before_ns: float) -> None:
        while self.pending and self.pending[0][0] < before_ns:
            t_ns, angle = self.pending.popleft()
            self.w.write_angle(topics.IMU_ANGLE, messages.Angle(t_ns, angle))
            self.imu_samples += 1

    def start_time(self) -> str:
        return datetime.fromtimestamp(self.first_ns / _NS, timezone.utc).isoformat(timespec="milliseconds")

    def frame(self, t_ns: int, frame: np.ndarray, out: Path) -> str | None:
        """Write one frame stamped t_ns (after the IMU samples stamped before it); a reason to
        stop, or None."""
        cfg = self.cfg
        if self.frames == 0:
            self.first_ns, self.shape = t_ns, frame.shape[:2]
            # what is known now, so that a log recovered after a crash says what it is; the
            # full record at the end supersedes it (LogReader.session: the last one)
            self.session(width=self.shape[1], height=self.shape[0], start_time=self.start_time(), fps_nominal=round(self.camera.fps, 3),
                         jpeg_quality=cfg.jpeg_quality, stopped_by="unfinished")
        elif cfg.seconds is not None and t_ns - self.first_ns >= cfg.seconds * _NS:
            return "seconds"
        # the IMU samples stamped before this frame, then the frame: the file stays in log-time
        # order, as a streaming reader (Foxglove without the index) wants it
        if self.imu is not None:
            self.pending.extend(self.imu.read())
            self.write_imu(t_ns)
        self.w.write_image(topics.CAMERA_IMAGE, t_ns, messages.encode_image(t_ns, frame, cfg.jpeg_quality), frame=self.frames)
        self.frames, self.last_ns = self.frames + 1, t_ns
        if self.frames % 30 == 0 and shutil.disk_usage(out.parent).free < _MIN_FREE:  # stop in time to finish the file
            return "disk nearly full"
        return None

    def run(self, stop: list[str], out: Path, progress) -> str:
        """Frames until a stop; the reason."""
        while True:
            if stop:  # 1. stop requested by a signal
                return stop[0]
            got = self.camera.read()  # 2. the next frame, stamped on delivery (blocks up to a frame period)
            if got is None:
                return "end of video" if self.camera.is_file else "camera stopped"
            why = self.frame(*got, out)  # 3. the IMU samples before it, then the frame
            if why:
                return why
            if progress:
                progress(self.frames)
            if self.imu is not None and self.imu.error is not None:
                return f"imu failed: {self.imu.error}"

    def finish(self, stopped_by: str) -> dict:
        """The IMU samples that arrived up to the stop, and the full session record."""
        if self.imu is not None:  # closed now
            self.pending.extend(self.imu.read())
            self.write_imu(float("inf"))
        # as for sim, seconds = frames / fps: the span of the stamps plus one frame period
        n = self.frames
        fps = (n - 1) * _NS / (self.last_ns - self.first_ns) if n > 1 and self.last_ns > self.first_ns else self.camera.fps
        bad_lines = self.imu.bad_lines if self.imu is not None else 0
        self.session(start_time=self.start_time(), width=self.shape[1], height=self.shape[0],
                     fps=round(fps, 3),  # measured from the frame stamps
                     fps_nominal=round(self.camera.fps, 3),  # what the device or file says
                     frames=n, seconds=round(n / fps, 3), jpeg_quality=self.cfg.jpeg_quality, imu_samples=self.imu_samples,
                     imu_bad_lines=bad_lines, stopped_by=stopped_by)
        return {"frames": n, "imu_samples": self.imu_samples, "imu_bad_lines": bad_lines, "seconds": n / fps, "fps": fps, "stopped_by": stopped_by}


def record_live(cfg: LiveConfig, out: str | Path, force: bool = False, progress=None) -> dict:
    """Record from the camera (and IMU) into `out` until a stop (see the module docstring).
    progress: optional callable(frames_so_far), called after each frame.

    Returns the summary: path, frames, imu_samples, imu_bad_lines, seconds, fps (measured),
    stopped_by ("seconds", "end of video", "camera stopped", "SIGINT", "SIGTERM" or
    "imu failed: ..."). InputError if a device cannot be opened or the camera gives no frame;
    then nothing is left at `out`."""
    clock = Clock()
    camera = CameraSource(cfg.source, clock, cfg.width, cfg.height, cfg.fps)
    imu = parse_imu(cfg.imu, clock) if cfg.imu else None
    stop: list[str] = []  # filled by the signal handler
    with stop_on_signals(stop), LogWriter(out, force=force, provenance=provenance("det record --source camera", asdict(cfg)),
                                           partial=True, flush_s=cfg.flush_s) as w:
        rec = _Recording(cfg, w, camera, imu)
        with camera, imu or nullcontext():
            stopped_by = rec.run(stop, Path(out), progress)
        if rec.frames == 0:
            raise InputError(cfg.source, f"the camera gave no frame (stopped by: {stopped_by})")
        summary = rec.finish(stopped_by)
    return {"path": str(out), **summary}
