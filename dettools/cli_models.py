"""`det train` and `det train-policy`: the commands that make the models the passes use (thin:
they parse options and call dettools.repair's and dettools.replay's training)."""

from __future__ import annotations

from pathlib import Path

import click

from dettools import registry
from dettools.cli_util import Default, Progress, command_line, refuse_existing
from dettools.runtime import DEVICES

TRAIN = "dettools.repair.config:TrainConfig"


@click.command()
@click.option("--logs", "pattern", required=True, help="Clean logs to train on: a glob (quote it), e.g. 'logs/train/*.mcap'.")
@click.option("--mode", type=click.Choice(registry.TRAIN_MODES), cls=Default, config=TRAIN,
              help="regress: the same network as a deterministic regressor; csdi: the 1-D imputer on the angle series (the two learned references).")
@click.option("--init", type=click.Path(dir_okay=False), default=None, help="Reuse the autoencoder of this model (skips phase 1).")
@click.option("--keep-denoiser", is_flag=True, help="With --init: start the denoiser from its weights too (fine-tune) instead of afresh.")
@click.option("--prior", type=click.Choice(registry.PRIORS), cls=Default, config=TRAIN,
              help="What the denoiser is conditioned on: the valid crops turned to this baseline's angle (3 in 4 batches), or 'blend' only (the paper's form).")
@click.option("--prior-pool", type=click.IntRange(1), cls=Default, config=TRAIN,
              help="Windows per gap length whose warp prior is fitted before training (a GP fit each: fewer is faster).")
@click.option("--ae-steps", type=click.IntRange(0), cls=Default, config=TRAIN)
@click.option("--minutes", type=click.FloatRange(0, min_open=True), default=None,
              help="A wall-clock budget for the whole run: the autoencoder stops at 45% of it, the denoiser at 100% (or at their step counts, if sooner).")
@click.option("--steps", type=click.IntRange(0), cls=Default, config=TRAIN, help="Denoiser steps (csdi: its training steps).")
@click.option("--decoder-steps", type=click.IntRange(0), cls=Default, config=TRAIN,
              help="Then D alone on E's frozen latents (a sharper decoder; the denoiser stays valid), e.g. with --init M --keep-denoiser --steps 0.")
@click.option("--seed", type=int, cls=Default, config=TRAIN)
@click.option("--device", type=click.Choice(DEVICES), cls=Default, config=TRAIN,
              help="Where it trains: auto takes a CUDA GPU where torch sees one. Not in the model's header: the CPU's weights are the same whatever the setting.")
@click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False), help="The model to write (.safetensors).")
@click.option("--force", is_flag=True, help="Overwrite OUT if it exists.")
def train(pattern, init, keep_denoiser, out, force, **o):
    """Train the learned repair on clean logs (self-supervised: gaps cut at random, no IMU).

    Resumable: a checkpoint OUT.ckpt is kept while training; the same command resumes it.
    The logs are read as a stream into a crop store on disk, OUT.crops/ (about 86 kB a frame,
    removed at the end), so the training set may be larger than memory.

    \b
    Example:
      det train --logs 'logs/train/*.mcap' -o models/mine.safetensors
      det train --logs 'logs/train/*.mcap' --minutes 30 --ae-steps 5000 --steps 5000 -o models/mine.safetensors
      det train --logs 'logs/train/*.mcap' --mode regress --init models/mine.safetensors -o models/mine-regress.safetensors
      det train --logs 'logs/train/*.mcap' --device cuda -o models/on-the-gpu.safetensors
    """
    import glob

    from dettools.errors import InputError

    refuse_existing(out, force)
    paths = sorted(Path(p) for p in glob.glob(pattern))
    if not paths:
        raise InputError(pattern, "matches no file")
    bars: dict = {}

    def progress(phase, done, total, loss):
        if phase not in bars:
            for b in bars.values():
                b.__exit__()
            bars[phase] = Progress(phase)
        bars[phase](done, total)

    try:
        meta = _train(paths, Path(out), o, init, keep_denoiser, command_line(skip="--force", skip_valued=("--device",)), progress)
    finally:
        for b in bars.values():
            b.__exit__()
    if meta is None:
        click.echo(f"wrote {out}")
        return
    dec = f", {meta['decoder_seconds']} s decoder" if meta.get("decoder_steps") else ""
    click.echo(f"wrote {out} ({meta.get('ae_seconds', 0)} s autoencoder, {meta.get('denoiser_seconds', 0)} s {o['mode']}, "
               f"{meta.get('denoiser_steps', 0)} steps{dec}; {meta['total_seconds']} s in all)")


def _train(paths, out, o: dict, init, keep_denoiser: bool, command: str, progress) -> dict | None:
    """The training run `det train` asked for: csdi's (returns None), or the frame model's."""
    from dettools.errors import InputError
    from dettools.repair.config import CsdiTrainConfig, TrainConfig

    if o["mode"] == "csdi":
        from dettools.repair.series.csdi.train import train as train_csdi

        train_csdi(paths, out, CsdiTrainConfig(steps=o["steps"], seed=o["seed"], device=o["device"]), command=command, progress=progress)
        return None
    from dettools.repair.frames.diffusion.train import train as run

    if keep_denoiser and not init:
        raise InputError(out, "--keep-denoiser needs --init")
    return run(paths, out, TrainConfig(**o, init=Path(init) if init else None, keep_denoiser=keep_denoiser), command=command, progress=progress)


@click.command("train-policy")
@click.option("--timesteps", type=click.IntRange(1), default=300_000, help="Environment steps of PPO (one step = one 1/30 s control step).")
@click.option("--envs", type=click.IntRange(1, 64), default=2, help="Simulations in parallel (processes).")
@click.option("--in-hand", is_flag=True, help="Train the fingers-only ablation (wrist held).")
@click.option("--seed", type=int, default=0)
@click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False), help="The policy to write (.safetensors).")
@click.option("--force", is_flag=True, help="Overwrite OUT if it exists.")
def train_policy(timesteps, envs, in_hand, seed, out, force):
    """Train the replay's policy with PPO (stable-baselines3) on random targets in simulation.

    \b
    Example:
      det train-policy --timesteps 300000 -o models/my-policy.safetensors
      det replay log.mcap --policy models/my-policy.safetensors -o robot.mcap
    """
    from dettools.replay.policy import PolicyConfig
    from dettools.replay.policy import train_policy as run

    refuse_existing(out, force)
    with Progress("PPO") as p:
        meta = run(Path(out), PolicyConfig(in_hand=in_hand), timesteps, seed=seed, envs=envs, command=command_line(skip="--force"), progress=p)
    click.echo(f"wrote {out} ({meta['timesteps']} steps in {meta['seconds']} s)")




@click.command()
@click.option("--logs", "pattern", default=None, help="Tracked logs to calibrate on: a glob (quote it). Default: simulated sessions (--sim).")
@click.option("--sim", type=click.IntRange(1), default=12, show_default=True, help="Without --logs: this many simulated sessions, an anomaly in the middle of each.")
@click.option("--seed", type=int, default=35000, show_default=True, help="The first simulated session's seed (none of the benchmarks' seeds).")
@click.option("--seconds", type=click.FloatRange(3, 600), default=8.0, show_default=True, help="Length of each simulated session.")
@click.option("--jobs", type=click.IntRange(1), default=1, show_default=True, help="Logs calibrated at once.")
@click.option("--live", is_flag=True, help="The live angle's band instead (det live): --sim sessions played through the live chain.")
@click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False), help="The reference to write (.json).")
@click.option("--force", is_flag=True, help="Overwrite OUT if it exists.")
def calibrate(pattern, sim, seed, seconds, jobs, live, out, force):  # noqa: PLR0913 (click passes each option)
    """Make the reference calibration the bands fall back to where a log is too short to calibrate.

    Self-validation (docs/bands.md) pooled over many logs: every method's errors on
    stretches hidden and degraded like each log's anomaly, by distance to the nearest
    observation. The shipped one is dettools/models/sim-calibration.json (its command is in it).

    \b
    Examples:
      det calibrate --sim 12 --seconds 8 --seed 35000 --jobs 2 -o dettools/models/sim-calibration.json --force
      det calibrate --logs 'logs/rig/*-tracked.mcap' -o rig-calibration.json
      det calibrate --live --sim 20 --seconds 5 --seed 36000 -o dettools/models/live-calibration.json --force
    """
    import glob

    from dettools.repair.bands.reference import build

    refuse_existing(out, force)
    if live:
        from dettools.live.calibration import build as build_live

        with Progress("calibrating the live band") as bar:
            doc = build_live(out, logs=sim, seed=seed, seconds=seconds, command=command_line(), progress=bar)
        click.echo(f"wrote {out}: {doc['logs']} sessions; scores per lag: " + ", ".join(f"{k} {len(v)}" for k, v in doc["lags"].items()))
        return
    paths = None
    if pattern is not None:
        paths = sorted(glob.glob(pattern))
        if not paths:
            raise click.UsageError(f"--logs {pattern!r} matches no file")
    with Progress("calibrating") as bar:
        doc = build(out, logs=sim, seed=seed, seconds=seconds, paths=paths, jobs=jobs, command=command_line(), progress=bar)
    click.echo(f"wrote {out}: {doc['logs']} logs; RMSE over the stretches, evidence auto: "
               + ", ".join(f"{m} {r:.2f}" for m, r in sorted(doc["rmse"].get("auto", {}).items(), key=lambda x: x[1])))
