"""dettools.log.spans: a log's time spans on several processes give the single pass's result,
on a toy pass whose state is known, and on detect and track themselves (the same bytes)."""

from __future__ import annotations

import numpy as np
import pytest

from dettools import detect, inject, track
from dettools.inject import InjectConfig
from dettools.log import spans
from dettools.log.spans import Part, Span

from .conftest import sha256

# the toy pass: frame i at 10 i ns; its output is how many frames in a row up to it were positive,
# which is also its state (a span that starts cold inside a long positive run is wrong until a 0)
X = np.array([0, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 1, 0, 1, 1, 1, 0, 0, 1, 1, 1, 1, 1, 1])


def _toy(span: Span) -> Part:
    t = np.arange(len(X)) * 10
    lo = 0 if span.read_from is None else int(np.searchsorted(t, span.read_from))
    hi = len(X) if span.end_ns is None else int(np.searchsorted(t, span.end_ns))
    run, out = 0, []
    for x in X[lo:hi]:
        run = run + 1 if x > 0 else 0
        out.append(run)
    return Part(t[lo:hi], {"run": np.array(out)}, list(out))


def test_stitch_gives_the_single_pass_and_reads_a_span_again_where_it_must():
    whole = _toy(Span(None, None)).rows["run"]
    plan = [Span(None, 80), Span(80, 160, 20), Span(160, 240, 20), Span(240, None, 20)]
    redone = []

    def redo(span):
        redone.append(span)
        return _toy(span)

    got = spans.stitch([_toy(s) for s in plan], plan, redo)
    assert np.array_equal(got.rows["run"], whole) and np.array_equal(got.times, np.arange(len(X)) * 10)
    # the span from 80 ns starts cold inside the run of frames 4-14: read again from further back
    # (once); the others agree within their warm-up (a 0 in it)
    assert [(s.start_ns, s.warm_ns) for s in redone] == [(80, 80)]
    # without the warm-up agreeing anywhere, the stitch is wrong: the check is what makes it right
    cold = [_toy(s) for s in plan]
    assert not np.array_equal(np.concatenate([p.rows["run"][-p.own(s):] for p, s in zip(cold, plan)]), whole)


def test_a_span_without_frames_of_its_own_adds_nothing():
    plan = [Span(None, 100), Span(100, 100, 20), Span(100, None, 20)]  # the middle one is empty
    got = spans.stitch([_toy(s) for s in plan], plan, _toy)
    assert np.array_equal(got.rows["run"], _toy(Span(None, None)).rows["run"])


def test_plan_splits_only_a_long_enough_log(sim_log, monkeypatch):
    from dettools.log import LogReader

    with LogReader(sim_log) as r:
        assert spans.plan(r, "/camera/image", 2) == [Span(None, None)]  # 100 frames < 2 MIN_SPAN
        monkeypatch.setattr(spans, "MIN_SPAN", 20)
        plan = spans.plan(r, "/camera/image", 2)
        assert len(plan) == 2 * spans.SPANS_PER_JOB and spans.plan(r, "/camera/image", 1) == [Span(None, None)]
        assert plan[0].start_ns is None and plan[-1].end_ns is None
        assert all(a.end_ns == b.start_ns and b.warm_ns > 0 for a, b in zip(plan, plan[1:]))


@pytest.mark.parametrize("kind", ["occlusion", "out-of-frame"])
def test_detect_and_track_on_two_processes_write_the_same_log(sim_log, tmp_path, monkeypatch, kind):
    # spans of 25 frames and a warm-up of 2: the anomaly over 60:90 crosses a seam, where a span
    # starts inside a run and must be read again
    monkeypatch.setattr(spans, "MIN_SPAN", 20)
    monkeypatch.setattr(spans, "WARM_FRAMES", 2)
    redone, stitch = [], spans.stitch

    def spy(parts, plan, redo):
        return stitch(parts, plan, lambda s: redone.append(s) or redo(s))

    monkeypatch.setattr(spans, "stitch", spy)
    raw = tmp_path / "raw.mcap"
    inject.run(sim_log, raw, InjectConfig(kind, 60, 90))
    with_jobs = {}
    for jobs in (1, 2):
        d, t = tmp_path / f"d{jobs}.mcap", tmp_path / f"t{jobs}.mcap"
        with_jobs[jobs] = detect.run(raw, d, detect.DEFAULT, jobs=jobs)
        track.run(raw, t, track.TrackConfig(), jobs=jobs)  # its own scan: every frame decoded for ArUco
    assert [(iv.start_frame, iv.end_frame) for iv in with_jobs[2]] == [(iv.start_frame, iv.end_frame) for iv in with_jobs[1]]
    assert with_jobs[1] and sha256(tmp_path / "d1.mcap") == sha256(tmp_path / "d2.mcap")
    assert sha256(tmp_path / "t1.mcap") == sha256(tmp_path / "t2.mcap")
    assert redone  # some span was read again (detect's, which starts inside the anomaly's run)


def test_the_jobs_option_on_one_log_reads_its_spans(sim_log, tmp_path, monkeypatch):
    from click.testing import CliRunner

    from dettools.cli import main

    monkeypatch.setattr(spans, "MIN_SPAN", 20)
    calls, run = [], spans.run
    monkeypatch.setattr(spans, "run", lambda *a, **k: calls.append(a[3]) or run(*a, **k))
    for jobs in ("1", "2"):
        res = CliRunner().invoke(main, ["process", str(sim_log), "--method", "spline", "-o", str(tmp_path / f"p{jobs}.mcap"), "--jobs", jobs])
        assert res.exit_code == 0, res.output
    assert calls == [2, 2]  # detect's and track's passes, on two processes
    with_jobs = [_messages(tmp_path / f"p{jobs}.mcap") for jobs in "12"]
    assert with_jobs[0] == with_jobs[1]


def _messages(path) -> list:
    from dettools.log import LogReader

    with LogReader(path) as r:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in r.messages(log_time_order=True)]


def test_the_workers_kept_strips_spare_the_backward_pass_its_decoding(sim_log, tmp_path, monkeypatch):
    """The strips each span's worker kept (score.Kept) come back with its part, so the parent's
    backward pass decodes fewer frames than with none kept; the scores are the same."""
    import sys

    from dettools import vision
    from dettools.log import LogReader, messages

    scoring = sys.modules["dettools.detect.score"]
    monkeypatch.setattr(spans, "MIN_SPAN", 20)
    raw = tmp_path / "raw.mcap"
    inject.run(sim_log, raw, InjectConfig("occlusion", 60, 90))
    real, got = messages.decode_image, {}
    with LogReader(raw) as r:
        dictionary, marker_id = vision.identify(r, detect.DEFAULT.image_topic, None, None)
        for kept in (scoring.KEPT_BYTES, 0):  # the parent's budget: the workers keep theirs either way
            decodes: list[int] = []
            monkeypatch.setattr(scoring, "KEPT_BYTES", kept)
            monkeypatch.setattr(messages, "decode_image", lambda d, scale=1, seen=decodes: seen.append(1) or real(d, scale))
            _, sc, _ = detect.score(r, detect.DEFAULT, dictionary, marker_id, jobs=2)
            got[kept] = sc.d_back.copy(), len(decodes)
    (with_kept, n_with), (without, n_without) = got.values()
    assert np.array_equal(with_kept, without) and with_kept.any()
    assert n_with < n_without


def test_a_spans_scan_reuses_the_markers_det_detect_read(sim_log, tmp_path, monkeypatch):
    """A worker's scan of a span (frames numbered from its own first) takes each frame's marker
    from det detect's marker channel, matched by log time and CRC-32, as the whole log's scan
    does: no frame decoded, the same corners."""
    from dettools import vision
    from dettools.log import LogReader, messages

    fdd = tmp_path / "fdd.mcap"
    detect.run(sim_log, fdd, detect.DEFAULT)  # 240 px frames: decoded whole, so their markers are written
    with LogReader(fdd) as r:
        dictionary, marker_id = vision.identify(r, "/camera/image")
        det = vision.make_detector(dictionary)
        whole = [c for _, _, c in vision.scan_messages(r, "/camera/image", det, marker_id)]
        t = r.frame_times("/camera/image")
        decodes: list[int] = []
        real = messages.decode_gray
        monkeypatch.setattr(messages, "decode_gray", lambda d: decodes.append(1) or real(d))
        got = [c for _, _, c in vision.scan_messages(r, "/camera/image", det, marker_id, Span(int(t[40]), int(t[70]), int(t[40] - t[30])))]
    assert not decodes and len(got) == 40
    assert all((a is None and b is None) or np.array_equal(a, b) for a, b in zip(got, whole[30:70]))
