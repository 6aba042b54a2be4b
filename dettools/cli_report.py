"""`det report` and `det experiment`: the scoring commands (thin: they parse options and call
dettools.report and dettools.experiment)."""

from __future__ import annotations

import sys

import click

from dettools import registry
from dettools.cli_util import Progress, command_line, expand, refuse_existing
from dettools.errors import DetError


# --- report ----------------------------------------------------------------------------------
@click.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path())
@click.option("-o", "--output", "out", type=click.Path(file_okay=False), default=None, help="Folder for report.md, metrics.csv, detection.csv and metrics.json.")
@click.option("--jobs", "-j", type=click.IntRange(1, 64), default=1, help="Logs scored in parallel (processes).")
@click.option("--force", is_flag=True, help="Replace the report files in OUT if they exist.")
@click.option("--ray", default=None, metavar="auto|ADDRESS", help="Score the logs as Ray tasks (pip install 'dettools[cluster]').")
def report(logs, out, jobs, force, ray):
    """RMSE, SSI and ESI of every angle method and robot replay on every injected window, as the
    DET paper's tables (mean ± std across logs), and FDD detection scores.

    \b
    Examples:
      det report logs/demo/robot-gt.mcap
      det report 'reports/experiments/logs/durations/*.mcap' -o reports/durations-again --jobs 2
    """
    from pathlib import Path

    from rich.console import Console

    from dettools.report import print_tables, score, write

    paths = expand(logs)
    if out and (Path(out) / "metrics.json").exists():
        refuse_existing(str(Path(out) / "metrics.json"), force)
    with Progress("score") as p:
        res = score(paths, progress=p if len(paths) > 1 else None, jobs=jobs, ray=ray)
    for skipped in res["skipped"]:
        click.echo(f"warning: {skipped}", err=True)
    if not res["rows"] and not res["detection"]:
        raise DetError("nothing to score: no log has /truth/anomaly with /imu/angle, or /fdd/intervals")
    print_tables(res, Console())
    if out:
        write(res, Path(out), command=command_line())
        click.echo(f"wrote {out}/report.md, metrics.csv, metrics.json")


# --- experiment ------------------------------------------------------------------------------
@click.command()
@click.argument("name", type=click.Choice([*registry.EXPERIMENTS, "all"]))
@click.option("--logs", "logs", multiple=True, help="Clean recordings to use (a folder, files or globs; repeatable). Default: sim sessions.")
@click.option("--per-cell", type=click.IntRange(1, 100), default=5, help="Sim sessions per cell (the paper's five).")
@click.option("--seed", type=int, default=40000, help="Seed of the first sim session (the training logs use 10000-10023).")
@click.option("--samples", type=click.IntRange(1, 64), default=8, help="Diffusion and csdi draws per gap.")
@click.option("--stretches", type=click.IntRange(0, 100), default=6,
              help="The repair's self-validation stretches per interval (0: bands and auto's choice from the shipped reference).")
@click.option("--model", type=click.Path(dir_okay=False), default=None, help="A diffusion model from `det train` (default: the shipped one).")
@click.option("--policy", type=click.Path(dir_okay=False), default=None, help="A replay policy from `det train-policy` (default: the shipped one).")
@click.option("--evidence/--no-evidence", default=True,
              help="Also repair every log with the evidence inside the intervals (det repair --evidence auto), reported as <method>+evidence beside the paper's protocol.")
@click.option("--jobs", "-j", type=click.IntRange(1, 64), default=1, help="Logs processed in parallel (processes).")
@click.option("--ray", default=None, metavar="auto|ADDRESS", help="Run the logs as Ray tasks (pip install 'dettools[cluster]').")
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@click.option("--resume", is_flag=True, help="Keep the finished logs of an interrupted run in OUT (same parameters) and make the rest.")
@click.option("-o", "--output", "out", required=True, type=click.Path(file_okay=False), help="Folder for the report, figures and logs.")
def experiment(name, logs, force, resume, out, **o):
    """Run one of the DET paper's experiments end to end: record (or take --logs), inject,
    detect, track, repair with every method, replay on the robot, report.

    \b
    anomaly-types  Table I: the four anomalies, 1 s, L2 (gamma 0.01)
    speeds         Table II: L1-L4, a 1 s lighting change
    durations      Table III: 0.5, 1, 1.5 s lighting changes on the random trajectory (L4)
    all            the three, one folder each under OUT

    \b
    Examples:
      det experiment durations -o reports/durations --jobs 2
      det experiment all --per-cell 5 -o reports/paper --jobs 2
      det experiment anomaly-types --logs recordings/ -o reports/my-scene
    """
    from pathlib import Path

    from dettools.experiment import ExperimentConfig
    from dettools.experiment import run as run_experiments

    sources = []
    for pat in logs:
        sources += sorted(Path(pat).glob("*.mcap")) if Path(pat).is_dir() else expand([pat])
    if logs and not sources:
        raise DetError(f"{', '.join(logs)}: no .mcap logs there")
    names = registry.EXPERIMENTS if name == "all" else (name,)
    cfg = ExperimentConfig(names=tuple(names), logs=tuple(str(p) for p in sources), **o)
    with Progress(f"experiment {name} (logs)") as p:
        res = run_experiments(cfg, Path(out), force=force, resume=resume, progress=p, command=command_line())
    for log, why in res["failed"]:
        click.echo(f"warning: {log} failed: {why}", err=True)
    for n, folder in res["reports"].items():
        click.echo(f"{n}: wrote {folder}/report.md (+ metrics.csv, metrics.json, fig-methods.png, fig-robot.png)")
    if res["failed"]:
        sys.exit(1)
