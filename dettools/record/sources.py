"""Camera and IMU sources for `det record --source camera:...`: one small interface
(connect / read / disconnect, and a context manager that does the first and the last).

Specs, as the CLI takes them:

    camera:0                  OpenCV device index 0 (a live camera)
    camera:/dev/video2        a V4L2 device by path (also live)
    camera:clip.mp4           a video file standing in for a camera: frames are delivered at the
                              file's FPS, as a live camera would, and it ends at the end of the file
    serial:/dev/ttyUSB0       an IMU on a serial port, 115200 baud ...
    serial:/dev/ttyUSB0@921600  ... or the baud rate given
    udp:9000                  an IMU sending datagrams to 127.0.0.1:9000 ...
    udp:0.0.0.0:9000          ... or to the address given (0.0.0.0 listens on every interface)
    csv:imu.csv               a logger's file (header `timestamp_s,angle_deg`) replayed in real time

IMU line protocol (docs/imu-protocol.md):

- ASCII/UTF-8 lines terminated by "\\n" ("\\r\\n" accepted).
- Each line is `ANGLE_DEG` or `DEVICE_TIME_S,ANGLE_DEG`: the block's yaw about the vertical axis,
  in degrees, counter-clockwise seen from above, not wrapped (written as sent).
- Blank lines and lines starting with `#` are ignored.
- A malformed line or a non-finite number is counted (`bad_lines`) and skipped, never fatal.
- Over UDP each datagram carries one or more lines; the end of a datagram ends its last line.

Stamping: every sample is stamped with the host's receipt time on the shared Clock, and so is
every camera frame, so both streams are on one time base in Unix-epoch nanoseconds (what
Foxglove expects). A device time, when sent, is checked like the angle and otherwise unused
live: mapping it onto the host clock needs an estimate of the offset and drift between the two
clocks, and a wrong estimate costs more than the millisecond or two of transport jitter it would
remove. The csv: source uses it to pace the replay.
"""

from __future__ import annotations

import math
import queue
import socket
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import serial

from dettools.errors import ConfigError, InputError

DEFAULT_BAUD = 115200
DEFAULT_UDP_HOST = "127.0.0.1"  # loopback: a sender on another machine needs udp:0.0.0.0:PORT
CSV_HEADER = "timestamp_s,angle_deg"
_MAX_LINE = 256  # bytes; a longer run without a newline is noise on the wire, not a sample
_POLL_S = 0.1  # how often a reader thread looks up from a blocking read to see if it must stop

CAMERA_FORMS = "camera:INDEX or camera:VIDEO_FILE"
IMU_FORMS = "serial:PORT[@BAUD], udp:[HOST:]PORT or csv:FILE"


class Clock:
    """The one time base of a recording: Unix-epoch nanoseconds that never step backwards.

    The wall clock is read once, at creation; after that only the monotonic clock advances it,
    so an NTP adjustment during a recording cannot reorder or bunch the samples."""

    def __init__(self):
        self.epoch_ns = time.time_ns() - time.monotonic_ns()

    def now_ns(self) -> int:
        return self.epoch_ns + time.monotonic_ns()


class Source:
    """connect() opens the device (InputError if it cannot), read() gives what it has,
    disconnect() releases it and may be called twice."""

    def connect(self) -> None:
        raise NotImplementedError

    def read(self):
        raise NotImplementedError

    def disconnect(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()


# --- camera ---------------------------------------------------------------------------------
def parse_camera(spec: str) -> int | Path:
    """The device index or path named by a camera spec; ConfigError if it is not one."""
    kind, _, rest = spec.partition(":")
    if kind != "camera" or not rest:
        raise ConfigError("source", CAMERA_FORMS, spec)
    return int(rest) if rest.isdigit() else Path(rest)


class CameraSource(Source):
    """A camera through cv2.VideoCapture, or a video file played at its own FPS.

    width, height, fps: requests for a device (it may choose otherwise; the frames say what it
    chose); a file plays as it is."""

    def __init__(self, spec: str, clock: Clock, width: int | None = None, height: int | None = None, fps: float | None = None):
        self.spec, self.clock = spec, clock
        self.target = parse_camera(spec)
        self.width, self.height, self.fps = width, height, fps
        # a file is paced by us; a device (an index, or a path such as /dev/video0) paces itself
        self.is_file = isinstance(self.target, Path) and not self.target.is_char_device()
        self._cap: cv2.VideoCapture | None = None
        self._next_s: float | None = None  # monotonic time at which the next file frame is due

    def connect(self) -> None:
        if self.is_file and not self.target.is_file():
            raise InputError(self.spec, "cannot open camera (no such video file)")
        cap = cv2.VideoCapture(self.target if isinstance(self.target, int) else str(self.target))
        if not cap.isOpened():
            cap.release()
            what = "not a video OpenCV can read" if self.is_file else "no such device, or it is busy"
            raise InputError(self.spec, f"cannot open camera ({what})")
        if not self.is_file:
            for prop, value in ((cv2.CAP_PROP_FRAME_WIDTH, self.width), (cv2.CAP_PROP_FRAME_HEIGHT, self.height), (cv2.CAP_PROP_FPS, self.fps)):
                if value:
                    cap.set(prop, value)
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = fps if fps and math.isfinite(fps) and fps > 0 else (self.fps or 30.0)  # some files do not say
        self._cap = cap
        self._next_s = None

    def read(self) -> tuple[int, np.ndarray] | None:
        """(t_ns, BGR frame (H, W, 3) uint8), stamped when the frame is delivered; None when
        the file has ended or the device stopped giving frames."""
        ok, frame = self._cap.read()
        if not ok or frame is None:
            return None
        if self.is_file:
            # deliver at the file's rate: frame i is due i / fps after the first. A schedule,
            # not a sleep of one period, so sleep overshoot does not add up; a frame that is
            # late (the loop was slow) goes out at once, so the file keeps its rate overall
            now = time.monotonic()
            if self._next_s is None:  # the first frame starts the schedule
                self._next_s = now
            if self._next_s > now:
                time.sleep(self._next_s - now)
            self._next_s += 1.0 / self.fps
        return self.clock.now_ns(), frame

    def disconnect(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


# --- IMU ------------------------------------------------------------------------------------
def parse_line(line: bytes | str) -> tuple[float | None, float] | None:
    """One protocol line -> (device time s or None, angle deg); None for a blank or # line;
    ValueError for anything else."""
    text = line.decode() if isinstance(line, bytes) else line  # UnicodeDecodeError is a ValueError
    text = text.strip()
    if not text or text.startswith("#"):
        return None
    fields = text.split(",")
    if len(fields) > 2:
        raise ValueError(f"{len(fields)} fields")
    values = [float(f) for f in fields]
    if not all(math.isfinite(v) for v in values):
        raise ValueError("non-finite number")
    return (values[0], values[1]) if len(values) == 2 else (None, values[0])


class ImuSource(Source):
    """Reads samples on its own thread and queues them, stamped on arrival; read() hands over
    what has arrived so far. Only the caller's thread writes the log, so it never waits on
    the device and the log writer is never shared between threads.

    bad_lines: lines skipped as malformed. error: the exception that ended the reader thread
    (a port unplugged, say), or None."""

    def __init__(self, spec: str, clock: Clock):
        self.spec, self.clock = spec, clock
        self.bad_lines = 0
        self.error: Exception | None = None
        self._queue: queue.SimpleQueue[tuple[int, float]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending = b""  # the start of a line whose newline has not arrived yet

    # subclasses: _open() in the caller's thread (so errors reach it), _run() on the reader thread
    def _open(self) -> None:
        raise NotImplementedError

    def _run(self) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        pass

    def connect(self) -> None:
        self._open()
        self._thread = threading.Thread(target=self._guarded_run, name=f"imu {self.spec}", daemon=True)
        self._thread.start()

    def _guarded_run(self) -> None:
        try:
            self._run()
        except Exception as e:  # the main loop looks at .error and ends the recording cleanly
            self.error = e

    def read(self) -> list[tuple[int, float]]:
        """(t_ns, angle_deg) of every sample that arrived since the last read; never blocks."""
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def disconnect(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self._close()

    def _feed(self, data: bytes, t_ns: int) -> None:
        """Parse every complete line of what has arrived (all received at t_ns); keep the rest."""
        *lines, self._pending = (self._pending + data).split(b"\n")
        if len(self._pending) > _MAX_LINE:
            self._pending = b""
            self.bad_lines += 1
        for line in lines:
            try:
                sample = parse_line(line)
            except ValueError:
                self.bad_lines += 1
                continue
            if sample is not None:
                self._queue.put((t_ns, sample[1]))


class SerialImu(ImuSource):
    def __init__(self, spec: str, clock: Clock, port: str, baud: int = DEFAULT_BAUD):
        super().__init__(spec, clock)
        self.port, self.baud = port, baud
        self._serial: serial.Serial | None = None

    def _open(self) -> None:
        try:
            # exclusive: two readers of one port would each get pieces of every line
            self._serial = serial.Serial(self.port, self.baud, timeout=_POLL_S, exclusive=True)
        except (serial.SerialException, ValueError) as e:
            raise InputError(self.spec, f"cannot open serial port ({e})") from None

    def _run(self) -> None:
        while not self._stop.is_set():
            # read what is waiting, or block (up to the timeout) for one byte: a line is stamped
            # as soon as its newline arrives, not when some buffer fills
            data = self._serial.read(self._serial.in_waiting or 1)
            if data:
                self._feed(data, self.clock.now_ns())

    def _close(self) -> None:
        if self._serial is not None:
            self._serial.close()
            self._serial = None


class UdpImu(ImuSource):
    """port 0 binds a free port; `port` is the bound one after connect()."""

    def __init__(self, spec: str, clock: Clock, host: str, port: int):
        super().__init__(spec, clock)
        self.host, self.port = host, port
        self._sock: socket.socket | None = None

    def _open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.host, self.port))
        except OSError as e:
            sock.close()
            raise InputError(self.spec, f"cannot listen on UDP {self.host}:{self.port} ({e.strerror or e})") from None
        sock.settimeout(_POLL_S)
        self.port = sock.getsockname()[1]
        self._sock = sock

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            self._feed(data + b"\n", self.clock.now_ns())  # a datagram's end ends its last line

    def _close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class CsvImu(ImuSource):
    """Replays `timestamp_s,angle_deg` rows in real time: row i is delivered (and stamped, as a
    live sample would be) timestamp_i - timestamp_0 after connect(). The file ending ends the
    IMU stream, not the recording."""

    def __init__(self, spec: str, clock: Clock, path: Path):
        super().__init__(spec, clock)
        self.path = path
        self._file = None

    def _open(self) -> None:
        try:
            f = open(self.path, "rb")
        except OSError as e:
            raise InputError(self.path, f"cannot read IMU CSV ({e.strerror})") from None
        header = b""
        for header in f:
            if header.strip() and not header.startswith(b"#"):
                break
        if header.removeprefix(b"\xef\xbb\xbf").decode(errors="replace").replace(" ", "").strip() != CSV_HEADER:
            f.close()
            raise InputError(self.path, f"IMU CSV must start with the header {CSV_HEADER!r}; got {header[:60]!r}")
        self._file = f

    def _run(self) -> None:
        start_s, t0 = time.monotonic(), None
        for line in self._file:
            try:
                sample = parse_line(line)
            except ValueError:
                self.bad_lines += 1
                continue
            if sample is None:
                continue
            device_s, angle = sample
            if device_s is None:  # a row without its time cannot be paced
                self.bad_lines += 1
                continue
            t0 = device_s if t0 is None else t0
            delay = start_s + (device_s - t0) - time.monotonic()  # a step back in time: at once
            if self._stop.wait(max(0.0, delay)):
                return
            self._queue.put((self.clock.now_ns(), angle))

    def _close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def parse_imu(spec: str, clock: Clock) -> ImuSource:
    """The IMU source a spec names, not yet connected; ConfigError if the spec is not one."""
    kind, _, rest = spec.partition(":")
    bad = ConfigError("imu", IMU_FORMS, spec)
    if not rest:
        raise bad
    if kind == "serial":
        port, _, baud = rest.partition("@")
        if not port or (baud and not baud.isdigit()) or baud == "0":
            raise bad
        return SerialImu(spec, clock, port, int(baud or DEFAULT_BAUD))
    if kind == "udp":
        host, _, port = rest.rpartition(":")
        if not port.isdigit() or int(port) > 65535:
            raise bad
        return UdpImu(spec, clock, host or DEFAULT_UDP_HOST, int(port))
    if kind == "csv":
        return CsvImu(spec, clock, Path(rest))
    raise bad
