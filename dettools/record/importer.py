"""`det import`: an existing recording into a log: any video OpenCV reads, or a folder of images,
plus an IMU CSV (header `timestamp_s,angle_deg`) at its own rate, on a clock that may be offset
from the video's.

Frames that already are JPEGs (an MJPG video's packets, a folder's .jpg files) are copied into
the log as they are, checked for being whole (record/jpeg.py) but not decoded: the camera's own
bytes, at the cost of reading them. Every other frame (another codec, PNG, a motion JPEG without
its own Huffman tables) is decoded and encoded at --jpeg-quality, and the import says why;
--reencode forces that for every frame. The session's jpeg_quality is then the copied frames'
own (the IJG quality nearest their table), which later passes re-encode repaired frames at.

Clocks: the video's t = 0 is its first frame; frame i is at i / fps. An IMU sample with
timestamp_s = t is placed at video time t + imu_offset_s. Both go into the log as start_ns plus
video time (Unix-epoch nanoseconds, as Foxglove expects).
"""

from __future__ import annotations

import csv
import itertools
import math
import re
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from dettools import topics
from dettools.errors import InputError, check
from dettools.log import messages
from dettools.log.writer import LogWriter, provenance
from dettools.record import SESSION_EPOCH_NS, jpeg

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
    reencode: bool = False  # decode and encode every frame, even where its JPEG could be copied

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


class Frame(NamedTuple):
    """One source frame: its JPEG to copy (with its size and quality) or its image to encode."""

    jpeg: bytes | None
    image: np.ndarray | None
    shape: tuple[int, int]  # (height, width)
    quality: int | None = None  # the copied JPEG's (record/jpeg.py)

    @classmethod
    def copy_of(cls, data: bytes | None) -> Frame | None:
        """The frame of JPEG bytes a copy can keep (record/jpeg.py), or None."""
        got = jpeg.info(data) if data else None
        return None if got is None else cls(data, None, (got[1], got[0]), got[2])

    @classmethod
    def copied(cls, data: bytes | None, where: Path, what: str) -> Frame:
        f = cls.copy_of(data)
        if f is None:
            raise InputError(where, f"{what} is not a whole JPEG with its own Huffman tables: import it with --reencode")
        return f

    @classmethod
    def decoded(cls, img: np.ndarray) -> Frame:
        return cls(None, img, img.shape[:2])


def _frames(cfg: ImportConfig) -> tuple[float, int, Iterator[Frame], str]:
    """(fps, frame count or -1 if unknown, iterator of Frames, why frames are encoded: "" where
    every one is copied)."""
    src = Path(cfg.video)
    if src.is_dir():
        return _folder(cfg, src)
    if not src.exists():
        raise InputError(src, "no such file")
    cap = cv2.VideoCapture(str(src))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("latin-1") if cap.isOpened() else ""
    why = "--reencode" if cfg.reencode else ("" if fourcc.upper() == "MJPG" else f"the video is {fourcc.strip() or 'not MJPG'}, not MJPG")
    first = None
    if not why and cap.set(cv2.CAP_PROP_FORMAT, -1):  # FFmpeg hands over each packet: an MJPG frame's JPEG
        ok, pkt = cap.read()
        first = jpeg.whole(pkt.tobytes()) if ok and pkt is not None else None
        if first is None or jpeg.info(first) is None or cv2.imdecode(np.frombuffer(first, np.uint8), cv2.IMREAD_COLOR) is None:
            why, first = "its frames are not whole JPEGs with their own Huffman tables", None
            cap.release()
            cap = cv2.VideoCapture(str(src))
    elif not why:
        why = "OpenCV gives no packets of this video"
    if first is None:
        ok, img = cap.read() if cap.isOpened() else (False, None)
        if not ok or img is None:
            cap.release()
            raise InputError(src, "cannot be read as a video (OpenCV found no decodable frame)")
    fps = cfg.fps or cap.get(cv2.CAP_PROP_FPS)
    if not fps or not (0 < fps <= 1000):
        cap.release()
        raise InputError(src, "the video does not say its frame rate: give --fps")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or -1)

    def gen():
        try:
            f0 = Frame.copied(first, src, "frame 0") if first is not None else Frame.decoded(img)
            shape = f0.shape
            yield f0
            for i in itertools.count(1):
                ok, got = cap.read()
                if not ok:
                    return
                f = Frame.decoded(got) if first is None else Frame.copied(jpeg.whole(got.tobytes()), src, f"frame {i}")
                if f.shape != shape:
                    raise InputError(src, f"frame {i} is {f.shape[1]}x{f.shape[0]}, frame 0 is {shape[1]}x{shape[0]}")
                yield f
        finally:
            cap.release()

    return float(fps), count, gen(), why


def _folder(cfg: ImportConfig, src: Path):
    """_frames of a folder of images: its JPEG files copied, the others decoded."""
    files = sorted((p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXTS), key=_natural_key)
    if not files:
        raise InputError(src, f"no images ({', '.join(sorted(IMAGE_EXTS))}) in this folder")
    if cfg.fps is None:
        raise InputError(src, "a folder of images has no frame rate: give --fps")

    def gen():
        size = None
        for p in files:
            try:
                data = p.read_bytes()
            except OSError as e:
                raise InputError(p, f"cannot be opened ({e.strerror})") from None
            f = None if cfg.reencode else Frame.copy_of(jpeg.whole(data))  # its headers read once
            if f is None:  # not a JPEG file a copy can keep (import_recording says how many)
                img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                if img is None:
                    raise InputError(p, "cannot be read as an image")
                f = Frame.decoded(img)
            if size is not None and f.shape != size:
                raise InputError(p, f"is {f.shape[1]}x{f.shape[0]}, the first image is {size[1]}x{size[0]}")
            size = f.shape
            yield f

    return cfg.fps, len(files), gen(), "--reencode" if cfg.reencode else ""


def import_recording(cfg: ImportConfig, out: str | Path, force: bool = False, progress=None) -> dict:
    """Write `out` from a video (or image folder) and an IMU CSV. progress: callable(done, total)."""
    imu_t, imu_a = read_imu_csv(cfg.imu) if cfg.imu else (np.zeros(0), np.zeros(0))
    fps, count, frames, why = _frames(cfg)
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
        k, n, shape, copied, quality = 0, 0, None, 0, None
        for i, f in enumerate(frames):
            t_ns = cfg.start_ns + int(round(i / fps * 1e9))
            while k < imu_ns.size and imu_ns[k] < t_ns:
                w.write_angle(topics.IMU_ANGLE, messages.Angle(int(imu_ns[k]), float(imu_a[k])))
                k += 1
            if f.jpeg is not None:  # the source's own JPEG, as it is
                w.write_image(topics.CAMERA_IMAGE, t_ns, messages.image_message(t_ns, f.jpeg), frame=i)
                copied, quality = copied + 1, f.quality if quality is None else quality
            else:
                w.write_image(topics.CAMERA_IMAGE, t_ns, messages.encode_image(t_ns, f.image, cfg.jpeg_quality), frame=i)
            n, shape = i + 1, (*f.shape, 3)
            if progress:
                progress(n, count)
        for j in range(k, imu_ns.size):  # the samples after the last frame
            w.write_angle(topics.IMU_ANGLE, messages.Angle(int(imu_ns[j]), float(imu_a[j])))
        if plate is not None:
            if plate.shape != shape:
                raise InputError(cfg.background, f"is {plate.shape[1]}x{plate.shape[0]}, the frames are {shape[1]}x{shape[0]}")
            w.add_attachment(topics.ATTACHMENT_BACKGROUND, "image/png", cv2.imencode(".png", plate)[1].tobytes(), cfg.start_ns)
        if copied < n and not why:  # a folder's files that are not JPEGs a copy can keep
            why = f"{n - copied} of {n} images are not JPEG files a copy can keep (another format, EXIF-rotated, 12-bit, ...)"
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
            # the copied frames' own quality where every frame is theirs, else the one encoded at
            "jpeg_quality": quality if copied == n and quality is not None else cfg.jpeg_quality,
            "frames_copied": copied,
            "reencoded_because": why,
        })
        w.add_pass(w.provenance)
    return {"path": str(out), "frames": n, "imu_samples": int(imu_ns.size), "fps": fps, "copied": copied, "reencoded_because": why}
