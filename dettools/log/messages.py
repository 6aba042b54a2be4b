"""Encoding and decoding of the messages dettools writes (see docs/log-format.md).

Images are foxglove.CompressedImage (protobuf) so Foxglove's Image panel shows them; scalar
series and intervals are JSON messages with a jsonschema from schemas/, which Foxglove's Plot
and Raw Messages panels read directly.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources

import cv2
import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap_protobuf.schema import build_file_descriptor_set

from dettools import topics
from dettools.log.crc import crc32

_NS = 1_000_000_000


def stamp(t_ns: int) -> dict:
    """Foxglove time {sec, nsec} from Unix-epoch nanoseconds."""
    return {"sec": int(t_ns // _NS), "nsec": int(t_ns % _NS)}


def unstamp(t: dict) -> int:
    return int(t["sec"]) * _NS + int(t["nsec"])


def json_schema(name: str) -> bytes:
    """The jsonschema of one of our own message types, as shipped in schemas/."""
    return (resources.files("dettools.schemas") / f"{name}.json").read_bytes()


PROTOBUF_TYPES = {topics.SCHEMA_IMAGE: CompressedImage, topics.SCHEMA_ANNOTATIONS: ImageAnnotations, topics.SCHEMA_TRANSFORMS: FrameTransforms,
                  topics.SCHEMA_SCENE_UPDATE: SceneUpdate}


def proto_schema(name: str) -> bytes:
    """FileDescriptorSet of a Foxglove protobuf type, as MCAP protobuf schemas carry it."""
    return build_file_descriptor_set(PROTOBUF_TYPES[name]).SerializeToString()


def image_schema() -> bytes:
    return proto_schema(topics.SCHEMA_IMAGE)


# --- angles ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Angle:
    t_ns: int
    angle_deg: float
    frame: int | None = None
    low_deg: float | None = None  # a repair's calibrated band on an anomalous frame (absent otherwise)
    high_deg: float | None = None
    samples: int | None = None  # draws in which the marker was read (sampled repairs)
    band: str | None = None  # where the band was calibrated: "log" or "reference"
    method: str | None = None  # /angle/auto: the method chosen

    def encode(self) -> bytes:
        msg = {"timestamp": stamp(self.t_ns), "angle_deg": float(self.angle_deg)}
        if self.frame is not None:
            msg["frame"] = int(self.frame)
        for k in ("low_deg", "high_deg"):
            if getattr(self, k) is not None:
                msg[k] = float(getattr(self, k))
        if self.samples is not None:
            msg["samples"] = int(self.samples)
        for k in ("band", "method"):
            if getattr(self, k) is not None:
                msg[k] = str(getattr(self, k))
        return json.dumps(msg, separators=(",", ":")).encode()


def decode_angle(data: bytes) -> Angle:
    msg = json.loads(data)
    return Angle(unstamp(msg["timestamp"]), float(msg["angle_deg"]), msg.get("frame"), msg.get("low_deg"), msg.get("high_deg"), msg.get("samples"),
                 msg.get("band"), msg.get("method"))


# --- intervals ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Interval:
    """Frames [start_frame, end_frame): start_frame is the first anomalous frame (the paper's
    S), end_frame the first valid frame after it (the paper's E in its (S_A, E_A) pairs: (60, 90)
    is 30 frames, 1 s at 30 FPS)."""

    start_frame: int
    end_frame: int
    start_ns: int
    end_ns: int
    kind: str
    detail: dict = field(default_factory=dict)

    def encode(self) -> bytes:
        msg = {
            "timestamp": stamp(self.start_ns),
            "start": stamp(self.start_ns),
            "end": stamp(self.end_ns),
            "start_frame": int(self.start_frame),
            "end_frame": int(self.end_frame),
            "kind": self.kind,
            "detail": self.detail,
        }
        return json.dumps(msg, separators=(",", ":")).encode()

    def overlaps(self, other: "Interval") -> bool:
        return self.start_frame < other.end_frame and other.start_frame < self.end_frame


def decode_interval(data: bytes) -> Interval:
    m = json.loads(data)
    return Interval(
        int(m["start_frame"]),
        int(m["end_frame"]),
        unstamp(m["start"]),
        unstamp(m["end"]),
        str(m["kind"]),
        dict(m.get("detail") or {}),
    )


# --- images ---------------------------------------------------------------------------------
def encode_image(t_ns: int, bgr: np.ndarray, quality: int) -> bytes:
    """JPEG-encode a BGR uint8 image (H, W, 3) into a serialized foxglove.CompressedImage."""
    ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # only for degenerate arrays; our own frames always encode
        raise ValueError("JPEG encoding failed")
    return image_message(t_ns, jpeg.tobytes())


def image_message(t_ns: int, jpeg: bytes) -> bytes:
    msg = CompressedImage(frame_id=topics.CAMERA_FRAME_ID, data=jpeg, format="jpeg")
    msg.timestamp.FromNanoseconds(t_ns)
    return msg.SerializeToString()


def image_jpeg(data: bytes) -> bytes:
    """The JPEG bytes inside a serialized foxglove.CompressedImage."""
    return CompressedImage.FromString(data).data


# cv2.imdecode's flag for a BGR decode at 1/scale of the frame's side: libjpeg scales in the
# DCT (each 8x8 block becomes 8/scale px), so it skips most of the work; a PNG is decoded whole
# and resized
REDUCED = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def decode_image(data: bytes, scale: int = 1) -> np.ndarray | None:
    """BGR uint8 image (H, W, 3) from a serialized foxglove.CompressedImage, at 1/scale of its
    side (1, 2, 4, 8: REDUCED; (ceil(H / scale), ceil(W / scale), 3)); None if the payload does
    not decode (the caller names the file and frame)."""
    return _decode(data, REDUCED[scale])


def decode_gray(data: bytes) -> np.ndarray | None:
    """Grey uint8 image (H, W) from a serialized foxglove.CompressedImage, at full size: a JPEG's
    own luma (libjpeg's Y plane: no chroma is upsampled or converted, about 0.6x of a colour
    decode's cost), a PNG's grey as OpenCV converts it; None if the payload does not decode.
    What ArUco reads wherever its corners are kept (vision.scan_messages, vision.scan with luma)."""
    return _decode(data, cv2.IMREAD_GRAYSCALE)


def _decode(data: bytes, flag: int) -> np.ndarray | None:
    try:
        msg = CompressedImage.FromString(data)
    except Exception:  # protobuf raises DecodeError and friends; any failure means "bad payload"
        return None
    buf = np.frombuffer(msg.data, np.uint8)
    return cv2.imdecode(buf, flag) if buf.size else None


# --- FDD per-frame score and image annotations ------------------------------------------------
def fdd_score(t_ns: int, frame: int, d: int, impulses: int, roi: bool, anomalous: bool) -> bytes:
    msg = {"timestamp": stamp(t_ns), "frame": int(frame), "d": int(d), "impulses": int(impulses), "roi": bool(roi), "anomalous": bool(anomalous)}
    return json.dumps(msg, separators=(",", ":")).encode()


def marker(t_ns: int, frame: int, corners: np.ndarray, image_data: bytes) -> bytes:
    """dettools.Marker: the marker's corners (4, 2) on one frame (NaN: not found), and the CRC-32
    of the frame's serialized image message they were read from. The corners go out as the float32 values
    ArUco gave (exactly: JSON writes the shortest decimal that reads back to the same double)."""
    found = not np.isnan(corners[0, 0])
    msg = {"timestamp": stamp(t_ns), "frame": int(frame), "found": found, "corners": [float(v) for v in corners.ravel()] if found else [],
           "message_crc32": crc32(image_data)}
    return json.dumps(msg, separators=(",", ":")).encode()


def decode_marker(data: bytes) -> tuple[int, np.ndarray | None, int]:
    """(frame, corners (4, 2) float32 or None where not found, CRC-32 of the frame it was read from)."""
    m = json.loads(data)
    corners = np.array(m["corners"], np.float32).reshape(4, 2) if m["found"] else None
    return int(m["frame"]), corners, int(m["message_crc32"])


def evidence(t_ns: int, frame: int, angle_deg: float | None, variance_deg2: float | None, source: str, rejected: bool) -> bytes:
    """dettools.Evidence: what one anomalous frame contributed to the repair (source "" and no
    angle: nothing was read on it, and the methods fill it)."""
    msg = {"timestamp": stamp(t_ns), "frame": int(frame), "source": source, "rejected": bool(rejected), "used": bool(source) and not rejected}
    if angle_deg is not None:
        msg["angle_deg"], msg["variance_deg2"] = float(angle_deg), float(variance_deg2)
    return json.dumps(msg, separators=(",", ":")).encode()


def annotations(t_ns: int, loops: list[tuple[np.ndarray, tuple[float, float, float, float], float]]) -> bytes:
    """foxglove.ImageAnnotations of closed polylines: (points (N, 2) pixels, RGBA 0-1, thickness).
    The timestamp must be exactly the image's for Foxglove to draw it on that image."""
    msg = ImageAnnotations()
    for pts, rgba, thickness in loops:
        p = msg.points.add()
        p.timestamp.FromNanoseconds(t_ns)
        p.type = PointsAnnotation.LINE_LOOP
        for x, y in np.asarray(pts, float):
            q = p.points.add()
            q.x, q.y = float(x), float(y)
        p.outline_color.r, p.outline_color.g, p.outline_color.b, p.outline_color.a = rgba
        p.thickness = float(thickness)
    return msg.SerializeToString()


# --- robot replay ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RobotState:
    t_ns: int
    frame: int
    target_deg: float
    block_deg: float
    palm_deg: float
    dropped: bool
    joint_positions: tuple

    def encode(self) -> bytes:
        msg = {"timestamp": stamp(self.t_ns), "frame": int(self.frame), "target_deg": float(self.target_deg), "block_deg": float(self.block_deg),
               "palm_deg": float(self.palm_deg), "dropped": bool(self.dropped), "joint_positions": [round(float(q), 6) for q in self.joint_positions]}
        return json.dumps(msg, separators=(",", ":")).encode()


def decode_robot_state(data: bytes) -> RobotState:
    m = json.loads(data)
    return RobotState(unstamp(m["timestamp"]), int(m["frame"]), float(m["target_deg"]), float(m["block_deg"]), float(m["palm_deg"]),
                      bool(m["dropped"]), tuple(m["joint_positions"]))


def encode_transforms(t_ns: int, parent: str, poses) -> bytes:
    """foxglove.FrameTransforms: parent -> each (child frame id, position (3,) m, quaternion (w, x, y, z))."""
    msg = FrameTransforms()
    for child, pos, q in poses:
        tf = msg.transforms.add()
        tf.timestamp.FromNanoseconds(int(t_ns))
        tf.parent_frame_id = parent
        tf.child_frame_id = child
        tf.translation.x, tf.translation.y, tf.translation.z = (float(v) for v in pos)
        tf.rotation.w, tf.rotation.x, tf.rotation.y, tf.rotation.z = (float(v) for v in q)
    return msg.SerializeToString()


def encode_scene(t_ns: int, entities) -> bytes:
    """foxglove.SceneUpdate of one entity per (frame id, shapes) (dettools.replay.visuals.Shape),
    each frame-locked and forever (lifetime 0): drawn in its frame wherever the transforms move it."""
    msg = SceneUpdate()
    for frame_id, shapes in entities:
        e = msg.entities.add()
        e.timestamp.FromNanoseconds(int(t_ns))
        e.frame_id = e.id = frame_id
        e.frame_locked = True
        for s in shapes:
            _add_primitive(e, s)
    return msg.SerializeToString()


def _add_primitive(entity, s) -> None:
    if s.kind == "mesh":
        p = entity.triangles.add()
        # indexed: each vertex once, not once per triangle (a third of the size for these meshes)
        p.points.extend(Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in s.vertices)
        p.indices.extend(int(i) for i in np.asarray(s.faces).ravel())
        if s.colors is not None:
            p.colors.extend(_color(c) for c in s.colors)
    else:
        p = {"box": entity.cubes, "sphere": entity.spheres, "cylinder": entity.cylinders}[s.kind].add()
        p.size.x, p.size.y, p.size.z = (float(v) for v in s.size)
        if s.kind == "cylinder":
            p.bottom_scale = p.top_scale = 1.0  # protobuf's default 0 would draw a cone's point
    p.pose.position.x, p.pose.position.y, p.pose.position.z = (float(v) for v in s.pos)
    p.pose.orientation.w, p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z = (float(v) for v in s.quat)
    p.color.CopyFrom(_color(s.rgba))


def _color(rgba) -> Color:
    r, g, b, a = (float(v) for v in rgba)
    return Color(r=r, g=g, b=b, a=a)
