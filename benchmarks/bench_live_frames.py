"""det live --frames: the repaired frames' rate, latency and whether ArUco reads them, in real
time: results/live-frames.md and results/live-frames.png.

A fresh --seconds simulated session at 720 x 720 (seed 61000, none of the calibration's or
bench_live's seeds) with a 1 s anomaly every 10 s, cycling through the paper's four kinds and the
frozen stream, played live (`det live --source log:FILE --frames --replay --serve`, paced at its
own times) with a Foxglove viewer in a process of its own reading every message. Read off the
log: /live/camera/repaired's rate against the camera's, its latency (publish_time - log_time) on
the redrawn frames and on all, ArUco's reads of the redrawn frames and their angle against
/live/angle (in the IMU's convention), and the same angle against the IMU beside the occluded
frames' own reading. Beside it, what the learned frame models would cost per frame, one frame
filled from Clip_A alone (the shipped regress model's one prediction; one diffusion draw at the
default steps), against the frame period: why the live frames are the warp and not the
denoiser's output on these cores.

    .venv/bin/python benchmarks/bench_live_frames.py                  # 90 s (about 4 min)
    .venv/bin/python benchmarks/bench_live_frames.py --seconds 30     # a shorter session
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import publish  # noqa: E402
from bench_live import rmse, with_viewer  # noqa: E402

SEED = 61000
KINDS = ("occlusion", "lighting", "noise", "out-of-frame", "frozen")


def session(seconds: float, tmp: Path) -> tuple[Path, list]:
    """The played log: a sim session with a 1 s anomaly every 10 s from 5 s on; (its path, [(kind, S, E)])."""
    from dettools import inject
    from dettools.record.sim import SimConfig, record_sim

    src = tmp / "raw.mcap"
    record_sim(SimConfig(speed="L2", seed=SEED, seconds=seconds), src, force=True)
    spans = [(KINDS[k % len(KINDS)], 150 + 300 * k, 180 + 300 * k) for k in range(int((seconds * 30 - 180) // 300) + 1)]
    for k, (kind, s, e) in enumerate(spans):
        out = tmp / f"inj{k}.mcap"
        inject.run(src, out, inject.InjectConfig(kind=kind, start_frame=s, end_frame=e, seed=SEED + k), force=True)
        src = out
    return src, spans


def live(src: Path, out: Path) -> dict:
    """src played live with --frames --replay and a viewer reading every message: the summary."""
    from dettools.live import OnlineConfig, run

    return with_viewer(lambda serve: run(OnlineConfig(source=f"log:{src}", frames=True, replay=True, serve=serve), out))


def read(out: Path, spans: list) -> dict:
    """What the live log shows: per frame of /live/camera/repaired its latency (ms), whether it
    was redrawn, ArUco's angle on it (IMU convention, NaN where not read); the live angle and the
    IMU there."""
    import cv2

    from dettools import topics, vision
    from dettools.log import messages
    from dettools.log.reader import LogReader

    with LogReader(out) as r:
        cam = {m.sequence: m.data for _, _, m in r.messages([topics.CAMERA_IMAGE])}
        ft = r.frame_times()
        ti, ai = r.angles(topics.IMU_ANGLE)
        live = {a.frame: a.angle_deg for a in (messages.decode_angle(m.data) for _, _, m in r.messages([topics.LIVE_ANGLE]))}
        flagged = {s["frame"] for s in (json.loads(m.data) for _, _, m in r.messages([topics.LIVE_FDD_SCORE])) if s["anomalous"]}
        name, marker_id = vision.autodetect([cv2.cvtColor(messages.decode_image(cam[0]), cv2.COLOR_BGR2GRAY)])
        det = vision.make_detector(name)
        rows = []
        for _, _, m in r.messages([topics.LIVE_REPAIRED_IMAGE]):
            i, drawn = m.sequence, m.sequence in flagged
            got = vision.detect(det, cv2.cvtColor(messages.decode_image(m.data), cv2.COLOR_BGR2GRAY), marker_id) if drawn else None
            rows.append((i, (m.publish_time - m.log_time) / 1e6, drawn, np.nan if got is None else got.angle_deg))
    imu = np.interp(ft, ti, ai)
    return {"rows": rows, "live": live, "imu": imu, "n": len(cam), "frame_times": ft}


def model_cost(repeats: int = 5) -> dict:
    """ms per frame of the shipped frame models filling one frame from Clip_A alone (K crops): the
    regress model's one prediction, one diffusion draw at the default steps."""
    import torch

    from dettools.models import shipped
    from dettools.repair.config import RepairConfig
    from dettools.repair.frames.diffusion.checkpoint import load
    from dettools.repair.frames.diffusion.pipeline import Sampling, fill

    out = {}
    for method in ("regress", "diffusion"):
        model = load(shipped(f"sim-{method}"))[0].to_channels_last()
        R, K = model.cfg.resolution, model.cfg.context
        clip = [np.full((R, R, 3), 128, np.uint8)] * K
        steps = RepairConfig().steps
        sampling = Sampling(samples=1, steps=steps, prior="blend", residual=False)
        fill(model, clip, [], 1, sampling, torch.Generator().manual_seed(0))  # warm
        t = time.perf_counter()
        for _ in range(repeats):
            fill(model, clip, [], 1, sampling, torch.Generator().manual_seed(0))
        out[method] = {"ms": 1000 * (time.perf_counter() - t) / repeats, "steps": 1 if method == "regress" else steps, "threads": torch.get_num_threads()}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=90.0, help="the played session's length (a 1 s anomaly every 10 s)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("bench live frames: recording and injecting", file=sys.stderr, flush=True)
        src, spans = session(args.seconds, tmp)
        print(f"bench live frames: playing {args.seconds:g} s live", file=sys.stderr, flush=True)
        res = live(src, tmp / "live.mcap")
        got = read(tmp / "live.mcap", spans)
    cost = model_cost()
    rows, imu, live_a = got["rows"], got["imu"], got["live"]
    fps = 1e9 * (len(rows) - 1) / (got["frame_times"][rows[-1][0]] - got["frame_times"][rows[0][0]])
    drawn = [r for r in rows if r[2]]
    lat_all = np.array([r[1] for r in rows if r[0] >= 60])  # the first two seconds wait for the alignment (bench_live)
    lat_drawn = np.array([r[1] for r in drawn if r[0] >= 60])
    read_ok = [r for r in drawn if np.isfinite(r[3])]
    sign, offset = res["alignment"]["sign"], res["alignment"]["offset_deg"]
    back = [sign * r[3] + offset - live_a[r[0]] for r in read_ok]
    vs_imu = [sign * r[3] + offset - imu[r[0]] for r in read_ok]
    period = 1000 / 30
    table = [["/live/camera/repaired, all frames", f"{len(rows)} of {got['n']}", f"{fps:.2f} FPS", f"{np.percentile(lat_all, 50):.1f}",
              f"{np.percentile(lat_all, 99):.1f}", "", ""],
             ["redrawn (online FDD anomalous)", f"{len(drawn)}", "", f"{np.percentile(lat_drawn, 50):.1f}", f"{np.percentile(lat_drawn, 99):.1f}",
              f"{len(read_ok)} ({100 * len(read_ok) / max(1, len(drawn)):.1f}%)", f"{rmse(back):.2f} / {rmse(vs_imu):.2f}"]]
    for kind in KINDS:  # the redrawn frames of each kind's intervals, and the second after them (the chain catching up)
        near = [r for r in rows if any(k == kind and s <= r[0] < e + 30 for k, s, e in spans)]
        ok = [r for r in near if r[2] and np.isfinite(r[3])]
        if near:
            lat = np.array([r[1] for r in near])
            table.append([f"{kind}: its frames and the second after", f"{sum(r[2] for r in near)} redrawn", "", f"{np.percentile(lat, 50):.1f}",
                          f"{np.percentile(lat, 99):.1f}", f"{len(ok)}", f"{rmse([sign * r[3] + offset - imu[r[0]] for r in ok]):.2f} against the IMU"])
    header = ["frames", "count", "rate", "latency p50 ms", "latency p99 ms", "ArUco reads", "read angle RMSE deg: against /live/angle / against the IMU"]
    kinds = ", ".join(f"{k} at {s}:{e}" for k, s, e in spans)
    found = sum(any(min(iv.end_frame, e) - max(iv.start_frame, s) > 0.5 * (max(iv.end_frame, e) - min(iv.start_frame, s)) for iv in res["intervals"])
                for _, s, e in spans)
    notes = [f"A {args.seconds:g} s 720 x 720 L2 sim session (seed {SEED}), 1 s anomalies: {kinds}; played live with "
             f"`det live --source log:FILE --frames --replay --serve` and one Foxglove viewer reading every message ({res['viewer_messages']} messages); "
             f"{res['frames']} frames, {res['processed']} processed, {res['dropped']} dropped; online FDD found {found} of the {len(spans)} "
             f"anomalies (IoU >= 0.5) and closed {len(res['intervals'])} intervals; a frame period is {period:.1f} ms. "
             "The latencies leave out the first two seconds (the frames that wait for the alignment, as bench_live).",
             "The learned frame models on this machine, one frame filled from Clip_A alone (" +
             "; ".join(f"{m}: {c['ms']:.0f} ms, {c['ms'] / period:.1f} frame periods, {c['steps']} denoising step(s), {c['threads']} torch threads"
                       for m, c in cost.items()) + "): over the frame period on these cores, so the live frames are the warp the models start from."]
    publish.write("live-frames", "det live --frames: repaired frames in real time", header, table, notes=notes, headline=[
        ("det live --frames, repaired frames' rate and latency p99 (redrawn), ArUco reads", f"{fps:.1f} FPS, {np.percentile(lat_drawn, 99):.1f} ms, "
         f"{100 * len(read_ok) / max(1, len(drawn)):.1f}%")])
    _plot(rows, live_a, imu, sign, offset, spans)
    print((publish.RESULTS / "live-frames.md").read_text())


def _plot(rows, live_a, imu, sign, offset, spans) -> None:
    """The angle ArUco reads on /live/camera/repaired against /live/angle and the IMU over the first anomalies."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, min(3, len(spans)), figsize=(10, 3.2), dpi=120, squeeze=False)
    for ax, (kind, s, e) in zip(axes[0], spans):
        fr = np.arange(s - 30, e + 30)
        ax.plot(fr, imu[fr], "k-", lw=2, label="IMU")
        ax.plot(fr, [live_a.get(i, np.nan) for i in fr], "-", color="#e53935", label="/live/angle")
        pts = [(r[0], sign * r[3] + offset) for r in rows if s <= r[0] < e + 30 and r[2] and np.isfinite(r[3])]
        if pts:
            ax.plot(*zip(*pts), "o", ms=3, color="#1e88e5", label="ArUco on the redrawn frame")
        ax.axvspan(s, e, color="grey", alpha=0.15)
        ax.set_title(kind)
        ax.set_xlabel("frame")
    axes[0][0].set_ylabel("angle (deg)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(publish.RESULTS / "live-frames.png")


if __name__ == "__main__":
    main()
