"""det live --frames (dettools/live/frames.py): a frame drawn at an angle shows the block at that
angle where it was last seen, on a sim scene rendered at a known yaw."""

from __future__ import annotations

import cv2
import numpy as np

from dettools import vision
from dettools.live.frames import LiveFrames
from dettools.log import messages
from dettools.record.sim import SimConfig, simulate
from dettools.track import Alignment


def _marker(det, img, marker_id):
    return vision.detect(det, cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), marker_id)


def _scene(theta: float):
    """A 360 x 360 sim scene, its detector, and LiveFrames with the block at theta as the reference (and its marker)."""
    scene = simulate(SimConfig(speed="L2", seed=3, width=360, height=360))[0]
    det = vision.make_detector(scene.dictionary)
    ref = scene.render(theta)
    return scene, det, LiveFrames(90, det, scene.marker_id), ref, _marker(det, ref, scene.marker_id)


def test_a_frame_drawn_at_an_angle_reads_back_at_that_angle_where_the_block_was():
    scene, det, frames, ref, m = _scene(10.0)
    assert frames.draw(0, 5.0, Alignment()) is None  # nothing to draw from yet
    frames.clean(ref, m.corners)
    for target in (-25.0, m.angle_deg, 20.0, 40.0):
        got = _marker(det, messages.decode_image(frames.draw(0, target, Alignment())), scene.marker_id)
        assert got is not None and abs(got.angle_deg - target) < 1.0, (target, got)
        # the same scene rendered with the block turned by as much: the marker on the same pixels
        truth = _marker(det, scene.render(10.0 + (target - m.angle_deg)), scene.marker_id)
        assert np.abs(got.corners - truth.corners).max() < 2.0, (target, got.corners, truth.corners)
    assert frames.drawn == frames.read == 4
    s = frames.summary()
    assert s["repaired_read_max_deg"] < 1.0 and s["repaired_drawn"] == 4


def test_the_sign_and_offset_of_the_alignment_are_drawn_as_the_imu_has_them():
    scene, det, frames, ref, m = _scene(0.0)
    frames.clean(ref, m.corners)
    al = Alignment(sign=-1, offset_deg=30.0)
    got = _marker(det, messages.decode_image(frames.draw(0, 15.0, al)), scene.marker_id)
    assert abs(float(al.angle(got.angle_deg, got.center)) - 15.0) < 1.0  # read back in the IMU's convention: the angle drawn
