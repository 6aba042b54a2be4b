"""Evidence inside the anomalous intervals (dettools/repair/evidence/readings.py): restorations that make
the marker readable again, the rejection of readings the trajectory contradicts, and the angle
methods with `--evidence auto` against `none` on a log of known answer."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dettools import detect, inject, repair, topics, track, vision
from dettools.log import LogReader
from dettools.record.scene import DICTIONARIES
from dettools.repair.config import RepairConfig
from dettools.repair.evidence import partial
from dettools.repair.evidence.readings import VARIANCE, read_restored, reject, restore_gain, restore_median
from dettools.repair.frames.crops import keep_observed
from dettools.turns import nearest_turn


def _marker_frame(angle_deg: float, size: int = 240) -> np.ndarray:
    """A 4x4 marker (id 3) turned by angle_deg on a grey table, BGR."""
    img = np.full((size, size, 3), 170, np.uint8)
    tag = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(DICTIONARIES["DICT_4X4_50"]), 3, 80)
    tag = cv2.copyMakeBorder(tag, 16, 16, 16, 16, cv2.BORDER_CONSTANT, value=255)
    M = cv2.getRotationMatrix2D((56, 56), angle_deg, 1.0)
    turned = cv2.warpAffine(cv2.cvtColor(tag, cv2.COLOR_GRAY2BGR), M, (112, 112), borderValue=(170, 170, 170))
    o = (size - 112) // 2
    img[o : o + 112, o : o + 112] = turned
    return img


def _block_frame(angle_deg: float, size: int = 320, dx: int = 0, with_block: bool = True) -> np.ndarray:
    """A green block (150 px) carrying the marker of _marker_frame, turned by angle_deg about
    the frame's centre and moved dx px right, on a textured red floor, BGR: what a partial view
    reads; with_block=False: the floor alone (the empty-scene plate)."""
    rng = np.random.default_rng(7)
    floor = np.clip(cv2.GaussianBlur(rng.normal(0, 40, (size, size)), (0, 0), 6) + np.array(100.0), 0, 255)
    img = np.dstack([floor * 0.5, floor * 0.4, floor]).astype(np.uint8)
    block = np.full((150, 150, 3), (90, 170, 80), np.uint8)
    tag = _marker_frame(0.0, 112)
    block[19:131, 19:131] = tag
    o = (size - 150) // 2
    mask = np.zeros((size, size), np.uint8)
    mask[o : o + 150, o : o + 150] = 255
    layer = img.copy()
    layer[o : o + 150, o : o + 150] = block
    M = cv2.getRotationMatrix2D((size / 2 - 0.5, size / 2 - 0.5), angle_deg, 1.0)
    M[0, 2] += dx
    turned = cv2.warpAffine(layer, M, (size, size))
    m = cv2.warpAffine(mask, M, (size, size)) > 127
    if with_block:
        img[m] = turned[m]
    return img


def _read(img):
    m = vision.detect(vision.make_detector("DICT_4X4_50"), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), 3)
    return None if m is None else m.angle_deg


def test_the_median_restores_a_marker_that_impulses_hide():
    clean = _marker_frame(20.0)
    rng = np.random.default_rng(0)
    noisy = clean.copy()
    u = rng.random(clean.shape[:2])
    noisy[u < 0.15] = 0
    noisy[(u >= 0.15) & (u < 0.3)] = 255
    assert _read(noisy) is None  # 30% salt and pepper: ArUco reads nothing
    assert _read(restore_median(noisy)) == pytest.approx(20.0, abs=1.5)


def test_the_partial_view_of_the_median_reads_a_block_through_dense_impulses():
    ref = _block_frame(10.0)
    m = vision.detect(vision.make_detector("DICT_4X4_50"), cv2.cvtColor(ref, cv2.COLOR_BGR2GRAY), 3)
    tpl = partial.Template.from_frame(ref, m.corners, m.angle_deg, _block_frame(0.0, with_block=False))
    noisy = _block_frame(17.0)
    u = np.random.default_rng(2).random(noisy.shape[:2])
    noisy[u < 0.25] = 0
    noisy[(u >= 0.25) & (u < 0.5)] = 255  # 50% salt and pepper, the injector's densest
    yaw = partial.read(restore_median(noisy), tpl, m.corners.mean(axis=0), m.angle_deg)[0]
    assert yaw == pytest.approx(17.0, abs=0.5)


def test_the_gain_restores_a_marker_that_darkness_hides():
    clean = _marker_frame(-35.0)
    dark = np.clip(clean.astype(np.float32) * 0.04 + np.random.default_rng(1).normal(0, 1.0, clean.shape), 0, 255).astype(np.uint8)
    assert _read(dark) is None
    assert _read(restore_gain(dark, clean)) == pytest.approx(-35.0, abs=1.5)


def test_a_reading_the_trajectory_contradicts_is_rejected():
    line = np.linspace(0.0, 10.0, 11)  # the straight line between the valid frames
    angle = line + np.array([0.1, -0.1, 0.0, 0.2, 90.0, 0.0, -0.2, 6.0, 0.1, 0.0, np.nan])
    var = np.full(11, VARIANCE["raw"])
    out = reject(angle, var, line)
    assert out[4]  # a marker misread by a quarter turn: gross
    assert out[7]  # 6 deg off its neighbours, 0.2 deg standard deviation
    assert not out[[0, 1, 2, 3, 5, 6, 8, 9, 10]].any()  # the consistent readings, and no reading, stay


def test_nearest_turn():
    assert nearest_turn(np.array([170.0, -170.0]), np.array([-175.0, 185.0])).tolist() == [-190.0, 190.0]


@pytest.fixture(scope="module")
def dark(sim_log, tmp_path_factory):
    """The conftest session with a 1 s lighting anomaly (frames 40:70) detected and tracked: the
    marker is read on none of the dark frames as they are."""
    d = tmp_path_factory.mktemp("evidence")
    inj, fdd, trk = d / "inj.mcap", d / "fdd.mcap", d / "trk.mcap"
    inject.run(sim_log, inj, inject.InjectConfig("lighting", 40, 70))
    detect.run(inj, fdd, detect.DEFAULT)
    track.run(fdd, trk, track.TrackConfig())
    return trk


def _rmse_inside(path, method, s=40, e=70):
    with LogReader(path) as r:
        t, a = r.angles(topics.angle(method))
        ti, ai = r.angles(topics.IMU_ANGLE)
    return float(np.sqrt(np.mean((a[s:e] - np.interp(t[s:e], ti, ai)) ** 2)))


def test_evidence_makes_the_angle_methods_read_the_dark_frames(dark, tmp_path):
    none, auto = tmp_path / "none.mcap", tmp_path / "auto.mcap"
    repair.run(dark, none, RepairConfig(methods=("spline", "gp"), evidence="none"))
    res = repair.run(dark, auto, RepairConfig(methods=("spline", "gp"), evidence="auto"))
    assert res[0]["evidence"] >= 20  # most of the 30 dark frames read once restored
    for m in ("spline", "gp"):
        without, with_ = _rmse_inside(none, m), _rmse_inside(auto, m)
        assert with_ < 1.0 and with_ < 0.5 * without, (m, with_, without)
    with LogReader(auto) as r:
        msgs = [json.loads(m.data) for _, _, m in r.messages([topics.REPAIR_EVIDENCE])]
        assert r.passes()[-1]["parameters"]["evidence"] == "auto"
    assert [m["frame"] for m in msgs] == list(range(40, 70))  # one message per anomalous frame
    assert {m["source"] for m in msgs if m["used"]} <= {"gain", "median"} and sum(m["used"] for m in msgs) == res[0]["evidence"]


def test_evidence_leaves_valid_frames_and_clean_logs_unchanged(sim_log, dark, tmp_path):
    none, auto = tmp_path / "none.mcap", tmp_path / "auto.mcap"
    repair.run(dark, none, RepairConfig(methods=("linear",), evidence="none"))
    repair.run(dark, auto, RepairConfig(methods=("linear",), evidence="auto"))
    with LogReader(none) as a, LogReader(auto) as b:
        x, y = a.angles(topics.angle("linear"))[1], b.angles(topics.angle("linear"))[1]
    outside = np.ones(len(x), bool)
    outside[40:70] = False
    assert np.array_equal(x[outside], y[outside])  # the valid frames are the tracked angle either way
    clean_fdd, clean_trk = tmp_path / "c.fdd.mcap", tmp_path / "c.trk.mcap"
    detect.run(sim_log, clean_fdd, detect.DEFAULT)
    track.run(clean_fdd, clean_trk, track.TrackConfig())
    repair.run(clean_trk, tmp_path / "c-none.mcap", RepairConfig(methods=("gp",), evidence="none"))
    repair.run(clean_trk, tmp_path / "c-auto.mcap", RepairConfig(methods=("gp",), evidence="auto"))
    with LogReader(tmp_path / "c-none.mcap") as a, LogReader(tmp_path / "c-auto.mcap") as b:
        assert np.array_equal(a.angles(topics.angle("gp"))[1], b.angles(topics.angle("gp"))[1])
        assert b.count(topics.REPAIR_EVIDENCE) == 0  # no interval, no evidence


def test_a_partial_view_reads_the_yaw_of_a_block_whose_marker_is_hidden():
    ref = _block_frame(10.0)
    m = vision.detect(vision.make_detector("DICT_4X4_50"), cv2.cvtColor(ref, cv2.COLOR_BGR2GRAY), 3)
    tpl = partial.Template.from_frame(ref, m.corners, m.angle_deg)
    hidden = _block_frame(22.0)
    cv2.rectangle(hidden, (0, 100), (200, 215), (200, 60, 40), -1)  # an occluder over the marker and half the block
    assert _read(hidden) is None
    yaw, _, inside = partial.read(hidden, tpl, m.corners.mean(axis=0) + 1.5, m.angle_deg + 4.0)  # a guess 8 deg off, the centre 2 px off
    assert yaw == pytest.approx(22.0, abs=0.6) and inside == 1.0
    gone = _block_frame(22.0)
    cv2.rectangle(gone, (40, 40), (280, 280), (200, 60, 40), -1)  # the whole block hidden: nothing to read
    assert partial.read(gone, tpl, m.corners.mean(axis=0), m.angle_deg) is None


def test_without_the_plate_a_partial_view_is_not_read_where_the_block_leaves_the_frame():
    ref = _block_frame(0.0)
    m = vision.detect(vision.make_detector("DICT_4X4_50"), cv2.cvtColor(ref, cv2.COLOR_BGR2GRAY), 3)
    tpl = partial.Template.from_frame(ref, m.corners, m.angle_deg)
    assert not tpl.masked
    assert partial.read(ref, tpl, (20.0, 160.0), 0.0) is None  # the disc round that centre is half out of the frame


def test_with_the_plate_a_block_half_out_of_the_frame_is_read_from_the_part_in_view():
    ref, plate = _block_frame(10.0), _block_frame(0.0, with_block=False)
    m = vision.detect(vision.make_detector("DICT_4X4_50"), cv2.cvtColor(ref, cv2.COLOR_BGR2GRAY), 3)
    tpl = partial.Template.from_frame(ref, m.corners, m.angle_deg, plate)
    assert tpl.masked and tpl.block[..., 3].sum() < 0.8 * tpl.disc.sum()  # the floor round the block is left out
    hidden = _block_frame(22.0, dx=-135)  # the block's centre 25 px from the left edge: a third of it out of the frame
    assert _read(hidden) is None
    yaw, _, inside = partial.read(hidden, tpl, m.corners.mean(axis=0) + (-135.0 + 1.5, 1.5), m.angle_deg + 4.0)
    assert yaw == pytest.approx(22.0, abs=0.6) and 0.5 < inside < 0.9
    gone = _block_frame(22.0, dx=-320)  # wholly out: nothing to read
    assert partial.read(gone, tpl, m.corners.mean(axis=0) + (-320.0, 0.0), m.angle_deg) is None


def test_partial_centre_goes_on_where_the_block_was_moving_fast():
    seen = {10: np.array([100.0, 50.0]), 11: np.array([90.0, 50.0]), 30: np.array([100.0, 50.0])}
    assert partial.centre(13, seen).tolist() == [70.0, 50.0]  # 10 px a frame to the left, two frames on


def test_partial_centre_between_the_frames_where_the_marker_was_seen():
    seen = {10: np.array([100.0, 50.0]), 20: np.array([120.0, 70.0])}
    assert partial.centre(15, seen).tolist() == [110.0, 60.0]
    assert partial.centre(25, seen).tolist() == [120.0, 70.0]
    assert partial.centre(5, {}) is None


def test_a_reading_at_the_end_of_its_run_is_checked_against_its_near_neighbours():
    # the readings at 10-12 follow a steep turn (3 deg a frame) into valid frames 13-16; a line
    # drawn to the readings at the interval's other end (0-2) would reject them
    truth = np.concatenate([np.zeros(8), 3.0 * np.arange(1, 10)])
    angle = np.full(17, np.nan)
    angle[[0, 1, 2, 10, 11, 12]] = truth[[0, 1, 2, 10, 11, 12]]
    valid = np.full(17, np.nan)
    valid[13:] = truth[13:]
    line = np.interp(np.arange(17), [0, 16], [truth[0], truth[16]])
    assert not reject(angle, np.full(17, VARIANCE["raw"]), line, valid).any()


def test_keep_observed_keeps_what_the_frame_shows_and_generates_the_rest():
    rng = np.random.default_rng(0)
    scene = rng.integers(60, 200, (80, 80, 3)).astype(np.uint8)
    observed = scene.copy()
    observed[10:40, 10:40] = (255, 0, 255)  # an occluder
    observed[60, 60] = 0  # a leftover impulse: the observation's, kept
    generated = np.full_like(scene, 128)
    out = keep_observed(generated, observed, expected=scene)
    assert (out[14:36, 14:36] == 128).all()  # the occluder's blob is generated
    assert np.array_equal(out[50:, 50:], observed[50:, 50:])  # the rest is the observation


def test_evidence_at_the_logs_ends_and_with_nothing_to_read(sim_log, tmp_path):
    """Intervals at the very start and end of a log, three kinds in one log, one of which hides
    the marker and the block on some frames (an occluder): every frame of every interval has
    its evidence message, the unread ones with no reading (the methods fill them as without)."""
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    inject.run(sim_log, a, inject.InjectConfig("noise", 0, 10))
    inject.run(a, b, inject.InjectConfig("occlusion", 30, 50, seed=1))
    inject.run(b, c, inject.InjectConfig("lighting", 88, 100, seed=2))
    fdd, trk, out = tmp_path / "fdd.mcap", tmp_path / "trk.mcap", tmp_path / "out.mcap"
    detect.run(c, fdd, detect.DEFAULT)
    track.run(fdd, trk, track.TrackConfig())
    res = repair.run(trk, out, RepairConfig(methods=("linear", "gp"), evidence="auto"))
    with LogReader(out) as r:
        ivs = [(iv.start_frame, iv.end_frame) for iv in r.intervals(topics.FDD_INTERVALS)]
        msgs = [json.loads(m.data) for _, _, m in r.messages([topics.REPAIR_EVIDENCE])]
        n = r.count(topics.CAMERA_IMAGE)
        assert r.count(topics.angle("gp")) == n  # every frame has an angle, the ends too
    assert ivs[0][0] == 0 and ivs[-1][1] == n and len(ivs) >= 3
    assert [m["frame"] for m in msgs] == [i for s, e in ivs for i in range(s, e)]
    assert res[0]["evidence"] == sum(m["used"] for m in msgs) > 0
    unread = [m for m in msgs if m["source"] == ""]
    assert unread and all("angle_deg" not in m and not m["used"] for m in unread)
    assert {m["source"] for m in msgs if m["frame"] >= 88} == {"gain"}  # the end's dark frames, restored


def test_a_marker_of_another_id_is_not_evidence():
    dark = np.clip(_marker_frame(-35.0).astype(np.float32) * 0.04, 0, 255).astype(np.uint8)
    det = vision.make_detector("DICT_4X4_50")
    assert read_restored(det, 3, dark, _marker_frame(0.0), False) is not None
    assert read_restored(det, 7, dark, _marker_frame(0.0), False) is None  # the log's marker is id 7: id 3 says nothing


def test_through_a_lens_a_block_half_out_of_the_frame_is_read_in_the_top_down_view():
    """Known answer: the scene of the test above seen through a strong lens (tilt, barrel). The
    block a third out of the frame, at 22 deg from above, read in the top-down view (Lens.view_maps,
    the footprint: what evidence.py does for a lens camera's partial views) is 22 deg; read on
    screen against the template of the frame beside it, which the lens bends otherwise near the
    centre, it is several degrees off."""
    from dettools.lens import Lens
    from dettools.track import Alignment

    lens = Lens(12.0, -0.12, 400.0, 320, 320)

    def camera(view):  # the top-down scene as the lens records it
        return cv2.remap(view, *lens.maps(), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)

    def top_down(img):
        return cv2.remap(img, *lens.view_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    ref, plate, hidden = camera(_block_frame(10.0)), camera(_block_frame(0.0, with_block=False)), camera(_block_frame(22.0, dx=-135))
    m = vision.detect(vision.make_detector("DICT_4X4_50"), cv2.cvtColor(ref, cv2.COLOR_BGR2GRAY), 3)
    assert m is not None and _read(hidden) is None
    centre = np.array([159.5 - 135, 159.5])  # the hidden block's centre, in the view
    corners = lens.to_view(m.corners)
    tpl = partial.Template.from_frame(top_down(ref), corners, float(vision.yaw(corners)), top_down(plate))
    yaw, _, inside = partial.read(top_down(hidden), tpl, centre + 1.5, float(vision.yaw(corners)) + 4.0, lens.footprint)
    assert yaw == pytest.approx(22.0, abs=0.6) and 0.3 < inside < 0.9
    on_screen = partial.read(hidden, partial.Template.from_frame(ref, m.corners, m.angle_deg, plate), lens.to_camera(centre[None])[0] + 1.5, m.angle_deg + 4.0)
    al = Alignment(1, 0.0, lens, float(vision.side(m.corners)))
    assert on_screen is not None and abs(float(al.angle(on_screen[0], lens.to_camera(centre[None])[0])) - 22.0) > 3.0

