"""Our logs read by the TypeScript MCAP reader that the Foxglove app uses (@mcap/core under Node),
with protobuf decoding from the FileDescriptorSet in the file, as Foxglove does it.
The harness is tests/ts/read_log.mjs; `make test` installs it (npm ci)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from dettools import topics
from dettools.inject import InjectConfig, inject

HARNESS = Path(__file__).parent / "ts" / "read_log.mjs"
pytestmark = pytest.mark.skipif(shutil.which("node") is None, reason="Node.js is not installed")


def read_ts(path) -> dict:
    if not (HARNESS.parent / "node_modules").is_dir():
        pytest.fail("tests/ts/node_modules is missing: run `make node` (npm ci in tests/ts)")
    p = subprocess.run(["node", str(HARNESS), str(path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def test_recorded_log_reads_in_mcap_core(sim_log):
    d = read_ts(sim_log)
    ch = {c["topic"]: c for c in d["channels"]}
    assert ch[topics.CAMERA_IMAGE]["schemaName"] == "foxglove.CompressedImage"
    assert ch[topics.CAMERA_IMAGE]["messageEncoding"] == "protobuf"
    assert ch[topics.CAMERA_IMAGE]["messageCount"] == ch[topics.CAMERA_IMAGE]["decodedCount"] == 100
    assert ch[topics.IMU_ANGLE]["messageCount"] == ch[topics.IMU_ANGLE]["decodedCount"] > 300
    img = d["decoded"][topics.CAMERA_IMAGE]
    assert img["format"] == "jpeg" and img["frame_id"] == "camera"
    assert img["data_head"].startswith("ffd8ff") and img["data_length"] > 1000  # a JPEG
    assert img["timestamp"] == {"seconds": "1767225600", "nanos": 0}
    imu = d["decoded"][topics.IMU_ANGLE]
    assert set(imu) >= {"timestamp", "angle_deg"}
    assert {s["name"] for s in d["schemas"]} == {"foxglove.CompressedImage", "dettools.Angle"}
    assert ch[topics.CAMERA_IMAGE]["metadata"]["tool"] == "det record --source sim"
    assert [m["name"] for m in d["metadata"]] == [topics.META_SESSION, topics.META_PASS]
    assert [a["name"] for a in d["attachments"]] == [topics.ATTACHMENT_BACKGROUND]


def test_injected_log_reads_in_mcap_core(sim_log, tmp_path):
    out = tmp_path / "inj.mcap"
    inject(sim_log, InjectConfig("occlusion", 60, 90), out)
    d = read_ts(out)
    ch = {c["topic"]: c for c in d["channels"]}
    for t in (topics.CAMERA_IMAGE, topics.TRUTH_CAMERA_IMAGE):
        assert ch[t]["decodedCount"] == 100
    iv = d["decoded"][topics.TRUTH_ANOMALY]
    assert (iv["start_frame"], iv["end_frame"], iv["kind"]) == (60, 90, "occlusion")
    assert iv["timestamp"] == iv["start"]
