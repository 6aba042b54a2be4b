"""Running the experiments: every planned log through every pass, then one report per
experiment with its figures and the paper's table beside ours.

This module drives every stage, so it sits above them all (beside the CLI), never below.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path

from dettools import registry, report, topics
from dettools.errors import DetError, OutputError
from dettools.experiment.paper import paper_comparison
from dettools.experiment.planning import EXPERIMENTS, ExperimentConfig, check_source, interval, plan
from dettools.log.reader import LogReader
from dettools.report import figures
from dettools.runtime import imap


def _record(job: dict, work: Path) -> Path:
    """The job's clean session: its given log, or a sim session recorded into `work`."""
    if "source" in job:
        return Path(job["source"])
    from dettools.record.sim import SimConfig, record_sim

    session = work / "session.mcap"
    record_sim(SimConfig(speed=job["speed"], seed=job["seed"]), session, force=True)
    return session


def evidence_log(dest: Path) -> Path:
    """Where a job's repair with the evidence goes: beside its log, in evidence/ (the same file
    name, so a report counts the session once)."""
    return dest.parent / "evidence" / dest.name


def _repair(src: Path, dest: Path, cfg: ExperimentConfig, seed: int, work: Path, evidence: str = "none") -> None:
    """Every method of `cfg` with `evidence` (det repair --evidence); a given diffusion model
    gets a pass of its own (a model goes with exactly one learned method)."""
    from dettools import repair
    from dettools.repair.config import RepairConfig

    opts = {"samples": cfg.samples, "steps": cfg.steps, "stretches": cfg.stretches, "seed": seed, "evidence": evidence}
    if cfg.model:  # auto chooses among the first pass's angle methods (a given model's diffusion is the second pass)
        others = work / f"others-{evidence}.mcap"
        rest = tuple(m for m in cfg.methods if m != "diffusion")
        repair.run(src, others, RepairConfig(methods=(*rest, registry.AUTO), candidates=_candidates(rest), **opts), force=True)
        repair.run(others, dest, RepairConfig(methods=("diffusion",), model=cfg.model, **opts), force=True)
    else:
        repair.run(src, dest, RepairConfig(methods=(*cfg.methods, registry.AUTO), candidates=_candidates(cfg.methods), **opts), force=True)


def _candidates(methods) -> tuple[str, ...]:
    """auto's candidates among `methods` (registry.AUTO_CANDIDATES that the experiment runs)."""
    return tuple(m for m in registry.AUTO_CANDIDATES if m in methods)


def run_job(job: dict, cfg: ExperimentConfig, dest: Path) -> Path:
    """One log through every pass: record (or the given log), inject, detect, track, repair,
    replay twice (Robot follows the diffusion angle, GT-Robot the IMU). With cfg.evidence, the
    tracked log also repaired with the evidence into evidence_log(dest). The intermediates live
    in a scratch folder beside `dest`; only `dest` (and its evidence log) remains."""
    from dettools import detect, inject, replay, track
    from dettools.inject import InjectConfig
    from dettools.replay import ReplayConfig
    from dettools.track import TrackConfig

    work = dest.parent / f".{dest.stem}.work"
    work.mkdir(parents=True, exist_ok=True)
    step = lambda n: work / f"{n}.mcap"  # noqa: E731
    try:
        session = _record(job, work)
        with LogReader(session) as r:
            times = r.frame_times()
        s, e = interval(len(times), LogReader.frame_rate(times), job["duration"])
        inject.run(session, step("inject"), InjectConfig(kind=job["kind"], start_frame=s, end_frame=e, seed=job["seed"]), force=True)
        detect.run(step("inject"), step("detect"), detect.DEFAULT, force=True)
        track.run(step("detect"), step("track"), TrackConfig(), force=True)
        _repair(step("track"), step("repair"), cfg, job["seed"], work)  # the paper's protocol: the interval is lost
        if cfg.evidence:  # before the job's own log, whose existence marks the job done (--resume)
            evidence_log(dest).parent.mkdir(parents=True, exist_ok=True)
            _repair(step("track"), evidence_log(dest), cfg, job["seed"], work, evidence="auto")
        replay.run(step("repair"), step("robot"), ReplayConfig(target=topics.angle("diffusion"), policy=cfg.policy), force=True)
        replay.run(step("robot"), dest, ReplayConfig(target=topics.IMU_ANGLE, policy=cfg.policy), force=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return dest


def _job(job: dict, cfg: ExperimentConfig, dest: Path) -> tuple[str, str | None]:
    """run_job for a worker: (name, None), or (name, why) on a DetError."""
    try:
        run_job(job, cfg, dest)
        return job["name"], None
    except DetError as e:
        return job["name"], str(e)


def params(cfg: ExperimentConfig) -> dict:
    """The parameters that make a run's logs what they are (not how many workers made them)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items() if k not in ("jobs", "ray")}


def _check_output(out: Path, cfg: ExperimentConfig, force: bool, resume: bool) -> None:
    """Refuse a used folder unless force (start afresh) or resume (same parameters only)."""
    stamp = out / "experiment.json"
    if resume and stamp.exists():
        if json.loads(stamp.read_text()) != params(cfg):
            raise OutputError(out, f"--resume with other parameters than the run there ({stamp}); use a new folder or --force")
        return
    if out.exists() and any(out.iterdir()) and not (force or resume):
        raise OutputError(out, "already exists (use --force to replace it, --resume to finish an interrupted run)")
    if out.exists() and force:
        shutil.rmtree(out / "logs", ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps(params(cfg), indent=1))


def _make_logs(jobs: list[dict], cfg: ExperimentConfig, dest, resume: bool, progress) -> list[tuple[str, str]]:
    """Every job's log (one process or Ray task per log); returns the [(name, why)] that failed."""
    todo = [j for j in jobs if not (resume and dest(j).exists())]  # a log exists only once its last pass renamed it into place
    failed, done = [], len(jobs) - len(todo)
    if progress:
        progress(done, len(jobs))
    for name, err in imap(_job, [(j, cfg, dest(j)) for j in todo], cfg.jobs, cfg.ray):
        done += 1
        if err:
            failed.append((name, err))
        if progress:
            progress(done, len(jobs))
    return failed


def run(cfg: ExperimentConfig, out: str | Path, force: bool = False, resume: bool = False, progress=None, command: str | None = None) -> dict:
    """Make every log of `cfg.names` under out/logs, then one report per experiment (out/<name>
    when several, else out itself). Returns {"reports": {name: folder}, "failed": [(log, why)],
    "logs": how many were planned}."""
    out = Path(out)
    for src in cfg.logs:
        check_source(src)
    jobs = plan(cfg)
    _check_output(out, cfg, force, resume)
    dest = lambda j: out / "logs" / j["experiment"] / f"{j['name']}.mcap"  # noqa: E731
    failed = _make_logs(jobs, cfg, dest, resume, progress)
    reports = {}
    for name in cfg.names:
        folder = out if len(cfg.names) == 1 else out / name
        logs = sorted(dest(j) for j in jobs if j["experiment"] == name and dest(j).exists())
        if not logs:
            raise DetError(f"{name}: every log failed: " + "; ".join(f"{n}: {e}" for n, e in failed[:3]))
        reports[name] = write_report(name, logs, folder, cfg, command)
    if len(cfg.names) > 1:
        index = ["# dettools experiments", ""] + [f"- [{n}]({n}/report.md): {EXPERIMENTS[n]['table']}" for n in cfg.names]
        (out / "report.md").write_text("\n".join(index) + "\n")
    return {"reports": reports, "failed": failed, "logs": len(jobs)}


def _figures(name: str, result: dict, logs: list[Path], folder: Path, cfg: ExperimentConfig) -> list[tuple[str, str]]:
    """fig-methods.png and fig-robot.png, a panel per cell (its first log); [(caption, file)]."""
    dim = EXPERIMENTS[name]["dim"]
    first = {}
    for row in result["rows"]:
        first.setdefault(row[dim], row["log"])
    by_name = {p.name: p for p in logs}
    cells = [(report.group_label(dim, g), by_name[first[g]]) for g in sorted(first, key=report.group_key(dim))]
    methods = [m for m in figures.PAPER_METHODS if m in cfg.methods]
    figures.panels(folder / "fig-methods.png", cells, methods, f"{name}: every baseline beside diffusion (first log of each cell)")
    figures.panels(folder / "fig-robot.png", cells, figures.ENTITY_METHODS, f"{name}: Human, Robot and GT-Robot (first log of each cell)")
    return [("The angle over time, the injected anomaly shaded: IMU, diffusion and the baselines (first log of each cell)", "fig-methods.png"),
            ("Human (the angle read on the diffusion repair), Robot (the hand following it) and GT-Robot (the hand following the IMU)", "fig-robot.png")]


def write_report(name: str, logs: list[Path], folder: Path, cfg: ExperimentConfig, command: str | None) -> Path:
    """The experiment's report: the same numbers as `det report` on `logs`, its figures, and
    the paper's table beside ours."""
    # in path order, as `det report` takes them (the same rows from the same globs)
    result = report.score(sorted(logs + [p for p in map(evidence_log, logs) if cfg.evidence and p.exists()]), jobs=cfg.jobs, ray=cfg.ray)
    result["command"] = command
    result["parameters"] = {"experiment": name, **params(cfg)}
    e = EXPERIMENTS[name]
    result["dimensions"] = [e["dim"]] + [d for d in result["dimensions"] if d != e["dim"]]
    figs = _figures(name, result, logs, folder, cfg)
    result["paper_comparison"] = paper_comparison(name, result)
    preamble = [f"The DET paper's {e['table']} ({name}), reproduced on {len(logs)} logs; "
                f"{cfg.per_cell if not cfg.logs else len(cfg.logs)} per cell. Our number first, the paper's in brackets.", "",
                *result["paper_comparison"], ""]
    report.write(result, folder, title=f"Experiment: {name}", figures=figs, preamble=preamble)
    return folder
