"""Our logs read by the TypeScript MCAP reader that the Foxglove app uses (@mcap/core under Node),
with protobuf decoding from the FileDescriptorSet in the file, as Foxglove does it.
The harness is tests/ts/read_log.mjs; `make test` installs it (npm ci).

These tests are marked `node`. Without Node.js or the harness they fail, never skip: a machine
that cannot run them leaves them out by name, `pytest -m "not node"`."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from dettools import inject, topics
from dettools.inject import InjectConfig

HARNESS = Path(__file__).parent / "ts" / "read_log.mjs"
pytestmark = pytest.mark.node


def read_ts(path) -> dict:
    """The harness's JSON description of the log at `path` (a test failure if Node.js or the
    harness is missing)."""
    if shutil.which("node") is None:
        pytest.fail("Node.js is not installed: install it and run `make node`, or leave these tests out with -m 'not node'")
    if not (HARNESS.parent / "node_modules").is_dir():
        pytest.fail("tests/ts/node_modules is missing: run `make node` (npm ci in tests/ts), or leave these tests out with -m 'not node'")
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
    inject.run(sim_log, out, InjectConfig("occlusion", 60, 90))
    d = read_ts(out)
    ch = {c["topic"]: c for c in d["channels"]}
    for t in (topics.CAMERA_IMAGE, topics.TRUTH_CAMERA_IMAGE):
        assert ch[t]["decodedCount"] == 100
    iv = d["decoded"][topics.TRUTH_ANOMALY]
    assert (iv["start_frame"], iv["end_frame"], iv["kind"]) == (60, 90, "occlusion")
    assert iv["timestamp"] == iv["start"]


def test_a_live_log_reads_in_mcap_core(sim_log, tmp_path):
    from dettools.live import OnlineConfig, run

    out = tmp_path / "live.mcap"
    run(OnlineConfig(source=f"log:{sim_log}", lags=(5,), serve=None, pace=False), out)
    d = read_ts(out)
    ch = {c["topic"]: c for c in d["channels"]}
    for t in (topics.LIVE_ANGLE, topics.live_angle(5), topics.LIVE_FDD_SCORE, topics.CAMERA_IMAGE, topics.IMU_ANGLE):
        assert ch[t]["messageCount"] == ch[t]["decodedCount"] > 0, t
    assert ch[topics.LIVE_FDD_SCORE]["messageCount"] == 100
    assert set(d["decoded"][topics.LIVE_ANGLE]) >= {"timestamp", "angle_deg", "frame"}
