"""`make bench`: every speed benchmark of dettools in one table, each as a ratio against a
reference measured in the same run, because these machines are noisy.

    .venv/bin/python benchmarks/bench.py        (or: make bench)

- record: a 5 s 720x720 sim session, frames/s, against real time (30 FPS);
- import: a 150-frame 720x720 MJPG video, frames/s, against decoding the same video with
  OpenCV alone (what an import that decoded its frames would pay at least: det import copies
  an MJPG video's JPEGs as they are), and beside it the same import with --reencode;
- write: MB/s of LogWriter writing the payloads of a recorded log, against the plain mcap
  writer writing the same payloads (both fsync at the end, both compress their chunks at
  writer.ZSTD_LEVEL, which importing dettools.log sets for mcap's Writer: the row is what
  LogWriter adds to the writer it wraps);
- detect (default and --preset paper) and track: frames/s on the 720p log with a 1 s
  occlusion, against decoding its JPEGs alone; track after detect (whose default half-size
  decode writes no markers, so track reads every frame) and, beside it, after detect
  --decode-scale 1 (track reuses the markers detect's scan read, /camera/image/marker);
- repair: the angle baselines on that log, and the diffusion repair of its 1 s gap, seconds
  against the gap's own duration (real time), each without the self-validation that calibrates
  the bands (--stretches 0) and, beside it, with it (the default) as a ratio against the repair
  itself: the whole pass with the default settings (1 draw,
  10 steps), the gap's own work in it (the whole pass minus the same pass over the clean log,
  which has no gap: reading, finding the marker and writing 5 s of video), that work with the
  evidence inside the interval (the default) against the same without it (--evidence none),
  and the whole pass
  with 8 draws of 20 steps (the experiments' setting);
- replay: the policy on the 5 s log, against real time;
- batch: 8 such logs through detect with --jobs 2, against --jobs 1 (the speed-up; about 2 on
  2 cores).

Everything runs with glibc's allocator tuned as the det command tunes it (dettools/runtime.py),
the reference decodes too: in a fresh process with the allocator as it comes, a decoded frame's
pages are faulted in afresh for every frame, which made a plain decode 1.7-3x slower here
(docs/performance.md, "The allocator").

Accuracy has its own benchmarks: bench_fdd.py, bench_track.py, bench_repair.py (ratios against
the best baseline) and bench_replay.py.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import publish  # this folder: writes results/<name>.md
from mcap.writer import Writer
from rich.console import Console
from rich.table import Table

from dettools import runtime, topics
from dettools.log import LogReader, LogWriter
from dettools.log.messages import image_schema
from dettools.record.importer import ImportConfig, import_recording
from dettools.record.sim import SimConfig, record_sim


def best_of(n, fn):
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main():
    runtime.tune_allocator()
    tmp = Path(tempfile.mkdtemp(prefix="detbench-"))
    rows = []

    # 1. record
    cfg = SimConfig(seconds=5.0, width=720, height=720, seed=0)
    log = tmp / "sim.mcap"
    t = best_of(2, lambda: record_sim(cfg, log, force=True))
    fps = cfg.frames / t
    rows.append(("record sim 5 s 720p", f"{fps:.1f} frames/s", "real time (30 frames/s)", f"{fps / cfg.fps:.2f}x"))

    # 2. import a 150-frame video
    video = tmp / "clip.avi"
    with LogReader(log) as r:
        frames = [img for _, _, img in r.frames()]
        payloads = [(m.log_time, m.data) for _, _, m in r.messages([topics.CAMERA_IMAGE], log_time_order=True)]
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (720, 720))
    for img in frames:
        vw.write(img)
    vw.release()

    def decode_only():
        cap = cv2.VideoCapture(str(video))
        while cap.read()[0]:
            pass
        cap.release()

    t_dec = best_of(3, decode_only)
    t_imp = best_of(3, lambda: import_recording(ImportConfig(video), tmp / "imp.mcap", force=True))
    rows.append(("import 150-frame MJPG video (frames copied)", f"{150 / t_imp:.1f} frames/s", f"OpenCV decode alone ({150 / t_dec:.0f} frames/s)", f"{t_dec / t_imp:.2f}x"))
    t_re = best_of(2, lambda: import_recording(ImportConfig(video, reencode=True), tmp / "imp.mcap", force=True))
    rows.append(("  with --reencode (decoded, encoded again)", f"{150 / t_re:.1f} frames/s", f"OpenCV decode alone ({150 / t_dec:.0f} frames/s)", f"{t_dec / t_re:.2f}x"))

    # 3. write throughput, same payloads
    mb = sum(len(d) for _, d in payloads) / 1e6

    def ours():
        with LogWriter(tmp / "w1.mcap", force=True) as w:
            for i, (t_ns, d) in enumerate(payloads):
                w.write_image(topics.CAMERA_IMAGE, t_ns, d, frame=i)

    def plain():
        with open(tmp / "w2.mcap", "wb") as f:
            w = Writer(f)
            w.start()
            sid = w.register_schema(topics.SCHEMA_IMAGE, "protobuf", image_schema())
            cid = w.register_channel(topics.CAMERA_IMAGE, "protobuf", sid)
            for i, (t_ns, d) in enumerate(payloads):
                w.add_message(cid, log_time=t_ns, publish_time=t_ns, sequence=i, data=d)
            w.finish()
            f.flush()
            os.fsync(f.fileno())  # LogWriter fsyncs before its atomic rename: same durability

    t_plain = best_of(5, plain)
    t_ours = best_of(5, ours)
    rows.append(("write JPEG payloads", f"{mb / t_ours:.0f} MB/s", f"plain mcap writer, same zstd level ({mb / t_plain:.0f} MB/s)", f"{t_plain / t_ours:.2f}x"))

    # 4. FDD speed on the 720p log, against decoding the same JPEGs alone (detect decodes twice:
    # its forward and backward passes)
    from dettools import detect
    from dettools.detect import DEFAULT, PAPER
    from dettools.log.messages import decode_image

    def decode_all():
        for _, d in payloads:
            decode_image(d)

    t_dec = best_of(3, decode_all)
    for name, cfg in (("default", DEFAULT), ("paper", PAPER)):
        t_fdd = best_of(2, lambda cfg=cfg: detect.run(log, tmp / "fdd.mcap", cfg, force=True))
        n = len(payloads)
        rows.append((f"detect ({name}) 720p", f"{n / t_fdd:.1f} frames/s", f"JPEG decode alone ({n / t_dec:.0f} frames/s)", f"{t_dec / t_fdd:.2f}x"))

    # 5. track, repair and replay on the log with a 1 s occlusion (the paper's 60:90)
    from dettools import inject, repair, replay, track
    from dettools.inject import InjectConfig
    from dettools.registry import ANGLE_METHODS as METHODS
    from dettools.repair.config import DEFAULT_STEPS, RepairConfig
    from dettools.replay import ReplayConfig
    from dettools.track import TrackConfig

    occl, fdd, trk = tmp / "occl.mcap", tmp / "occl.fdd.mcap", tmp / "occl.trk.mcap"
    inject.run(log, occl, InjectConfig(kind="occlusion", start_frame=60, end_frame=90), force=True)
    detect.run(occl, fdd, DEFAULT, force=True)  # its half-size decode writes no markers: track reads every frame
    t_trk = best_of(2, lambda: track.run(fdd, trk, TrackConfig(), force=True))
    rows.append(("track 720p, after detect (every frame decoded)", f"{n / t_trk:.1f} frames/s", f"JPEG decode alone ({n / t_dec:.0f} frames/s)", f"{t_dec / t_trk:.2f}x"))
    fdd1 = tmp / "occl.fdd1.mcap"
    detect.run(occl, fdd1, replace(DEFAULT, decode_scale=1), force=True)
    t_re = best_of(2, lambda: track.run(fdd1, tmp / "occl.trk1.mcap", TrackConfig(), force=True))
    rows.append(("  after detect --decode-scale 1 (its markers reused)", f"{n / t_re:.1f} frames/s", f"JPEG decode alone ({n / t_dec:.0f} frames/s)", f"{t_dec / t_re:.2f}x"))
    gap_s = 30 / 30.0
    # the repair itself: without the self-validation that calibrates its bands (stretches 0: reference bands)
    t_base = best_of(2, lambda: repair.run(trk, tmp / "base.mcap", RepairConfig(methods=METHODS, stretches=0), force=True))
    rows.append((f"repair, {len(METHODS)} angle baselines, 1 s gap", f"{t_base:.2f} s", f"the gap's duration ({gap_s:g} s)", f"{gap_s / t_base:.2f}x"))
    t_sv = best_of(1, lambda: repair.run(trk, tmp / "base-sv.mcap", RepairConfig(methods=METHODS), force=True))
    rows.append(("  with self-validation (default, 6 stretches: the bands)", f"{t_sv:.2f} s", "the repair itself (stretches 0)", f"{t_sv / t_base:.2f}x"))
    t_diff = best_of(2, lambda: repair.run(trk, tmp / "diff.mcap", RepairConfig(methods=("diffusion",), stretches=0), force=True))
    rows.append((f"repair, diffusion (defaults: 1 draw, {DEFAULT_STEPS} steps), 1 s gap, whole pass", f"{t_diff:.2f} s", f"the gap's duration ({gap_s:g} s)", f"{gap_s / t_diff:.2f}x"))
    t_dsv = best_of(1, lambda: repair.run(trk, tmp / "diff-sv.mcap", RepairConfig(methods=("diffusion",)), force=True))
    rows.append(("  with self-validation (default, 6 stretches: the bands)", f"{t_dsv:.2f} s", "the repair itself (stretches 0)", f"{t_dsv / t_diff:.2f}x"))
    # the same pass over the clean session (FDD finds no interval there): what any pass over 5 s
    # of video costs; the difference is the gap's own work
    clean_fdd, clean_trk = tmp / "clean.fdd.mcap", tmp / "clean.trk.mcap"
    detect.run(log, clean_fdd, DEFAULT, force=True)
    track.run(clean_fdd, clean_trk, TrackConfig(), force=True)
    with LogReader(clean_trk) as r:
        clean = not r.intervals(topics.FDD_INTERVALS)
    if clean:
        t_none = best_of(2, lambda: repair.run(clean_trk, tmp / "diff-clean.mcap", RepairConfig(methods=("diffusion",), stretches=0), force=True))
        t_gap = t_diff - t_none
        rows.append(("  of which the gap's own work (pass minus the pass over the clean log)", f"{t_gap:.2f} s", f"the gap's duration ({gap_s:g} s)", f"{gap_s / t_gap:.2f}x"))
        # the evidence inside the interval (the default) against the paper's protocol: the gap's own work both ways
        t_paper = best_of(2, lambda: repair.run(trk, tmp / "diff-paper.mcap", RepairConfig(methods=("diffusion",), evidence="none", stretches=0), force=True))
        t_gap0 = t_paper - t_none
        rows.append(("  the gap's own work with the evidence (default) / without (--evidence none)", f"{t_gap:.2f} / {t_gap0:.2f} s",
                     "the same without the evidence", f"{t_gap / t_gap0:.2f}x"))
    else:
        rows.append(("  of which the gap's own work", "-", "FDD flagged the clean log: no reference", "-"))
    t_d8 = best_of(1, lambda: repair.run(trk, tmp / "diff8.mcap", RepairConfig(methods=("diffusion",), samples=8, steps=20, stretches=0), force=True))
    rows.append(("repair, diffusion (8 draws, 20 steps), 1 s gap, whole pass", f"{t_d8:.2f} s", f"the gap's duration ({gap_s:g} s)", f"{gap_s / t_d8:.2f}x"))
    t_rep = best_of(1, lambda: replay.run(tmp / "diff.mcap", tmp / "robot.mcap", ReplayConfig(target="/angle/diffusion"), force=True))
    clip_s = n / 30.0
    rows.append(("replay 5 s on the hand (policy; whole pass)", f"{t_rep:.2f} s", f"real time ({clip_s:g} s)", f"{clip_s / t_rep:.2f}x"))

    # 6. batch: 8 logs through detect, 1 worker against 2
    from dettools import detect as detect_stage
    from dettools.batch import BatchConfig
    from dettools.batch import run as run_batch

    logs8 = []
    for k in range(8):
        p = tmp / "batch-in" / f"b{k}.mcap"
        p.parent.mkdir(exist_ok=True)
        record_sim(SimConfig(seconds=5.0, width=720, height=720, seed=100 + k), p, force=True)
        logs8.append(p)
    times = {}
    for jobs in (1, 2):
        t = time.perf_counter()
        res = run_batch(detect_stage.run, logs8, tmp / f"batch-{jobs}", detect_stage.DEFAULT, BatchConfig(jobs=jobs), force=True)
        times[jobs] = time.perf_counter() - t
        assert res["done"] == 8, res
    rows.append(("batch: 8 logs through detect, --jobs 2", f"{times[2]:.1f} s", f"--jobs 1 ({times[1]:.1f} s)", f"{times[1] / times[2]:.2f}x"))

    header = ["benchmark", "measured", "reference", "ratio"]
    table = Table(title=f"dettools benchmarks on {os.cpu_count()} cores (ratio > 1: faster than the reference)")
    for c in header:
        table.add_column(c)
    for r in rows:
        table.add_row(*r)
    Console(width=120).print(table)
    ratio = {r[0].strip(): r[3] for r in rows}
    publish.write("bench", "Speed benchmarks (`make bench`)", header, [[c.replace("  ", "... ", 1) if c.startswith("  ") else c for c in r] for r in rows],
                  notes=["Each ratio is against a reference measured in the same run: the reference's time over the benchmark's (> 1: faster than it), "
                         "except the rows against the repair itself, which give how many times its time they take. Rows that start with ... qualify the row above."],
                  headline=[("det detect, 720p, against a plain JPEG decode of the same frames", ratio["detect (default) 720p"]),
                            ("det track after det detect, against the same decode", ratio["track 720p, after detect (every frame decoded)"]),
                            ("det repair --method diffusion of a 1 s gap, whole pass with the bands (5 s log)", f"{t_dsv:.2f} s"),
                            ("det replay on the hand, against real time", ratio["replay 5 s on the hand (policy; whole pass)"])])


if __name__ == "__main__":
    main()
