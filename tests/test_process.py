"""det process: the stages' passes in one command, the same messages as the separate commands."""

from __future__ import annotations

import pytest

from dettools import detect, inject, process, repair, track
from dettools.errors import ConfigError, InputError
from dettools.inject import InjectConfig
from dettools.log import LogReader
from dettools.repair import RepairConfig

METHODS = ("spline", "diffusion")


def _channels(path) -> dict:
    """topic -> [(log time, data)] of every message, in log-time order."""
    out: dict = {}
    with LogReader(path) as r:
        for _, ch, m in r.messages(log_time_order=True):
            out.setdefault(ch.topic, []).append((m.log_time, m.data))
    return out


def test_process_writes_what_the_separate_commands_write(sim_log, tmp_path):
    raw = tmp_path / "raw.mcap"
    inject.run(sim_log, raw, InjectConfig("occlusion", 60, 90))
    cfg = process.ProcessConfig(repair=RepairConfig(methods=METHODS, stretches=2))
    got = process.run(raw, tmp_path / "processed.mcap", cfg)
    detect.run(raw, tmp_path / "d.mcap", cfg.detect)
    track.run(tmp_path / "d.mcap", tmp_path / "t.mcap", cfg.track)
    repair.run(tmp_path / "t.mcap", tmp_path / "r.mcap", cfg.repair)
    a, b = _channels(tmp_path / "processed.mcap"), _channels(tmp_path / "r.mcap")
    assert sorted(a) == sorted(b) and "/camera/repaired/diffusion" in a
    for topic in a:
        assert a[topic] == b[topic], topic
    assert [(iv.start_frame, iv.end_frame) for iv in got["intervals"]] == [(60, 90)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.mcap", "processed.mcap", "r.mcap", "raw.mcap", "t.mcap"]  # no temporary left
    with LogReader(tmp_path / "processed.mcap") as r:
        tools = [p["tool"] for p in r.passes()]
    assert tools[tools.index("det detect"):] == ["det detect", "det track", "det repair", "det repair"]  # repair: the frame pass, then the angle pass


def test_a_failed_step_leaves_nothing(blank_log, tmp_path):
    out = tmp_path / "out.mcap"
    with pytest.raises(InputError, match="no ArUco marker"):
        process.run(blank_log, out, process.ProcessConfig())
    assert [p.name for p in tmp_path.iterdir() if p != blank_log] == []


def test_config_is_checked():
    with pytest.raises(ConfigError, match="repair"):
        process.ProcessConfig(repair="gp")
