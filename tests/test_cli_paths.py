"""The `det` commands that the other tests reach only through the library: replay (a policy and
a classical controller), train (diffusion and csdi), train-policy, all at tiny sizes, and the
one-line errors for bad input (a log without the marker, a bad --model, --preset, --dictionary,
--source camera: and --imu spec).

Every call goes through click (CliRunner, catch_exceptions=False: an exception that `det` does
not turn into its one-line error fails the test)."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from dettools import topics
from dettools.cli import main
from dettools.log.reader import LogReader

FRAMES = 120  # 4 s at 30 FPS: longer than the longest training window of diffusion and csdi


def det(*args: str):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def ok(*args: str) -> str:
    res = det(*args)
    assert res.exit_code == 0, res.output
    return res.stdout


def fails(args, *words: str, code: int = 1) -> str:
    """`det args` exits with `code`, says why in one error line on stderr naming `words`, prints
    no traceback and writes no output."""
    res = det(*args)
    assert res.exit_code == code, (res.exit_code, res.output)
    err = res.stderr
    assert "Traceback" not in res.output and "Traceback" not in err
    lines = [x for x in err.splitlines() if x.startswith(("error: ", "Error: "))]
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A clean 120-frame sim session (160 px) and the same injected, detected and tracked."""
    d = tmp_path_factory.mktemp("cli")
    clean, inj, fdd, trk = (d / f"{n}.mcap" for n in ("clean", "inj", "fdd", "trk"))
    ok("record", "--source", "sim", "--seconds", "4", "--width", "160", "--height", "160", "--seed", "5", "-o", clean)
    ok("inject", clean, "--kind", "occlusion", "--interval", "40:60", "-o", inj)
    ok("detect", inj, "-o", fdd)
    ok("track", fdd, "-o", trk)
    return {"dir": d, "clean": clean, "trk": trk}


def _rmse_printed(stdout: str) -> float:
    m = re.search(r"RMSE (\S+) deg", stdout)
    assert m, stdout
    return float(m.group(1))


# --- replay ---------------------------------------------------------------------------------
@pytest.mark.parametrize("target,controller,name", [(topics.IMU_ANGLE, "policy", "imu"), (topics.ANGLE_CAMERA, "pi", "camera")])
def test_replay_writes_the_robot_angle_and_prints_its_rmse(logs, tmp_path, target, controller, name):
    out = tmp_path / "robot.mcap"
    stdout = ok("replay", logs["trk"], "--target", target, "--controller", controller, "-o", out)
    rmse = _rmse_printed(stdout)
    assert f"{controller} followed {target} over {FRAMES} frames" in stdout
    with LogReader(out) as r:
        t, a = r.angles(topics.robot_angle(name))
        tt, at = r.angles(target)
        ft = r.frame_times()
    assert np.array_equal(t, ft) and np.isfinite(a).all()
    ref = np.interp(ft, tt, at)
    assert np.isfinite(rmse) and rmse == pytest.approx(np.sqrt(np.mean((a - ref) ** 2)), abs=0.005)  # printed to 2 places
    assert rmse < np.sqrt(np.mean((ref - np.median(ref)) ** 2))  # it moved: better than a still hand


# --- train ----------------------------------------------------------------------------------
def test_train_diffusion_writes_a_model_that_repair_loads(logs, tmp_path):
    model = tmp_path / "tiny.safetensors"
    stdout = ok("train", "--logs", logs["clean"], "--ae-steps", "2", "--steps", "2", "--prior", "blend", "-o", model)
    assert f"wrote {model}" in stdout and model.stat().st_size > 0
    assert not list(tmp_path.glob("*.ckpt")) and not list(tmp_path.glob("*.crops"))  # the training state is cleaned up
    out = tmp_path / "rep.mcap"
    stdout = ok("repair", logs["trk"], "--method", "diffusion", "--model", model, "--stretches", "0", "--steps", "2", "-o", out)  # no band under test
    assert "diffusion: repaired 20 frames in 1 intervals" in stdout
    with LogReader(out) as r:
        assert r.count(topics.angle("diffusion")) == FRAMES and r.count(topics.repaired_image("diffusion")) == FRAMES
        assert r.passes()[-1]["parameters"]["model"] == str(model)
    # a diffusion model is not a regress model, nor a csdi one
    fails(["repair", logs["trk"], "--method", "regress", "--model", model, "-o", tmp_path / "x.mcap"], "tiny.safetensors", "diffusion", "regress")
    fails(["repair", logs["trk"], "--method", "csdi", "--csdi-model", model, "-o", tmp_path / "x.mcap"], "tiny.safetensors", "csdi")
    assert not (tmp_path / "x.mcap").exists()


def test_train_csdi_writes_a_model_that_repair_loads(logs, tmp_path):
    model = tmp_path / "csdi.safetensors"
    stdout = ok("train", "--logs", logs["clean"], "--mode", "csdi", "--steps", "2", "-o", model)
    assert f"wrote {model}" in stdout and model.stat().st_size > 0
    out = tmp_path / "rep.mcap"
    stdout = ok("repair", logs["trk"], "--method", "csdi", "--csdi-model", model, "--samples", "2", "--evidence", "none", "--stretches", "0", "-o", out)
    assert "csdi: filled 20 frames" in stdout
    with LogReader(out) as r:
        t, a = r.angles(topics.angle("csdi"))
    assert len(t) == FRAMES and np.isfinite(a).all()
    # a csdi model is not a frame model
    fails(["repair", logs["trk"], "--method", "diffusion", "--model", model, "-o", tmp_path / "x.mcap"], "csdi.safetensors", "not a dettools repair model")


def test_train_policy_writes_a_policy_that_replay_loads(logs, tmp_path):
    pol = tmp_path / "pol.safetensors"
    stdout = ok("train-policy", "--timesteps", "128", "--envs", "1", "-o", pol)
    assert f"wrote {pol} (128 steps" in stdout
    out = tmp_path / "robot.mcap"
    stdout = ok("replay", logs["trk"], "--policy", pol, "-o", out)
    assert np.isfinite(_rmse_printed(stdout))
    with LogReader(out) as r:
        assert r.count(topics.robot_angle("imu")) == FRAMES
        assert r.passes()[-1]["parameters"]["policy"] == str(pol)
    fails(["train-policy", "--timesteps", "128", "-o", pol], "pol.safetensors", "already exists")


def test_train_refuses_a_pattern_that_matches_nothing(tmp_path):
    fails(["train", "--logs", str(tmp_path / "none-*.mcap"), "-o", tmp_path / "m.safetensors"], "none-*.mcap", "matches no file")
    assert not (tmp_path / "m.safetensors").exists()


# --- errors ---------------------------------------------------------------------------------
@pytest.mark.parametrize("mode,frames", [("diffusion", 72), ("csdi", 112)])
def test_train_refuses_logs_shorter_than_its_windows(tmp_path, mode, frames):
    """A 2 s log holds no training window (diffusion's are up to 72 frames, csdi's 112): one
    line saying so, not a search for a window that never ends, and no checkpoint or crop store."""
    short = tmp_path / "short.mcap"
    ok("record", "--source", "sim", "--seconds", "2", "--width", "160", "--height", "160", "-o", short)
    out = tmp_path / "m.safetensors"
    fails(["train", "--logs", short, "--mode", mode, "--ae-steps", "1", "--steps", "2", "--prior", "blend", "-o", out],
          "short.mcap", f"needs {frames} consecutive frames", "longest run in these logs is 60")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.mcap"]


@pytest.fixture(scope="module")
def plain(tmp_path_factory) -> str:
    """A log whose frames have no marker: an imported folder of plain grey images."""
    d = tmp_path_factory.mktemp("plain")
    (d / "frames").mkdir()
    for i in range(12):
        cv2.imwrite(str(d / "frames" / f"f{i:02d}.png"), np.full((64, 64, 3), 40 + 5 * i, np.uint8))
    out = d / "plain.mcap"
    assert "12 frames at 30 FPS" in ok("import", d / "frames", "--fps", "30", "-o", out)
    return str(out)


def test_a_log_without_the_marker(plain, tmp_path):
    fails(["track", plain, "-o", tmp_path / "x.mcap"], "plain.mcap", "no ArUco marker found", "--dictionary")
    fails(["track", plain, "--dictionary", "DICT_4X4_50", "-o", tmp_path / "x.mcap"], "plain.mcap", "never found")
    fails(["replay", plain, "-o", tmp_path / "x.mcap"], "plain.mcap", "/imu/angle")
    fails(["repair", plain, "--method", "linear", "-o", tmp_path / "x.mcap"], "plain.mcap", "/fdd/intervals")
    assert not (tmp_path / "x.mcap").exists()


def test_a_model_that_is_not_safetensors(logs, tmp_path):
    junk = tmp_path / "junk.safetensors"
    junk.write_text("not a model")
    fails(["repair", logs["trk"], "--method", "diffusion", "--model", junk, "-o", tmp_path / "x.mcap"], "junk.safetensors", "not a safetensors model")
    fails(["repair", logs["trk"], "--method", "csdi", "--csdi-model", junk, "-o", tmp_path / "x.mcap"], "junk.safetensors", "not a safetensors model")
    fails(["replay", logs["trk"], "--policy", junk, "-o", tmp_path / "x.mcap"], "junk.safetensors")
    fails(["repair", logs["trk"], "--method", "diffusion", "--model", tmp_path / "none.safetensors", "-o", tmp_path / "x.mcap"], "none.safetensors")
    assert not (tmp_path / "x.mcap").exists()


def test_a_bad_preset_is_a_usage_error(logs, tmp_path):
    fails(["detect", logs["trk"], "--preset", "nope", "-o", tmp_path / "x.mcap"], "--preset", "'nope'", "default", "paper", code=2)
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("cmd", ["detect", "track"])
def test_a_bad_dictionary(logs, tmp_path, cmd):
    fails([cmd, logs["clean"], "--dictionary", "DICT_NOPE", "-o", tmp_path / "x.mcap"], "`dictionary`", "DICT_NOPE")
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize(
    "source,words",
    [
        ("camera:/no/such/file.mp4", ("camera:/no/such/file.mp4", "cannot open camera")),
        ("camera:", ("`source`", "camera:INDEX", "'camera:'")),
        ("camera:x:y", ("camera:x:y", "cannot open camera")),
    ],
)
def test_a_bad_camera_source(tmp_path, source, words):
    fails(["record", "--source", source, "--seconds", "1", "-o", tmp_path / "x.mcap"], *words)
    assert not list(tmp_path.iterdir())


def test_a_source_that_is_neither_sim_nor_camera_is_a_usage_error(tmp_path):
    fails(["record", "--source", "webcam", "-o", tmp_path / "x.mcap"], "--source", "'webcam'", code=2)


@pytest.mark.parametrize("imu", ["bogus:1", "serial:", "udp:port", "csv:"])
def test_a_bad_imu_spec(tmp_path, imu):
    fails(["record", "--source", "camera:0", "--imu", imu, "--seconds", "1", "-o", tmp_path / "x.mcap"], "`imu`", f"'{imu}'", "serial:PORT")
    assert not list(tmp_path.iterdir())


def test_an_imu_with_the_sim_source_is_a_usage_error(tmp_path):
    fails(["record", "--source", "sim", "--imu", "udp:9000", "-o", tmp_path / "x.mcap"], "--imu", code=2)
