"""det live against the truth, and what waiting buys: results/live.md and results/live-lag.png.

Accuracy (unpaced, every frame through the chain): fresh simulated sessions of 5 s at 720 x 720
(seeds from 52000, none of the calibration's 36000-36019), the paper's four anomalies and the
frozen stream x L1-L4 x 0.5/1/1.5 s (60 sessions) plus 20 clean ones. Per lag (0, 5, 15, 30
frames): the live angle's RMSE against the IMU on the anomalous frames, pooled and per kind,
its band's coverage and width; beside it the offline repair of the same log (`det repair
--method kalman`, the evidence on, no self-validation: every frame of the log known), the
reference the ratios are against. Detection: the live FDD's intervals against the injected
ones (IoU >= 0.5), its onset delay (frames from S to the first frame it flagged), and the false
intervals on the clean sessions.

Latency (paced): one `det live --source sim --replay --serve` session of --minutes with a
Foxglove viewer connected that reads every message (a process of its own, as the app is), read off the log (publish_time -
log_time of /live/angle), with /live/stats' drops.

    .venv/bin/python benchmarks/bench_live.py                 # the grid and a 10-minute session (about 20 min)
    .venv/bin/python benchmarks/bench_live.py --minutes 1     # a shorter paced session
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import publish  # noqa: E402

from dettools.live.calibration import DURATIONS, KINDS, LAGS, SPEEDS  # noqa: E402

SEED = 52000


def one(cell, seed: int, tmp: Path) -> dict:
    """A session through the live chain (calibration.session) and the offline kalman repair of it."""
    from dettools import detect, repair, topics, track
    from dettools.live.calibration import session
    from dettools.log.reader import LogReader
    from dettools.repair import RepairConfig

    row = session(cell, seed, 5.0, tmp, keep=True)
    src, span = row.pop("log"), row["span"]
    if span:
        on = [i for i in range(span[0], len(row["flagged"])) if row["flagged"][i]]
        row["onset"] = on[0] - span[0] if on and on[0] < span[1] else None
        for v in row["lags"].values():
            e, h = np.array(v["err"]), np.array(v["half"])
            v["cov"], v["width"] = (np.abs(e) <= h)[np.isfinite(h)].tolist(), (2 * h[np.isfinite(h)]).tolist()
        fdd, trk, rep = (tmp / f"{seed}-{x}.mcap" for x in ("fdd", "trk", "rep"))
        # the offline reference on the same log: every frame known
        detect.run(src, fdd, detect.DEFAULT, force=True)
        track.run(fdd, trk, track.TrackConfig(), force=True)
        repair.run(trk, rep, RepairConfig(methods=("kalman",), stretches=0), force=True)
        with LogReader(rep) as r:  # on the log's own clock
            fo = r.frame_times()
            t, a = r.angles(topics.angle("kalman"))
            ti, ai = r.angles(topics.IMU_ANGLE)
            row["offline"] = (np.interp(fo[span[0] : span[1]], t, a) - np.interp(fo[span[0] : span[1]], ti, ai)).tolist()
        for p in (fdd, trk, rep):
            p.unlink()
    Path(src).unlink()
    return row


def grid(progress) -> list[dict]:
    cells = [(k, s, d) for k in KINDS for s in SPEEDS for d in DURATIONS] + [("clean", SPEEDS[j % 4], 0.0) for j in range(20)]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n, cell in enumerate(cells):
            rows.append(one(cell, SEED + n, Path(tmp)))
            progress(n + 1, len(cells))
    return rows


def _viewer(port: int, count, stop) -> None:
    """A Foxglove client in a process of its own (as the app is), counting what it receives."""
    from dettools.live.serve import watch

    def on_message(_topic, _data):
        with count.get_lock():
            count.value += 1

    watch(port, on_message, stop)


def with_viewer(go) -> dict:
    """go(serve address) with a Foxglove viewer in a process of its own reading every message
    (as the app is) at that address: go's summary, with "viewer_messages" (what it received)."""
    import multiprocessing as mp
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctx = mp.get_context("spawn")
    count, stop = ctx.Value("q", 0), ctx.Event()
    proc = ctx.Process(target=_viewer, args=(port, count, stop), daemon=True)
    proc.start()
    try:
        res = go(f"127.0.0.1:{port}")
    finally:
        stop.set()
        proc.join(10)
    return {**res, "viewer_messages": count.value}


def paced(minutes: float) -> dict:
    """A paced sim session with the hand and one reading viewer: its summary and its latencies."""
    from dettools import topics
    from dettools.live import OnlineConfig, run
    from dettools.log.reader import LogReader
    from dettools.record.sim import SimConfig

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "paced.mcap"
        res = with_viewer(lambda serve: run(OnlineConfig(source="sim", replay=True, serve=serve), out,
                                            sim=SimConfig(speed="L2", seed=SEED + 999, seconds=60 * minutes)))
        with LogReader(out) as r:
            got = [(json.loads(m.data)["frame"], (m.publish_time - m.log_time) / 1e6) for _, _, m in r.messages([topics.LIVE_ANGLE])]
            stats = [json.loads(m.data) for _, _, m in r.messages([topics.LIVE_STATS])]
    # the frames before the alignment (the first valid second) wait for it and come late: apart
    first = [ms for f, ms in got if f < 60]
    lat = np.array([ms for f, ms in got if f >= 60])
    return {**res, "lat": lat, "first_max": max(first, default=float("nan")), "viewers_max": max((s.get("viewers", 0) for s in stats), default=0)}


def rmse(x) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the paced session (the issue's target: 10)")
    args = ap.parse_args()
    from dettools.cli_util import Progress

    with Progress("bench live: the grid") as p:
        rows = grid(p)
    run_ = paced(args.minutes)
    anom = [r for r in rows if r["span"]]
    off = rmse(np.concatenate([r["offline"] for r in anom]))
    table = []
    for lag in LAGS:
        err = np.concatenate([r["lags"][lag]["err"] for r in anom])
        cov = np.concatenate([r["lags"][lag]["cov"] for r in anom])
        wid = np.concatenate([r["lags"][lag]["width"] for r in anom])
        per = {k: rmse(np.concatenate([r["lags"][lag]["err"] for r in anom if r["cell"][0] == k])) for k in KINDS}
        low = min(np.mean(np.concatenate([r["lags"][lag]["cov"] for r in anom if r["cell"][0] == k])) for k in KINDS)
        table.append([f"{lag}", f"{lag / 30 * 1000:.0f} ms", f"{rmse(err):.2f}", f"{rmse(err) / off:.1f}x", *(f"{per[k]:.2f}" for k in KINDS),
                      f"{100 * np.mean(cov):.0f}% (lowest kind {100 * low:.0f}%)", f"{np.mean(wid):.1f}"])
    found = sum(any(min(e, r["span"][1]) - max(s, r["span"][0]) > 0.5 * (max(e, r["span"][1]) - min(s, r["span"][0])) for s, e in r["intervals"]) for r in anom)
    onsets = [r["onset"] for r in anom if r.get("onset") is not None]
    false = sum(len(r["intervals"]) for r in rows if not r["span"])
    lat = run_["lat"]
    header = ["lag (frames)", "waits", "RMSE deg, anomalous frames", "against offline kalman", *KINDS, "90% band coverage", "band width deg"]
    notes = [f"Offline reference (det repair --method kalman, the evidence on, every frame of the log): {off:.2f} deg RMSE on the same frames.",
             f"Live FDD: {found}/{len(anom)} injected intervals found (IoU >= 0.5); onset delay median {np.median(onsets):.0f} frames, "
             f"max {max(onsets)} ({len(onsets)} flagged inside the interval); {false} false intervals on 20 clean sessions.",
             f"Paced: a {args.minutes:g}-minute `det live --source sim --replay --serve` session with one viewer reading every message: "
             f"{run_['frames']} frames, {run_['processed']} processed, {run_['dropped']} dropped; latency capture to /live/angle "
             f"p50 {np.percentile(lat, 50):.1f} ms, p99 {np.percentile(lat, 99):.1f} ms (a frame is {1000 / 30:.1f} ms) from the third second on "
             f"(the first two seconds' frames wait for the alignment: up to {run_['first_max']:.0f} ms late); "
             f"the viewer ({run_['viewers_max']} connected) received {run_['viewer_messages']} messages; the hand's RMSE against /live/angle {run_.get('hand_rmse_deg', float('nan')):.2f} deg."]
    publish.write("live", "det live: accuracy by lag, detection and latency", header, table, notes=notes, headline=[
        ("det live, latency p50 / p99 (capture to /live/angle, 720p 30 FPS, with the hand and a viewer)", f"{np.percentile(lat, 50):.1f} / {np.percentile(lat, 99):.1f} ms"),
        ("det live, RMSE on anomalous frames at lag 0 / 15 frames, against offline kalman", f"{table[0][2]} / {table[2][2]} deg, offline {off:.2f}")])
    _plot([int(t[0]) for t in table], [float(t[2]) for t in table], off)
    print((publish.RESULTS / "live.md").read_text())


def _plot(lags, err, off) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=120)
    ax.plot(lags, err, "o-", label="det live (/live/angle[/lagN])")
    ax.axhline(off, color="grey", ls="--", label="offline kalman (the whole log)")
    ax.set_xlabel("lag (frames at 30 FPS)")
    ax.set_ylabel("RMSE on anomalous frames (deg)")
    ax.set_title("What waiting buys")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(publish.RESULTS / "live-lag.png")


if __name__ == "__main__":
    main()
