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


def test_the_square_s_second_try_reads_what_the_frame_s_second_try_reads():
    """detect_near(second=True), the self-validation's search (repair/bands/validate.py): on the
    frames of the fixture above, where the whole frame's first try loses the big marker on
    some, the square (first try, else second) reads every frame the whole frame reads, its
    corners within 0.1 px (0.04 deg of yaw on this 157 px marker: the square's first try reads
    some frames the frame's loses, and the two then come from different tries)."""
    cfg = SimConfig(speed="L2", seed=501, wander_px=110.0, light_drift=0.199)
    scene, _, _, theta, sway, flicker, _, _ = simulate(cfg)
    det = vision.make_detector("DICT_5X5_50")
    last, lost = None, 0
    for i in range(128, 150):
        frame = scene.render(float(theta[i]), sway[i], float(flicker[i]), noise=i)
        gray = cv2.cvtColor(messages.decode_image(messages.encode_image(0, frame, cfg.jpeg_quality)), cv2.COLOR_BGR2GRAY)
        full = vision.detect(det, gray, 20)
        if last is not None:
            _, ids, _ = det.tries[0].detectMarkers(gray)
            lost += ids is None or 20 not in np.ravel(ids)
            m = vision.detect_near(det, gray, 20, last, second=True)
            assert m is not None and np.abs(m.corners - full.corners).max() < 0.1
        last = full.corners
    assert lost > 0, "fixture no longer exercises the second try"


def test_the_square_round_the_last_marker_reads_what_the_whole_frame_reads():
    """detect(near=...) searches the square round the marker of the frame before first: on a
    sim session at 1280x720 it finds the marker on the frames the whole frame does, with its
    corners within 1e-3 px (float32 rounding of the square's offset); a marker far from `near`
    (out of the square) is still found, from the whole frame, and a frame without the marker
    gives None either way."""
    cfg = SimConfig(speed="L3", seed=77, width=1280, height=720, seconds=1.0)
    scene, _, _, theta, sway, flicker, _, _ = simulate(cfg)
    grays = [cv2.cvtColor(messages.decode_image(messages.encode_image(0, scene.render(float(theta[i]), sway[i], float(flicker[i]), noise=i),
                                                                      cfg.jpeg_quality)), cv2.COLOR_BGR2GRAY) for i in range(0, 30, 3)]
    name, mid = vision.autodetect(grays[:2])
    det = vision.make_detector(name)
    last, region = None, 0
    for gray in grays:
        full = vision.detect(det, gray, mid)
        assert full is not None
        if last is not None:
            near = vision.detect_near(det, gray, mid, last)
            region += near is not None
            m = vision.detect(det, gray, mid, near=last)
            assert np.abs(m.corners - full.corners).max() < 1e-3
            far = last + np.float32([[-500, 0]]) if last[0, 0] > 640 else last + np.float32([[500, 0]])
            assert vision.detect_near(det, gray, mid, far) is None  # the square misses the marker ...
            assert np.abs(vision.detect(det, gray, mid, near=far).corners - full.corners).max() < 1e-3  # ... the frame does not
        last = full.corners
    assert region == 9  # every frame after the first was read in its square
    blank = np.full((720, 1280), 128, np.uint8)
    assert vision.detect(det, blank, mid, near=last) is None
