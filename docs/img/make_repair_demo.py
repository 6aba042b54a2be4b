"""Regenerates docs/img/repair-demo.png from `make demo`'s output:

    .venv/bin/python docs/img/make_repair_demo.py [logs/demo/repaired.mcap]

Top row: /camera/image (the occluded frames), bottom: /camera/repaired/diffusion (sample 0)."""

import sys

import cv2
import numpy as np

from dettools import topics
from dettools.log import LogReader

FRAMES = (62, 70, 80, 88)
log = sys.argv[1] if len(sys.argv) > 1 else "logs/demo/repaired.mcap"
with LogReader(log) as r:
    rep = {i: img for i, _, img in r.frames(topics.repaired_image("diffusion")) if i in FRAMES}
    orig = {i: img for i, _, img in r.frames(topics.CAMERA_IMAGE) if i in FRAMES}
tiles = [cv2.resize(np.vstack([orig[i], rep[i]]), (200, 400), interpolation=cv2.INTER_AREA) for i in FRAMES]
cv2.imwrite("docs/img/repair-demo.png", np.hstack(tiles))
