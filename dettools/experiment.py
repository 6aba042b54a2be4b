"""The DET paper's three experiments, end to end over many logs: record (or take the given clean
logs) -> inject -> detect -> track -> repair with every method -> replay on the robot (Robot
follows the diffusion angle, GT-Robot the IMU) -> report, with figures like its Fig. 3.

This module drives every stage, so it sits above them all (beside the CLI), never below.

The experiments (paper, section IV; choices where it is silent are in docs/paper-notes.md):
- anomaly-types (Table I): the four anomalies, 1 s at (S_A, E_A) = (60, 90), gamma = 0.01 (L2);
- speeds (Table II): L1-L4, 1 s; the paper does not say which anomaly: lighting change, the one
  its Table III uses;
- durations (Table III): lighting change of 0.5, 1 and 1.5 s on the random trajectory (L4).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

from dettools import report as rep
from dettools.batch import imap
from dettools import topics
from dettools.errors import ConfigError, DetError, InputError, OutputError, check
from dettools.inject import KINDS, PAPER_INTERVALS
from dettools.log.reader import LogReader

SPEEDS = ("L1", "L2", "L3", "L4")
DURATIONS = (0.5, 1.0, 1.5)
# Each experiment: the cells it crosses, the dimension its main table groups by, its table.
EXPERIMENTS = {
    "anomaly-types": {"kinds": KINDS, "speeds": ("L2",), "durations": (1.0,), "dim": "kind", "table": "Table I"},
    "speeds": {"kinds": ("lighting",), "speeds": SPEEDS, "durations": (1.0,), "dim": "speed", "table": "Table II"},
    "durations": {"kinds": ("lighting",), "speeds": ("L4",), "durations": DURATIONS, "dim": "duration", "table": "Table III"},
}
SEED_OFFSET = {"anomaly-types": 0, "speeds": 1000, "durations": 2000}  # each experiment its own sessions
ALL_METHODS = ("linear", "spline", "fft", "fft-iterative", "smoothing-spline", "kalman", "gp", "diffusion", "regress", "csdi")

# The DET paper's numbers, to set ours beside (Tables I-III; RMSE deg, SSI, ESI).
PAPER = {
    "anomaly-types": {  # kind -> entity -> (RMSE, SSI, ESI)
        "occlusion": {"Human": (7.20, 2.66, 17.65), "Robot": (7.86, 3.69, 9.6), "GT-Robot": (7.29, 3.26, 11.17)},
        "lighting": {"Human": (5.05, 1.71, 29.90), "Robot": (7.15, 3.57, 10.72), "GT-Robot": (6.00, 2.31, 8.87)},
        "noise": {"Human": (5.83, 2.00, 38.96), "Robot": (7.37, 3.63, 6.89), "GT-Robot": (6.25, 2.76, 8.10)},
        "out-of-frame": {"Human": (7.50, 2.58, 16.94), "Robot": (10.47, 2.41, 12.35), "GT-Robot": (6.74, 2.56, 11.50)},
    },
    "speeds": {  # speed -> entity -> (RMSE, SSI, ESI); the paper has no GT-Robot column here
        "L1": {"Human": (1.18, 0.27, 21.70), "Robot": (1.19, 0.11, 7.37)},
        "L2": {"Human": (8.05, 1.94, 14.06), "Robot": (9.47, 2.33, 4.51)},
        "L3": {"Human": (13.41, 3.01, 18.83), "Robot": (15.57, 3.33, 1.01)},
        "L4": {"Human": (16.03, 7.36, 26.47), "Robot": (15.69, 7.80, 5.78)},
    },
    "durations": {  # duration -> method -> (RMSE, SSI, ESI); lighting change, random trajectory
        0.5: {"diffusion": (5.08, 2.05, 15.45), "fft": (21.73, 8.27, 47.22), "spline": (4.99, 1.39, 7.93)},
        1.0: {"diffusion": (11.01, 5.45, 10.30), "fft": (24.64, 6.40, 51.71), "spline": (15.97, 8.04, 5.36)},
        1.5: {"diffusion": (17.27, 6.57, 10.87), "fft": (21.80, 3.36, 42.60), "spline": (19.31, 6.97, 6.78)},
    },
}


@dataclass(frozen=True)
class ExperimentConfig:
    """One run of one or more experiments. seed: the first sim session's seed (sessions and
    anomalies are drawn from it; far from the training logs' 10000-10023 and the benchmarks')."""

    names: tuple[str, ...] = ("anomaly-types",)
    per_cell: int = 5  # logs per cell (the paper: five)
    seed: int = 40000
    samples: int = 8  # diffusion and csdi draws per gap (median and 5-95% band)
    steps: int = 20  # diffusion sampling steps: with 8 samples, the slower setting `det repair --samples 8 --steps 20` gives, for the band
    methods: tuple[str, ...] = ALL_METHODS
    model: str | None = None  # diffusion model (default: the shipped one)
    policy: str | None = None  # replay policy (default: the shipped one)
    jobs: int = 1
    logs: tuple[str, ...] = field(default=())  # clean logs to use instead of sim sessions
    ray: str | None = None  # run the logs as Ray tasks: auto or a cluster address

    def __post_init__(self):
        check(len(self.names) >= 1 and all(n in EXPERIMENTS for n in self.names), "experiment", f"among {', '.join(EXPERIMENTS)}", self.names)
        check(1 <= self.per_cell <= 100, "per_cell", "in [1, 100]", self.per_cell)
        check(self.seed >= 0, "seed", ">= 0", self.seed)
        check(1 <= self.samples <= 64, "samples", "in [1, 64]", self.samples)
        check(1 <= self.steps <= 1000, "steps", "in [1, 1000]", self.steps)
        check(1 <= self.jobs <= 64, "jobs", "in [1, 64]", self.jobs)
        check("diffusion" in self.methods and set(self.methods) <= set(ALL_METHODS), "methods",
              f"diffusion (the Human and Robot columns follow it) and any of {', '.join(ALL_METHODS)}", self.methods)


def interval(frames: int, fps: float, duration: float) -> tuple[int, int]:
    """The anomaly's (S_A, E_A): the paper's frames for its 150-frame 30 FPS clips, else the
    same length centred on the log."""
    if frames == 150 and abs(fps - 30) < 0.5:
        return PAPER_INTERVALS[duration]
    n = int(round(duration * fps))
    s = max(1, frames // 2 - n // 2)
    if s + n >= frames:
        raise ConfigError("duration", f"shorter than the log ({frames} frames at {fps:g} FPS)", duration)
    return s, s + n


def plan(cfg: ExperimentConfig) -> list[dict]:
    """Every log to make: one job per (experiment, cell, log)."""
    jobs = []
    for name in cfg.names:
        e = EXPERIMENTS[name]
        cell = 0
        for kind in e["kinds"]:
            for dur in e["durations"]:
                if cfg.logs:
                    for src in cfg.logs:
                        seed = cfg.seed + SEED_OFFSET[name] + 100 * cell
                        jobs.append({"experiment": name, "name": f"{kind}-{dur:g}s-{Path(src).stem}", "source": src, "kind": kind, "duration": dur, "seed": seed})
                    cell += 1
                    continue
                for speed in e["speeds"]:
                    for i in range(cfg.per_cell):
                        seed = cfg.seed + SEED_OFFSET[name] + 100 * cell + i
                        jobs.append({"experiment": name, "name": f"{kind}-{speed}-{dur:g}s-{i}", "speed": speed, "kind": kind, "duration": dur, "seed": seed})
                    cell += 1
    return jobs


def check_source(path: str) -> None:
    """A given log must be a clean recording: frames and an IMU, no anomaly injected yet (a file
    that is no readable log at all is a LogError from the reader)."""
    with LogReader(path) as r:
        ch = r.channels()
    if topics.CAMERA_IMAGE not in ch or topics.IMU_ANGLE not in ch:
        raise InputError(path, f"needs {topics.CAMERA_IMAGE} and {topics.IMU_ANGLE} (a recording from `det record` or `det import`)")
    if topics.TRUTH_ANOMALY in ch:
        raise InputError(path, "already has an injected anomaly: give clean recordings (or run `det report` on finished logs)")


def run_job(job: dict, cfg: ExperimentConfig, dest: Path) -> Path:
    """One log through every pass; intermediates in a scratch folder, only `dest` remains."""
    from dettools.detect import DEFAULT, detect
    from dettools.inject import InjectConfig, inject
    from dettools.repair import repair
    from dettools.replay import ReplayConfig, replay
    from dettools.track import TrackConfig, track

    work = dest.parent / f".{dest.stem}.work"
    work.mkdir(parents=True, exist_ok=True)
    try:
        if "source" in job:
            session = Path(job["source"])
        else:
            from dettools.record.sim import SimConfig, record_sim

            session = work / "session.mcap"
            record_sim(SimConfig(speed=job["speed"], seed=job["seed"]), session, force=True)
        with LogReader(session) as r:
            times = r.frame_times()
        fps = (len(times) - 1) / ((times[-1] - times[0]) / 1e9)
        s, e = interval(len(times), fps, job["duration"])
        step = lambda n: work / f"{n}.mcap"  # noqa: E731
        inject(session, InjectConfig(kind=job["kind"], start_frame=s, end_frame=e, seed=job["seed"]), step("inject"), force=True)
        detect(step("inject"), DEFAULT, step("detect"), force=True)
        track(step("detect"), TrackConfig(), step("track"), force=True)
        if cfg.model:  # a given diffusion model: its own pass (repair takes a model for one learned method at a time)
            repair(step("track"), [m for m in cfg.methods if m != "diffusion"], step("others"), force=True, samples=cfg.samples, steps=cfg.steps, seed=job["seed"])
            repair(step("others"), ["diffusion"], step("repair"), force=True, samples=cfg.samples, steps=cfg.steps, seed=job["seed"], model=cfg.model)
        else:
            repair(step("track"), list(cfg.methods), step("repair"), force=True, samples=cfg.samples, steps=cfg.steps, seed=job["seed"])
        replay(step("repair"), ReplayConfig(target=topics.angle("diffusion"), policy=cfg.policy), step("robot"), force=True)
        replay(step("robot"), ReplayConfig(target=topics.IMU_ANGLE, policy=cfg.policy), dest, force=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return dest


def _job(job: dict, cfg: ExperimentConfig, dest: Path) -> tuple[str, str | None]:
    try:
        run_job(job, cfg, dest)
        return job["name"], None
    except DetError as e:
        return job["name"], str(e)


def _check_output(out: Path, cfg: ExperimentConfig, force: bool, resume: bool) -> None:
    params = _params(cfg)
    stamp = out / "experiment.json"
    if resume and stamp.exists():
        old = json.loads(stamp.read_text())
        if old != params:
            raise OutputError(out, f"--resume with other parameters than the run there ({stamp}); use a new folder or --force")
        return
    if out.exists() and any(out.iterdir()) and not (force or resume):
        raise OutputError(out, "already exists (use --force to replace it, --resume to finish an interrupted run)")
    if out.exists() and force:
        shutil.rmtree(out / "logs", ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps(params, indent=1))


def _params(cfg: ExperimentConfig) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items() if k not in ("jobs", "ray")}


def run(cfg: ExperimentConfig, out: str | Path, force: bool = False, resume: bool = False, progress=None, command: str | None = None) -> dict:
    """Make every log of `cfg.names` under out/logs, then one report per experiment (out/<name>
    when several, else out itself). Returns {"reports": {name: folder}, "failed": [(log, why)]}."""
    out = Path(out)
    for src in cfg.logs:
        check_source(src)
    jobs = plan(cfg)
    _check_output(out, cfg, force, resume)
    dest = lambda j: out / "logs" / j["experiment"] / f"{j['name']}.mcap"  # noqa: E731
    todo = [j for j in jobs if not (resume and dest(j).exists())]  # a log exists only once its last pass renamed it into place
    failed, done = [], len(jobs) - len(todo)
    if progress:
        progress(done, len(jobs))
    for name, err in imap(_job, [(j, cfg, dest(j)) for j in todo], cfg.jobs, cfg.ray):  # one process or Ray task per log
        done += 1
        if err:
            failed.append((name, err))
        if progress:
            progress(done, len(jobs))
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


def write_report(name: str, logs: list[Path], folder: Path, cfg: ExperimentConfig, command: str | None) -> Path:
    """The experiment's report: the same numbers as `det report` on `logs`, its figures, and
    the paper's table beside ours."""
    from dettools.report import figures

    result = rep.score(logs, jobs=cfg.jobs, ray=cfg.ray)
    result["command"] = command
    result["parameters"] = {"experiment": name, **_params(cfg)}
    e = EXPERIMENTS[name]
    dim = e["dim"]
    result["dimensions"] = [dim] + [d for d in result["dimensions"] if d != dim]
    first = {}  # the first log of each cell, for the figures
    for row in result["rows"]:
        first.setdefault(row[dim], row["log"])
    by_name = {p.name: p for p in logs}
    cells = [(rep._group_label(dim, g), by_name[first[g]]) for g in sorted(first, key=rep._group_key(dim))]
    figs = []
    methods = [m for m in figures.PAPER_METHODS if m in cfg.methods]
    figures.panels(folder / "fig-methods.png", cells, methods, f"{name}: every baseline beside diffusion (first log of each cell)")
    figs.append(("The angle over time, the injected anomaly shaded: IMU, diffusion and the baselines (first log of each cell)", "fig-methods.png"))
    figures.panels(folder / "fig-robot.png", cells, figures.ENTITY_METHODS, f"{name}: Human, Robot and GT-Robot (first log of each cell)")
    figs.append(("Human (the angle read on the diffusion repair), Robot (the hand following it) and GT-Robot (the hand following the IMU)", "fig-robot.png"))
    result["paper_comparison"] = paper_comparison(name, result)
    preamble = [f"The DET paper's {e['table']} ({name}), reproduced on {len(logs)} logs; "
                f"{cfg.per_cell if not cfg.logs else len(cfg.logs)} per cell. Our number first, the paper's in brackets.", "",
                *result["paper_comparison"], ""]
    rep.write(result, folder, title=f"Experiment: {name}", figures=figs, preamble=preamble)
    return folder


def paper_comparison(name: str, result: dict) -> list[str]:
    """Markdown: the experiment's table, each cell 'ours (paper)'."""
    dim = EXPERIMENTS[name]["dim"]
    paper = PAPER[name]
    if name == "durations":
        methods = ["diffusion", "fft", "spline"]
        groups = result["tables"]["methods_by_duration"]
        header = ["duration"] + [f"{m} {rep.METRIC_LABEL[k]}" for k in rep.METRICS for m in methods]
        body = []
        for g in groups:
            ref = paper.get(g[dim], {})
            body.append([rep._group_label(dim, g[dim])] + [_cell(g.get(m, {}).get(k), ref.get(m), i) for i, k in enumerate(rep.METRICS) for m in methods])
        return rep.markdown_table(header, body)
    entities = list(rep.ENTITIES)
    groups = result["tables"][f"entities_by_{dim}"]
    header = [rep.DIMENSIONS[dim]] + [f"{e} {rep.METRIC_LABEL[k]}" for e in entities for k in rep.METRICS]
    body = []
    for g in groups:
        ref = paper.get(g[dim], {})
        body.append([rep._group_label(dim, g[dim])] + [_cell(g[rep.ENTITIES[e]][k], ref.get(e), i) for e in entities for i, k in enumerate(rep.METRICS)])
    return rep.markdown_table(header, body)


def _cell(s: dict | None, ref: tuple | None, i: int) -> str:
    ours = "-" if not s or s["mean"] is None else f"{s['mean']:.2f}"
    return f"{ours} ({ref[i]:.2f})" if ref else ours
