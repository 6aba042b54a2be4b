"""The report over a log that went through the whole angle pipeline, via the CLI."""

from __future__ import annotations

import csv
import json

from click.testing import CliRunner

from dettools.cli import main


def test_pipeline_and_report(sim_log, tmp_path):
    run = lambda *a: CliRunner().invoke(main, [str(x) for x in a], catch_exceptions=False)  # noqa: E731
    i, f, t, r = (tmp_path / f"{n}.mcap" for n in "iftr")
    assert run("inject", sim_log, "--kind", "occlusion", "-o", i).exit_code == 0
    res = run("detect", i, "-o", f)
    assert res.exit_code == 0 and "edge-intrusion" in res.stdout
    assert run("track", f, "-o", t).exit_code == 0
    res = run("repair", t, "--method", "linear", "--method", "spline", "--method", "fft", "--evidence", "none", "-o", r)
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.mcap", "i.mcap", "r.mcap", "t.mcap"]  # no temporaries left
    res = run("report", r, "-o", tmp_path / "rep")
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    methods = {row["method"] for row in data["rows"]}
    assert methods == {"camera", "linear", "spline", "fft"}
    agg = {a["method"]: a for a in data["aggregate"]}
    assert all(agg[m]["rmse_mean"] is not None for m in ("linear", "spline", "fft"))
    assert data["detection"][0]["iou"] >= 0.9
    rows = list(csv.DictReader(open(tmp_path / "rep" / "metrics.csv")))
    assert len(rows) == 4 and rows[0]["window"] == "60:90"
    md = (tmp_path / "rep" / "report.md").read_text()
    # Table III form: one column per method, the one log's RMSE in each cell (std 0 over one log)
    assert "| anomaly type | logs | fft | spline | linear | camera |" in md
    assert f"| occlusion | 1 | {agg['fft']['rmse_mean']:.2f} ± 0.00 | {agg['spline']['rmse_mean']:.2f} ± 0.00 |" in md
    assert "i.mcap" not in md and "r.mcap" in md  # the logs it came from are listed
    # the same log repaired with the evidence (the default), under the same name elsewhere:
    # each method both ways side by side, the session counted once
    (tmp_path / "ev").mkdir()
    assert run("repair", t, "--method", "linear", "--method", "spline", "--method", "fft", "-o", tmp_path / "ev" / "r.mcap").exit_code == 0
    assert run("report", r, tmp_path / "ev" / "r.mcap", "-o", tmp_path / "both").exit_code == 0
    both = json.loads((tmp_path / "both" / "metrics.json").read_text())
    assert {row["method"] for row in both["rows"]} == methods | {"linear+evidence", "spline+evidence", "fft+evidence"}
    assert "| anomaly type | logs | fft | fft+evidence | spline | spline+evidence | linear | linear+evidence | camera |" in (tmp_path / "both" / "report.md").read_text()
    assert both["tables"]["methods_by_kind"][0]["logs"] == 1


def test_report_says_when_there_is_nothing_to_score(sim_log, tmp_path):
    res = CliRunner().invoke(main, ["report", str(sim_log)])
    assert res.exit_code == 1
    assert "warning: " in res.stderr and "no /truth/anomaly and no /fdd/intervals, nothing to score" in res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith("error: nothing to score")


def test_clean_log_detection_counts_false_intervals(sim_log, tmp_path):
    from dettools import detect
    from dettools.report import report

    detect.run(sim_log, tmp_path / "f.mcap", detect.DEFAULT)
    res = report([tmp_path / "f.mcap"], tmp_path / "rep")
    assert res["detection"] == [{"log": "f.mcap", "kind": "clean", "truth": "", "found": "", "iou": None,
                                 "start_error": None, "end_error": None, "false_intervals": 0}]


def test_band_coverage_counts_the_frames_whose_band_holds_the_truth(sim_log, tmp_path):
    # Known answer: a band around the truth on the first half of the window, beside it on the
    # second half, gives a coverage of exactly 0.5.
    import numpy as np

    from dettools import inject, topics
    from dettools.inject import InjectConfig
    from dettools.log import LogReader, messages
    from dettools.log.writer import LogWriter
    from dettools.report import score_log

    i, o = tmp_path / "i.mcap", tmp_path / "o.mcap"
    inject.run(sim_log, i, InjectConfig(kind="occlusion", start_frame=60, end_frame=90))
    with LogReader(i) as r:
        times = r.frame_times()
        ti, ai = r.angles(topics.IMU_ANGLE)
        x = np.interp(times, ti, ai)
        with LogWriter(o, inputs=[i]) as w:
            def on_frame(k, msg):
                off = 0.0 if k < 75 else 5.0
                w.write_angle("/angle/test", messages.Angle(msg.log_time, x[k], frame=k, low_deg=x[k] + off - 1, high_deg=x[k] + off + 1, samples=4))

            w.copy_forward(r, on_frame, frame_topic=topics.CAMERA_IMAGE)
    row = next(r for r in score_log(o)[0] if r["method"] == "test")
    assert row["band_coverage"] == 0.5 and abs(row["band_width"] - 2.0) < 1e-9


def test_a_bad_log_is_skipped_by_name_and_jobs_give_the_same_numbers(sim_log, tmp_path):
    from dettools import detect
    from dettools.report import report

    detect.run(sim_log, tmp_path / "f.mcap", detect.DEFAULT)
    (tmp_path / "bad.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 10)
    one = report([tmp_path / "f.mcap", tmp_path / "bad.mcap"], None)
    assert len(one["skipped"]) == 1 and "bad.mcap" in one["skipped"][0] and "\n" not in one["skipped"][0]
    assert [d["log"] for d in one["detection"]] == ["f.mcap"]
    two = report([tmp_path / "f.mcap", tmp_path / "bad.mcap"], None, jobs=2)
    assert two["detection"] == one["detection"] and two["skipped"] == one["skipped"] and two["provenance"] == one["provenance"]


def test_existing_outputs_are_kept_unless_force(sim_log, tmp_path):
    from dettools import detect

    detect.run(sim_log, tmp_path / "f.mcap", detect.DEFAULT)
    run = lambda *a: CliRunner().invoke(main, [str(x) for x in a])  # noqa: E731
    assert run("report", tmp_path / "f.mcap", "-o", tmp_path / "rep").exit_code == 0
    before = (tmp_path / "rep" / "metrics.json").read_bytes()
    res = run("report", tmp_path / "f.mcap", "-o", tmp_path / "rep")
    assert res.exit_code == 1 and "already exists (use --force" in res.stderr
    assert run("report", tmp_path / "f.mcap", "-o", tmp_path / "rep", "--force").exit_code == 0
    assert (tmp_path / "rep" / "metrics.json").read_bytes() == before  # the same numbers, the same bytes
    (tmp_path / "m.safetensors").write_bytes(b"keep me")
    for cmd in (["train", "--logs", str(sim_log)], ["train-policy", "--timesteps", "1"]):
        res = run(*cmd, "-o", tmp_path / "m.safetensors")
        assert res.exit_code == 1 and "already exists" in res.stderr and (tmp_path / "m.safetensors").read_bytes() == b"keep me"


# --- pure parts: scoring a window, statistics, the display order -------------------------------
def test_window_metrics_on_hand_made_arrays():
    import numpy as np

    from dettools.report.scoring import window_metrics

    x = np.arange(10.0)  # the truth: 0, 1, ..., 9 deg
    nan = np.full(10, np.nan)
    off = np.stack([x + 1.0, nan, nan])  # one degree above the truth everywhere
    row = window_metrics(x, off, 3, 7)
    assert row["frames"] == 4 and row["covered"] == 4 and abs(row["rmse"] - 1.0) < 1e-12
    assert row["esi"] is not None and "band_coverage" not in row  # the neighbours 2 and 7 are there; no band
    gap = off.copy()
    gap[0, 4] = np.nan  # one frame of the window missing: RMSE on the three others, no SSI
    row = window_metrics(x, gap, 3, 7)
    assert row["covered"] == 3 and abs(row["rmse"] - 1.0) < 1e-12 and row["ssi"] is None and row["ssi_cosine"] is None
    edge = off.copy()
    edge[0, 2] = np.nan  # the frame before the window missing: no ESI
    assert window_metrics(x, edge, 3, 7)["esi"] is None
    assert "rmse" not in window_metrics(x, np.stack([nan, nan, nan]), 3, 7)  # nothing covered, nothing scored
    banded = np.stack([x, x - 1.0, np.where(np.arange(10) < 5, x + 1.0, x - 0.5)])  # holds the truth on frames 3, 4 of 3..6
    row = window_metrics(x, banded, 3, 7)
    assert row["band_coverage"] == 0.5 and abs(row["band_width"] - (2.0 + 2.0 + 0.5 + 0.5) / 4) < 1e-12


def test_stats_are_mean_and_sample_std_over_the_values_there():
    from dettools.report import stats

    assert stats([1.0, 3.0, None]) == {"mean": 2.0, "std": 2 ** 0.5, "n": 2}
    assert stats([4.0]) == {"mean": 4.0, "std": 0.0, "n": 1}
    assert stats([None]) == {"mean": None, "std": None, "n": 0}


def test_method_order_places_every_registry_method():
    from dettools import registry
    from dettools.report import METHOD_ORDER, method_order

    assert sorted(METHOD_ORDER) == sorted([*registry.METHODS, registry.AUTO, "camera"]) and METHOD_ORDER[:3] == ["diffusion", "fft", "spline"]
    assert method_order({"robot/imu", "zz", "spline", "camera", "diffusion"}) == ["diffusion", "spline", "camera", "zz", "robot/imu"]


# --- the console tables at a fixed width (CONVENTIONS 13) ----------------------------------------
def _synthetic_result(kinds, logs_per_kind=2, detection=True) -> dict:
    """A report's result over made-up rows: every registry method, the raw tracking and both
    robot replays on one window of each log, the numbers a known function of (log, method)."""
    from dettools import registry
    from dettools.report import ROBOT, summarize

    methods = [*registry.METHODS, "camera", ROBOT + "diffusion", ROBOT + "imu"]
    rows, det, logs = [], [], []
    for k, kind in enumerate(kinds):
        for i in range(logs_per_kind):
            log = f"{kind}-session-{i:02d}.mcap"
            logs.append(log)
            for j, m in enumerate(methods):
                rows.append({"log": log, "kind": kind, "speed": "L2", "duration": 1.0, "window": "60:90", "method": m, "frames": 30,
                             "covered": 30, "rmse": 10.0 * k + j + i, "ssi": 0.5 * j, "ssi_cosine": 100 - 0.5 * j, "esi": 40.0 - j})
            if detection:
                det.append({"log": log, "kind": kind, "speed": "L2", "duration": 1.0, "truth": "60:90", "found": "61:90", "iou": 29 / 30,
                            "start_error": 1, "end_error": 0, "false_intervals": 0})
    return {"logs": logs, "provenance": [{"log": g} for g in logs], **summarize(rows, det)}


def _console_text(result: dict) -> str:
    import io

    from rich.console import Console

    from dettools.report import print_tables

    console = Console(width=80, record=True, file=io.StringIO())
    print_tables(result, console)
    return console.export_text()


def test_console_tables_fit_80_columns_with_every_method_whole():
    from dettools import registry

    result = _synthetic_result(registry.KINDS)
    text = _console_text(result)
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= 80
    assert "…" not in text  # nothing cut
    first_cells = [line.split()[0] for line in lines if line.split()]
    for m in [*registry.METHODS, "camera", "robot/diffusion", "robot/imu"]:
        assert first_cells.count(m) == 3, m  # a row in each of the RMSE, SSI and ESI tables
    for title in ("RMSE (deg) by anomaly type (8 logs, mean ± std)", "SSI by anomaly type", "ESI by anomaly type",
                  "FDD detection against the injected intervals (errors in frames)", "Human = diffusion; Robot = robot/diffusion;"):
        assert title in text, title
    for kind in registry.KINDS:
        assert kind in text and first_cells.count(kind) == 1  # a row of the detection table
    assert "0.97 ± 0.00" in text  # the IoU, 29/30, the same on every log
    # one group (anomaly type occlusion): one table of the three metrics; with two logs, a table per log
    two = _console_text(_synthetic_result(["occlusion"], logs_per_kind=2, detection=False))
    assert max(len(line) for line in two.splitlines()) <= 80
    assert "anomaly type occlusion (2 logs, mean ± std)" in two and "occlusion-session-00.mcap" in two and "occlusion-session-01.mcap" in two
    assert "method ┃ RMSE (deg) ┃ SSI ┃ ESI" in " ".join(two.split()) and "FDD detection" not in two


def _private_uses(root) -> list[str]:
    """Every use, outside their own package, of a private name of dettools.report,
    dettools.experiment or dettools.info: `from M import _x`, or `alias._x` on an imported M."""
    import ast

    owners = {"dettools.report", "dettools.experiment", "dettools.info"}
    bad = []
    for path in [*(root / "dettools").rglob("*.py"), *(root / "tests").rglob("*.py"), *(root / "benchmarks").rglob("*.py")]:
        own = path.relative_to(root).with_suffix("").as_posix().replace("/", ".")
        aliases = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    pkg = next((o for o in owners if node.module.startswith(o) or full == o), None)
                    if pkg and not own.startswith(pkg):
                        if a.name.startswith("_"):
                            bad.append(f"{own}: {full}")
                        if full in owners:
                            aliases.add(a.asname or a.name)
            elif isinstance(node, ast.Import):
                aliases |= {a.asname for a in node.names if a.name in owners and a.asname and not own.startswith(a.name)}
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                if isinstance(node.value, ast.Name) and node.value.id in aliases:
                    bad.append(f"{own}: {node.value.id}.{node.attr}")
    return bad


def test_no_module_uses_a_private_name_of_report_experiment_or_info():
    from pathlib import Path

    assert _private_uses(Path(__file__).resolve().parents[1]) == []


def test_human_is_the_diffusion_repair_the_robot_followed():
    """Table I's Human is the diffusion repair: in the paper's protocol where the logs have it,
    else the one with the evidence (the default), never an empty column."""
    from dettools.report.aggregate import tables

    def rows(*methods):
        return [{"log": "a.mcap", "kind": "occlusion", "speed": "L2", "duration": 1.0, "method": m, "rmse": 1.0 + k, "ssi": 0.1, "esi": 2.0}
                for k, m in enumerate(methods)]

    t = tables(rows("diffusion+evidence", "robot/diffusion", "robot/imu"))
    assert t["entities"]["Human"] == "diffusion+evidence"
    assert t["entities_by_kind"][0]["diffusion+evidence"]["rmse"]["mean"] == 1.0
    assert tables(rows("diffusion", "diffusion+evidence", "robot/diffusion", "robot/imu"))["entities"]["Human"] == "diffusion"
