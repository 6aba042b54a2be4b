"""`det live`: record and run DET during the session (thin: it parses options and calls
dettools.live)."""

from __future__ import annotations

import click

from dettools import registry
from dettools.cli_util import Default, Progress, given, output_option

SIM = "dettools.record.sim:SimConfig"


@click.command()
@click.option("--source", default="sim", help="sim (paced at real time), camera:INDEX|camera:VIDEO_FILE, or log:FILE (a recorded log played at its own times).")
@click.option("--imu", default=None, help="A camera's IMU: serial:/dev/ttyUSB0[@BAUD], udp:PORT or csv:FILE (docs/imu-protocol.md).")
@click.option("--seconds", type=float, default=None, help="Stop after this long (sim: the session's length, default 10 s; otherwise: the source's end or Ctrl-C).")
@click.option("--lag", "lags", type=click.IntRange(1, 300), multiple=True,
              help="Also /live/angle/lagN: the angle of each frame from the frames up to N after it (fixed-lag smoothing; repeat for several).")
@click.option("--replay", is_flag=True, help="The Shadow Hand follows /live/angle in real time (/robot/live/*).")
@click.option("--frames", is_flag=True, help="Also /live/camera/repaired: each anomalous frame redrawn with the block at its live angle.")
@click.option("--serve", default="127.0.0.1:8765", show_default=True, metavar="[HOST:]PORT", help="The Foxglove WebSocket server's address.")
@click.option("--no-serve", is_flag=True, help="No live view.")
@click.option("--coverage", type=click.FloatRange(0, 1, min_open=True, max_open=True), default=0.9, show_default=True,
              help="Nominal coverage of the live angle's band inside the intervals.")
@click.option("--speed", type=click.Choice(registry.RECORD_SPEEDS), cls=Default, config=SIM, help="Sim: the operator's speed.")
@click.option("--seed", type=int, cls=Default, config=SIM, help="Sim: seeds the scene, the operator and the IMU noise.")
@click.option("--camera", type=click.Choice(["ideal", "realistic"]), cls=Default, config=SIM, help="Sim: the camera model.")
@click.option("--width", type=int, cls=Default, config=SIM, shown_only=True, help="Sim: frame width.")
@click.option("--height", type=int, cls=Default, config=SIM, shown_only=True, help="Sim: frame height.")
@output_option
def live(source, lags, serve, no_serve, out, force, **o):
    """Record a session and run DET on it while it is recorded: online FDD, the tracked angle
    and a causal fill inside each anomaly (/live/angle, with its band), the hand following it
    (--replay), all in the log and live in Foxglove (ws://127.0.0.1:8765).

    \b
    Examples:
      det live --source sim --seconds 60 --replay -o logs/live.mcap
      det live --source camera:0 --imu serial:/dev/ttyUSB0 --replay -o logs/live-cam.mcap
      det live --source log:logs/demo/occlusion.mcap --lag 15 --frames --no-serve -o logs/demo/live.mcap
      det live --source sim --speed L4 --serve 0.0.0.0:8765 -o logs/shared.mcap

    While recording, the log is OUT.part; after a crash, `det recover OUT.part -o OUT`.
    Afterwards `det process OUT` adds the offline topics and `det report` scores live beside them.
    """
    from dettools.live import OnlineConfig, run
    from dettools.record.sim import SimConfig

    seconds, imu = o.pop("seconds"), o.pop("imu")
    cfg = OnlineConfig(source=source, imu=imu, lags=tuple(lags), replay=o.pop("replay"), frames=o.pop("frames"), serve=None if no_serve else serve, coverage=o.pop("coverage"),
                       seconds=seconds if source != "sim" else None)
    sim_cfg = SimConfig(**given(o), seconds=seconds or 10.0) if source == "sim" else None
    with Progress("live (Ctrl-C stops)") as p:
        r = run(cfg, out, sim=sim_cfg, force=force, progress=lambda n: p(n, None))
    click.echo(f"wrote {out}: {r['frames']} frames, {r['processed']} through the live chain, {r['dropped']} dropped; "
               f"latency p50 {r['latency_p50_ms']:.1f} ms, p99 {r['latency_p99_ms']:.1f} ms; {len(r['intervals'])} intervals")
    if "repaired_drawn" in r:
        click.echo(f"repaired frames: {r['repaired_drawn']} drawn, ArUco read {r['repaired_read']} of them back; "
                   f"latency p50 {r['repaired_latency_p50_ms']:.1f} ms, p99 {r['repaired_latency_p99_ms']:.1f} ms")
    if "hand_rmse_deg" in r:
        click.echo(f"hand: RMSE {r['hand_rmse_deg']:.2f} deg against /live/angle")
