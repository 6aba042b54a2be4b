"""Where det detect's time goes: each part of its per-frame work timed one frame after another
on one thread, ms a frame, on the first --frames frames of LOG (the reading thread's decode,
grey conversion and ArUco; the comparison thread's quality statistics, shift, strips and D),
beside a plain full-size decode of the same frames (docs/performance.md).

    .venv/bin/python benchmarks/profile_detect.py LOG [--frames 600]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table

from dettools import runtime, vision
from dettools.detect import DEFAULT, decode_scale, quality
from dettools.detect import strips as st
from dettools.detect.score import Scorer, decoded_px, frame_px
from dettools.log import LogReader, messages


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log")
    ap.add_argument("--frames", type=int, default=600)
    a = ap.parse_args()
    runtime.tune_allocator()
    cfg, spent = DEFAULT, {}

    def timed(part, f, *args):
        t = time.perf_counter()
        out = f(*args)
        spent[part] = spent.get(part, 0.0) + time.perf_counter() - t
        return out

    with LogReader(a.log) as r:
        scale = decode_scale(r, cfg)
        dictionary, marker_id = vision.identify(r, cfg.image_topic, None, None, scale)
        data = [m.data for _, _, m in r.messages([cfg.image_topic], log_time_order=True)][: a.frames]
    det, last, frames = vision.make_detector(dictionary), None, []
    for x in data:  # the reading thread's work
        timed("plain full-size decode (the reference)", messages.decode_image, x)
        img = timed("read: decode at 1/scale", messages.decode_image, x, scale)
        gray = timed("read: grey conversion", cv2.cvtColor, img, cv2.COLOR_BGR2GRAY)
        m = timed("read: ArUco (its square first)", vision.detect, det, gray, marker_id, last)
        last = None if m is None else m.corners
        frames.append((img, gray, m))
    scorer = Scorer(cfg, frames[0][1].shape, scale=scale)
    base, shift, nan = scorer.baseline(), quality.Shift(), np.full((4, 2), np.nan, np.float32)
    prev, step = None, max(1, 4 // scale)
    for img, gray, m in frames:  # the comparison thread's work
        small = timed("compare: change from the frame before", lambda g=gray: g[::step, ::step].astype(np.int16))
        if prev is not None:
            timed("compare: change from the frame before", lambda a=small, b=prev: float(np.abs(a - b).mean()))
        prev = small
        q = timed("compare: working frame", quality.working, gray)
        timed("compare: noise, detail, saturation", quality.stats, q, gray, max(1, 2 // scale))
        timed("compare: shift (phase correlations)", shift, q)
        timed("compare: impulse count", scorer.impulses, gray)
        corners = nan if m is None else frame_px(m.corners, scale)
        block = st.block_of(decoded_px(corners, scale))
        keep = st.own_block_masks(scorer.geo.strips, block, cfg.own_block)
        px = timed("compare: strips' blur", st.blur, scorer.cut(img, gray), cfg.blur_sigma)
        v = timed("compare: strips' local max and min", st.view, px, keep, block, scorer.diff.kernel)
        timed("compare: D against the baseline", base, v, False)
    t = Table(title=f"det detect by part, {len(frames)} frames at 1/{scale} ({dictionary}, id {marker_id})")
    t.add_column("part")
    t.add_column("ms a frame", justify="right")
    for part, s in spent.items():
        t.add_row(part, f"{1000 * s / len(frames):.2f}")
    for side in ("read", "compare"):
        t.add_row(f"{side}: together", f"{1000 * sum(s for p, s in spent.items() if p.startswith(side)) / len(frames):.2f}")
    Console().print(t)


if __name__ == "__main__":
    main()
