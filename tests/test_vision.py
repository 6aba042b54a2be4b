"""ArUco detection: the second try for big markers (dettools.vision.Detector)."""

from __future__ import annotations

import cv2
import numpy as np

from dettools import vision
from dettools.log import messages
from dettools.record.sim import SimConfig, simulate


def test_big_marker_found_where_the_first_try_misses():
    # A clean sim session with a 157 px 5x5 marker (cells of 22 px, wider than ArUco's 23 px
    # threshold window): ArUco's defaults lose it in some of frames 130-149, the second try not.
    cfg = SimConfig(speed="L2", seed=501, wander_px=110.0, light_drift=0.199)
    scene, _, _, theta, sway, flicker, _, _ = simulate(cfg)
    det = vision.make_detector("DICT_5X5_50")
    first_only, both = 0, 0
    for i in range(130, 150):
        frame = scene.render(float(theta[i]), sway[i], float(flicker[i]), noise=i)
        gray = cv2.cvtColor(messages.decode_image(messages.encode_image(0, frame, cfg.jpeg_quality)), cv2.COLOR_BGR2GRAY)
        _, ids, _ = det.tries[0].detectMarkers(gray)
        first_only += ids is not None and 20 in np.ravel(ids)
        m = vision.detect(det, gray, 20)
        both += m is not None
    assert first_only < 20, "fixture no longer exercises the second try"
    assert both == 20
