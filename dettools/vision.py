"""ArUco marker detection shared by the detect and track stages (below both in the pipeline).

Angle from corners: OpenCV returns a marker's corners clockwise on screen from its top-left.
The angle of the top edge (corner 0 -> corner 1) measured counter-clockwise on screen, with the
image's downward rows flipped, is the marker's yaw seen from above for a camera looking down.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dettools import topics
from dettools.errors import LogError
from dettools.log import messages
from dettools.log.ahead import ahead, ahead_map
from dettools.log.crc import crc32

# Dictionaries tried when none is given, most common first (the sim uses the first two).
AUTODETECT = ["DICT_4X4_50", "DICT_5X5_50", "DICT_6X6_250", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL", "DICT_APRILTAG_36h11"]


def dictionary(name: str):
    code = getattr(cv2.aruco, name, None)
    if code is None or not name.startswith("DICT_"):
        raise ValueError(f"unknown ArUco dictionary {name!r}")
    return cv2.aruco.getPredefinedDictionary(code)


SECOND_TRY = {"adaptiveThreshWinSizeMin": 43, "adaptiveThreshWinSizeMax": 43}  # Detector's second try: a 43 px threshold window


class Detector:
    """cv2.aruco.ArucoDetector, with a second try for big markers.

    ArUco binarises with adaptive thresholds over windows of 3-23 px. A marker whose cells are
    wider than that (a 5x5 marker of 157 px has cells of 22 px) can lose its black border to the
    threshold and is then not even a candidate. Frames where the first detector finds nothing
    are tried again with a 43 px window; tests/test_vision.py renders such frames (a clean sim
    session whose marker the first try loses) and checks that the second try reads them all.
    """

    def __init__(self, name: str):
        self.name = name
        self.tries = [self._make(), self._make(**SECOND_TRY)]
        self._regions: dict[tuple[int, int], cv2.aruco.ArucoDetector] = {}

    def _make(self, scale: float = 1.0, **params):
        p = cv2.aruco.DetectorParameters()
        # sub-pixel corners: the angle is read from the corners, so their precision is its own
        p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        # the perimeter limits are shares of the image's longer side: on a region `scale` times
        # smaller than the frame, the same limits in pixels
        p.minMarkerPerimeterRate *= scale
        p.maxMarkerPerimeterRate *= scale
        for k, v in params.items():
            setattr(p, k, v)
        return cv2.aruco.ArucoDetector(dictionary(self.name), p)

    def region(self, side: int, frame_side: int, second: bool = False):
        """The first try's detector (second: the second's) for a square region of `side` px of
        a frame whose longer side is `frame_side` px: the frame's limits, in pixels."""
        key = (side, frame_side, second)
        if key not in self._regions:
            self._regions[key] = self._make(frame_side / side, **(SECOND_TRY if second else {}))
        return self._regions[key]


# What Detector is, as a log's marker channel records it: a pass reuses the markers another
# pass's scan read (scan_messages) only where this is the same, so it changes with Detector.
DETECTOR = (f"OpenCV {cv2.__version__} ArucoDetector on the JPEG's luma (IMREAD_GRAYSCALE): CORNER_REFINE_SUBPIX; first in a square "
            "round the last marker, then the frame; where nothing is found, again with a 43 px threshold window")
# The square searched first round the marker of the frame before: REGION_SIDES times its side
# plus REGION_MARGIN px each way (past the 23 px threshold windows and the corner refinement's),
# rounded up to 64 px so few sizes occur; moved inside the frame rather than cut by its edge.
REGION_SIDES, REGION_MARGIN = 2.0, 48


def make_detector(name: str) -> Detector:
    return Detector(name)


def yaw(corners: np.ndarray) -> np.ndarray:
    """Counter-clockwise yaw (deg, in (-180, 180]) of the top edge seen from above, for marker
    corners (..., 4, 2) -> (...); NaN corners give NaN."""
    d = corners[..., 1, :] - corners[..., 0, :]
    return np.degrees(np.arctan2(-d[..., 1], d[..., 0]))


def unwrap(yaw: np.ndarray, use: np.ndarray | None = None) -> np.ndarray:
    """A copy of `yaw` (deg) made one continuous turn over its entries that are not NaN (and in
    `use`, if given); the others NaN. Consecutive readings differ by less than 180 deg."""
    ok = ~np.isnan(yaw) if use is None else use & ~np.isnan(yaw)
    out = np.full(yaw.shape, np.nan)
    out[ok] = np.degrees(np.unwrap(np.radians(yaw[ok])))
    return out


def side(corners: np.ndarray) -> np.ndarray:
    """Mean edge length of marker corners (..., 4, 2) -> (...), pixels."""
    return np.linalg.norm(corners - np.roll(corners, 1, axis=-2), axis=-1).mean(axis=-1)


@dataclass(frozen=True)
class Marker:
    id: int
    corners: np.ndarray  # (4, 2) float32, pixels, clockwise on screen from the marker's top-left

    @property
    def angle_deg(self) -> float:
        """Counter-clockwise yaw of the top edge seen from above, in (-180, 180] (yaw())."""
        return float(yaw(self.corners))

    @property
    def center(self) -> np.ndarray:
        return self.corners.mean(axis=0)


def detect(detector: Detector, gray: np.ndarray, marker_id: int | None = None, near: np.ndarray | None = None) -> Marker | None:
    """The marker `marker_id` (or the largest one found) in a grayscale image, or None. near:
    the marker's corners (4, 2) on the frame before (None or NaN: none): with a marker_id, the
    square round them is searched first (detect_near), the whole frame only where it holds none."""
    if near is not None and marker_id is not None and not np.isnan(near[0, 0]):
        m = detect_near(detector, gray, marker_id, near)
        if m is not None:
            return m
    for det in detector.tries:  # the second try only where the first found nothing
        corners, ids, _ = det.detectMarkers(gray)
        if ids is None or len(ids) == 0:  # OpenCV 5 returns an empty array, 4 returned None
            continue
        found = [Marker(int(i), c.reshape(4, 2)) for i, c in zip(ids.ravel(), corners)]
        if marker_id is not None:
            found = [m for m in found if m.id == marker_id]
        if found:
            return max(found, key=lambda m: cv2.contourArea(m.corners))
    return None


def region(near: np.ndarray, shape: tuple[int, ...]) -> tuple[int, int, int] | None:
    """(x0, y0, R): the square of R px round corners `near` (4, 2) that detect_near searches
    (REGION_SIDES, REGION_MARGIN; moved inside the frame of `shape`), or None where it is not
    smaller than the frame."""
    H, W = shape[:2]
    centre, s = near.mean(axis=0), float(side(near))
    R = int(64 * np.ceil((REGION_SIDES * s + 2 * REGION_MARGIN) / 64))
    if R >= min(H, W):
        return None
    return int(np.clip(round(centre[0] - R / 2), 0, W - R)), int(np.clip(round(centre[1] - R / 2), 0, H - R)), R


def detect_near(detector: Detector, gray: np.ndarray, marker_id: int, near: np.ndarray, second: bool = False) -> Marker | None:
    """The marker `marker_id` in the square round corners `near` (region()), read by the first
    try (and where it finds nothing and `second`, the second) with the frame's limits in pixels,
    or None. Its corners are the whole frame's: ArUco's thresholds, contours and corner
    refinement are local to the marker, and the square holds all they see (tests/test_vision.py
    compares the two on every frame of logs)."""
    sq = region(near, gray.shape)
    if sq is None:
        return None
    x0, y0, R = sq
    H, W = gray.shape[:2]
    for k in (False, True) if second else (False,):
        corners, ids, _ = detector.region(R, max(H, W), k).detectMarkers(gray[y0 : y0 + R, x0 : x0 + R])
        found = [] if ids is None else [c.reshape(4, 2) + np.float32([x0, y0]) for i, c in zip(ids.ravel(), corners) if int(i) == marker_id]
        if found:
            return Marker(marker_id, max(found, key=cv2.contourArea))
    return None


def autodetect(grays: list[np.ndarray], names: list[str] = AUTODETECT) -> tuple[str, int] | None:
    """(dictionary name, marker id) seen most often in `grays`, or None if no marker is seen."""
    counts: dict[tuple[str, int], int] = {}
    for name in names:
        det = make_detector(name)
        for g in grays:
            m = detect(det, g)
            if m is not None:
                counts[(name, m.id)] = counts.get((name, m.id), 0) + 1
        if counts and max(counts.values()) >= max(1, len(grays) // 2):
            break  # good enough: later dictionaries are rarer, and each try costs a pass
    return max(counts, key=counts.get) if counts else None


def identify(reader, topic: str, dictionary: str | None = None, marker_id: int | None = None, scale: int = 1) -> tuple[str, int | None]:
    """(dictionary, marker id) of the marker a pass follows on `topic`: the given ones, or the
    pair det detect followed (followed()), or the pair seen most often on a few frames spread
    over the log's start (autodetect), decoded at 1/scale of their side (a pass that reads them
    so). marker_id None with a dictionary given: the largest marker of that dictionary in each
    frame. An InputError naming the log when no marker of any known dictionary is seen."""
    if dictionary is not None:
        return dictionary, marker_id
    if (prior := followed(reader, topic)) is not None:
        return prior[0], prior[1] if marker_id is None else marker_id
    from dettools.errors import InputError

    found = autodetect([cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) for img in reader.sample_frames(topic, scale=scale)])
    if found is None:
        raise InputError(reader.path, f"no ArUco marker found on {topic} (tried {', '.join(AUTODETECT)}); give --dictionary")
    return found[0], found[1] if marker_id is None else marker_id


def followed(reader, topic: str) -> tuple[str, int | None] | None:
    """(dictionary, marker id) that det detect followed on `topic` (its /fdd/intervals
    channel's parameters), or None where the log has no such detection. A later pass follows
    the same marker, and skips autodetect's sample decodes."""
    params = reader.channel_parameters(topics.FDD_INTERVALS)
    name, marker_id = params.get("dictionary_used"), params.get("marker_id_used")
    if params.get("image_topic") != topic or not isinstance(name, str) or getattr(cv2.aruco, name, None) is None:
        return None
    return (name, marker_id) if marker_id is None or isinstance(marker_id, int) else None


def _marker_scan_matches(reader, topic: str, dictionary: str, marker_id: int | None) -> bool:
    """The log has det detect's marker channel for `topic` (<topic>/marker), from a scan that
    followed the same marker (dictionary, marker_id) with the same DETECTOR."""
    if topics.marker(topic) not in reader.channels():
        return False
    params = reader.channel_parameters(topics.marker(topic))
    return (params.get("dictionary_used"), params.get("marker_id_used"), params.get("detector")) == (dictionary, marker_id, DETECTOR)


def _decode_marker(data: bytes) -> tuple[np.ndarray | None, int] | None:
    """(corners or None, CRC-32 of the frame they were read on), or None for a damaged message."""
    try:
        _, corners, crc = messages.decode_marker(data)
    except (ValueError, KeyError, TypeError):  # a damaged message: that frame is read again
        return None
    return corners, crc


def scan_messages(reader, topic: str, detector: Detector, marker_id: int | None, span=None):
    """(frame index, message, corners (4, 2) float32 or None) for each frame of `topic`: the
    marker an earlier pass's scan read (det detect's on the full frames, or det track's) where
    the frame is the one it read (its <topic>/marker message, the same CRC-32 of the frame's
    message), else read here on the frame's luma (messages.decode_gray: what every kept
    reading is made on, DETECTOR). The same corners either way, so a later pass decodes no frame
    it does not need for itself. The reading runs ahead in a thread of its own
    (ahead), the decoding on a few (ahead_map), ArUco here. span: only its frames
    (dettools.log.spans.Span; frame indexes from 0)."""
    last = None  # the marker on the frame before, where it was found

    def decode(item):
        i, msg, reused = item
        if reused is not None:
            return i, msg, reused[0], None
        gray = messages.decode_gray(msg.data)
        if gray is None:
            raise LogError(reader.path, f"{topic} frame {i} does not decode as a JPEG/PNG image")
        return i, msg, None, gray

    # the log read in a thread of its own, the frames decoded on OpenCV's threads
    # (cv2.getNumThreads(): the cores, or their share in a batch), ArUco here beside them
    frames = ahead(_frames(reader, topic, detector.name, marker_id, span))
    for i, msg, corners, gray in ahead_map(decode, frames, max(1, cv2.getNumThreads())):
        if gray is not None:
            m = detect(detector, gray, marker_id, last)
            corners = None if m is None else m.corners
        last = corners
        yield i, msg, corners


def _frames(reader, topic: str, dictionary: str, marker_id: int | None, span=None):
    """(frame index, message, (the corners an earlier scan read,)) for each frame an earlier
    pass's scan read as it is (scan_messages: its marker channel, the frame's CRC-32; the corners
    None where it found no marker), else (frame index, message, None): the frames to decode. One
    pass over the log: the marker channel has each frame's marker at the frame's log time, so a
    frame waits only until a later time comes. A marker is matched to its frame by that time and
    the frame's CRC-32, not by the frame index it names: a span's frames are numbered from its
    own first. span: its frames only (not gathering the angles and frame times: a worker's,
    dettools.log.spans)."""
    reader.require(topic, topics.SCHEMA_IMAGE)
    read = [topic] + ([topics.marker(topic)] if _marker_scan_matches(reader, topic, dictionary, marker_id) else [])
    cache: dict[tuple[int, int], np.ndarray | None] = {}  # (log time, the frame's CRC-32) -> the corners read on it
    held: list[tuple[int, object]] = []  # frames of one log time, waiting for their markers
    n = 0

    def give():
        for i, msg in held:
            key = (msg.log_time, crc32(msg.data))
            yield i, msg, ((cache.pop(key),) if key in cache else None)
        for key in [k for k in cache if k[0] <= held[-1][1].log_time]:  # a marker whose frame is not in the log as it was read
            del cache[key]
        held.clear()

    records = reader.read_through(read) if span is None else reader.messages(read, log_time_order=True, start_ns=span.read_from, end_ns=span.end_ns)
    for _, ch, msg in records:  # the whole log's read gathers the angles and frame times on the way
        if held and msg.log_time > held[0][1].log_time:
            yield from give()
        if ch.topic == topic:
            held.append((n, msg))
            n += 1
        elif (got := _decode_marker(msg.data)) is not None:
            cache[(msg.log_time, got[1])] = got[0]
    if held:
        yield from give()


def scan(frames, detector: Detector, marker_id: int | None, luma: bool = False):
    """(frame index, message, BGR image, grey image, Marker or None) for each of `frames`
    (LogReader.frames), each frame searched first round the marker of the frame before (detect's
    near). The grey is the BGR image's conversion; ArUco reads it, or with `luma` the frame's
    own luma decoded besides (messages.decode_gray), as scan_messages does: det detect on the
    full frames, whose markers later passes reuse."""
    last = None
    for i, msg, img in frames:
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        m = detect(detector, messages.decode_gray(msg.data) if luma else gray, marker_id, None if last is None else last.corners)
        last = m
        yield i, msg, img, gray, m
