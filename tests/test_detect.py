"""FDD: the pure pieces by hand, and the whole pass on small sim logs with a known answer."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from dettools import inject, registry, topics
from dettools.detect import DEFAULT, PAPER, intervals, roi_lost, run, with_options
from dettools.errors import ConfigError, InputError
from dettools.inject import InjectConfig
from dettools.log import LogReader
from dettools.metrics import interval_iou


def test_roi_lost_counts_from_the_first_missing_frame():
    roi = np.array([1, 1, 0, 0, 0, 1, 0, 0, 1], bool)
    assert roi_lost(roi, 3, backfill=True).astype(int).tolist() == [0, 0, 1, 1, 1, 0, 0, 0, 0]
    # Algorithm 1 as written marks the k-th missing frame and on
    assert roi_lost(roi, 3, backfill=False).astype(int).tolist() == [0, 0, 0, 0, 1, 0, 0, 0, 0]
    assert roi_lost(np.zeros(4, bool), 3, True).all()  # a log that starts without the marker


def test_intervals_are_half_open_and_merge_small_gaps():
    f = np.array([0, 1, 1, 0, 0, 1, 0, 0, 0, 1], bool)
    assert intervals(f, 0) == [(1, 3), (5, 6), (9, 10)]
    assert intervals(f, 2) == [(1, 6), (9, 10)]


def test_config_checks():
    with pytest.raises(ConfigError, match="`baseline` must be 'first' or 'running'"):
        with_options("default", baseline="median")
    with pytest.raises(ConfigError, match="`dictionary` must be an OpenCV ArUco dictionary"):
        with_options("default", dictionary="DICT_NOPE")
    assert with_options("paper").threshold == 100 and with_options("paper", k=5).k == 5


@pytest.mark.parametrize("kind", registry.KINDS)
def test_defaults_find_the_injected_interval(sim_log, tmp_path, kind):
    src = tmp_path / "in.mcap"
    inject.run(sim_log, src, InjectConfig(kind, 60, 90, seed=1))
    out = tmp_path / "fdd.mcap"
    found = run(src, out, DEFAULT)
    assert len(found) == 1 and interval_iou((found[0].start_frame, found[0].end_frame), (60, 90)) >= 0.9, found
    with LogReader(out) as r:
        assert r.count(topics.FDD_SCORE) == r.count(topics.CAMERA_IMAGE) == r.count(topics.FDD_ANNOTATIONS) == 100
        image_times = [m.log_time for _, _, m in r.messages([topics.CAMERA_IMAGE], log_time_order=True)]
        ann_times = [m.log_time for _, _, m in r.messages([topics.FDD_ANNOTATIONS], log_time_order=True)]
        assert ann_times == image_times  # Foxglove draws annotations on the image of the same stamp
        (iv,) = r.intervals(topics.FDD_INTERVALS)
        assert iv.start_ns == image_times[iv.start_frame]
        assert r.channels()[topics.FDD_INTERVALS].metadata["tool"] == "det detect"


def test_clean_log_has_no_interval(sim_log, tmp_path):
    assert run(sim_log, tmp_path / "a.mcap", DEFAULT) == []


def test_anomaly_at_the_start(sim_log, tmp_path):
    src = tmp_path / "in.mcap"
    inject.run(sim_log, src, InjectConfig("occlusion", 0, 25, seed=2))
    found = run(src, tmp_path / "fdd.mcap", DEFAULT)
    assert len(found) == 1 and found[0].start_frame == 0 and abs(found[0].end_frame - 25) <= 3, found


def test_paper_preset_runs_algorithm_1(sim_log, tmp_path):
    src = tmp_path / "in.mcap"
    inject.run(sim_log, src, InjectConfig("occlusion", 60, 90, seed=1))
    found = run(src, tmp_path / "fdd.mcap", PAPER)
    # T = 100 and the k-th missing frame: found, but later than it began
    assert found and all(iv.start_frame > 60 for iv in found), found


def test_refuses_a_log_that_already_has_fdd(sim_log, tmp_path):
    run(sim_log, tmp_path / "a.mcap", DEFAULT)
    with pytest.raises(InputError, match="already has /fdd/intervals"):
        run(tmp_path / "a.mcap", tmp_path / "b.mcap", DEFAULT)


def test_band_strips_cover_the_edge_mask_exactly():
    from dettools.detect import band_strips, edge_mask

    h, w, B = 90, 120, 10
    cover = np.zeros((h, w), int)
    for (oy, ox), (iy, ix) in band_strips(h, w, B, pad=4):
        region = np.zeros((oy.stop - oy.start, ox.stop - ox.start), int)
        region[iy, ix] = 1
        cover[oy, ox] += region
    assert (cover == edge_mask(h, w, B)).all()  # every mask pixel once, nothing else


def test_no_marker_at_all_is_a_clear_error(blank_log, tmp_path):
    # one place decides the marker (vision.identify): detect raises where track does
    with pytest.raises(InputError, match="no ArUco marker found on /camera/image"):
        run(blank_log, tmp_path / "fdd.mcap", DEFAULT)
    assert not (tmp_path / "fdd.mcap").exists()


def test_missing_image_topic_and_progress(sim_log, tmp_path):
    with pytest.raises(InputError, match="/camera/other"):
        run(sim_log, tmp_path / "a.mcap", with_options("default", image_topic="/camera/other"))
    seen = []
    run(sim_log, tmp_path / "b.mcap", DEFAULT, progress=lambda done, total: seen.append((done, total)))
    assert seen[0] == (1, 200) and seen[-1] == (200, 200) and len(seen) == 200  # two passes of 100 frames
    with LogReader(tmp_path / "b.mcap") as r:
        params = json.loads(r.channels()[topics.FDD_INTERVALS].metadata[topics.PROV_PARAMETERS])
    assert params["image_topic"] == topics.CAMERA_IMAGE and params["dictionary_used"] == "DICT_4X4_50" and params["recent_frames"] == 5


@pytest.mark.parametrize("kinds", [("occlusion", "noise"), ("out-of-frame", "lighting")])
def test_the_backward_pass_decoding_few_frames_is_the_pass_over_every_frame(sim_log, tmp_path, kinds, monkeypatch):
    """Scorer.backward takes D outside its runs from the forward pass and decodes only where it
    compares frames anew, and not even there where the forward pass kept the frame's strips
    (score.Kept); its D on every frame equals the running baseline's over every decoded frame
    (the plain backward pass, here by hand), on logs with runs, onsets and noisy frames, with
    the strips kept and without."""
    from dettools import vision
    from dettools.detect import score
    from dettools.log import messages

    scoring = sys.modules["dettools.detect.score"]
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    inject.run(sim_log, a, InjectConfig(kinds[0], 0, 20, seed=3))
    inject.run(a, b, InjectConfig(kinds[1], 55, 80, seed=4))
    real = messages.decode_image
    with LogReader(b) as r:
        dictionary, marker_id = vision.identify(r, DEFAULT.image_topic, DEFAULT.dictionary, DEFAULT.marker_id)
        got = {}
        for kept in (0, scoring.KEPT_BYTES):
            decodes: list[int] = []
            monkeypatch.setattr(scoring, "KEPT_BYTES", kept)
            monkeypatch.setattr(messages, "decode_image", lambda d, scale=1, seen=decodes: seen.append(1) or real(d, scale))
            scorer, sc, _ = score(r, DEFAULT, dictionary, marker_id)
            got[kept] = sc.d_back, len(decodes)
        n = len(sc.d)
        assert sc.d_back.any() and sc.noise.any() == ("noise" in kinds)
        assert got[0][1] < n + 15 + n // 2  # the forward pass, the reference frames, and fewer than half again
        assert got[scoring.KEPT_BYTES][1] < got[0][1]  # fewer with the strips kept
        monkeypatch.setattr(messages, "decode_image", real)
        base, d_ref = scorer.baseline(), np.zeros(n, np.int64)
        for i, _, img in r.frames(DEFAULT.image_topic, reverse=True, scale=scorer.scale):
            d_ref[i], _ = base(scorer.view(scorer.cut(img, None), sc.corners[i]), bool(sc.noise[i]))
    for d_back, _ in got.values():
        assert np.array_equal(d_back, d_ref)


def test_the_kept_strips_hold_a_flagged_frame_its_neighbours_and_stay_within_their_budget(monkeypatch):
    """score.Kept: a flagged frame, the frame after it and the RECENT frames before it are kept
    (copies), each given once; the frames before are fewer where their strips would pass a
    quarter of the budget, and nothing is kept past the budget."""
    scoring = sys.modules["dettools.detect.score"]
    monkeypatch.setattr(scoring, "KEPT_BYTES", 4 * 10 * 1000)  # a quarter holds 10 frames of 1000 bytes
    kept = scoring.Kept()
    frame = [np.zeros(1000, np.uint8)]
    for i in range(30):
        kept.offer(i, frame, flagged=i == 20)
    assert sorted(kept.strips) == list(range(10, 22))  # 10 before, the flagged one, the one after
    assert kept.strips[20][0] is not frame[0] and kept.take(20) is not None and kept.take(20) is None
    for i in range(30, 100):
        kept.offer(i, frame, flagged=True)
    assert kept.bytes == scoring.KEPT_BYTES and len(kept.strips) == 40 and 99 not in kept.strips  # full: the last not kept


def test_the_half_size_decode_reads_the_marker_where_the_full_frame_does_and_finds_the_same_interval(sim_log_720, tmp_path):
    """decode_scale 2 (the default) against 1 on a 720 px log: the marker on the same frames,
    its corners in the full frame's pixels (frame_px: no half-pixel bias, which a plain x2
    would leave), and the same interval on a log with an occlusion."""
    from dettools import vision
    from dettools.detect import score

    src = tmp_path / "i.mcap"
    inject.run(sim_log_720, src, InjectConfig("occlusion", 40, 60, seed=2))
    got = {}
    with LogReader(src) as r:
        dictionary, marker_id = vision.identify(r, DEFAULT.image_topic)
        for s in (1, 2):
            scorer, got[s], _ = score(r, with_options("default", decode_scale=s), dictionary, marker_id)
            assert scorer.scale == s and scorer.shape == (720 // s, 720 // s)
    full, half = got[1], got[2]
    outside = np.r_[0:40, 60:80]  # inside the occlusion a half-hidden marker may be read by one alone
    assert np.array_equal(full.roi[outside], half.roi[outside]) and full.roi[outside].all()
    dxy = (half.corners - full.corners)[outside].reshape(-1, 2)
    assert np.all(np.abs(dxy.mean(axis=0)) < 0.1) and np.median(np.linalg.norm(dxy, axis=1)) < 0.6
    found = [[(iv.start_ns, iv.end_ns) for iv in run(src, tmp_path / f"d{s}.mcap", with_options("default", decode_scale=s))] for s in (1, 2)]
    assert found[0] == found[1] and len(found[0]) == 1


def test_a_small_frame_is_decoded_whole(sim_log):
    """A 240 px log: a half-size decode would leave 120 px, under MIN_DECODED_SIDE, so FDD reads
    the full frames there."""
    from dettools.detect import decode_scale

    with LogReader(sim_log) as r:
        assert decode_scale(r, DEFAULT) == 1 and decode_scale(r, with_options("default", decode_scale=8)) == 1
