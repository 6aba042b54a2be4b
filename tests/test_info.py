"""`det info` on a log that went through every pass: at 80 columns every topic name is whole and
no line is wider; a pass's parameters are one key=value line; --json keeps them all."""

from __future__ import annotations

import io
import json

import pytest
from click.testing import CliRunner
from rich.console import Console

from dettools.cli import main
from dettools.info import info, parameter_line, render, short_value


@pytest.fixture(scope="module")
def every_pass(sim_log, tmp_path_factory):
    """sim_log through inject, detect, track, repair (two baselines) and replay, by the CLI."""
    d = tmp_path_factory.mktemp("info")
    run = lambda *a: CliRunner().invoke(main, [str(x) for x in a])  # noqa: E731
    steps = [("inject", sim_log, "--kind", "occlusion"), ("detect",), ("track",), ("repair", "--method", "linear", "--method", "spline"),
             ("replay", "--target", "/angle/spline", "--controller", "pi")]
    src = sim_log
    for k, (cmd, *args) in enumerate(steps):
        dest = d / f"{k}-{cmd}.mcap"
        res = run(cmd, *(args if cmd == "inject" else [src, *args]), "-o", dest)
        assert res.exit_code == 0, res.output
        src = dest
    return src


def _render(d: dict, width: int = 80) -> str:
    console = Console(width=width, record=True, file=io.StringIO())
    render(d, console)
    return console.export_text()


def test_info_fits_80_columns_with_every_topic_whole(every_pass):
    d = info(every_pass)
    assert [p["tool"] for p in d["passes"]] == ["det record --source sim", "det inject", "det detect", "det track", "det repair", "det replay"]
    text = _render(d)
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= 80
    rows = [line.split() for line in lines]
    for c in d["channels"]:
        # the topic starts its row, whole, and names the pass that made it (1-based)
        row = next(r for r in rows if r and r[0] == c["topic"])
        made_by = next(i for i, p in enumerate(d["passes"], 1) if p["tool"] == c["metadata"]["tool"] and p.get("input") == c["metadata"].get("input"))
        assert row[-1] == str(made_by), (c["topic"], row)
    assert "…" not in "".join(line for line in lines if line.startswith(" /"))  # no topic or schema cut
    assert "/robot/spline/angle" in text and "/camera/image" in text


def test_each_pass_has_a_key_value_line_and_json_keeps_them_all(every_pass):
    text = _render(info(every_pass))
    words = text.split()  # a parameter line wraps between key=value pairs, never inside one
    assert {"kind=occlusion", "start_frame=60", "end_frame=90", "seed=0"} <= set(words)  # inject
    assert {"methods=linear,spline", "controller=pi", "target=/angle/spline", "policy=null"} <= set(words)  # repair, replay
    assert "{" not in text  # no JSON dump
    res = CliRunner().invoke(main, ["info", str(every_pass), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    inject = next(p for p in d["passes"] if p["tool"] == "det inject")["parameters"]
    assert inject["kind"] == "occlusion" and inject["start_frame"] == 60 and "jpeg_quality" in inject
    assert d["passes"] == info(every_pass)["passes"]


def test_values_are_shortened_for_one_line():
    assert short_value(None) == "null" and short_value(True) == "true" and short_value(0.05) == "0.05" and short_value(30.0) == "30"
    assert short_value("/home/me/models/sim-diffusion.safetensors") == "sim-diffusion.safetensors"  # a file by its name
    assert short_value("/angle/spline") == "/angle/spline"  # a topic stays whole
    assert short_value(["spline", "fft", "gp"]) == "spline,fft,gp"
    assert short_value([f"j{i:02d}" for i in range(40)]).endswith("j19,…(+20)")  # 20 of 40 fit in 2 x 40 characters (4 each)
    cmd = short_value("det train --logs 'logs/train/*.mcap' --init base.safetensors -o out.safetensors")
    assert cmd.startswith('"det train --logs') and cmd.endswith('…"') and len(cmd) == 40
    assert parameter_line({"seed": 1, "kind": "noise", "color": None}) == "color=null kind=noise seed=1"
