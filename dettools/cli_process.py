"""`det process`: detect, track and repair (and replay) in one command (thin: it parses options
and calls dettools.process)."""

from __future__ import annotations

import click

from dettools import registry
from dettools.cli_util import batch_options, each, repair_line
from dettools.runtime import DEVICES


@click.command()
@click.option("--method", "methods", multiple=True, type=click.Choice((*registry.METHODS, registry.AUTO)),
              help="Repair methods, as `det repair --method` (repeat for several). Default: gp and diffusion.")
@click.option("--preset", type=click.Choice(registry.PRESETS), default="default", help="Detection settings, as `det detect --preset`.")
@click.option("--evidence", type=click.Choice(registry.EVIDENCE), default=None, help="As `det repair --evidence` (default: auto).")
@click.option("--stretches", type=click.IntRange(0, 100), default=None, help="As `det repair --stretches` (default: its own).")
@click.option("--device", type=click.Choice(DEVICES), default=None, help="As `det repair --device` (default: auto).")
@click.option("--frame-bands", type=click.Choice(registry.FRAME_BANDS), default=None, help="As `det repair --frame-bands` (default: prior).")
@click.option("--replay", "target", default=None, help="Also replay this angle topic on the hand, as `det replay --target` (e.g. /angle/diffusion).")
@batch_options
def process(logs, methods, preset, target, out, force, jobs, ray, **o):
    """Detect, track and repair a raw log in one command (and replay it with --replay): the
    stages' own passes, with only the repaired log left. Detect decodes every frame at half
    size, track once whole for the marker; repair reuses the marker track read, so only the
    frames a repair needs are decoded again.

    \b
    Examples:
      det process logs/demo/occlusion.mcap -o logs/demo/processed.mcap
      det process raw.mcap --method spline --method gp --method diffusion -o repaired.mcap
      det process raw.mcap --replay /angle/diffusion -o robot.mcap
      det process 'logs/week12/*.mcap' -o logs/week12-processed/ --jobs 2
      det process long.mcap -o long-repaired.mcap --jobs 4
    """
    from dataclasses import replace

    from dettools.detect.config import PRESETS
    from dettools.process import DEFAULT_METHODS, ProcessConfig, run
    from dettools.repair.config import RepairConfig
    from dettools.replay import ReplayConfig

    rep = RepairConfig(methods=tuple(methods) or DEFAULT_METHODS)
    rep = replace(rep, **{k: v for k, v in o.items() if v is not None})  # --evidence, --stretches, --device, --frame-bands: as det repair's
    cfg = ProcessConfig(detect=PRESETS[preset], repair=rep, replay=None if target is None else ReplayConfig(target=target))
    r = each(run, logs, out, cfg, force=force, jobs=jobs, ray=ray)
    if r is not None:
        click.echo(f"{len(r['intervals'])} intervals detected; marker on {r['track']['found']}/{r['track']['frames']} frames")
        for x in r["repair"]:
            click.echo(repair_line(x))
        click.echo(f"wrote {out}")
