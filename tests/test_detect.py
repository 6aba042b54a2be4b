"""FDD: the pure pieces by hand, and the whole pass on small sim logs with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from dettools import topics
from dettools.detect import DEFAULT, PAPER, detect, intervals, roi_lost, with_options
from dettools.errors import ConfigError, InputError
from dettools.inject import InjectConfig, inject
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


@pytest.mark.parametrize("kind", ["occlusion", "lighting", "noise", "out-of-frame"])
def test_defaults_find_the_injected_interval(sim_log, tmp_path, kind):
    src = tmp_path / "in.mcap"
    inject(sim_log, InjectConfig(kind, 60, 90, seed=1), src)
    out = tmp_path / "fdd.mcap"
    found = detect(src, DEFAULT, out)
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
    assert detect(sim_log, DEFAULT, tmp_path / "a.mcap") == []


def test_anomaly_at_the_start(sim_log, tmp_path):
    src = tmp_path / "in.mcap"
    inject(sim_log, InjectConfig("occlusion", 0, 25, seed=2), src)
    found = detect(src, DEFAULT, tmp_path / "fdd.mcap")
    assert len(found) == 1 and found[0].start_frame == 0 and abs(found[0].end_frame - 25) <= 3, found


def test_paper_preset_runs_algorithm_1(sim_log, tmp_path):
    src = tmp_path / "in.mcap"
    inject(sim_log, InjectConfig("occlusion", 60, 90, seed=1), src)
    found = detect(src, PAPER, tmp_path / "fdd.mcap")
    # T = 100 and the k-th missing frame: found later than it began, if at all
    assert all(iv.start_frame > 60 for iv in found)


def test_refuses_a_log_that_already_has_fdd(sim_log, tmp_path):
    detect(sim_log, DEFAULT, tmp_path / "a.mcap")
    with pytest.raises(InputError, match="already has /fdd/intervals"):
        detect(tmp_path / "a.mcap", DEFAULT, tmp_path / "b.mcap")


def test_band_strips_cover_the_edge_mask_exactly():
    from dettools.detect import band_strips, edge_mask

    h, w, B = 90, 120, 10
    cover = np.zeros((h, w), int)
    for (oy, ox), (iy, ix) in band_strips(h, w, B, pad=4):
        region = np.zeros((oy.stop - oy.start, ox.stop - ox.start), int)
        region[iy, ix] = 1
        cover[oy, ox] += region
    assert (cover == edge_mask(h, w, B)).all()  # every mask pixel once, nothing else
