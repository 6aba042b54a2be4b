"""The det command: each command works, and bad input gets one line, a non-zero exit, no output."""

from __future__ import annotations

import json
import subprocess
import sys

import click
import pytest
from click.testing import CliRunner

from dettools import topics
from dettools.cli import main
from dettools.log import Angle, LogReader, LogWriter
from tests.test_import import make_video, write_csv


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_record_inject_info(tmp_path):
    log, out = tmp_path / "s.mcap", tmp_path / "o.mcap"
    r = run("record", "--source", "sim", "--seconds", "3.2", "--width", "160", "--height", "160", "--speed", "L4", "--seed", "2", "-o", log)
    assert r.exit_code == 0, r.output
    assert "96 frames" in r.stdout
    r = run("inject", log, "--kind", "occlusion", "--duration", "0.5", "-o", out)
    assert r.exit_code == 0, r.output
    r = run("info", out, "--json")
    d = json.loads(r.stdout)
    (iv,) = d["intervals"]
    detail = iv.pop("detail")
    assert iv == {"topic": "/truth/anomaly", "kind": "occlusion", "start_frame": 68, "end_frame": 83,
                  "start_s": pytest.approx(68 / 30, abs=1e-3), "end_s": pytest.approx(83 / 30, abs=1e-3)}
    # the occlusion's own description: seeded (seed 0), fully opaque by default, from one edge
    assert detail["seed"] == 0 and detail["strength"] == 1.0 and detail["opacity"] == 1.0
    assert detail["edge"] in ("left", "top", "right", "bottom") and len(detail["color_bgr"]) == 3
    rates = {c["topic"]: c["rate_hz"] for c in d["channels"]}
    assert rates[topics.CAMERA_IMAGE] == pytest.approx(30, abs=0.01) and rates[topics.IMU_ANGLE] == pytest.approx(100, abs=0.5)
    assert d["session"]["speed"] == "L4" and [p["tool"] for p in d["passes"]] == ["det record --source sim", "det inject"]
    assert d["passes"][1]["parameters"]["start_frame"] == 68
    r = run("info", out)
    assert "/truth/anomaly" in r.stdout and "68:83" in r.stdout and "det inject" in r.stdout


def test_import_command(tmp_path):
    video = make_video(tmp_path / "v.avi", n=10)
    csv = write_csv(tmp_path / "imu.csv", ["0.0,1.0", "0.5,2.0"])
    r = run("import", video, "--imu", csv, "--imu-offset", "0.1", "--start-time", "2026-03-01T10:00:00Z", "-o", tmp_path / "i.mcap")
    assert r.exit_code == 0, r.output
    with LogReader(tmp_path / "i.mcap") as log:
        t, _ = log.angles(topics.IMU_ANGLE)
        assert log.frame_times()[0] == 1772359200 * 10**9 and t[0] - log.frame_times()[0] == 100_000_000


def _no_camera_log(path):
    with LogWriter(path) as w:
        w.write_angle(topics.IMU_ANGLE, Angle(1, 0.0))
    return path


@pytest.fixture
def bad_inputs(tmp_path, sim_log):
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("just text\n")
    trunc = tmp_path / "trunc.mcap"
    trunc.write_bytes(sim_log.read_bytes()[:-5000])
    video = make_video(tmp_path / "v.avi", n=3)
    bad_video = tmp_path / "broken.mp4"
    bad_video.write_bytes(b"\x00\x01" * 500)
    return {
        "not-mcap": (["info", not_mcap], "notes.mcap: not an MCAP file"),
        "truncated": (["inject", trunc, "--kind", "noise", "-o", tmp_path / "out.mcap"], "trunc.mcap: "),
        "no-camera": (["inject", _no_camera_log(tmp_path / "imu_only.mcap"), "--kind", "noise", "-o", tmp_path / "out.mcap"], "imu_only.mcap: no /camera/image channel"),
        "csv-nan": (["import", video, "--imu", write_csv(tmp_path / "nan.csv", ["0,1", "1,nan"]), "-o", tmp_path / "out.mcap"], "nan.csv: line 3: angle_deg is not a finite number"),
        "csv-backwards": (["import", video, "--imu", write_csv(tmp_path / "back.csv", ["1,1", "0.5,1"]), "-o", tmp_path / "out.mcap"], "back.csv: line 3: timestamp_s goes backwards"),
        "interval-outside": (["inject", sim_log, "--kind", "noise", "--interval", "90:130", "-o", tmp_path / "out.mcap"], "session.mcap: interval 90:130 is outside the clip (frames 0:100)"),
        "bad-video": (["import", bad_video, "-o", tmp_path / "out.mcap"], "broken.mp4: cannot be read as a video"),
        "exists": (["inject", sim_log, "--kind", "noise", "-o", not_mcap], "notes.mcap: already exists"),
        "dropped-at-end": (["inject", sim_log, "--kind", "dropped", "--interval", "90:100", "-o", tmp_path / "out.mcap"],
                           "session.mcap: dropped frames 90:100 need a frame after them"),
    }


@pytest.mark.parametrize("case", ["not-mcap", "truncated", "no-camera", "csv-nan", "csv-backwards", "interval-outside", "bad-video", "exists", "dropped-at-end"])
def test_bad_input_one_line_nonzero_nothing_written(bad_inputs, tmp_path, case):
    args, expected = bad_inputs[case]
    before = sorted(p.name for p in tmp_path.iterdir())
    # a real process: the exit status and stderr a user sees
    p = subprocess.run([sys.executable, "-m", "dettools", *map(str, args)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], p.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written, no temp file left


def test_help_has_examples():
    for cmd in main.commands:
        r = run(cmd, "--help")
        assert r.exit_code == 0 and ("Examples:" in r.stdout or "Example:" in r.stdout) and "det " + cmd in r.stdout, cmd


def test_option_defaults_are_the_config_dataclasses():
    """The CLI reads its defaults from the stages' configs (cli_util.Default): --help shows them,
    and a command given no option builds the config's own defaults."""
    from dettools.detect import FddConfig
    from dettools.record.sim import SimConfig
    from dettools.repair.config import RepairConfig
    from dettools.replay import ReplayConfig

    assert f"[default: {SimConfig().amplitude_deg}]" in run("record", "--help").stdout
    assert f"[default: {RepairConfig().steps};" in run("repair", "--help").stdout
    assert f"[default: {ReplayConfig().target}]" in run("replay", "--help").stdout
    detect_help = " ".join(run("detect", "--help").stdout.split())
    assert f"[default: {FddConfig().threshold}]" in detect_help and f"[default: {FddConfig().image_topic}]" in detect_help
    ctx = click.Context(main.commands["replay"])
    defaults = {o.name: o.get_default(ctx) for o in main.commands["replay"].params if hasattr(o, "config_default")}
    assert ReplayConfig(**defaults) == ReplayConfig()


def test_bad_option_values_are_click_errors(sim_log, tmp_path):
    r = CliRunner().invoke(main, ["inject", str(sim_log), "--kind", "noise", "--interval", "9-3", "-o", str(tmp_path / "x.mcap")])
    assert r.exit_code == 2 and "is not S:E" in r.stderr
    r = CliRunner().invoke(main, ["record", "--speed", "L2", "--seconds", "-1", "-o", str(tmp_path / "x.mcap")])
    assert r.exit_code == 1 and "`seconds` must be in (0, 86400]" in r.stderr
    assert not (tmp_path / "x.mcap").exists()
