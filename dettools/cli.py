"""The `det` command: a thin click layer that parses options, builds a stage's config and calls
the stage's `run`. Defaults come from the config dataclasses (cli_util.Default), names from
dettools.registry.

Library errors (DetError) become one line on stderr and exit status 1, never a traceback.
Heavy imports (cv2, torch) happen inside the commands, so `det --help` stays fast.
"""

from __future__ import annotations

import sys

import click

from dettools import __version__, registry, runtime
from dettools.cli_util import Default, IntervalType, Progress, batch_options, each, given, output_option, repair_line, sim_only
from dettools.errors import DetError

runtime.configure()  # OpenCV's own logging quiet, glibc's allocator tuned (dettools/runtime.py)


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except DetError as e:
            click.echo(f"error: {e}", err=True)
            sys.exit(1)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"], "show_default": True})
@click.version_option(__version__, prog_name="det")
def main():
    """dettools: record, corrupt, detect, track, repair, replay and report on MCAP logs of
    vision-based telemanipulation (after the DET paper)."""


# the config dataclasses the options' defaults are read from (cli_util.Default)
SIM, FDD, REPAIR, REPLAY = ("dettools.record.sim:SimConfig", "dettools.detect:FddConfig", "dettools.repair.config:RepairConfig",
                            "dettools.replay:ReplayConfig")


# --- record ----------------------------------------------------------------------------------
@main.command()
@click.option("--source", default="sim", help="'sim' (the built-in simulated session) or camera:INDEX|camera:VIDEO_FILE.")
@click.option("--imu", default=None, help="Live IMU: serial:/dev/ttyUSB0[@BAUD], udp:PORT or csv:FILE (docs/imu-protocol.md).")
@click.option("--seconds", type=float, cls=Default, config=SIM, shown_only=True, help="Length (a camera: until Ctrl-C if not given).")
@click.option("--speed", type=click.Choice(registry.RECORD_SPEEDS), cls=Default, config=SIM, help="Sim: the paper's operator speeds (L4: random waypoints), or human (moves, dwells, lifts).")
@click.option("--gamma", type=float, default=None, help="Sim: sine frequency in cycles per frame (overrides --speed).")
@click.option("--amplitude", "amplitude_deg", type=float, cls=Default, config=SIM, help="Sim: the paper's A, in degrees.")
@click.option("--fps", type=float, cls=Default, config=SIM, shown_only=True, help="Frame rate (a camera: request this rate).")
@click.option("--width", type=int, cls=Default, config=SIM, shown_only=True, help="Frame width (a camera: request it).")
@click.option("--height", type=int, cls=Default, config=SIM, shown_only=True, help="Frame height (a camera: request it).")
@click.option("--imu-rate", "imu_rate_hz", type=float, cls=Default, config=SIM, help="Sim: IMU rate in Hz.")
@click.option("--seed", type=int, cls=Default, config=SIM, help="Sim: seeds the scene, the operator and the IMU noise.")
@click.option("--jpeg-quality", type=click.IntRange(1, 100), cls=Default, config=SIM)
@click.option("--wander", "wander_px", type=float, cls=Default, config=SIM, help="Sim: the operator moves the block about the frame, this many pixels (std).")
@click.option("--light-drift", type=float, cls=Default, config=SIM, help="Sim: the room light changes by this fraction over the session.")
@click.option("--camera", type=click.Choice(["ideal", "realistic"]), cls=Default, config=SIM, shown_only=True, help="Sim: realistic adds blur, rolling shutter, auto exposure, lens, noise, JPEG 70 (docs/camera.md).")
@click.option("--camera-effects", cls=Default, config=SIM, shown_only=True, help="Sim: only these camera effects, comma-separated (docs/camera.md), to measure one alone.")
@click.option("--realtime", is_flag=True, help="Sim: pace the frames at the camera's rate, as a live camera would.")
@click.option("--flush-seconds", type=click.FloatRange(0, 3600, min_open=True), default=1.0,
              help="A crash loses at most this much: the log (OUT.part until finished) is put on disk this often.")
@output_option
def record(source, imu, realtime, flush_seconds, out, force, **o):
    """Record a session (camera frames + IMU angle) into a new MCAP log.

    \b
    Examples:
      det record --source sim --speed L4 --seed 3 -o logs/l4.mcap
      det record --source camera:0 --imu serial:/dev/ttyUSB0 --seconds 60 -o logs/live.mcap
      det record --source camera:clip.mp4 --imu udp:9870 -o logs/from_file.mcap
      det record --source sim --realtime --seconds 60 -o logs/paced.mcap
      det record --source sim --camera realistic --seed 3 -o logs/hard.mcap
      det record --source sim --camera-effects blur,noise -o logs/blur-noise.mcap

    While recording, the log is OUT.part; after a crash, `det recover OUT.part -o OUT`.
    """
    if source == "sim":
        from dettools.record.sim import SimConfig, record_sim

        if imu:
            raise click.BadParameter("the sim source simulates its own IMU; drop --imu", param_hint="--imu")
        with Progress("record sim") as p:
            r = record_sim(SimConfig(**given(o)), out, force=force, progress=p, realtime=realtime, flush_s=flush_seconds)
        click.echo(f"wrote {out}: {r['frames']} frames, {r['imu_samples']} IMU samples")
        return
    if not source.startswith("camera:"):
        raise click.BadParameter(f"{source!r}: expected 'sim' or camera:INDEX|camera:FILE", param_hint="--source")
    from dettools.record.live import LiveConfig, record_live

    sim_only(realtime=realtime, camera=o.get("camera") or o.get("camera_effects"))
    cfg = LiveConfig(source=source, imu=imu, seconds=o["seconds"], jpeg_quality=o["jpeg_quality"], width=o["width"], height=o["height"],
                     fps=o["fps"], flush_s=flush_seconds)
    with Progress("record (Ctrl-C stops)") as p:
        r = record_live(cfg, out, force=force, progress=lambda n: p(n, None))
    bad = f", {r['imu_bad_lines']} bad IMU lines skipped" if r.get("imu_bad_lines") else ""
    click.echo(f"wrote {out}: {r['frames']} frames, {r['imu_samples']} IMU samples{bad} (stopped by {r['stopped_by']})")


# --- import ----------------------------------------------------------------------------------
@main.command("import")
@click.argument("video", type=click.Path())
@click.option("--imu", type=click.Path(dir_okay=False), default=None, help="IMU CSV with header timestamp_s,angle_deg.")
@click.option("--imu-offset", "imu_offset_s", type=float, default=0.0, help="Seconds added to the CSV's timestamps to put them on the video's clock (video t=0 at its first frame).")
@click.option("--fps", type=float, default=None, help="Frame rate (required for a folder of images; overrides a video's).")
@click.option("--start-time", default=None, help="Log time of the first frame: ISO 8601 or Unix seconds (default 2026-01-01T00:00:00Z).")
@click.option("--background", type=click.Path(dir_okay=False), default=None, help="Image of the empty scene, attached for the out-of-frame anomaly.")
@click.option("--jpeg-quality", type=click.IntRange(1, 100), cls=Default, config="dettools.record.importer:ImportConfig",
              help="Quality of the frames that must be encoded (an MJPG video's and a folder's JPEGs are copied as they are).")
@click.option("--reencode", is_flag=True, help="Decode and encode every frame at --jpeg-quality, even those that could be copied.")
@output_option
def import_(video, imu, background, start_time, out, force, **o):
    """Import an existing recording: a video (or a folder of images) and an IMU CSV.

    \b
    Examples:
      det import session.mp4 --imu imu.csv --imu-offset -0.25 -o logs/session.mcap
      det import frames/ --fps 30 --imu imu.csv -o logs/frames.mcap
      det import webcam.avi --reencode --jpeg-quality 80 -o logs/webcam.mcap
    """
    from pathlib import Path

    from dettools.cli_util import parse_time
    from dettools.record.importer import ImportConfig, import_recording

    t0 = parse_time(start_time)
    cfg = ImportConfig(video=Path(video), imu=Path(imu) if imu else None, background=Path(background) if background else None,
                       **given({**o, "start_ns": t0}))
    with Progress("import") as p:
        r = import_recording(cfg, out, force=force, progress=p)
    why = r["reencoded_because"]
    how = "every one copied" if not why else f"{'every one' if not r['copied'] else 'the others than ' + str(r['copied'])} encoded: {why}"
    click.echo(f"wrote {out}: {r['frames']} frames at {r['fps']:g} FPS ({how}), {r['imu_samples']} IMU samples")


# --- info and recover ------------------------------------------------------------------------
@main.command()
@click.argument("log", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print JSON (for scripts): every parameter of every pass.")
def info(log, as_json):
    """Describe a log: duration, channels (counts, rates, schemas), session, passes, intervals.

    \b
    Examples:
      det info logs/demo/occlusion.mcap
      det info logs/demo/occlusion.mcap --json | jq '.intervals'
    """
    from dettools import info as stage

    stage.show(stage.info(log), as_json)


@main.command()
@click.argument("broken", type=click.Path())
@output_option
def recover(broken, out, force):
    """Salvage every complete message of a damaged or unfinished log (a recording that was
    killed: OUT.part) into a new, whole log, and say what was lost.

    \b
    Examples:
      det recover logs/session.mcap.part -o logs/session.mcap
      det recover damaged.mcap -o salvaged.mcap
    """
    from dettools.log import recover as stage

    with Progress("recover") as p:
        r = stage.recover(broken, out, force=force, progress=p)
    click.echo("\n".join(stage.describe(r, out)))


# --- inject ----------------------------------------------------------------------------------
@main.command()
@click.argument("log", type=click.Path())
@click.option("--kind", required=True, type=click.Choice(registry.INJECT_KINDS), help="The paper's four, or a real camera's (docs/camera.md): frozen, dropped, shadow, glare, hand, blur, gaussian, blocking, shake.")
@click.option("--interval", type=IntervalType(), default=None, help="Frames S:E, S the first anomalous frame, E the first valid one after. Default 60:90 (the paper's 1 s).")
@click.option("--duration", type=click.Choice(["0.5", "1", "1.5"]), default=None, help="The paper's intervals: 0.5 -> 68:83, 1 -> 60:90, 1.5 -> 52:97.")
@click.option("--strength", type=float, default=None, help="Occlusion opacity (1); lighting brightness factor (0.05); noise final density (0.5); out-of-frame distance (1 = fully out).")
@click.option("--seed", type=int, default=0, help="Shape, colour and direction of the anomaly.")
@click.option("--jpeg-quality", type=click.IntRange(1, 100), default=None, help="Quality of the re-encoded frames (default: the session's).")
@output_option
def inject(log, kind, interval, duration, out, force, **o):
    """Inject an anomaly into a new log: one of the DET paper's four, or a camera-stream fault.

    The interval goes to /truth/anomaly (ground truth for scoring detection); the clean frames
    are kept on /truth/camera/image.

    \b
    Examples:
      det inject logs/demo/session.mcap --kind occlusion -o logs/demo/occlusion.mcap
      det inject in.mcap --kind noise --duration 1.5 -o noisy.mcap
      det inject in.mcap --kind lighting --interval 10:40 --strength 0.1 -o dark.mcap
      det inject in.mcap --kind frozen --interval 60:90 -o stalled.mcap
    """
    from dettools import inject as stage

    if interval and duration:
        raise click.BadParameter("give --interval or --duration, not both", param_hint="--duration")
    s, e = interval or stage.PAPER_INTERVALS[float(duration or 1.0)]
    with Progress(f"inject {kind}") as p:
        iv = stage.run(log, out, stage.InjectConfig(kind=kind, start_frame=s, end_frame=e, **o), force=force, progress=p)
    click.echo(f"wrote {out}: {kind} on frames {iv.start_frame}:{iv.end_frame}")


# --- detect ----------------------------------------------------------------------------------
@main.command()
@click.option("--preset", type=click.Choice(registry.PRESETS), default="default", help="'paper': B=50, T=100, P=1000, k=3, first-frame baseline, grey levels (Algorithm 1 as written).")
@click.option("--border", "-B", type=int, cls=Default, config=FDD, shown_only=True, help="B: edge mask width, pixels of a 720-pixel frame.")
@click.option("--threshold", "-T", type=int, cls=Default, config=FDD, shown_only=True, help="T: grey-level difference that counts (paper: 100).")
@click.option("--pixels", "-P", type=int, cls=Default, config=FDD, shown_only=True, help="P: differing mask pixels that make an anomaly, at 720x720.")
@click.option("-k", "k", type=int, cls=Default, config=FDD, shown_only=True, help="k: consecutive frames without the marker.")
@click.option("--tolerance", "tolerance_px", type=float, cls=Default, config=FDD, shown_only=True, help="Shift (pixels at 720) that explains a change away (paper: 0).")
@click.option("--frozen-diff", type=float, cls=Default, config=FDD, shown_only=True, help="Mean grey change from the frame before under which a frame is frozen (a stalled camera); 0: off.")
@click.option("--decode-scale", type=int, cls=Default, config=FDD, shown_only=True, help="Read the frames decoded at 1/N of their side (1, 2, 4, 8; less on small frames); 1 also writes the markers for det track.")
@click.option("--image-topic", cls=Default, config=FDD)
@click.option("--dictionary", default=None, help="ArUco dictionary, e.g. DICT_4X4_50 (default: autodetect).")
@click.option("--marker-id", type=int, default=None, help="Marker id (default: the one seen most often).")
@batch_options
def detect(logs, preset, out, force, jobs, ray, **o):
    """Frame-Difference Detection (the DET paper's Algorithm 1): write the anomalous intervals,
    the per-frame score and image annotations. Unset options take the preset's values.

    \b
    Examples:
      det detect logs/demo/occlusion.mcap -o logs/demo/fdd.mcap
      det detect in.mcap --preset paper -o fdd_paper.mcap
      det detect in.mcap -T 20 -P 1500 -o fdd.mcap
      det detect 'logs/week12/*.mcap' -o logs/week12-fdd/ --jobs 2
    """
    from dettools import detect as stage

    cfg = stage.with_options(preset, **o)  # checked here, before any log is read
    found = each(stage.run, logs, out, cfg, force=force, jobs=jobs, ray=ray)
    if found is not None:
        click.echo(f"wrote {out}: " + (", ".join(f"{iv.start_frame}:{iv.end_frame} {iv.kind}" for iv in found) or "no anomaly"))


# --- track -----------------------------------------------------------------------------------
@main.command()
@click.option("--image-topic", cls=Default, config="dettools.track:TrackConfig", help="Camera topic to read: /camera/image writes /angle/camera, /camera/repaired/M writes /angle/M.")
@click.option("--dictionary", default=None, help="ArUco dictionary, e.g. DICT_4X4_50 (default: autodetect).")
@click.option("--marker-id", type=int, default=None, help="Marker id (default: the one seen most often).")
@batch_options
def track(logs, out, force, jobs, ray, **o):
    """Track the marker angle with ArUco, aligned (sign, offset) to the IMU on valid frames.

    \b
    Examples:
      det track logs/demo/fdd.mcap -o logs/demo/tracked.mcap
      det track repaired.mcap --image-topic /camera/repaired/diffusion -o tracked.mcap
      det track 'logs/week12-fdd/*.mcap' -o logs/week12-tracked/ --jobs 2
    """
    from dettools import track as stage

    r = each(stage.run, logs, out, stage.TrackConfig(**o), force=force, jobs=jobs, ray=ray)
    if r is not None:
        res = f", residual {r['residual_deg']:.2f} deg on {r['fit_frames']} frames" if r["aligned"] else " (not aligned: no IMU, or fewer than 3 valid frames beside it)"
        click.echo(f"wrote {out}: {r['topic']} on {r['found']}/{r['frames']} frames, sign {r['sign']:+d}, offset {r['offset_deg']:.2f} deg{res}")


# --- repair ----------------------------------------------------------------------------------
@main.command()
@click.option("--method", "methods", multiple=True, required=True, type=click.Choice((*registry.METHODS, registry.AUTO)),
              help="Repeat for several. Each writes /angle/<method>; diffusion and regress also write /camera/repaired/<method>; auto writes /angle/auto, per interval the candidate that self-validation on the log scores best (and writes every candidate).")
@click.option("--candidates", default=None, help="auto: the methods it chooses from, comma-separated (default: the angle baselines and diffusion).")
@click.option("--coverage", type=click.FloatRange(0, 1, min_open=True, max_open=True), cls=Default, config=REPAIR, help="Nominal coverage of the calibrated band (low_deg, high_deg) on every anomalous frame (docs/bands.md).")
@click.option("--stretches", type=click.IntRange(0, 100), cls=Default, config=REPAIR, help="Self-validation stretches per interval at most (hidden, degraded like it, filled by every method); 0: bands from the shipped reference.")
@click.option("--model", type=click.Path(dir_okay=False), default=None, help="diffusion or regress: a model from `det train` (default: the shipped sim model).")
@click.option("--csdi-model", type=click.Path(dir_okay=False), default=None, help="csdi: a model from `det train --mode csdi` (default: the shipped one).")
@click.option("--samples", type=click.IntRange(1, 64), default=None, help="diffusion and csdi: draws per gap; with 2 or more the angle is their median. Default: 1 for diffusion, 8 for csdi (docs/repair.md).")
@click.option("--seed", type=int, cls=Default, config=REPAIR, help="Diffusion: seeds the sampling noise (same seed, same output).")
@click.option("--steps", type=click.IntRange(1, 1000), cls=Default, config=REPAIR, help="Diffusion: denoising steps (of the 100 of a full chain).")
@click.option("--prior", type=click.Choice(registry.PRIORS), default=None,
              help="diffusion and regress: what the gap's latents are conditioned on: the valid crops turned to this baseline's angle, or 'blend' (the paper's form). Default: what the model was trained with.")
@click.option("--strength", type=click.FloatRange(0.0, 1.0, min_open=True), cls=Default, config=REPAIR, help="Diffusion: where the chain starts, 1 = pure noise, less = the noised prior (SDEdit).")
@click.option("--decode", type=click.Choice(registry.DECODES), cls=Default, config=REPAIR,
              help="diffusion and regress with a warp prior: residual = the prior's pixels plus what the model changed, D(z) - D(E(prior)); direct = D(z) alone.")
@click.option("--evidence", type=click.Choice(registry.EVIDENCE), cls=Default, config=REPAIR,
              help="auto: every method also uses what the anomalous frames still show (the marker read on them, their restorations, partial views; docs/repair.md); none: the paper's protocol, the interval lost.")
@click.option("--device", type=click.Choice(runtime.DEVICES), cls=Default, config=REPAIR,
              help="Where diffusion, regress and csdi run: auto takes a CUDA GPU where torch sees one. The CPU's output is the same whatever the setting.")
@click.option("--frame-bands", type=click.Choice(registry.FRAME_BANDS), cls=Default, config=REPAIR, help="diffusion and regress: score the stretches by the warp prior's fill, the band widened by each frame's departure from its prior (prior), or by the model's repair of each (model; docs/bands.md).")
@batch_options
def repair(logs, methods, candidates, out, force, jobs, ray, **o):
    """Fill the detected anomalous intervals: the angle baselines, and the learned frame repair.

    \b
    Examples:
      det repair logs/demo/tracked.mcap --method spline -o logs/demo/spline.mcap
      det repair tracked.mcap --method spline --method fft --method gp -o repaired.mcap
      det repair tracked.mcap --method diffusion --method csdi --samples 8 --steps 20 -o learned.mcap
      det repair tracked.mcap --method diffusion --prior blend --strength 1 -o paper-form.mcap
      det repair tracked.mcap --method gp --method diffusion --evidence none -o paper-protocol.mcap
      det repair 'logs/week12-tracked/*.mcap' --method gp --method diffusion -o logs/week12-repaired/ --jobs 2
      det repair tracked.mcap --method auto --candidates gp,kalman,diffusion --coverage 0.8 -o auto.mcap
      det repair tracked.mcap --method diffusion --device cuda -o on-the-gpu.mcap
    """
    from dettools import repair as stage
    from dettools.repair.config import RepairConfig

    if candidates is not None:
        o["candidates"] = tuple(c.strip() for c in candidates.split(",") if c.strip())
    cfg = RepairConfig(methods=tuple(methods), **o)
    results = each(stage.run, logs, out, cfg, models=[cfg.model, cfg.csdi_model], force=force, jobs=jobs, ray=ray)
    for r in results or ():
        click.echo(repair_line(r))
    if results is not None:
        click.echo(f"wrote {out}")


# --- replay ----------------------------------------------------------------------------------
@main.command()
@click.option("--target", cls=Default, config=REPLAY, help="The angle topic the hand follows: /imu/angle (GT-Robot) or /angle/<method> (Robot).")
@click.option("--controller", type=click.Choice(registry.CONTROLLERS), cls=Default, config=REPLAY,
              help="policy: the PPO-trained network; the others are the classical baselines.")
@click.option("--policy", type=click.Path(dir_okay=False), default=None, help="A policy from `det train-policy` (default: the shipped one).")
@click.option("--in-hand", is_flag=True, help="Ablation: the wrist held still, the fingers alone turn the block.")
@batch_options
def replay(logs, out, force, jobs, ray, **o):
    """Replay an angle stream on a simulated Shadow Hand turning a block (MuJoCo).

    Writes /robot/<name>/angle, /robot/<name>/state, /robot/<name>/tf and /robot/<name>/scene,
    where <name> is imu for /imu/angle and M for /angle/M.

    \b
    Examples:
      det replay logs/demo/repaired.mcap --target /angle/diffusion -o logs/demo/robot.mcap
      det replay logs/demo/robot.mcap --target /imu/angle -o logs/demo/robot-gt.mcap
      det replay repaired.mcap --target /angle/gp --controller pi -o pi.mcap
    """
    from dettools import replay as stage

    cfg = stage.ReplayConfig(**o)
    r = each(stage.run, logs, out, cfg, models=[cfg.policy], force=force, jobs=jobs, ray=ray)
    if r is not None:
        drop = "never dropped" if r["dropped_at"] is None else f"DROPPED at frame {r['dropped_at']}"
        click.echo(f"wrote {out}: {r['controller']} followed {r['target']} over {r['frames']} frames, RMSE {r['rmse_deg']:.2f} deg "
                   f"({r['first_second_rmse_deg']:.2f} in the first second), palm share {r['palm_share']:.2f}, block {drop}")


# the commands that make models and reports, in modules of their own
from dettools.cli_live import live  # noqa: E402
from dettools.cli_models import calibrate, train, train_policy  # noqa: E402
from dettools.cli_process import process  # noqa: E402
from dettools.cli_report import experiment, report  # noqa: E402

for _command in (process, live, train, train_policy, calibrate, report, experiment):
    main.add_command(_command)
