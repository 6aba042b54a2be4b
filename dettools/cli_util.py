"""The pieces every `det` command shares: options whose defaults live in a config dataclass,
the S:E interval type, the progress bar, the LOGS... -o OUT batch shape. Light: click only."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import sys
from pathlib import Path

import click


class Default(click.Option):
    """An option whose default is a field of a config dataclass, `config="module:Class"`, read
    when the command runs or shows its --help: the CLI never restates a default, and `det
    --help` imports no stage. The field is the option's name unless `field=` says otherwise.
    shown_only: the option itself defaults to None ("the config's", or a preset's, or a
    camera's own), and --help shows the config's value."""

    def __init__(self, *decls, config: str, field: str | None = None, shown_only: bool = False, **kw):
        super().__init__(*decls, **kw)
        self._config, self._field, self._shown_only = config, field or self.name, shown_only
        if not shown_only:
            self.default = self.config_default

    def config_default(self):
        module, name = self._config.split(":")
        cls = getattr(importlib.import_module(module), name)
        return next(f.default for f in dataclasses.fields(cls) if f.name == self._field)

    def get_help_extra(self, ctx):
        own, self.default = self.default, self.config_default()  # shown as a plain value, not "(dynamic)"
        try:
            return super().get_help_extra(ctx)
        finally:
            self.default = own


SIM_ONLY = {"realtime": "a camera is real time already; --realtime paces the sim source",
            "camera": "a real camera has its own look; --camera and --camera-effects model the sim's"}


def sim_only(**options) -> None:
    """A usage error naming the first sim-only option (SIM_ONLY) given with a real camera."""
    for name, on in options.items():
        if on:
            raise click.BadParameter(SIM_ONLY[name], param_hint=f"--{name}")


def given(options: dict) -> dict:
    """The options the user gave (None: not given, so the config's default stands)."""
    return {k: v for k, v in options.items() if v is not None}


class IntervalType(click.ParamType):
    """S:E frames, S the first anomalous frame, E the first valid one after it."""

    name = "S:E"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple):
            return value
        try:
            s, e = (int(v) for v in str(value).split(":"))
        except ValueError:
            self.fail(f"{value!r} is not S:E (two frame numbers, e.g. 60:90)", param, ctx)
        if not 0 <= s < e:
            self.fail(f"{value!r}: need 0 <= S < E", param, ctx)
        return s, e


class Progress:
    """A rich progress bar on stderr; call it with (done, total). It appears at the first call,
    so an error found before any work is the only line printed."""

    def __init__(self, description: str):
        self._desc = description
        self._p = self._task = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._p is not None:
            self._p.stop()

    def __call__(self, done: int, total: int | None = None):
        if self._p is None:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=Console(stderr=True))
            self._task = self._p.add_task(self._desc, total=None)
            self._p.start()
        self._p.update(self._task, completed=done, total=total if total and total > 0 else None)


def output_option(f):
    f = click.option("--force", is_flag=True, help="Overwrite OUT if it exists.")(f)
    return click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False), help="The log to write (a new file).")(f)


def batch_options(f):
    """LOGS... -o OUT: one log to a file, or many (paths or globs) into the folder OUT."""
    f = click.option("--ray", default=None, metavar="auto|ADDRESS", help="Run the logs as Ray tasks (pip install 'dettools[cluster]'); one log with --jobs N: its time spans.")(f)
    f = click.option("--jobs", "-j", type=click.IntRange(1, 256), default=1,
                     help="Processes: logs in parallel; one log's time spans with det detect, track and process (the same output).")(f)
    f = click.option("--force", is_flag=True, help="Overwrite OUT if it exists (many logs: redo outputs that are current too).")(f)
    f = click.option("-o", "--output", "out", required=True, type=click.Path(), help="The log to write; with several logs, or a folder (ending in /), the folder to write them into.")(f)
    return click.argument("logs", nargs=-1, required=True, type=click.Path())(f)


def each(run, logs, out: str, cfg, *, models=(), force: bool, jobs: int, ray: str | None):
    """A pass over LOGS: `run(log, out, cfg)` for one log to one file, returning its result (a
    run that takes `jobs` is given them and `ray`: the log's time spans on that many processes,
    or as Ray tasks with --ray and --jobs over 1); or, for many logs (or -o a folder), one task
    per log through dettools.batch, reporting what happened and returning None (exit 1 if any
    failed)."""
    from dettools.batch import BatchConfig
    from dettools.batch import run as run_batch

    label = run.__module__.rsplit(".", 1)[-1]  # dettools.track -> track
    paths = expand(logs)
    spans = "jobs" in inspect.signature(run).parameters  # detect, track, process (dettools.log.spans)
    if len(paths) == 1 and not out.endswith("/") and not Path(out).is_dir() and (ray is None or (spans and jobs > 1)):
        with Progress(label) as p:
            return run(paths[0].as_posix(), out, cfg, force=force, progress=p, **({"jobs": jobs, "ray": ray} if spans else {}))
    with Progress(label) as p:
        res = run_batch(run, paths, Path(out), cfg, BatchConfig(jobs=jobs, ray=ray), models=[m for m in models if m], force=force, progress=p)
    for src, why in res["failed"]:
        click.echo(f"warning: {src} failed: {why}", err=True)
    click.echo(f"{res['out']}/: {res['done']} written, {res['skipped']} already current (skipped), {len(res['failed'])} failed")
    if res["failed"]:
        sys.exit(1)
    return None


def expand(patterns) -> list[Path]:
    """Paths and globs -> sorted unique paths (a pattern matching nothing is kept, so the pass names it)."""
    import glob

    return sorted({Path(p) for pat in patterns for p in (glob.glob(pat) or [pat])})


def refuse_existing(out: str, force: bool) -> None:
    """An existing output is kept unless --force (before any work is done)."""
    from dettools.errors import OutputError

    if Path(out).exists() and not force:
        raise OutputError(out, "already exists (use --force to overwrite)")


def command_line(skip: str | None = None, skip_valued: tuple[str, ...] = ()) -> str:
    """The command as typed (`det ...`), for provenance; `skip`: a flag left out of it;
    skip_valued: options left out with their value (`--device cuda`, `--device=cuda`)."""
    import shlex

    args, out = sys.argv[1:], []
    i = 0
    while i < len(args):
        a = args[i]
        if a in skip_valued:
            i += 2
            continue
        if a != skip and not any(a.startswith(f"{o}=") for o in skip_valued):
            out.append(shlex.quote(a))
        i += 1
    return "det " + " ".join(out)


def parse_time(value: str | None) -> int | None:
    """--start-time: ISO 8601 (2026-01-01T12:00:00Z) or Unix seconds -> Unix ns."""
    if value is None:
        return None
    from datetime import datetime, timezone

    try:
        seconds = float(value)
    except ValueError:
        try:
            t = datetime.fromisoformat(value.replace("Z", "+00:00"))
        except ValueError:
            raise click.BadParameter(f"{value!r} is neither ISO 8601 nor Unix seconds", param_hint="--start-time") from None
        seconds = (t if t.tzinfo else t.replace(tzinfo=timezone.utc)).timestamp()  # no zone: UTC, the same on every machine
    if not 0 <= seconds < 9.2e9:  # Unix ns must fit in 64 bits
        raise click.BadParameter(f"{value!r} is outside 1970..2261", param_hint="--start-time")
    return int(round(seconds * 1e9))


def repair_line(r: dict) -> str:
    """What `det repair` says of one method's result (repair.run's dict)."""
    if "filled" not in r:
        return f"{r['method']}: repaired {r['frames_repaired']} frames in {r['intervals']} intervals, marker read on {r['marker_read']} ({r['samples']} samples)"
    extra = f" and {r['evidence']} readings inside the intervals" if "evidence" in r else ""
    line = f"{r['method']}: filled {r['filled']} frames from {r['valid']} valid ones{extra} -> {r['topic']}"
    if "chosen" in r:
        line += "\n  chose, per interval: " + ", ".join(f"{c} (band from the {'/'.join(b) or 'none'})" for c, b in zip(r["chosen"], r["bands"]))
    return line
