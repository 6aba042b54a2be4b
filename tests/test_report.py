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
    res = run("repair", t, "--method", "linear", "--method", "spline", "--method", "fft", "-o", r)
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


def test_report_says_when_there_is_nothing_to_score(sim_log, tmp_path):
    res = CliRunner().invoke(main, ["report", str(sim_log)])
    assert res.exit_code == 1
    assert "warning: " in res.stderr and "no /truth/anomaly and no /fdd/intervals, nothing to score" in res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith("error: nothing to score")


def test_clean_log_detection_counts_false_intervals(sim_log, tmp_path):
    from dettools.detect import DEFAULT, detect
    from dettools.report import report

    detect(sim_log, DEFAULT, tmp_path / "f.mcap")
    res = report([tmp_path / "f.mcap"], tmp_path / "rep")
    assert res["detection"] == [{"log": "f.mcap", "kind": "clean", "truth": "", "found": "", "iou": None,
                                 "start_error": None, "end_error": None, "false_intervals": 0}]


def test_band_coverage_counts_the_frames_whose_band_holds_the_truth(sim_log, tmp_path):
    # Known answer: a band around the truth on the first half of the window, beside it on the
    # second half, gives a coverage of exactly 0.5.
    import numpy as np

    from dettools import topics
    from dettools.inject import InjectConfig, inject
    from dettools.log import LogReader, messages
    from dettools.log.writer import LogWriter
    from dettools.report import score_log

    i, o = tmp_path / "i.mcap", tmp_path / "o.mcap"
    inject(sim_log, InjectConfig(kind="occlusion", start_frame=60, end_frame=90), i)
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
    from dettools.detect import DEFAULT, detect
    from dettools.report import report

    detect(sim_log, DEFAULT, tmp_path / "f.mcap")
    (tmp_path / "bad.mcap").write_bytes(b"\x89MCAP0\r\n" + b"garbage" * 10)
    one = report([tmp_path / "f.mcap", tmp_path / "bad.mcap"], None)
    assert len(one["skipped"]) == 1 and "bad.mcap" in one["skipped"][0] and "\n" not in one["skipped"][0]
    assert [d["log"] for d in one["detection"]] == ["f.mcap"]
    two = report([tmp_path / "f.mcap", tmp_path / "bad.mcap"], None, jobs=2)
    assert two["detection"] == one["detection"] and two["skipped"] == one["skipped"] and two["provenance"] == one["provenance"]


def test_existing_outputs_are_kept_unless_force(sim_log, tmp_path):
    from dettools.detect import DEFAULT, detect

    detect(sim_log, DEFAULT, tmp_path / "f.mcap")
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
