"""A small fixed pipeline and the digests of what it writes: the golden file beside this script
(pipeline.json) and the test that compares against it (tests/test_golden.py).

The pipeline: a 100-frame 240 x 240 L2 session (seed 0), an occlusion at 30:45 and noise at
60:75, `det detect`, `det track`, `det repair` with every method and auto (2 self-validation
stretches, 1 draw, 2 denoising steps) with `--evidence auto` and with `--evidence none`, and
`det replay` of /angle/auto, and `det recover` of that. It runs through the CLI, so the digests hold across a move of the
code behind it. Digests: per topic, the SHA-256 of every message's log time, publish time and
data in log order (the channels, not the file: the same messages compressed by another mcap
version still match); and per step the SHA-256 of the whole file (the determinism test compares
those between processes). One torch thread, so the digests do not depend on the machine's cores.

    python -m tests.golden.pipeline            # print the digests as JSON
    python -m tests.golden.pipeline --write    # regenerate tests/golden/pipeline.json

Regenerate only when a change of output is meant, and say why in the commit.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import sys
import tempfile
from pathlib import Path

GOLDEN = Path(__file__).with_name("pipeline.json")
METHODS = ["linear", "spline", "fft", "fft-iterative", "smoothing-spline", "kalman", "gp", "diffusion", "regress", "csdi", "auto"]
REPAIR = [*(a for m in METHODS for a in ("--method", m)), "--stretches", "2", "--samples", "1", "--steps", "2", "--seed", "5"]


def steps(d: Path) -> list[tuple[str, list[str]]]:
    """(name, det's arguments) of each step, in order; each reads the one before."""
    return [
        ("record", ["record", "--source", "sim", "--speed", "L2", "--seed", "0", "--seconds", str(100 / 30), "--width", "240", "--height", "240",
                    "-o", str(d / "record.mcap")]),
        ("occlusion", ["inject", str(d / "record.mcap"), "--kind", "occlusion", "--interval", "30:45", "--seed", "1", "-o", str(d / "occlusion.mcap")]),
        ("noise", ["inject", str(d / "occlusion.mcap"), "--kind", "noise", "--interval", "60:75", "--seed", "2", "-o", str(d / "noise.mcap")]),
        ("detect", ["detect", str(d / "noise.mcap"), "-o", str(d / "detect.mcap")]),
        ("track", ["track", str(d / "detect.mcap"), "-o", str(d / "track.mcap")]),
        ("repair-auto", ["repair", str(d / "track.mcap"), *REPAIR, "--evidence", "auto", "-o", str(d / "repair-auto.mcap")]),
        ("repair-none", ["repair", str(d / "track.mcap"), *REPAIR, "--evidence", "none", "-o", str(d / "repair-none.mcap")]),
        ("replay", ["replay", str(d / "repair-auto.mcap"), "--target", "/angle/auto", "-o", str(d / "replay.mcap")]),
        ("recover", ["recover", str(d / "replay.mcap"), "-o", str(d / "recover.mcap")]),
    ]


def topic_digests(path: Path) -> dict[str, str]:
    """{topic: SHA-256 over its messages' (log_time, publish_time, data)} of one log, read with
    the official mcap reader."""
    from mcap.reader import make_reader

    h: dict[str, hashlib._Hash] = {}
    with open(path, "rb") as f:
        for _, channel, m in make_reader(f).iter_messages(log_time_order=True):
            d = h.setdefault(channel.topic, hashlib.sha256())
            d.update(m.log_time.to_bytes(8, "little") + m.publish_time.to_bytes(8, "little") + m.data)
    return {t: d.hexdigest() for t, d in sorted(h.items())}


def run() -> dict:
    """Run the pipeline in a temporary folder: {"topics": {step: {topic: digest}} for the last
    two repairs and the replay (the topics each step adds, and every earlier one it copies),
    "files": {step: SHA-256 of its whole log}}."""
    import torch

    from dettools.cli import main

    torch.set_num_threads(1)  # a float sum's order follows the thread count: one thread, the same digests on any machine
    out: dict = {"topics": {}, "files": {}}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for name, args in steps(d):
            print(f"golden: {name}", file=sys.stderr, flush=True)
            try:
                with contextlib.redirect_stdout(sys.stderr):  # what the commands say, kept off the JSON
                    main(args, standalone_mode=False)
            except SystemExit as e:  # a command's own exit
                if e.code:
                    raise
            path = Path(args[args.index("-o") + 1])
            out["files"][name] = hashlib.sha256(path.read_bytes()).hexdigest()
            if name in ("repair-auto", "repair-none", "replay"):
                out["topics"][name] = topic_digests(path)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="example: python -m tests.golden.pipeline --write")
    ap.add_argument("--write", action="store_true", help=f"write the topic digests to {GOLDEN.name}")
    got = run()
    if ap.parse_args().write:
        GOLDEN.write_text(json.dumps(got["topics"], indent=1, sort_keys=True) + "\n")
        print(f"wrote {GOLDEN}", file=sys.stderr)
    else:
        print(json.dumps(got, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
