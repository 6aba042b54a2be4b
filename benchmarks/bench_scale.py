"""Long logs: detect, track, det process and train over a synthetic long 720p log,
peak memory and frames/s, beside the same figures for a 5 s log, measured in the same run; with
--jobs, the long log's passes on that many processes too (its time spans: docs/performance.md, "One log
on several cores"), each beside the single-process run.

    .venv/bin/python benchmarks/bench_scale.py [--minutes 60] [--passes detect track process train] [--jobs 1 2] [--keep DIR]

The long log repeats a 5 s 720x720 sim session (its JPEG frames and IMU samples, re-stamped
so time runs on) for --minutes: the passes do the same work per frame as on a real session,
and writing it costs seconds instead of the 20 minutes the simulator would need. A one-hour
log is 108,000 frames, about 10 GB, and takes detect about 35 minutes on 2 cores; --minutes
makes a shorter one. Each pass runs in its own process, and its peak resident memory is that
process's ru_maxrss (os.wait4: the largest of it and its worker processes).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import publish  # this folder: writes results/<name>.md
from rich.console import Console
from rich.table import Table

from dettools import topics
from dettools.log import LogReader, LogWriter
from dettools.log.writer import provenance
from dettools.record.sim import SimConfig, record_sim

# each prints the seconds of the pass itself (imports excluded: they would count against the short log)
# (sys.argv[3]: the processes, for the passes that take them)
PASS = {
    "detect": "from dettools import detect; t = time.perf_counter(); detect.run(sys.argv[1], sys.argv[2], detect.DEFAULT, force=True, jobs=int(sys.argv[3]))",
    "track": "from dettools import track; t = time.perf_counter(); track.run(sys.argv[1], sys.argv[2], track.TrackConfig(), force=True, jobs=int(sys.argv[3]))",
    # the default methods (gp and diffusion); the long log's seams, where the clip starts again, are anomalies to repair
    "process": "from dettools import process; t = time.perf_counter(); process.run(sys.argv[1], sys.argv[2], process.ProcessConfig(), force=True, jobs=int(sys.argv[3]))",
    # det train reads its logs as a stream into a crop store on disk (train.Clips); a few steps
    # of each phase, so the figure is the reading's (the steps cost the same on any data set)
    "train": "from pathlib import Path; from dettools.repair.config import TrainConfig; from dettools.repair.frames.diffusion.train import train; t = time.perf_counter(); "
    "train([Path(sys.argv[1])], Path(sys.argv[2]), TrainConfig(ae_steps=10, steps=10, prior_pool=2), log=lambda *a: None)",
}


def long_log(clip: Path, out: Path, minutes: float) -> int:
    """`clip` repeated for `minutes`; returns the number of frames."""
    with LogReader(clip) as r:
        frames = [(m.log_time, m.data) for _, _, m in r.messages([topics.CAMERA_IMAGE], log_time_order=True)]
        imu = [(m.log_time, m.data) for _, _, m in r.messages([topics.IMU_ANGLE], log_time_order=True)]
        session = r.session()
        plate = r.attachment(topics.ATTACHMENT_BACKGROUND)
    from dettools.log import messages

    t0 = frames[0][0]
    period = len(frames) * 1_000_000_000 // 30
    n = int(round(minutes * 60 * 30))
    reps = -(-n // len(frames))
    with LogWriter(out, force=True, provenance=provenance("bench_scale", {"clip": clip.name, "minutes": minutes})) as w:
        w.add_metadata(topics.META_SESSION, {**session, "frames": n, "seconds": n / 30})
        w.add_attachment(topics.ATTACHMENT_BACKGROUND, "image/png", plate, t0)
        k = 0
        for rep in range(reps):
            shift = rep * period
            j = 0
            for t, data in frames:
                if k >= n:
                    break
                while j < len(imu) and imu[j][0] < t:
                    a = messages.decode_angle(imu[j][1])
                    w.write_angle(topics.IMU_ANGLE, messages.Angle(imu[j][0] + shift, a.angle_deg))
                    j += 1
                w.write_image(topics.CAMERA_IMAGE, t + shift, messages.image_message(t + shift, _jpeg(data)), frame=k)
                k += 1
    return n


def _jpeg(data: bytes) -> bytes:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    return CompressedImage.FromString(data).data


def run_pass(name: str, src: Path, dest: Path, jobs: int = 1) -> tuple[float, float]:
    """(seconds of the pass, peak RSS in MB of its process), the pass run in a process of its own."""
    code = "import sys, time; from dettools import runtime; runtime.tune_allocator(); " + PASS[name] + "; print(time.perf_counter() - t)"  # as det does
    code = f"if __name__ == '__main__':\n    {code}"  # the passes' worker processes are spawned, and import __main__
    p = subprocess.Popen([sys.executable, "-c", code, str(src), str(dest), str(jobs)], stdout=subprocess.PIPE, text=True)
    out = p.stdout.read()
    _, status, usage = os.wait4(p.pid, 0)
    if status != 0:
        raise SystemExit(f"{name} failed on {src} (status {status})")
    return float(out.strip().splitlines()[-1]), usage.ru_maxrss / 1024  # ru_maxrss is in kB on Linux


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="length of the long log (the issue's: 60)")
    ap.add_argument("--passes", nargs="+", choices=list(PASS), default=list(PASS), help="which passes (track needs detect's output)")
    ap.add_argument("--jobs", type=int, nargs="+", default=[1], help="processes for the long log's detect, track and process (a row each)")
    ap.add_argument("--keep", type=Path, default=None, help="folder for the logs (default: a temporary one, removed)")
    a = ap.parse_args()
    tmp = a.keep or Path(tempfile.mkdtemp(prefix="detscale-"))
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        clip = tmp / "clip.mcap"
        record_sim(SimConfig(seconds=5.0, width=720, height=720, seed=0), clip, force=True)
        t = time.perf_counter()
        n = long_log(clip, tmp / "long.mcap", a.minutes)
        t_write = time.perf_counter() - t
        size = (tmp / "long.mcap").stat().st_size / 1e9
        table = Table(title=f"{', '.join(a.passes)}: a {a.minutes:g}-minute 720p log ({n} frames, {size:.1f} GB, written in {t_write:.0f} s) against a 5 s one")
        for c in ("pass", "5 s: frames/s", "5 s: peak MB", "long: frames/s", "long: peak MB", "frames/s, long / 5 s", "peak memory, long / 5 s"):
            table.add_column(c, justify="right" if c != "pass" else "left")
        src = {"detect": (clip, tmp / "long.mcap"), "track": (tmp / "clip.fdd.mcap", tmp / "long.fdd.mcap"), "train": (clip, tmp / "long.mcap"),
               "process": (clip, tmp / "long.mcap")}
        dest = {"detect": "fdd.mcap", "track": "trk.mcap", "train": "model.safetensors", "process": "processed.mcap"}
        for name in a.passes:
            short, long_ = src[name]
            s_secs, s_mb = run_pass(name, short, tmp / f"clip.{dest[name]}")
            s_fps = 150 / s_secs
            for jobs in a.jobs if name != "train" else [1]:  # the long log's own output last: track reads detect's
                l_secs, l_mb = run_pass(name, long_, tmp / f"long.{dest[name]}", jobs)
                l_fps = n / l_secs
                label = name if jobs == 1 else f"{name}, --jobs {jobs}"
                table.add_row(label, f"{s_fps:.1f}", f"{s_mb:.0f}", f"{l_fps:.1f}", f"{l_mb:.0f}", f"{l_fps / s_fps:.2f}x", f"{l_mb / s_mb:.2f}x")
                Console(width=160).print(f"{label}: done ({l_secs:.0f} s on the long log)")
        Console(width=160).print(table)
        publish.write(f"scale-{a.minutes:g}min", table.title, *publish.from_rich(table))
    finally:
        if a.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
