"""Topic, schema and metadata names: the single source of truth, matching docs/log-format.md."""

# --- topics written by record / import -------------------------------------------------------
CAMERA_IMAGE = "/camera/image"  # foxglove.CompressedImage, JPEG; MCAP sequence = frame index
IMU_ANGLE = "/imu/angle"  # dettools.Angle, the block's yaw from the IMU (ground truth)

# --- written by inject ------------------------------------------------------------------------
TRUTH_ANOMALY = "/truth/anomaly"  # dettools.Interval, one message per injected interval
TRUTH_CAMERA_IMAGE = "/truth/camera/image"  # the clean frames, moved here unchanged by inject

# --- written by later passes (named here so every stage agrees) ------------------------------
FDD_INTERVALS = "/fdd/intervals"  # dettools.Interval
FDD_SCORE = "/fdd/score"  # dettools.FddScore, per frame
FDD_ANNOTATIONS = "/fdd/annotations"  # foxglove.ImageAnnotations: edge mask and marker outline
ANGLE_CAMERA = "/angle/camera"  # dettools.Angle tracked on the raw frames
REPAIR_EVIDENCE = "/repair/evidence"  # dettools.Evidence: what each anomalous frame contributed (det repair --evidence auto)

# --- written by det live, during the session (log_time: the frame's capture time; publish_time:
# when the message was ready, on the same clock) ----------------------------------------------
LIVE_ANGLE = "/live/angle"  # dettools.Angle: the tracked angle, the causal fill inside intervals (with its band)
LIVE_FDD_SCORE = "/live/fdd/score"  # dettools.FddScore, per frame, decided when the frame came
LIVE_FDD_INTERVALS = "/live/fdd/intervals"  # dettools.Interval, each written when it closed
LIVE_REPAIRED_IMAGE = "/live/camera/repaired"  # foxglove.CompressedImage (--frames): each anomalous frame redrawn at its /live/angle
LIVE_STATS = "/live/stats"  # dettools.LiveStats, once a second
LIVE_REPLAY = "live"  # the <target> of the live hand: /robot/live/angle, state, tf, scene


def live_angle(lag: int) -> str:
    """Topic of det live's angle at a lag of `lag` frames: /live/angle at 0, else /live/angle/lag<N>."""
    return LIVE_ANGLE if lag == 0 else f"{LIVE_ANGLE}/lag{lag}"


def marker(image_topic: str) -> str:
    """Topic of the marker as det detect's scan read it on each frame of `image_topic`
    (dettools.Marker): /camera/image -> /camera/image/marker."""
    return f"{image_topic}/marker"


def repaired_image(method: str) -> str:
    """Topic of the frames repaired by `method` (foxglove.CompressedImage)."""
    return f"/camera/repaired/{method}"


def angle(method: str) -> str:
    """Topic of the angle after repair by `method`, in the IMU's convention (dettools.Angle)."""
    return f"/angle/{method}"


def robot_angle(target: str) -> str:
    """Topic of the block angle of the robot replay driven by `target` (dettools.Angle)."""
    return f"/robot/{target}/angle"


def robot_state(target: str) -> str:
    """Topic of the replay's per-step state: target, block and palm yaw, joints (dettools.RobotState)."""
    return f"/robot/{target}/state"


def robot_tf(target: str) -> str:
    """Topic of the replay's body poses (foxglove.FrameTransforms: world -> <target>/<body>)."""
    return f"/robot/{target}/tf"


def robot_scene(target: str) -> str:
    """Topic of the replay's hand and block geometry, drawn in the <target>/<body> frames of
    robot_tf (foxglove.SceneUpdate, one message)."""
    return f"/robot/{target}/scene"


def replay_name(topic: str) -> str:
    """The <target> of a replay driven by `topic`: /imu/angle -> imu, /angle/M -> M."""
    parts = [p for p in topic.split("/") if p]
    return "imu" if topic == IMU_ANGLE else (parts[-1] if parts[:1] == ["angle"] else "-".join(parts))


# --- schema names ---------------------------------------------------------------------------
SCHEMA_IMAGE = "foxglove.CompressedImage"  # protobuf, from foxglove-schemas-protobuf
SCHEMA_ANGLE = "dettools.Angle"  # jsonschema, schemas/dettools.Angle.json
SCHEMA_INTERVAL = "dettools.Interval"  # jsonschema, schemas/dettools.Interval.json
SCHEMA_FDD_SCORE = "dettools.FddScore"  # jsonschema, schemas/dettools.FddScore.json
SCHEMA_ANNOTATIONS = "foxglove.ImageAnnotations"  # protobuf, from foxglove-schemas-protobuf
SCHEMA_ROBOT_STATE = "dettools.RobotState"  # jsonschema, schemas/dettools.RobotState.json
SCHEMA_EVIDENCE = "dettools.Evidence"  # jsonschema, schemas/dettools.Evidence.json
SCHEMA_MARKER = "dettools.Marker"  # jsonschema, schemas/dettools.Marker.json
SCHEMA_LIVE_STATS = "dettools.LiveStats"  # jsonschema, schemas/dettools.LiveStats.json
SCHEMA_TRANSFORMS = "foxglove.FrameTransforms"  # protobuf, from foxglove-schemas-protobuf
SCHEMA_SCENE_UPDATE = "foxglove.SceneUpdate"  # protobuf, from foxglove-schemas-protobuf

# --- encodings ----------------------------------------------------------------------------
ENCODING_PROTOBUF = "protobuf"
ENCODING_JSON = "json"
ENCODING_JSONSCHEMA = "jsonschema"

# --- MCAP metadata records and attachments --------------------------------------------------
PROFILE = ""  # no ROS profile: plain MCAP with protobuf and JSON channels
META_SESSION = "dettools.session"  # source, trajectory, gamma, seed, resolution, fps, ...
META_PASS = "dettools.pass"  # one record per pass that ran: tool, version, parameters, input hash
ATTACHMENT_BACKGROUND = "background.png"  # the empty scene (no hand, no block), when known

# --- channel metadata keys (provenance) -----------------------------------------------------
PROV_TOOL = "tool"
PROV_VERSION = "version"
PROV_PARAMETERS = "parameters"  # JSON object
PROV_INPUT = "input"  # input file name
PROV_INPUT_SHA256 = "input_sha256"

CAMERA_FRAME_ID = "camera"  # coordinate frame of the camera images (Foxglove frame_id)
WORLD_FRAME_ID = "world"  # parent frame of a replay's body transforms
