"""The experiments: their plan (cells, seeds, intervals) and one small run end to end, whose
tables `det report` must reproduce from its logs."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from dettools import __version__
from dettools.cli import main
from dettools.errors import ConfigError, OutputError
from dettools.experiment import EXPERIMENTS, PAPER, ExperimentConfig, interval, plan, run
from dettools.repair.config import RepairConfig


def test_plan_crosses_each_experiments_cells_with_unique_seeds():
    jobs = plan(ExperimentConfig(names=tuple(EXPERIMENTS), per_cell=2))
    by = lambda n: [j for j in jobs if j["experiment"] == n]  # noqa: E731
    assert len(by("anomaly-types")) == 4 * 2 and {j["kind"] for j in by("anomaly-types")} == {"occlusion", "lighting", "noise", "out-of-frame"}
    assert {(j["speed"], j["duration"]) for j in by("anomaly-types")} == {("L2", 1.0)}  # the paper: gamma 0.01, 1 s
    assert sorted({j["speed"] for j in by("speeds")}) == ["L1", "L2", "L3", "L4"] and len(by("speeds")) == 8
    assert {j["speed"] for j in by("durations")} == {"L4"} and sorted({j["duration"] for j in by("durations")}) == [0.5, 1.0, 1.5]
    seeds = [j["seed"] for j in jobs]
    assert len(set(seeds)) == len(seeds) and min(seeds) > 10023  # never a training log's seed
    assert len({(j["experiment"], j["name"]) for j in jobs}) == len(jobs)


def test_intervals_are_the_papers_on_its_clips_and_centred_elsewhere():
    assert [interval(150, 30.0, d) for d in (0.5, 1.0, 1.5)] == [(68, 83), (60, 90), (52, 97)]
    assert interval(300, 30.0, 1.0) == (135, 165)
    with pytest.raises(ConfigError):
        interval(20, 30.0, 1.0)


def test_the_experiments_and_methods_are_the_registrys():
    from dettools import registry

    assert tuple(EXPERIMENTS) == registry.EXPERIMENTS and tuple(PAPER) == registry.EXPERIMENTS
    assert ExperimentConfig().methods == registry.METHODS
    assert EXPERIMENTS["speeds"]["speeds"] == registry.SPEEDS and EXPERIMENTS["anomaly-types"]["kinds"] == registry.KINDS


def test_paper_comparison_sets_the_papers_number_beside_ours():
    from dettools.experiment import paper_comparison
    from dettools.report import summarize

    rows = [{"log": f"{d}-{i}.mcap", "kind": "lighting", "speed": "L4", "duration": d, "window": "0:1", "method": m, "frames": 30, "covered": 30,
             "rmse": d + i, "ssi": 1.0, "esi": 2.0} for d in (0.5, 1.0) for i in (0, 1) for m in ("diffusion", "fft", "spline")]
    lines = paper_comparison("durations", summarize(rows, []))
    assert lines[0] == ("| duration | diffusion RMSE (deg) | fft RMSE (deg) | spline RMSE (deg) | diffusion SSI | fft SSI | spline SSI "
                        "| diffusion ESI | fft ESI | spline ESI |")
    # 0.5 s: ours the mean of 0.5 and 1.5 over the two logs; the paper's Table III beside it
    assert lines[2] == "| 0.5 s | 1.00 (5.08) | 1.00 (21.73) | 1.00 (4.99) | 1.00 (2.05) | 1.00 (8.27) | 1.00 (1.39) | 2.00 (15.45) | 2.00 (47.22) | 2.00 (7.93) |"
    assert lines[3].startswith("| 1 s | 1.50 (11.01) |") and len(lines) == 4


def test_config_says_what_it_expected():
    with pytest.raises(ConfigError, match="experiment"):
        ExperimentConfig(names=("speed",))
    with pytest.raises(ConfigError, match="diffusion"):
        ExperimentConfig(methods=("spline",))
    with pytest.raises(ConfigError, match=r"stretches.*in \[0, 100\]"):
        ExperimentConfig(stretches=-1)
    assert ExperimentConfig().stretches == RepairConfig().stretches  # the experiment repairs as `det repair` does by default


@pytest.fixture(scope="module")
def small_run(sim_log, tmp_path_factory):
    """durations on the 100-frame fixture log, three methods, two samples of 2 steps, two workers;
    no self-validation (its bands are tested in test_repair_calibrate: here, the bands from the
    shipped reference)."""
    out = tmp_path_factory.mktemp("exp") / "durations"
    cfg = ExperimentConfig(names=("durations",), logs=(str(sim_log),), samples=2, steps=2, stretches=0, methods=("spline", "fft", "diffusion"), jobs=2)
    res = run(cfg, out)
    return out, res


def test_small_run_writes_tables_figures_and_traceable_logs(small_run):
    out, res = small_run
    assert res["failed"] == [] and res["logs"] == 3
    logs = sorted((out / "logs" / "durations").glob("*.mcap"))
    assert [p.name for p in logs] == ["lighting-0.5s-session.mcap", "lighting-1.5s-session.mcap", "lighting-1s-session.mcap"]
    assert not [p for p in out.rglob(".*")]  # no scratch folder or temporary file left
    data = json.loads((out / "metrics.json").read_text())
    groups = data["tables"]["methods_by_duration"]
    assert [g["duration"] for g in groups] == [0.5, 1.0, 1.5]  # 15, 30, 45 frames, centred on the 100-frame log
    assert all(g["diffusion"]["rmse"]["n"] == 1 and g["diffusion"]["rmse"]["mean"] is not None for g in groups)
    # beside the paper's protocol, every log repaired with the evidence, each method both ways
    assert sorted(p.name for p in (out / "logs" / "durations" / "evidence").glob("*.mcap")) == [p.name for p in logs]
    assert all(g["diffusion+evidence"]["rmse"]["n"] == 1 and g["logs"] == 1 for g in groups)
    # auto, chosen among the experiment's own methods, both ways
    assert all(g[m]["rmse"]["n"] == 1 and g[m]["rmse"]["mean"] is not None for g in groups for m in ("auto", "auto+evidence"))
    md = (out / "report.md").read_text()
    assert f"- dettools {__version__}, commit " in md and "- made " in md and " cores, " in md  # what, when and where
    assert f"({PAPER['durations'][1.0]['diffusion'][0]:.2f})" in md  # the paper's cell beside ours
    assert "Table I/II form: Human / Robot / GT-Robot by duration" in md
    assert all(p.name in md and data["provenance"][k]["sha256"][:12] in md for k, p in enumerate(logs))
    for fig in ("fig-methods.png", "fig-robot.png"):
        img = cv2.imread(str(out / fig))
        assert img is not None and img.shape[1] > 1000 and (img < 100).mean() > 0.005  # drawn, not blank


def test_det_report_on_the_logs_reproduces_the_tables(small_run, tmp_path):
    out, _ = small_run
    logs = [str(out / "logs" / "durations" / "*.mcap"), str(out / "logs" / "durations" / "evidence" / "*.mcap")]  # both protocols
    res = CliRunner().invoke(main, ["report", *logs, "-o", str(tmp_path / "again")])
    assert res.exit_code == 0, res.output
    a, b = (json.loads((p / "metrics.json").read_text()) for p in (out, tmp_path / "again"))
    assert a["tables"] == b["tables"] and a["aggregate"] == b["aggregate"] and a["rows"] == b["rows"]
    assert [p["sha256"] for p in a["provenance"]] == [p["sha256"] for p in b["provenance"]]


def test_robot_entities_are_scored(small_run):
    out, _ = small_run
    data = json.loads((out / "metrics.json").read_text())
    ent = data["tables"]["entities_by_duration"]
    for g in ent:
        for m in ("diffusion", "robot/diffusion", "robot/imu"):
            assert g[m]["rmse"]["mean"] is not None and np.isfinite(g[m]["rmse"]["mean"])


def test_existing_output_is_refused_and_resume_checks_parameters(small_run, sim_log):
    out, _ = small_run
    cfg = ExperimentConfig(names=("durations",), logs=(str(sim_log),), samples=2, methods=("spline", "fft", "diffusion"))
    with pytest.raises(OutputError, match="already exists"):
        run(cfg, out)
    with pytest.raises(OutputError, match="other parameters"):
        run(ExperimentConfig(names=("durations",), logs=(str(sim_log),), samples=3, methods=("spline", "fft", "diffusion")), out, resume=True)


def test_an_injected_log_is_refused_before_any_work(sim_log, tmp_path):
    from dettools import inject
    from dettools.inject import InjectConfig

    bad = tmp_path / "in" / "already.mcap"
    bad.parent.mkdir()
    inject.run(sim_log, bad, InjectConfig(kind="noise"))
    res = CliRunner().invoke(main, ["experiment", "durations", "--logs", str(bad.parent), "-o", str(tmp_path / "out")])
    assert res.exit_code == 1 and "already.mcap: already has an injected anomaly" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / "out").exists()
