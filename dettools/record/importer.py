"""`det import`: an existing recording into a log: any video OpenCV reads, or a folder of images,
plus an IMU CSV (header `timestamp_s,angle_deg`) at its own rate, on a clock that may be offset
from the video's.

Clocks: the video's t = 0 is its first frame; frame i is at i / fps. An IMU sample with
timestamp_s = t is placed at video time t + imu_offset_s. Both go into the log as start_ns plus
video time (Unix-epoch nanoseconds, as Foxglove expects).
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from dettools import topics
from dettools.errors import InputError, check
from dettools.log import messages
from dettools.log.writer import LogWriter, provenance
from dettools.record.sim import SESSION_EPOCH_NS

IMAGE_EXTS = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


@dataclass(frozen=True)
class ImportConfig:
    video: Path  # a video file, or a folder of images (sorted by name, numbers in order)
    imu: Path | None = None  # CSV with header timestamp_s,angle_deg
    imu_offset_s: float = 0.0  # added to the CSV's timestamps to put them on the video's clock
    fps: float | None = None  # required for an image folder; overrides a video's own rate
    start_ns: int = SESSION_EPOCH_NS  # log time of the first frame
    jpeg_quality: int = 90
    background: Path | None = None  # an image of the empty scene, attached for out-of-frame

    def __post_init__(self):
        check(self.fps is None or 0 < self.fps <= 1000, "fps", "in (0, 1000]", self.fps)
        check(math.isfinite(self.imu_offset_s), "imu_offset_s", "a finite number of seconds", self.imu_offset_s)
        check(1 <= self.jpeg_quality <= 100, "jpeg_quality", "in [1, 100]", self.jpeg_quality)
        check(self.start_ns >= 0, "start_ns", ">= 0", self.start_ns)


def read_imu_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(timestamp_s, angle_deg) from an IMU CSV; strictly increasing finite timestamps, finite
    angles, or an InputError naming the line."""
    path = Path(path)
    try:
        f = open(path, newline="", encoding="utf-8")
    except OSError as e:
        raise InputError(path, f"cannot open ({e.strerror})") from None
    ts, angles = [], []
    with f:
        try:
            rows = csv.reader(f)
            header = [c.strip() for c in next(rows, [])]
            if header[:2] != ["timestamp_s", "angle_deg"]:
                raise InputError(path, f"header must start with timestamp_s,angle_deg (got {','.join(header)[:60]!r})")
            for row in rows:
                line = rows.line_num
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) < 2:
                    raise InputError(path, f"line {line}: expected timestamp_s,angle_deg, got {','.join(row)[:40]!r}")
                try:
                    t, a = float(row[0]), float(row[1])
                except ValueError:
                    raise InputError(path, f"line {line}: not numbers: {','.join(row[:2])[:40]!r}") from None
                if not math.isfinite(t):
                    raise InputError(path, f"line {line}: timestamp_s is not a finite number ({row[0].strip()})")
                if not math.isfinite(a):
                    raise InputError(path, f"line {line}: angle_deg is not a finite number ({row[1].strip()})")
                if ts and t <= ts[-1]:
                    raise InputError(path, f"line {line}: timestamp_s goes backwards or repeats ({t} after {ts[-1]})")
                ts.append(t)
                angles.append(a)
        except UnicodeDecodeError:
            raise InputError(path, "not a text CSV file") from None
        except csv.Error as e:
            raise InputError(path, f"malformed CSV ({e})") from None
    if not ts:
        raise InputError(path, "no IMU samples")
    return np.array(ts), np.array(angles)


def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", p.name)]


def _frames(cfg: ImportConfig) -> tuple[float, int, Iterator[np.ndarray]]:
    """(fps, frame count or -1 if unknown, iterator of BGR frames) from a video or an image folder."""
    src = Path(cfg.video)
    if src.is_dir():
        files = sorted((p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXTS), key=_natural_key)
        if not files:
            raise InputError(src, f"no images ({', '.join(sorted(IMAGE_EXTS))}) in this folder")
        if cfg.fps is None:
            raise InputError(src, "a folder of images has no frame rate: give --fps")

        def gen():
            shape = None
            for p in files:
                img = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if img is None:
                    raise InputError(p, "cannot be read as an image")
                if shape is not None and img.shape != shape:
                    raise InputError(p, f"is {img.shape[1]}x{img.shape[0]}, the first image is {shape[1]}x{shape[0]}")
                shape = img.shape
                yield img

        return cfg.fps, len(files), gen()
    if not src.exists():
        raise InputError(src, "no such file")
    cap = cv2.VideoCapture(str(src))
    ok, first = cap.read() if cap.isOpened() else (False, None)
    if not ok or first is None:
        cap.release()
        raise InputError(src, "cannot be read as a video (OpenCV found no decodable frame)")
    fps = cfg.fps or cap.get(cv2.CAP_PROP_FPS)
    if not fps or not (0 < fps <= 1000):
        cap.release()
        raise InputError(src, "the video does not say its frame rate: give --fps")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or -1)

    def gen():
        try:
            yield first
            while True:
                ok, img = cap.read()
                if not ok:
                    return
                yield img
        finally:
            cap.release()

    return float(fps), count, gen()


def import_recording(cfg: ImportConfig, out: str | Path, force: bool = False, progress=None) -> dict:
    """Write `out` from a video (or image folder) and an IMU CSV. progress: callable(done, total)."""
    imu_t, imu_a = read_imu_csv(cfg.imu) if cfg.imu else (np.zeros(0), np.zeros(0))
    fps, count, frames = _frames(cfg)
    plate = None
    if cfg.background is not None:
        plate = cv2.imread(str(cfg.background), cv2.IMREAD_COLOR)
        if plate is None:
            raise InputError(cfg.background, "cannot be read as an image")
    imu_ns = cfg.start_ns + np.round((imu_t + cfg.imu_offset_s) * 1e9).astype(np.int64)
    if imu_ns.size and imu_ns[0] < 0:
        raise InputError(cfg.imu, f"--imu-offset {cfg.imu_offset_s} puts IMU samples before the Unix epoch")
    inputs = [p for p in (cfg.video, cfg.imu, cfg.background) if p is not None and Path(p).is_file()]
    params = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()}
    size = sum(Path(p).stat().st_size for p in inputs)
    with LogWriter(out, force=force, provenance=provenance("det import", params, inputs), inputs=inputs, expected_bytes=size) as w:
        k, n, shape = 0, 0, None
        for i, img in enumerate(frames):
            t_ns = cfg.start_ns + int(round(i / fps * 1e9))
            while k < imu_ns.size and imu_ns[k] < t_ns:
                w.write_angle(topics.IMU_ANGLE, messages.Angle(int(imu_ns[k]), float(imu_a[k])))
                k += 1
            w.write_image(topics.CAMERA_IMAGE, t_ns, messages.encode_image(t_ns, img, cfg.jpeg_quality), frame=i)
            n, shape = i + 1, img.shape
            if progress:
                progress(n, count)
        for j in range(k, imu_ns.size):  # the samples after the last frame
            w.write_angle(topics.IMU_ANGLE, messages.Angle(int(imu_ns[j]), float(imu_a[j])))
        if plate is not None:
            if plate.shape != shape:
                raise InputError(cfg.background, f"is {plate.shape[1]}x{plate.shape[0]}, the frames are {shape[1]}x{shape[0]}")
            w.add_attachment(topics.ATTACHMENT_BACKGROUND, "image/png", cv2.imencode(".png", plate)[1].tobytes(), cfg.start_ns)
        w.add_metadata(topics.META_SESSION, {
            "source": "import",
            "video": Path(cfg.video).name,
            "imu": Path(cfg.imu).name if cfg.imu else "",
            "imu_offset_s": cfg.imu_offset_s,
            "fps": fps,
            "frames": n,
            "width": shape[1],
            "height": shape[0],
            "imu_samples": int(imu_ns.size),
            "jpeg_quality": cfg.jpeg_quality,
        })
        w.add_pass(w.provenance)
    return {"path": str(out), "frames": n, "imu_samples": int(imu_ns.size), "fps": fps}
