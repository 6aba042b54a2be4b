"""docs/foxglove-layout.json: a valid Foxglove layout that names only topics and fields dettools writes.

Fast: reads the layout and schemas/*.json, generates no log.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from dettools import topics
from dettools.registry import AUTO, METHODS, VIDEO_METHODS

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove-layout.json"
SCHEMAS = ROOT / "schemas"

ROBOTS = ["imu", *METHODS, topics.LIVE_REPLAY]  # replay targets: topics.replay_name of /imu/angle and of each /angle/<method>
PANEL_TYPES = {"Image", "Plot", "3D", "StateTransitions", "RawMessages", "Indicator", "Table", "Tab"}
TIMESTAMP_METHODS = {"receiveTime", "publishTime", "headerStamp"}
PLOTTABLE = {"number", "integer", "boolean"}  # what a Plot series can draw
STATES = PLOTTABLE | {"string"}  # a State Transitions series takes any primitive


IMAGE_TOPICS = {topics.CAMERA_IMAGE, topics.TRUTH_CAMERA_IMAGE, *(topics.repaired_image(m) for m in VIDEO_METHODS)}
ANNOTATION_TOPICS = {topics.FDD_ANNOTATIONS}
SCENE_TOPICS = {t for n in ROBOTS for t in (topics.robot_tf(n), topics.robot_scene(n))}
# JSON topics, with the schema (the file in schemas/) their messages follow
JSON_TOPICS = {
    topics.IMU_ANGLE: topics.SCHEMA_ANGLE,
    topics.ANGLE_CAMERA: topics.SCHEMA_ANGLE,
    topics.FDD_SCORE: topics.SCHEMA_FDD_SCORE,
    topics.FDD_INTERVALS: topics.SCHEMA_INTERVAL,
    topics.TRUTH_ANOMALY: topics.SCHEMA_INTERVAL,
    **{topics.angle(m): topics.SCHEMA_ANGLE for m in (*METHODS, AUTO)},
    **{topics.robot_angle(n): topics.SCHEMA_ANGLE for n in ROBOTS},
    **{topics.robot_state(n): topics.SCHEMA_ROBOT_STATE for n in ROBOTS},
    topics.LIVE_ANGLE: topics.SCHEMA_ANGLE,
    topics.LIVE_FDD_SCORE: topics.SCHEMA_FDD_SCORE,
    topics.LIVE_FDD_INTERVALS: topics.SCHEMA_INTERVAL,
    topics.LIVE_STATS: topics.SCHEMA_LIVE_STATS,
}
LIVE_LAYOUT = ROOT / "docs" / "foxglove-layout-live.json"


@pytest.fixture(scope="module")
def layout() -> dict:
    return json.loads(LAYOUT.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def schemas() -> dict:
    out = {}
    for f in SCHEMAS.glob("*.json"):
        s = json.loads(f.read_text(encoding="utf-8"))
        out[s["title"]] = s
    return out


def panels(layout, kind):
    return {pid: cfg for pid, cfg in layout["configById"].items() if pid.split("!", 1)[0] == kind}


def leaves(node, where="layout"):
    """Panel ids of a mosaic tree: a string, or {first, second, direction, splitPercentage}."""
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict), f"{where}: a panel id or a split, not {node!r}"
    assert node.get("direction") in ("row", "column"), f"{where}: direction {node.get('direction')!r}"
    if "splitPercentage" in node:
        assert 0 < node["splitPercentage"] < 100, f"{where}: splitPercentage {node['splitPercentage']}"
    return leaves(node["first"], where + ".first") + leaves(node["second"], where + ".second")


def all_leaves(layout):
    ids = leaves(layout["layout"])
    for pid, cfg in panels(layout, "Tab").items():  # panels inside tabs (the layout may have none)
        for tab in cfg.get("tabs", []):
            if tab.get("layout") is not None:
                ids += leaves(tab["layout"], f"{pid}.tabs")
    return ids


def split_path(path: str) -> tuple[str, str]:
    """'/fdd/score.d' -> ('/fdd/score', '.d')."""
    m = re.match(r"^(/[^.\[{@]*)(.*)$", path)
    assert m, f"message path {path!r} does not start with a topic"
    return m.group(1), m.group(2)


def resolve(schema: dict, fields: str, path: str) -> dict:
    """Walk `.a.b[0]` through a JSON schema; return the leaf's schema."""
    node = schema
    for seg in re.findall(r"\.([A-Za-z_][A-Za-z0-9_]*)((?:\[[^\]]*\])*)", fields):
        name, index = seg
        props = node.get("properties", {})
        assert name in props, f"{path}: no field {name!r} in {schema['title']} (has {sorted(props)})"
        node = props[name]
        for _ in re.findall(r"\[[^\]]*\]", index):
            assert node.get("type") == "array", f"{path}: {name} is not an array"
            node = node.get("items", {})
    rebuilt = "".join(f".{n}{i}" for n, i in re.findall(r"\.([A-Za-z_][A-Za-z0-9_]*)((?:\[[^\]]*\])*)", fields))
    assert rebuilt == fields, f"{path}: cannot read the field part {fields!r}"
    return node


def series(layout):
    """(panel id, path entry) for every Plot and StateTransitions series."""
    for kind in ("Plot", "StateTransitions"):
        for pid, cfg in panels(layout, kind).items():
            for p in cfg.get("paths", []):
                yield pid, p


def is_reference_line(value: str) -> bool:
    try:
        float(value)
        return True
    except ValueError:
        return False


def test_top_level(layout):
    assert set(layout) >= {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    assert layout["playbackConfig"].get("speed", 1) > 0


def test_tree_and_configs_agree(layout):
    ids = all_leaves(layout)
    assert len(ids) == len(set(ids)), f"a panel appears twice: {ids}"
    assert set(ids) == set(layout["configById"]), (
        f"in the tree, not configured: {set(ids) - set(layout['configById'])}; "
        f"configured, not in the tree: {set(layout['configById']) - set(ids)}")
    for pid in ids:
        kind, _, suffix = pid.partition("!")
        assert kind in PANEL_TYPES and suffix, f"panel id {pid!r}: want <Type>!<id>"


def test_images(layout):
    imgs = panels(layout, "Image")
    shown = {}
    for pid, cfg in imgs.items():
        mode = cfg["imageMode"]
        assert mode["imageTopic"] in IMAGE_TOPICS, f"{pid}: {mode['imageTopic']} is not a dettools image topic"
        assert "calibrationTopic" not in mode, f"{pid}: dettools logs have no calibration topic"
        for t, s in mode.get("annotations", {}).items():
            assert t in ANNOTATION_TOPICS, f"{pid}: {t} is not a dettools annotation topic"
            assert s.get("visible") is True, f"{pid}: annotations on {t} configured but hidden"
        shown[mode["imageTopic"]] = set(mode.get("annotations", {}))
    assert topics.FDD_ANNOTATIONS in shown.get(topics.CAMERA_IMAGE, set()), "raw image without the FDD overlay"
    assert topics.repaired_image("diffusion") in shown, "no panel shows the repaired frames"


def test_plot_series(layout, schemas):
    for pid, p in series(layout):
        value = p["value"]
        if pid.startswith("Plot!") and is_reference_line(value):
            continue
        assert p.get("enabled", True) is True, f"{pid}: {value} disabled"
        assert p.get("timestampMethod") in TIMESTAMP_METHODS, f"{pid}: {value} timestampMethod"
        # dettools messages have no header.stamp: receive (= log) time is the capture time
        assert p["timestampMethod"] != "headerStamp", f"{pid}: {value} has no header.stamp"
        topic, fields = split_path(value)
        assert topic in JSON_TOPICS, f"{pid}: {topic} is not a JSON topic dettools writes"
        assert fields, f"{pid}: {value} names no field"
        title = JSON_TOPICS[topic]
        assert title in schemas, f"no schemas/{title}.json"
        leaf = resolve(schemas[title], fields, value)
        allowed = PLOTTABLE if pid.startswith("Plot!") else STATES
        assert leaf.get("type") in allowed, f"{pid}: {value} is a {leaf.get('type')}, not one of {sorted(allowed)}"


def test_plot_colors_and_labels(layout):
    for pid, cfg in panels(layout, "Plot").items():
        paths = [p for p in cfg["paths"] if not is_reference_line(p["value"])]
        colors = [p.get("color") for p in paths]
        assert all(c and re.fullmatch(r"#[0-9a-fA-F]{6}([0-9a-fA-F]{2})?", c) for c in colors), f"{pid}: colours {colors}"
        assert len(set(c.lower() for c in colors)) == len(colors), f"{pid}: two series share a colour"
        labels = [p.get("label") for p in paths]
        assert all(labels) and len(set(labels)) == len(labels), f"{pid}: labels {labels}"


def test_angle_plot_has_every_method(layout):
    plotted = {split_path(p["value"])[0] for pid, p in series(layout) if pid.startswith("Plot!")}
    want = {topics.IMU_ANGLE, *(topics.angle(m) for m in METHODS)}
    by_panel = {pid: {split_path(p["value"])[0] for p in cfg["paths"]} for pid, cfg in panels(layout, "Plot").items()}
    assert any(want <= got for got in by_panel.values()), f"no one plot has the IMU and every method; missing {want - plotted}"


def test_anomaly_and_robot_series(layout):
    topics_in = {split_path(p["value"]) for _, p in series(layout)}
    assert (topics.FDD_SCORE, ".anomalous") in topics_in, "the per-frame FDD flag is not shown"
    assert (topics.FDD_SCORE, ".d") in topics_in, "the per-frame FDD score D is not shown"
    by_panel = {pid: {split_path(p["value"])[0] for p in cfg["paths"]} for pid, cfg in panels(layout, "Plot").items()}
    robots = {topics.IMU_ANGLE, topics.robot_angle("diffusion"), topics.robot_angle("imu")}
    assert any(robots <= got for got in by_panel.values()), "no plot of the robot angles against the IMU"


def test_3d(layout):
    three = panels(layout, "3D")
    assert three, "no 3D panel"
    for pid, cfg in three.items():
        assert cfg.get("followTf") == topics.WORLD_FRAME_ID, f"{pid}: follows {cfg.get('followTf')!r}"
        for t in cfg.get("topics", {}):
            assert t in SCENE_TOPICS, f"{pid}: {t} is not a /robot/<name>/tf or /scene topic"
        for name in ("diffusion", "imu"):
            for t in (topics.robot_tf(name), topics.robot_scene(name)):
                assert cfg["topics"].get(t, {}).get("visible") is True, f"{pid}: {t} not visible"


def test_the_live_layout(schemas):
    """docs/foxglove-layout-live.json (det live's view) by the same rules, and it shows the live topics."""
    live = json.loads(LIVE_LAYOUT.read_text(encoding="utf-8"))
    for check in (test_top_level, test_tree_and_configs_agree, test_plot_colors_and_labels):
        check(live)
    test_plot_series(live, schemas)
    shown = {split_path(p["value"])[0] for _, p in series(live)}
    assert {topics.IMU_ANGLE, topics.LIVE_ANGLE, topics.LIVE_FDD_SCORE, topics.LIVE_STATS, topics.robot_angle("live")} <= shown
    images = {cfg["imageMode"]["imageTopic"] for cfg in panels(live, "Image").values()}
    assert images == {topics.CAMERA_IMAGE, topics.LIVE_REPAIRED_IMAGE}
    (three,) = panels(live, "3D").values()
    assert three["topics"][topics.robot_tf("live")]["visible"] and three["topics"][topics.robot_scene("live")]["visible"]
