"""The `det` command: a thin click layer that parses options and calls the library.

Library errors (DetError) become one line on stderr and exit status 1, never a traceback.
Heavy imports (cv2, torch) happen inside the commands, so `det --help` stays fast.
"""

from __future__ import annotations

import os
import sys

import click

# FFmpeg inside OpenCV prints its own complaints ("moov atom not found") to stderr; we report a
# bad video ourselves in one line, so keep it quiet unless the user asks for its logs.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")

from dettools import __version__
from dettools.errors import DetError
from dettools.repair import DECODES  # a constant; the stage itself is imported by its command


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


# --- shared pieces ---------------------------------------------------------------------------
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


class _Progress:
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


def _output_option(f):
    f = click.option("--force", is_flag=True, help="Overwrite OUT if it exists.")(f)
    return click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False), help="The log to write (a new file).")(f)


def _batch_options(f):
    """LOGS... -o OUT: one log to a file, or many (paths or globs) into the folder OUT."""
    f = click.option("--ray", default=None, metavar="auto|ADDRESS", help="Run the logs as Ray tasks (pip install 'dettools[cluster]').")(f)
    f = click.option("--jobs", "-j", type=click.IntRange(1, 256), default=1, show_default=True, help="Logs processed in parallel (processes).")(f)
    f = click.option("--force", is_flag=True, help="Overwrite OUT if it exists (many logs: redo outputs that are current too).")(f)
    f = click.option("-o", "--output", "out", required=True, type=click.Path(), help="The log to write; with several logs, or a folder (ending in /), the folder to write them into.")(f)
    return click.argument("logs", nargs=-1, required=True, type=click.Path())(f)


def _batch(logs, out: str, force: bool, jobs: int, ray: str | None, task, params: dict, models=(), label: str = "logs") -> bool:
    """Many logs (or -o a folder): run `task` on each through dettools.batch and say what
    happened; returns False when there is one log to one file (the caller runs it)."""
    from pathlib import Path

    from dettools.batch import BatchConfig
    from dettools.batch import run as run_batch

    paths = _expand(logs)
    if len(paths) == 1 and not out.endswith("/") and not Path(out).is_dir() and ray is None:
        return False
    with _Progress(label) as p:
        res = run_batch(task, paths, Path(out), params, BatchConfig(jobs=jobs, ray=ray), models=[m for m in models if m], force=force, progress=p)
    for src, why in res["failed"]:
        click.echo(f"warning: {src} failed: {why}", err=True)
    click.echo(f"{res['out']}/: {res['done']} written, {res['skipped']} already current (skipped), {len(res['failed'])} failed")
    if res["failed"]:
        sys.exit(1)
    return True


def _log(logs) -> str:
    return _expand(logs)[0].as_posix()


def _refuse_existing(out: str, force: bool) -> None:
    """An existing output is kept unless --force (before any work is done)."""
    from pathlib import Path

    from dettools.errors import OutputError

    if Path(out).exists() and not force:
        raise OutputError(out, "already exists (use --force to overwrite)")


def _parse_time(value: str | None) -> int | None:
    """--start-time: ISO 8601 (2026-01-01T12:00:00Z) or Unix seconds -> Unix ns."""
    if value is None:
        return None
    from datetime import datetime

    from datetime import timezone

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


# --- record ----------------------------------------------------------------------------------
@main.command()
@click.option("--source", default="sim", show_default=True, help="'sim' (the built-in simulated session) or camera:INDEX|camera:VIDEO_FILE.")
@click.option("--imu", "imu", default=None, help="Live IMU: serial:/dev/ttyUSB0[@BAUD], udp:PORT or csv:FILE (docs/imu-protocol.md).")
@click.option("--seconds", type=float, default=None, help="Length. Sim: 5 s if not given. Camera: until Ctrl-C if not given.")
@click.option("--speed", type=click.Choice(["L1", "L2", "L3", "L4"]), default="L2", show_default=True, help="Sim: the paper's operator speeds (gamma 0.002, 0.01, 0.03; L4 random waypoints).")
@click.option("--gamma", type=float, default=None, help="Sim: sine frequency in cycles per frame (overrides --speed).")
@click.option("--amplitude", type=float, default=20.0, show_default=True, help="Sim: the paper's A, in degrees.")
@click.option("--fps", type=float, default=None, help="Frame rate (sim: 30; camera: request this rate).")
@click.option("--width", type=int, default=None, help="Frame width (sim: 720; camera: request this width).")
@click.option("--height", type=int, default=None, help="Frame height (sim: 720; camera: request this height).")
@click.option("--imu-rate", type=float, default=100.0, show_default=True, help="Sim: IMU rate in Hz.")
@click.option("--seed", type=int, default=0, show_default=True, help="Sim: seeds the scene, the operator and the IMU noise.")
@click.option("--jpeg-quality", type=click.IntRange(1, 100), default=90, show_default=True)
@click.option("--wander", type=float, default=0.0, show_default=True, help="Sim: the operator moves the block about the frame, this many pixels (std).")
@click.option("--light-drift", type=float, default=0.0, show_default=True, help="Sim: the room light changes by this fraction over the session.")
@click.option("--realtime", is_flag=True, help="Sim: pace the frames at the camera's rate, as a live camera would.")
@click.option("--flush-seconds", type=click.FloatRange(0, 3600, min_open=True), default=1.0, show_default=True,
              help="A crash loses at most this much: the log (OUT.part until finished) is put on disk this often.")
@_output_option
def record(source, imu, seconds, speed, gamma, amplitude, fps, width, height, imu_rate, seed, jpeg_quality, wander, light_drift, realtime, flush_seconds, out, force):
    """Record a session (camera frames + IMU angle) into a new MCAP log.

    \b
    Examples:
      det record --source sim --speed L4 --seed 3 -o logs/l4.mcap
      det record --source camera:0 --imu serial:/dev/ttyUSB0 --seconds 60 -o logs/live.mcap
      det record --source camera:clip.mp4 --imu udp:9870 -o logs/from_file.mcap
      det record --source sim --realtime --seconds 60 -o logs/paced.mcap

    While recording, the log is OUT.part; after a crash, `det recover OUT.part -o OUT`.
    """
    if source == "sim":
        from dettools.record.sim import SimConfig, record_sim

        if imu:
            raise click.BadParameter("the sim source simulates its own IMU; drop --imu", param_hint="--imu")
        def given(v, default):
            return default if v is None else v

        cfg = SimConfig(speed=speed, gamma=gamma, amplitude_deg=amplitude, seconds=given(seconds, 5.0), fps=given(fps, 30.0),
                        width=given(width, 720), height=given(height, 720), imu_rate_hz=imu_rate, jpeg_quality=jpeg_quality, seed=seed,
                        wander_px=wander, light_drift=light_drift)
        with _Progress("record sim") as p:
            r = record_sim(cfg, out, force=force, progress=p, realtime=realtime, flush_s=flush_seconds)
        click.echo(f"wrote {out}: {r['frames']} frames, {r['imu_samples']} IMU samples")
        return
    if not source.startswith("camera:"):
        raise click.BadParameter(f"{source!r}: expected 'sim' or camera:INDEX|camera:FILE", param_hint="--source")
    from dettools.record.live import LiveConfig, record_live

    if realtime:
        raise click.BadParameter("a camera is real time already; --realtime paces the sim source", param_hint="--realtime")
    cfg = LiveConfig(source=source, imu=imu, seconds=seconds, jpeg_quality=jpeg_quality, width=width, height=height, fps=fps, flush_s=flush_seconds)
    with _Progress("record (Ctrl-C stops)") as p:
        r = record_live(cfg, out, force=force, progress=lambda n: p(n, None))
    bad = f", {r['imu_bad_lines']} bad IMU lines skipped" if r.get("imu_bad_lines") else ""
    click.echo(f"wrote {out}: {r['frames']} frames, {r['imu_samples']} IMU samples{bad} (stopped by {r['stopped_by']})")


# --- import ----------------------------------------------------------------------------------
@main.command("import")
@click.argument("video", type=click.Path())
@click.option("--imu", type=click.Path(dir_okay=False), default=None, help="IMU CSV with header timestamp_s,angle_deg.")
@click.option("--imu-offset", type=float, default=0.0, show_default=True, help="Seconds added to the CSV's timestamps to put them on the video's clock (video t=0 at its first frame).")
@click.option("--fps", type=float, default=None, help="Frame rate (required for a folder of images; overrides a video's).")
@click.option("--start-time", default=None, help="Log time of the first frame: ISO 8601 or Unix seconds (default 2026-01-01T00:00:00Z).")
@click.option("--background", type=click.Path(dir_okay=False), default=None, help="Image of the empty scene, attached for the out-of-frame anomaly.")
@click.option("--jpeg-quality", type=click.IntRange(1, 100), default=90, show_default=True)
@_output_option
def import_(video, imu, imu_offset, fps, start_time, background, jpeg_quality, out, force):
    """Import an existing recording: a video (or a folder of images) and an IMU CSV.

    \b
    Examples:
      det import session.mp4 --imu imu.csv --imu-offset -0.25 -o logs/session.mcap
      det import frames/ --fps 30 --imu imu.csv -o logs/frames.mcap
    """
    from pathlib import Path

    from dettools.record.importer import ImportConfig, import_recording
    from dettools.record.sim import SESSION_EPOCH_NS

    t0 = _parse_time(start_time)
    cfg = ImportConfig(video=Path(video), imu=Path(imu) if imu else None, imu_offset_s=imu_offset, fps=fps,
                       start_ns=SESSION_EPOCH_NS if t0 is None else t0, jpeg_quality=jpeg_quality,
                       background=Path(background) if background else None)
    with _Progress("import") as p:
        r = import_recording(cfg, out, force=force, progress=p)
    click.echo(f"wrote {out}: {r['frames']} frames at {r['fps']:g} FPS, {r['imu_samples']} IMU samples")


# --- info ------------------------------------------------------------------------------------
@main.command()
@click.argument("log", type=click.Path())
@click.option("--json", "as_json", is_flag=True, help="Print JSON (for scripts).")
def info(log, as_json):
    """Describe a log: duration, channels (counts, rates, schemas), session, passes, intervals.

    \b
    Examples:
      det info logs/demo/occlusion.mcap
      det info logs/demo/occlusion.mcap --json | jq '.intervals'
    """
    from dettools.info import info as describe
    from dettools.info import render

    d = describe(log)
    if as_json:
        import json

        click.echo(json.dumps(d, indent=2))
    else:
        from rich.console import Console

        render(d, Console())


# --- recover ---------------------------------------------------------------------------------
@main.command()
@click.argument("broken", type=click.Path())
@_output_option
def recover(broken, out, force):
    """Salvage every complete message of a damaged or unfinished log (a recording that was
    killed: OUT.part) into a new, whole log, and say what was lost.

    \b
    Examples:
      det recover logs/session.mcap.part -o logs/session.mcap
      det recover damaged.mcap -o salvaged.mcap
    """
    from dettools.log.recover import recover as run

    with _Progress("recover") as p:
        r = run(broken, out, force=force, progress=p)
    span = ""
    lost = []
    if r["cut"]:
        lost.append(f"the tail ({r['cut']})")
    if r["chunks"]:
        lost.append(f"{r['chunks']} damaged chunks")
    if r["records"]:
        lost.append(f"{r['records']} damaged records")
    if r["orphan_messages"]:
        lost.append(f"{r['orphan_messages']} messages whose channel was lost")
    if r["last_log_time_ns"] is not None:
        from dettools.info import _iso

        span = f", up to log time {_iso(r['last_log_time_ns'])}"
    click.echo(f"wrote {out}: {r['messages']} messages on {len(r['topics'])} topics{span} "
               f"({', '.join(f'{t} {n}' for t, n in sorted(r['topics'].items()))})")
    if not r["complete"] and not r["cut"]:
        lost.append("whatever followed the last complete chunk (the file ends without a summary: an unfinished recording)")
    click.echo("lost: " + ("; ".join(lost) if lost else "nothing (the file was whole)"))


# --- inject ----------------------------------------------------------------------------------
@main.command()
@click.argument("log", type=click.Path())
@click.option("--kind", required=True, type=click.Choice(["occlusion", "lighting", "noise", "out-of-frame"]))
@click.option("--interval", type=IntervalType(), default=None, help="Frames S:E, S the first anomalous frame, E the first valid one after. Default 60:90 (the paper's 1 s).")
@click.option("--duration", type=click.Choice(["0.5", "1", "1.5"]), default=None, help="The paper's intervals: 0.5 -> 68:83, 1 -> 60:90, 1.5 -> 52:97.")
@click.option("--strength", type=float, default=None, help="Occlusion opacity (1); lighting brightness factor (0.05); noise final density (0.5); out-of-frame distance (1 = fully out).")
@click.option("--seed", type=int, default=0, show_default=True, help="Shape, colour and direction of the anomaly.")
@click.option("--jpeg-quality", type=click.IntRange(1, 100), default=None, help="Quality of the re-encoded frames (default: the session's).")
@_output_option
def inject(log, kind, interval, duration, strength, seed, jpeg_quality, out, force):
    """Inject one of the DET paper's four anomalies into a new log.

    The interval goes to /truth/anomaly (ground truth for scoring detection); the clean frames
    are kept on /truth/camera/image.

    \b
    Examples:
      det inject logs/demo/session.mcap --kind occlusion -o logs/demo/occlusion.mcap
      det inject in.mcap --kind noise --duration 1.5 -o noisy.mcap
      det inject in.mcap --kind lighting --interval 10:40 --strength 0.1 -o dark.mcap
    """
    from dettools.inject import PAPER_INTERVALS, InjectConfig
    from dettools.inject import inject as run

    if interval and duration:
        raise click.BadParameter("give --interval or --duration, not both", param_hint="--duration")
    s, e = interval or PAPER_INTERVALS[float(duration or 1.0)]
    cfg = InjectConfig(kind=kind, start_frame=s, end_frame=e, strength=strength, seed=seed, jpeg_quality=jpeg_quality)
    with _Progress(f"inject {kind}") as p:
        iv = run(log, cfg, out, force=force, progress=p)
    click.echo(f"wrote {out}: {kind} on frames {iv.start_frame}:{iv.end_frame}")


# --- detect ----------------------------------------------------------------------------------
@main.command()
@click.option("--preset", type=click.Choice(["default", "paper"]), default="default", show_default=True, help="'paper': B=50, T=100, P=1000, k=3, first-frame baseline, grey levels (Algorithm 1 as written).")
@click.option("--border", "-B", type=int, default=None, help="B: edge mask width, pixels of a 720-pixel frame [default 50].")
@click.option("--threshold", "-T", type=int, default=None, help="T: grey-level difference that counts [default 10; paper 100].")
@click.option("--pixels", "-P", type=int, default=None, help="P: differing mask pixels that make an anomaly, at 720x720 [default 1000].")
@click.option("-k", "k", type=int, default=None, help="k: consecutive frames without the marker [default 3].")
@click.option("--tolerance", type=float, default=None, help="Shift (pixels at 720) that explains a change away [default 8; paper 0].")
@click.option("--image-topic", default="/camera/image", show_default=True)
@click.option("--dictionary", default=None, help="ArUco dictionary, e.g. DICT_4X4_50 (default: autodetect).")
@click.option("--marker-id", type=int, default=None, help="Marker id (default: the one seen most often).")
@_batch_options
def detect(logs, preset, border, threshold, pixels, k, tolerance, image_topic, dictionary, marker_id, out, force, jobs, ray):
    """Frame-Difference Detection (the DET paper's Algorithm 1): write the anomalous intervals,
    the per-frame score and image annotations.

    \b
    Examples:
      det detect logs/demo/occlusion.mcap -o logs/demo/fdd.mcap
      det detect in.mcap --preset paper -o fdd_paper.mcap
      det detect in.mcap -T 20 -P 1500 -o fdd.mcap
      det detect 'logs/week12/*.mcap' -o logs/week12-fdd/ --jobs 2
    """
    from dettools.detect import detect as run
    from dettools.detect import with_options

    overrides = dict(border=border, threshold=threshold, pixels=pixels, k=k, tolerance_px=tolerance, dictionary=dictionary, marker_id=marker_id)
    cfg = with_options(preset, **overrides)  # checked here, before any log is read
    if _batch(logs, out, force, jobs, ray, _detect_task, {"preset": preset, "overrides": overrides, "image_topic": image_topic}, label="detect"):
        return
    log = _log(logs)
    with _Progress("detect") as p:
        found = run(log, cfg, out, force=force, image_topic=image_topic, progress=p)
    click.echo(f"wrote {out}: " + (", ".join(f"{iv.start_frame}:{iv.end_frame} {iv.kind}" for iv in found) or "no anomaly"))


# --- track -----------------------------------------------------------------------------------
@main.command()
@click.option("--image-topic", default="/camera/image", show_default=True, help="Camera topic to read: /camera/image writes /angle/camera, /camera/repaired/M writes /angle/M.")
@click.option("--dictionary", default=None, help="ArUco dictionary, e.g. DICT_4X4_50 (default: autodetect).")
@click.option("--marker-id", type=int, default=None, help="Marker id (default: the one seen most often).")
@_batch_options
def track(logs, image_topic, dictionary, marker_id, out, force, jobs, ray):
    """Track the marker angle with ArUco, aligned (sign, offset) to the IMU on valid frames.

    \b
    Examples:
      det track logs/demo/fdd.mcap -o logs/demo/tracked.mcap
      det track repaired.mcap --image-topic /camera/repaired/diffusion -o tracked.mcap
      det track 'logs/week12-fdd/*.mcap' -o logs/week12-tracked/ --jobs 2
    """
    from dettools.track import TrackConfig
    from dettools.track import track as run

    TrackConfig(dictionary=dictionary, marker_id=marker_id)
    if _batch(logs, out, force, jobs, ray, _track_task, {"image_topic": image_topic, "dictionary": dictionary, "marker_id": marker_id}, label="track"):
        return
    log = _log(logs)
    with _Progress("track") as p:
        r = run(log, TrackConfig(dictionary=dictionary, marker_id=marker_id), out, force=force, image_topic=image_topic, progress=p)
    res = f", residual {r['residual_deg']:.2f} deg on {r['fit_frames']} frames" if r["aligned"] else " (not aligned: no IMU, or fewer than 3 valid frames beside it)"
    click.echo(f"wrote {out}: {r['topic']} on {r['found']}/{r['frames']} frames, sign {r['sign']:+d}, offset {r['offset_deg']:.2f} deg{res}")


# --- repair ----------------------------------------------------------------------------------
ANGLE_METHODS = ["linear", "spline", "fft", "fft-iterative", "smoothing-spline", "kalman", "gp"]
LEARNED_METHODS = ["diffusion", "regress", "csdi"]


@main.command()
@click.option("--method", "methods", multiple=True, required=True, type=click.Choice(ANGLE_METHODS + LEARNED_METHODS),
              help="Repeat for several. Each writes /angle/<method>; diffusion and regress also write /camera/repaired/<method>.")
@click.option("--model", type=click.Path(dir_okay=False), default=None, help="diffusion or regress: a model from `det train` (default: the shipped sim model).")
@click.option("--csdi-model", type=click.Path(dir_okay=False), default=None, help="csdi: a model from `det train --mode csdi` (default: the shipped one).")
@click.option("--samples", type=click.IntRange(1, 64), default=None,
              help="diffusion and csdi: draws per gap; with 2 or more the angle is their median with a 5-95% band. Default: 1 for diffusion (its draws barely differ, docs/repair.md), 8 for csdi.")
@click.option("--seed", type=int, default=0, show_default=True, help="Diffusion: seeds the sampling noise (same seed, same output).")
@click.option("--steps", type=click.IntRange(1, 1000), default=10, show_default=True, help="Diffusion: denoising steps (of the 100 of a full chain).")
@click.option("--prior", type=click.Choice(["blend"] + ANGLE_METHODS), default=None,
              help="diffusion and regress: what the gap's latents are conditioned on: the valid crops turned to this baseline's angle, or 'blend' (the paper's form: the gap's end latents blended). Default: what the model was trained with.")
@click.option("--strength", type=click.FloatRange(0.0, 1.0, min_open=True), default=1.0, show_default=True,
              help="Diffusion: where the chain starts, 1 = pure noise, less = the noised prior (SDEdit).")
@click.option("--decode", type=click.Choice(DECODES), default=DECODES[0], show_default=True,
              help="diffusion and regress with a warp prior: residual = the prior's pixels plus what the model changed, D(z) - D(E(prior)); direct = D(z) alone.")
@_batch_options
def repair(logs, methods, model, csdi_model, samples, seed, steps, prior, strength, decode, out, force, jobs, ray):
    """Fill the detected anomalous intervals: the angle baselines, and the learned frame repair.

    \b
    Examples:
      det repair logs/demo/tracked.mcap --method spline -o logs/demo/spline.mcap
      det repair tracked.mcap --method spline --method fft --method gp -o repaired.mcap
      det repair tracked.mcap --method diffusion --method csdi --samples 8 --steps 20 -o learned.mcap
      det repair tracked.mcap --method diffusion --prior blend --strength 1 -o paper-form.mcap
      det repair 'logs/week12-tracked/*.mcap' --method gp --method diffusion -o logs/week12-repaired/ --jobs 2
    """
    from dettools.repair import repair

    params = {"methods": list(methods), "model": model, "csdi_model": csdi_model, "samples": samples, "seed": seed, "steps": steps,
              "prior": prior, "strength": strength, "decode": decode}
    if _batch(logs, out, force, jobs, ray, _repair_task, params, models=[model, csdi_model], label="repair"):
        return
    log = _log(logs)
    with _Progress("repair") as p:
        results = repair(log, list(methods), out, force=force, model=model, csdi_model=csdi_model, samples=samples, seed=seed, steps=steps,
                         prior=prior, strength=strength, decode=decode, progress=p)
    for r in results:
        if "filled" in r:
            click.echo(f"{r['method']}: filled {r['filled']} frames from {r['valid']} valid ones -> {r['topic']}")
        else:
            click.echo(f"{r['method']}: repaired {r['frames_repaired']} frames in {r['intervals']} intervals, marker read on {r['marker_read']} ({r['samples']} samples)")
    click.echo(f"wrote {out}")


# --- train -----------------------------------------------------------------------------------
@main.command()
@click.option("--logs", "pattern", required=True, help="Clean logs to train on: a glob (quote it), e.g. 'logs/train/*.mcap'.")
@click.option("--mode", type=click.Choice(["diffusion", "regress", "csdi"]), default="diffusion", show_default=True,
              help="regress: the same network as a deterministic regressor; csdi: the 1-D imputer on the angle series (the two learned references).")
@click.option("--init", type=click.Path(dir_okay=False), default=None, help="Reuse the autoencoder of this model (skips phase 1).")
@click.option("--keep-denoiser", is_flag=True, help="With --init: start the denoiser from its weights too (fine-tune) instead of afresh.")
@click.option("--prior", type=click.Choice(["blend"] + ANGLE_METHODS), default="gp", show_default=True,
              help="What the denoiser is conditioned on: the valid crops turned to this baseline's angle (3 in 4 batches), or 'blend' only (the paper's form).")
@click.option("--prior-pool", type=click.IntRange(1), default=96, show_default=True,
              help="Windows per gap length whose warp prior is fitted before training (a GP fit each: fewer is faster).")
@click.option("--ae-steps", type=click.IntRange(0), default=1500, show_default=True)
@click.option("--minutes", type=click.FloatRange(0, min_open=True), default=None,
              help="A wall-clock budget for the whole run: the autoencoder stops at 45% of it, the denoiser at 100% (or at their step counts, if sooner).")
@click.option("--steps", type=click.IntRange(0), default=1500, show_default=True, help="Denoiser steps (csdi: its training steps).")
@click.option("--decoder-steps", type=click.IntRange(0), default=0, show_default=True,
              help="Then D alone on E's frozen latents (a sharper decoder; the denoiser stays valid), e.g. with --init M --keep-denoiser --steps 0.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False), help="The model to write (.safetensors).")
@click.option("--force", is_flag=True, help="Overwrite OUT if it exists.")
def train(pattern, mode, init, keep_denoiser, prior, prior_pool, ae_steps, minutes, steps, decoder_steps, seed, out, force):
    """Train the learned repair on clean logs (self-supervised: gaps cut at random, no IMU).

    Resumable: a checkpoint OUT.ckpt is kept while training; the same command resumes it.
    The logs are read as a stream into a crop store on disk, OUT.crops/ (about 86 kB a frame,
    removed at the end), so the training set may be larger than memory.

    \b
    Example:
      det train --logs 'logs/train/*.mcap' -o models/mine.safetensors
      det train --logs 'logs/train/*.mcap' --minutes 30 --ae-steps 5000 --steps 5000 -o models/mine.safetensors
      det train --logs 'logs/train/*.mcap' --mode regress --init models/mine.safetensors -o models/mine-regress.safetensors
    """
    import glob
    import shlex
    from pathlib import Path

    from dettools.errors import InputError
    from dettools.repair.train import TrainConfig
    from dettools.repair.train import train as run

    _refuse_existing(out, force)

    paths = sorted(Path(p) for p in glob.glob(pattern))
    if not paths:
        raise InputError(pattern, "matches no file")
    command = "det train " + " ".join(shlex.quote(a) for a in sys.argv[2:] if a != "--force")
    bars: dict = {}

    def progress(phase, done, total, loss):
        if phase not in bars:
            for b in bars.values():
                b.__exit__()
            bars[phase] = _Progress(phase)
        bars[phase](done, total)

    try:
        if mode == "csdi":
            from dettools.repair.csdi import train_csdi

            train_csdi(paths, Path(out), steps=steps, seed=seed, command=command, progress=progress)
            click.echo(f"wrote {out}")
            return
        if keep_denoiser and not init:
            raise InputError(out, "--keep-denoiser needs --init")
        cfg = TrainConfig(mode=mode, ae_steps=ae_steps, steps=steps, seed=seed, prior=prior, prior_pool=prior_pool, minutes=minutes, decoder_steps=decoder_steps)
        meta = run(paths, Path(out), cfg, init=Path(init) if init else None, keep_denoiser=keep_denoiser, command=command, progress=progress)
    finally:
        for b in bars.values():
            b.__exit__()
    dec = f", {meta['decoder_seconds']} s decoder" if meta.get("decoder_steps") else ""
    click.echo(f"wrote {out} ({meta.get('ae_seconds', 0)} s autoencoder, {meta.get('denoiser_seconds', 0)} s {mode}, "
               f"{meta.get('denoiser_steps', 0)} steps{dec}; {meta['total_seconds']} s in all)")


# --- replay ----------------------------------------------------------------------------------
@main.command()
@click.option("--target", default="/imu/angle", show_default=True,
              help="The angle topic the hand follows: /imu/angle (GT-Robot) or /angle/<method> (Robot).")
@click.option("--controller", type=click.Choice(["policy", "hold", "feed-forward", "pi"]), default="policy", show_default=True,
              help="policy: the PPO-trained network; the others are the classical baselines.")
@click.option("--policy", type=click.Path(dir_okay=False), default=None, help="A policy from `det train-policy` (default: the shipped one).")
@click.option("--in-hand", is_flag=True, help="Ablation: the wrist held still, the fingers alone turn the block.")
@_batch_options
def replay(logs, target, controller, policy, in_hand, out, force, jobs, ray):
    """Replay an angle stream on a simulated Shadow Hand turning a block (MuJoCo).

    Writes /robot/<name>/angle, /robot/<name>/state and /robot/<name>/tf, where <name> is imu
    for /imu/angle and M for /angle/M.

    \b
    Examples:
      det replay logs/demo/repaired.mcap --target /angle/diffusion -o logs/demo/robot.mcap
      det replay logs/demo/robot.mcap --target /imu/angle -o logs/demo/robot-gt.mcap
      det replay repaired.mcap --target /angle/gp --controller pi -o pi.mcap
    """
    from dettools.replay import ReplayConfig
    from dettools.replay import replay as run

    cfg = ReplayConfig(target=target, controller=controller, policy=policy, in_hand=in_hand)
    if _batch(logs, out, force, jobs, ray, _replay_task, {"target": target, "controller": controller, "policy": policy, "in_hand": in_hand},
              models=[policy], label="replay"):
        return
    log = _log(logs)
    with _Progress("replay") as p:
        r = run(log, cfg, out, force=force, progress=p)
    drop = "never dropped" if r["dropped_at"] is None else f"DROPPED at frame {r['dropped_at']}"
    click.echo(f"wrote {out}: {r['controller']} followed {r['target']} over {r['frames']} frames, RMSE {r['rmse_deg']:.2f} deg, "
               f"palm share {r['palm_share']:.2f}, block {drop}")


@main.command("train-policy")
@click.option("--timesteps", type=click.IntRange(1), default=300_000, show_default=True, help="Environment steps of PPO (one step = one 1/30 s control step).")
@click.option("--envs", type=click.IntRange(1, 64), default=2, show_default=True, help="Simulations in parallel (processes).")
@click.option("--in-hand", is_flag=True, help="Train the fingers-only ablation (wrist held).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False), help="The policy to write (.safetensors).")
@click.option("--force", is_flag=True, help="Overwrite OUT if it exists.")
def train_policy(timesteps, envs, in_hand, seed, out, force):
    """Train the replay's policy with PPO (stable-baselines3) on random targets in simulation.

    \b
    Example:
      det train-policy --timesteps 300000 -o models/my-policy.safetensors
      det replay log.mcap --policy models/my-policy.safetensors -o robot.mcap
    """
    import shlex
    from pathlib import Path

    from dettools.replay.policy import PolicyConfig, train_policy as run

    _refuse_existing(out, force)
    command = "det train-policy " + " ".join(shlex.quote(a) for a in sys.argv[2:] if a != "--force")
    with _Progress("PPO") as p:
        meta = run(Path(out), PolicyConfig(in_hand=in_hand), timesteps, seed=seed, envs=envs, command=command, progress=p)
    click.echo(f"wrote {out} ({meta['timesteps']} steps in {meta['seconds']} s)")


# --- report ----------------------------------------------------------------------------------
def _expand(patterns) -> list:
    """Paths and globs -> sorted unique paths (a pattern matching nothing is kept, so the pass names it)."""
    import glob
    from pathlib import Path

    return sorted({Path(p) for pat in patterns for p in (glob.glob(pat) or [pat])})


def _command() -> str:
    import shlex

    return "det " + " ".join(shlex.quote(a) for a in sys.argv[1:])


@main.command()
@click.argument("logs", nargs=-1, required=True, type=click.Path())
@click.option("-o", "--output", "out", type=click.Path(file_okay=False), default=None, help="Folder for report.md, metrics.csv, detection.csv and metrics.json.")
@click.option("--jobs", "-j", type=click.IntRange(1, 64), default=1, show_default=True, help="Logs scored in parallel (processes).")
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

    from dettools.report import report as run

    paths = _expand(logs)
    if out and (Path(out) / "metrics.json").exists():
        _refuse_existing(str(Path(out) / "metrics.json"), force)
    with _Progress("score") as p:
        res = run(paths, None, None, command=_command(), progress=p if len(paths) > 1 else None, jobs=jobs, ray=ray)
    for skipped in res["skipped"]:
        click.echo(f"warning: {skipped}", err=True)
    if not res["rows"] and not res["detection"]:
        raise DetError("nothing to score: no log has /truth/anomaly with /imu/angle, or /fdd/intervals")
    from dettools.report import print_tables, write

    print_tables(res, Console())
    if out:
        write(res, Path(out))
        click.echo(f"wrote {out}/report.md, metrics.csv, metrics.json")


# --- experiment ------------------------------------------------------------------------------
@main.command()
@click.argument("name", type=click.Choice(["anomaly-types", "speeds", "durations", "all"]))
@click.option("--logs", "logs", multiple=True, help="Clean recordings to use (a folder, files or globs; repeatable). Default: sim sessions.")
@click.option("--per-cell", type=click.IntRange(1, 100), default=5, show_default=True, help="Sim sessions per cell (the paper's five).")
@click.option("--seed", type=int, default=40000, show_default=True, help="Seed of the first sim session (the training logs use 10000-10023).")
@click.option("--samples", type=click.IntRange(1, 64), default=8, show_default=True, help="Diffusion and csdi draws per gap.")
@click.option("--model", type=click.Path(dir_okay=False), default=None, help="A diffusion model from `det train` (default: the shipped one).")
@click.option("--policy", type=click.Path(dir_okay=False), default=None, help="A replay policy from `det train-policy` (default: the shipped one).")
@click.option("--jobs", "-j", type=click.IntRange(1, 64), default=1, show_default=True, help="Logs processed in parallel (processes).")
@click.option("--ray", default=None, metavar="auto|ADDRESS", help="Run the logs as Ray tasks (pip install 'dettools[cluster]').")
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@click.option("--resume", is_flag=True, help="Keep the finished logs of an interrupted run in OUT (same parameters) and make the rest.")
@click.option("-o", "--output", "out", required=True, type=click.Path(file_okay=False), help="Folder for the report, figures and logs.")
def experiment(name, logs, per_cell, seed, samples, model, policy, jobs, ray, force, resume, out):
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

    from dettools.experiment import EXPERIMENTS, ExperimentConfig
    from dettools.experiment import run as run_experiments

    sources = []
    for pat in logs:
        sources += sorted(Path(pat).glob("*.mcap")) if Path(pat).is_dir() else _expand([pat])
    if logs and not sources:
        raise DetError(f"{', '.join(logs)}: no .mcap logs there")
    names = tuple(EXPERIMENTS) if name == "all" else (name,)
    cfg = ExperimentConfig(names=names, per_cell=per_cell, seed=seed, samples=samples, model=model, policy=policy, jobs=jobs,
                           logs=tuple(str(p) for p in sources), ray=ray)
    with _Progress(f"experiment {name} (logs)") as p:
        res = run_experiments(cfg, Path(out), force=force, resume=resume, progress=p, command=_command())
    for log, why in res["failed"]:
        click.echo(f"warning: {log} failed: {why}", err=True)
    for n, folder in res["reports"].items():
        click.echo(f"{n}: wrote {folder}/report.md (+ metrics.csv, metrics.json, fig-methods.png, fig-robot.png)")
    if res["failed"]:
        sys.exit(1)


# --- batch tasks: top level, so that processes and Ray can ship them -----------------------------
def _detect_task(src, dest, preset, overrides, image_topic):
    from dettools.detect import detect, with_options

    detect(src, with_options(preset, **overrides), dest, force=True, image_topic=image_topic)


def _track_task(src, dest, image_topic, dictionary, marker_id):
    from dettools.track import TrackConfig, track

    track(src, TrackConfig(dictionary=dictionary, marker_id=marker_id), dest, force=True, image_topic=image_topic)


def _repair_task(src, dest, methods, model, csdi_model, samples, seed, steps, prior, strength, decode):
    from dettools.repair import repair

    repair(src, methods, dest, force=True, model=model, csdi_model=csdi_model, samples=samples, seed=seed, steps=steps, prior=prior, strength=strength,
           decode=decode)


def _replay_task(src, dest, target, controller, policy, in_hand):
    from dettools.replay import ReplayConfig, replay

    replay(src, ReplayConfig(target=target, controller=controller, policy=policy, in_hand=in_hand), dest, force=True)
