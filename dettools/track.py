"""Stage 4, track: the marker's angle read by ArUco on a camera topic, in the IMU's convention.

Convention (docs/log-format.md): angles are the block's yaw in degrees, counter-clockwise seen
from above, unwrapped. ArUco gives the marker's yaw on screen (`vision.Marker.angle_deg`); the
camera may see it mirrored (a camera mounted upside down, a mirror, an IMU mounted with its axis
down) and the marker is never glued on at exactly zero, so

    angle = sign * marker_yaw + offset,   sign in {+1, -1}

with sign and offset fitted by least squares against the IMU on valid frames (marker found, not
in a detected anomaly interval). Without an IMU, or with fewer than 3 valid frames paired with
it, sign = +1 and offset = 0: the raw marker yaw, and the fit says `aligned: false`.
Frames where no marker is found have no message: never a made-up value.

Where the log says which lens took it (the session's camera.* keys: dettools/lens.py), the
marker yaw is the yaw seen from above: the screen yaw at the marker's centre mapped through the
inverse of the lens (a camera tilted over the table sees a turn foreshortened, by up to
(1 - cos tilt) / 2 rad at 45 deg). Alignment holds the whole map, screen yaw to angle and
back, so every stage that reads a marker (the repair's evidence and repaired frames) turns it
into an angle the same way; the fit records the lens it used.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dettools import topics, vision
from dettools.errors import InputError, LogError, check
from dettools.lens import Lens
from dettools.log import messages, spans
from dettools.log.passes import Pass
from dettools.log.reader import LogReader
from dettools.turns import nearest_turn


@dataclass(frozen=True)
class TrackConfig:
    image_topic: str = topics.CAMERA_IMAGE  # the camera topic read (output_topic names what it writes)
    dictionary: str | None = None  # None: autodetect
    marker_id: int | None = None  # None: the one seen most often

    def __post_init__(self):
        if self.dictionary is not None:
            try:
                vision.dictionary(self.dictionary)
            except ValueError:
                check(False, "dictionary", "an OpenCV ArUco dictionary name such as DICT_4X4_50", self.dictionary)
        check(self.marker_id is None or self.marker_id >= 0, "marker_id", ">= 0", self.marker_id)
        check(self.image_topic.startswith("/"), "image_topic", "a topic such as /camera/image", self.image_topic)


def output_topic(image_topic: str) -> str:
    """/camera/image -> /angle/camera; /camera/repaired/<m> -> /angle/<m>."""
    prefix = "/camera/repaired/"
    if image_topic.startswith(prefix):
        return topics.angle(image_topic[len(prefix):])
    return topics.ANGLE_CAMERA if image_topic == topics.CAMERA_IMAGE else topics.angle(image_topic.strip("/").replace("/", "_"))


@dataclass(frozen=True)
class Alignment:
    """Screen yaw (deg, vision.yaw's sense) of a marker centred at `centre` (px) <-> angle in
    the IMU's convention: angle = sign * from_above(yaw, centre) + offset_deg; without a lens
    from_above is the identity. Arrays broadcast: yaw (...,), centre (..., 2).

    The yaw is the top edge's (vision.yaw), and a tilted camera's keystone turns a direction by
    an amount that changes across the frame (0.5 deg between a 140 px marker's centre and its
    top edge at 45 deg, 6 deg of tilt), so from_above maps the top edge itself: rebuilt from the
    centre, the yaw and the marker's side on screen (side_px, the log's median)."""

    sign: int = 1
    offset_deg: float = 0.0
    lens: Lens | None = None
    side_px: float = 0.0

    @classmethod
    def of(cls, fit: dict) -> Alignment:
        """From det track's fit (align(): sign, offset_deg, lens, marker_side_px)."""
        lens = fit.get("lens")
        return cls(int(fit.get("sign", 1)), float(fit.get("offset_deg", 0.0)), Lens.of_session(lens) if isinstance(lens, dict) else None,
                   float(fit.get("marker_side_px") or 0.0))

    def from_above(self, yaw, centre) -> np.ndarray:
        """Screen yaw -> the yaw seen from above (deg), on the turn nearest `yaw`."""
        yaw = np.asarray(yaw, float)
        if self.lens is None:
            return yaw
        c = np.broadcast_to(np.asarray(centre, float), yaw.shape + (2,)).reshape(-1, 2)
        r, h = np.radians(yaw).reshape(-1, 1), 0.5 * (self.side_px or 20.0)  # 20 px where the side is not known
        u, v = np.c_[np.cos(r), -np.sin(r)], np.c_[np.sin(r), np.cos(r)]  # the top edge, down the side (rows grow downwards)
        mid = c - h * v
        d = self.lens.to_view(mid + h * u) - self.lens.to_view(mid - h * u)
        out = np.degrees(np.arctan2(-d[:, 1], d[:, 0])).reshape(yaw.shape)
        return nearest_turn(out, yaw)

    def angle(self, yaw, centre) -> np.ndarray:
        return self.sign * self.from_above(yaw, centre) + self.offset_deg

    def yaw(self, angle, centre) -> np.ndarray:
        """The inverse of angle(): the screen yaw a marker at `centre` shows at `angle`, by
        fixed-point steps to 1e-6 deg (from_above is the identity plus a few degrees at most)."""
        top = (np.asarray(angle, float) - self.offset_deg) / self.sign
        y = top.copy()
        for _ in range(50 if self.lens else 0):
            step = top - self.from_above(y, centre)
            y = y + step
            if not (np.abs(step) > 1e-6).any():  # NaN steps (no reading) count as done
                break
        return y


def fit_sign_offset(yaw: np.ndarray, imu: np.ndarray) -> tuple[int, float, float]:
    """(sign, offset, rms residual) minimising |sign * yaw + offset - imu| over paired samples."""
    best = None
    for sign in (1, -1):
        r = imu - sign * yaw
        offset = float(np.mean(r))
        rms = float(np.sqrt(np.mean((r - offset) ** 2)))
        if best is None or rms < best[2]:
            best = (sign, offset, rms)
    return best


def markers(r: LogReader, topic: str, cfg: TrackConfig, progress=None, on_frame=None, jobs: int = 1,
            ray: str | None = None) -> tuple[np.ndarray, np.ndarray, str, int | None]:
    """(frame times ns, marker corners (n, 4, 2) with NaN where not found, dictionary, id), in
    one pass over the frames, decoding only those det detect's scan did not read already
    (vision.scan_messages); on_frame(i, msg) sees every frame's message (for a caller that
    keeps some of them: one pass instead of two). jobs > 1 (and no on_frame): the scan over
    time spans of the log on that many processes, or as Ray tasks with ray (dettools.log.spans;
    the same corners)."""
    n = r.count(topic)  # for the progress; the frames are those the scan reads
    dictionary, marker_id = vision.identify(r, topic, cfg.dictionary, cfg.marker_id)
    plan = spans.plan(r, topic, jobs if on_frame is None else 1)
    if len(plan) > 1:
        part = spans.run(_scan_span, (str(r.path.absolute()), topic, dictionary, marker_id), plan, jobs, progress, n, ray)
        if len(part) != n:
            raise LogError(r.path, f"{topic} has {len(part)} frames in its messages against {n} in its summary")
        return part.times, part.rows["corners"], dictionary, marker_id
    found = []  # (4, 2) per frame, NaN where not found
    for i, msg, c in vision.scan_messages(r, topic, vision.make_detector(dictionary), marker_id):
        found.append(np.full((4, 2), np.nan) if c is None else c)
        if on_frame is not None:
            on_frame(i, msg)
        if progress:
            progress(i + 1, n)
    times = r.frame_times(topic)  # gathered by the scan's read (LogReader.read_through)
    corners = np.array(found, np.float64).reshape(-1, 4, 2)
    return times, corners, dictionary, marker_id


def _scan_span(k: int, path: str, topic: str, dictionary: str, marker_id: int | None, span: spans.Span) -> tuple[int, spans.Part]:
    """A worker's share of markers(): the scan over one span (k: its number, given back). The
    state after a frame is its marker, which the next frame is searched round."""
    times, found = [], []
    with LogReader(path) as r:
        for _, msg, c in vision.scan_messages(r, topic, vision.make_detector(dictionary), marker_id, span):
            times.append(msg.log_time)
            found.append(np.full((4, 2), np.nan) if c is None else c)
    corners = np.array(found, np.float64).reshape(-1, 4, 2)
    return k, spans.Part(np.array(times, np.int64), {"corners": corners}, [c.tobytes() for c in corners])


def marker_yaws(r: LogReader, topic: str, cfg: TrackConfig, progress=None, jobs: int = 1,
                ray: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, str | None, int | None]:
    """(frame times ns, unwrapped marker yaw on screen deg with NaN where not found, the
    marker's corners (n, 4, 2) px, dictionary, id); jobs and ray as in markers()."""
    times, corners, dictionary, marker_id = markers(r, topic, cfg, progress, jobs=jobs, ray=ray)
    yaw = vision.unwrap(vision.yaw(corners))  # one turn across the detected frames
    return times, yaw, corners, dictionary, marker_id


def valid_mask(r: LogReader, n: int) -> np.ndarray:
    """Frames outside every detected anomaly interval (/fdd/intervals); all if none detected."""
    valid = np.ones(n, bool)
    for iv in r.intervals(topics.FDD_INTERVALS):
        valid[iv.start_frame : min(iv.end_frame, n)] = False
    return valid


def align(r: LogReader, times: np.ndarray, yaw: np.ndarray, corners: np.ndarray) -> dict:
    """Sign and offset that put marker yaws on screen (NaN where not found) of the markers
    `corners` (n, 4, 2) in the IMU's convention, seen from above through the log's lens where its session
    names one (Alignment), fitted on valid frames (marker found, outside every
    /fdd/intervals interval)."""
    lens = Lens.of_session(r.session())
    side = vision.side(corners)
    side = float(np.nanmedian(side)) if np.isfinite(side).any() else 0.0
    fit = {"sign": 1, "offset_deg": 0.0, "residual_deg": None, "fit_frames": 0, "aligned": False,
           "lens": lens.describe() if lens else None, "marker_side_px": round(side, 3)}
    if topics.IMU_ANGLE in r.channels():
        ti, ai = r.angles(topics.IMU_ANGLE)
        pair = ~np.isnan(yaw) & valid_mask(r, len(times)) & (times >= ti[0]) & (times <= ti[-1])
        if pair.sum() >= 3:
            top = Alignment(lens=lens, side_px=side).from_above(yaw[pair], corners[pair].mean(axis=1))
            sign, offset, rms = fit_sign_offset(top, np.interp(times[pair], ti, ai))
            fit |= {"sign": sign, "offset_deg": round(offset, 4), "residual_deg": round(rms, 4), "fit_frames": int(pair.sum()), "aligned": True}
    return fit


def run(src: str | Path, dest: str | Path, cfg: TrackConfig = TrackConfig(), *, force: bool = False, progress=None, jobs: int = 1,
        ray: str | None = None) -> dict:
    """Write `dest`: `src` plus the tracked angle topic, and the markers its scan read
    (<image topic>/marker, for det repair's scan) where the log has none (det detect writes them
    only where it decoded the full frames). Returns the fit (sign, offset, residual). jobs (ray):
    processes (Ray tasks) for the scan (markers()); the same log whatever the number."""
    out_topic, marker_topic = output_topic(cfg.image_topic), topics.marker(cfg.image_topic)
    with Pass(src, dest, "det track", reads={cfg.image_topic: topics.SCHEMA_IMAGE}, adds=[out_topic], force=force) as p:
        times, yaw, corners, dictionary, marker_id = marker_yaws(p.reader, cfg.image_topic, cfg, progress, jobs, ray)
        ok = ~np.isnan(yaw)
        if not ok.any():
            raise InputError(src, f"the marker ({dictionary}, id {marker_id}) is never found on {cfg.image_topic}")
        fit = align(p.reader, times, yaw, corners)
        angle = Alignment.of(fit).angle(yaw, corners.mean(axis=1))
        write_markers = marker_topic not in p.reader.channels()
        params = {**asdict(cfg), "dictionary_used": dictionary, "marker_id_used": marker_id, "detector": vision.DETECTOR, **fit}
        with p.writer(params) as w:
            def on_frame(i, msg):
                t = msg.log_time
                if write_markers:
                    w.write(marker_topic, topics.SCHEMA_MARKER, messages.marker(t, i, corners[i], msg.data), t, sequence=i)
                if ok[i]:
                    w.write_angle(out_topic, messages.Angle(t, float(angle[i]), frame=i))

            w.copy_forward(p.reader, on_frame, frame_topic=cfg.image_topic)
    return {**fit, "topic": out_topic, "frames": len(times), "found": int(ok.sum()), "dictionary": dictionary, "marker_id": marker_id}
