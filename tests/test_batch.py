"""Batches: many logs through one pass, in processes or on a local Ray instance; reruns skip
outputs that are current; a bad log is reported and the others go on."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from dettools import detect, inject, repair, track
from dettools.batch import MANIFEST, BatchConfig
from dettools.batch import run as run_batch
from dettools.cli import main
from dettools.inject import InjectConfig
from dettools.log import spans
from dettools.record.sim import SimConfig, record_sim
from dettools.repair.config import RepairConfig
from tests.conftest import sha256


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Three 2 s sessions with a 0.5 s occlusion each."""
    d = tmp_path_factory.mktemp("batch-in")
    out = []
    for k, speed in enumerate(("L1", "L2", "L4")):
        raw, p = d / f"raw{k}.mcap.tmp", d / f"s{k}.mcap"
        record_sim(SimConfig(speed=speed, seed=70 + k, seconds=2.0, width=240, height=240), raw)
        inject.run(raw, p, InjectConfig(kind="occlusion", start_frame=25, end_frame=40, seed=k))
        raw.unlink()
        out.append(p)
    return out


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def test_a_batch_writes_each_log_and_a_rerun_skips_what_is_current(logs, tmp_path):
    out = tmp_path / "fdd"
    res = _cli("detect", *logs, "-o", out, "--jobs", "2")
    assert res.exit_code == 0, res.output
    assert "3 written, 0 already current" in res.stdout
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "s0.mcap", "s1.mcap", "s2.mcap"]
    single = tmp_path / "single.mcap"
    assert _cli("detect", logs[1], "-o", single).exit_code == 0
    assert sha256(single) == sha256(out / "s1.mcap")  # a batch task writes what the single command writes
    res = _cli("detect", *logs, "-o", out)
    assert "0 written, 3 already current (skipped)" in res.stdout
    res = _cli("detect", *logs, "-o", out, "-T", "12")  # other parameters: nothing is current
    assert "3 written, 0 already current" in res.stdout
    entry = json.loads((out / MANIFEST).read_text())["s0.mcap"]
    assert entry["input_sha256"] == sha256(logs[0]) and entry["output_sha256"] == sha256(out / "s0.mcap") and '"threshold": 12' in entry["parameters"]
    (out / "s2.mcap").write_bytes(b"tampered")  # an output that is not what the manifest says is redone
    res = _cli("detect", *logs, "-o", out, "-T", "12")
    assert "1 written, 2 already current" in res.stdout


def test_one_bad_log_is_reported_and_the_others_go_on(logs, tmp_path):
    bad = tmp_path / "in" / "broken.mcap"
    bad.parent.mkdir()
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 100)
    res = _cli("detect", logs[0], bad, logs[2], "-o", tmp_path / "out/", "--jobs", "2")
    assert res.exit_code == 1
    assert "broken.mcap failed: " in res.stderr and "2 written, 0 already current (skipped), 1 failed" in res.stdout
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [MANIFEST, "s0.mcap", "s2.mcap"]


def test_a_batch_refuses_its_inputs_folder_and_duplicate_names(logs, tmp_path):
    res = CliRunner().invoke(main, ["detect", str(logs[0]), str(logs[1]), "-o", str(logs[0].parent)])
    assert res.exit_code == 1 and "holds the input" in res.stderr
    other = tmp_path / "x" / logs[0].name
    other.parent.mkdir()
    other.write_bytes(logs[0].read_bytes())
    res = CliRunner().invoke(main, ["detect", str(logs[0]), str(other), "-o", str(tmp_path / "o")])
    assert res.exit_code == 1 and "different file names" in res.stderr


@pytest.mark.cluster
def test_detect_and_repair_on_a_local_ray_instance(logs, sim_log, tmp_path, monkeypatch):
    import ray  # the 'cluster' extra, which `make test` installs: a broken install fails here
    local = tmp_path / "local"
    run_batch(detect.run, logs, local / "fdd", detect.DEFAULT)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        cfg = BatchConfig(ray="auto")
        res = run_batch(detect.run, logs, tmp_path / "ray" / "fdd", detect.DEFAULT, cfg)
        assert res["done"] == 3 and not res["failed"]
        fdd = sorted((tmp_path / "ray" / "fdd").glob("*.mcap"))
        assert [sha256(p) for p in fdd] == [sha256(local / "fdd" / p.name) for p in fdd]  # Ray or not, the same bytes
        res = run_batch(track.run, fdd, tmp_path / "ray" / "trk", track.TrackConfig(), cfg)
        assert res["done"] == 3 and not res["failed"]
        rcfg = RepairConfig(methods=("spline", "gp"), stretches=0)  # no band under test here: no self-validation
        res = run_batch(repair.run, sorted((tmp_path / "ray" / "trk").glob("*.mcap")), tmp_path / "ray" / "rep", rcfg, cfg)
        assert res["done"] == 3 and not res["failed"] and len(list((tmp_path / "ray" / "rep").glob("*.mcap"))) == 3
        from dettools.report import score

        reps = sorted((tmp_path / "ray" / "rep").glob("*.mcap"))
        assert score(reps, ray="auto")["rows"] == score(reps)["rows"]  # det report --ray: the same numbers, in the same order
        from dettools.experiment import ExperimentConfig
        from dettools.experiment import run as run_experiment

        exp = run_experiment(ExperimentConfig(names=("durations",), logs=(str(sim_log),), samples=1, steps=2, stretches=0,
                                              methods=("spline", "diffusion"), evidence=False, ray="auto"), tmp_path / "exp")  # Ray's path, not the evidence's: one protocol
        assert exp["failed"] == [] and len(list((tmp_path / "exp" / "logs" / "durations").glob("*.mcap"))) == 3
        again = run_batch(detect.run, logs, tmp_path / "ray" / "fdd", detect.DEFAULT, cfg)
        assert again["skipped"] == 3 and again["done"] == 0
        # one log's time spans as Ray tasks (dettools.log.spans): the bytes of one process
        monkeypatch.setattr(spans, "MIN_SPAN", 20)
        detect.run(logs[0], tmp_path / "spans-fdd.mcap", detect.DEFAULT, jobs=2, ray="auto")
        assert sha256(tmp_path / "spans-fdd.mcap") == sha256(local / "fdd" / logs[0].name)
        track.run(local / "fdd" / logs[0].name, tmp_path / "spans-trk.mcap", track.TrackConfig(), jobs=2, ray="auto")
        track.run(local / "fdd" / logs[0].name, tmp_path / "trk.mcap", track.TrackConfig())
        assert sha256(tmp_path / "spans-trk.mcap") == sha256(tmp_path / "trk.mcap")
    finally:
        ray.shutdown()
