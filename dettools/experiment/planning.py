"""Planning the DET paper's experiments: the cells each crosses, one job per log to make, the
anomaly's interval on a log, and the check that a given log is a clean recording.

The experiments (paper, section IV; choices where it is silent are in docs/experiments.md):
- anomaly-types (Table I): the four anomalies, 1 s at (S_A, E_A) = (60, 90), gamma = 0.01 (L2);
- speeds (Table II): L1-L4, 1 s; the paper does not say which anomaly: lighting change, the one
  its Table III uses;
- durations (Table III): lighting change of 0.5, 1 and 1.5 s on the random trajectory (L4).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from dettools import registry, topics
from dettools.errors import ConfigError, InputError, check
from dettools.inject import PAPER_INTERVALS
from dettools.log.reader import LogReader
from dettools.repair.config import RepairConfig

DURATIONS = tuple(PAPER_INTERVALS)  # s: the paper's 0.5, 1 and 1.5
# Each experiment (registry.EXPERIMENTS, in its order): the cells it crosses, the dimension its
# main table groups by, its table.
EXPERIMENTS = {
    "anomaly-types": {"kinds": registry.KINDS, "speeds": ("L2",), "durations": (1.0,), "dim": "kind", "table": "Table I"},
    "speeds": {"kinds": ("lighting",), "speeds": registry.SPEEDS, "durations": (1.0,), "dim": "speed", "table": "Table II"},
    "durations": {"kinds": ("lighting",), "speeds": ("L4",), "durations": DURATIONS, "dim": "duration", "table": "Table III"},
}
SEED_OFFSET = {"anomaly-types": 0, "speeds": 1000, "durations": 2000}  # each experiment its own sessions


@dataclass(frozen=True)
class ExperimentConfig:
    """One run of one or more experiments.

    names: the experiments (registry.EXPERIMENTS). per_cell: sim sessions per cell (the paper's
    five). seed: the first sim session's seed; sessions and anomalies are drawn from it, far from
    the training logs' 10000-10023 and the benchmarks' seeds. samples: diffusion and csdi draws
    per gap (their median is the angle). steps: diffusion sampling steps. stretches: the
    repair's self-validation stretches per interval (0: every band and auto's choice from the
    shipped reference).
    methods: the repair methods, diffusion among them (the Human and Robot columns follow it).
    model, policy: a diffusion model and a replay policy instead of the shipped ones. evidence:
    also repair every log with the evidence inside the intervals (`det repair --evidence
    auto`) into logs/<experiment>/evidence/, reported as <method>+evidence beside the paper's
    protocol (the main logs, the robot replays and the paper's tables). jobs: logs
    made in parallel (processes); ray: as Ray tasks instead (auto or a cluster address).
    logs: clean recordings to use instead of sim sessions.
    """

    names: tuple[str, ...] = ("anomaly-types",)
    per_cell: int = 5
    seed: int = 40000
    samples: int = 8
    steps: int = 20
    stretches: int = RepairConfig.stretches
    methods: tuple[str, ...] = registry.METHODS
    model: str | None = None
    policy: str | None = None
    evidence: bool = True
    jobs: int = 1
    logs: tuple[str, ...] = field(default=())
    ray: str | None = None

    def __post_init__(self):
        check(len(self.names) >= 1 and all(n in EXPERIMENTS for n in self.names), "experiment", f"among {', '.join(EXPERIMENTS)}", self.names)
        check(1 <= self.per_cell <= 100, "per_cell", "in [1, 100]", self.per_cell)
        check(self.seed >= 0, "seed", ">= 0", self.seed)
        check(1 <= self.samples <= 64, "samples", "in [1, 64]", self.samples)
        check(1 <= self.steps <= 1000, "steps", "in [1, 1000]", self.steps)
        check(0 <= self.stretches <= 100, "stretches", "in [0, 100]", self.stretches)
        check(1 <= self.jobs <= 64, "jobs", "in [1, 64]", self.jobs)
        check("diffusion" in self.methods and set(self.methods) <= set(registry.METHODS), "methods",
              f"diffusion (the Human and Robot columns follow it) and any of {', '.join(registry.METHODS)}", self.methods)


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


def _cell_jobs(cfg: ExperimentConfig, name: str, cell: int, kind: str, dur: float) -> list[dict]:
    """The jobs of one (kind, duration) cell: every given log, or per_cell sim sessions at each
    of the experiment's speeds (each speed its own cell number)."""
    base = cfg.seed + SEED_OFFSET[name] + 100 * cell
    if cfg.logs:
        return [{"experiment": name, "name": f"{kind}-{dur:g}s-{Path(src).stem}", "source": src, "kind": kind, "duration": dur, "seed": base}
                for src in cfg.logs]
    jobs = []
    for k, speed in enumerate(EXPERIMENTS[name]["speeds"]):
        for i in range(cfg.per_cell):
            jobs.append({"experiment": name, "name": f"{kind}-{speed}-{dur:g}s-{i}", "speed": speed, "kind": kind, "duration": dur,
                         "seed": base + 100 * k + i})
    return jobs


def plan(cfg: ExperimentConfig) -> list[dict]:
    """Every log to make: one job per (experiment, cell, log), each with its own seed."""
    jobs = []
    for name in cfg.names:
        e = EXPERIMENTS[name]
        cell = 0
        for kind in e["kinds"]:
            for dur in e["durations"]:
                jobs += _cell_jobs(cfg, name, cell, kind, dur)
                cell += 1 if cfg.logs else len(e["speeds"])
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
