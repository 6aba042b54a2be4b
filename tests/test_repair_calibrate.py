"""Calibrated bands and self-validation (dettools/repair/bands/calibrate.py, validate.py): the conformal
band's coverage on synthetic series of known noise, the stretches a log yields, the kind an
interval shows, and `det repair --method auto` on a log of known answer."""

from __future__ import annotations

import collections
import json

import cv2
import numpy as np
import pytest

from dettools import detect, inject, registry, repair, topics, track, vision
from dettools.log import LogReader
from dettools.repair.bands import calibrate, validate
from dettools.repair.config import RepairConfig
from dettools.repair.series import angles, baselines


def _errors(rng, m: int, growth: float = 0.2):
    """m synthetic fill errors whose spread grows with the distance to the nearest observation:
    sd = 0.1 + growth * d deg, d uniform in 0..30 frames (the answer: |e| / sd is |N(0, 1)|)."""
    d = rng.integers(0, 31, m)
    sd = 0.1 + growth * d
    return rng.normal(0, sd), sd, d


@pytest.mark.parametrize("coverage", [0.5, 0.8, 0.9, 0.95])
def test_the_conformal_band_covers_fresh_errors_at_its_nominal_rate(coverage):
    rng = np.random.default_rng(0)
    err, _, d = _errors(rng, 20000)
    cal = calibrate.Calibration.from_errors(err, np.ones_like(err), d)  # unnormalised, binned by distance
    e2, _, d2 = _errors(rng, 20000)
    lo, hi = cal.band(np.zeros_like(e2), np.ones_like(e2), d2, coverage, target_var=0.0)  # the conformal band alone
    got = np.mean((e2 >= lo) & (e2 <= hi))
    assert abs(got - coverage) < 0.03
    # in every bin, not only pooled: the band follows the error's growth with distance
    for k in range(len(calibrate.BINS)):
        inb = calibrate.bin_of(d2) == k
        assert abs(np.mean((e2[inb] >= lo[inb]) & (e2[inb] <= hi[inb])) - coverage) < 0.06


def test_the_trackers_own_error_widens_the_band_to_cover_the_truth():
    # scores against a tracked angle y = truth + e_track; the fill's error against the truth is
    # the scored error plus an independent tracker error of TARGET_VARIANCE (known answer)
    rng = np.random.default_rng(6)
    err, _, d = _errors(rng, 20000, growth=0.02)
    cal = calibrate.Calibration.from_errors(err, np.ones_like(err), d)
    e2, _, d2 = _errors(rng, 20000, growth=0.02)
    truth_err = e2 + rng.normal(0, np.sqrt(calibrate.TARGET_VARIANCE), e2.size)
    lo, hi = cal.band(np.zeros_like(e2), np.ones_like(e2), d2, 0.9)
    near = d2 <= 2  # where the fill's own error is smallest, the tracker's matters most
    assert abs(np.mean((truth_err[near] >= lo[near]) & (truth_err[near] <= hi[near])) - 0.9) < 0.03
    lo0, hi0 = cal.band(np.zeros_like(e2), np.ones_like(e2), d2, 0.9, target_var=0.0)
    assert np.mean((truth_err[near] >= lo0[near]) & (truth_err[near] <= hi0[near])) < 0.8  # without it, short


def test_normalised_by_a_true_spread_the_quantile_is_the_gaussians():
    rng = np.random.default_rng(1)
    err, sd, d = _errors(rng, 5000)
    q = calibrate.Calibration.from_errors(err, sd, d).quantile(0.9)
    assert np.allclose(q, 1.645, atol=0.15)


def test_a_band_that_too_few_scores_cannot_claim_is_infinite():
    cal = calibrate.Calibration.from_errors(np.array([0.1, 0.2, 0.3]), np.ones(3), np.zeros(3))
    assert np.isinf(cal.quantile(0.9)).all()  # 3 scores: the ceil(4 * 0.9) = 4th smallest does not exist
    assert np.isfinite(cal.quantile(0.5)).all()


def test_the_reference_survives_its_json_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    err, sd, d = _errors(rng, 4000)
    cal = calibrate.Calibration.from_errors(err, sd, d)
    back = calibrate.Calibration.from_json(json.loads(json.dumps(cal.to_json(points=100))))
    assert back.source == "reference"
    assert np.allclose(back.quantile(0.9), cal.quantile(0.9), rtol=0.05)


def test_distance_to_the_nearest_observation():
    obs = np.array([1, 0, 0, 0, 1, 0, 0], bool)
    assert calibrate.distance(obs).tolist() == [0, 1, 2, 1, 0, 1, 2]


def test_stretches_avoid_the_intervals_and_keep_context():
    n = 200
    inside = np.zeros(n, bool)
    inside[90:120] = True
    ok = np.ones(n, bool)
    got = validate.stretches(inside, ok, 30, 6)
    assert 3 <= len(got) <= 6
    for a, b in got:
        assert b - a == 30
        assert not inside[a - validate.MIN_CONTEXT : b + validate.MIN_CONTEXT].any()
        assert a >= validate.MIN_CONTEXT and b + validate.MIN_CONTEXT <= n
    # a log too short round a long interval yields none
    inside2 = np.zeros(150, bool)
    inside2[52:97] = True
    assert validate.stretches(inside2, np.ones(150, bool), 45, 6) == []
    # ... of its own length; longest() takes the longest that fits, down to SHORTEST of it
    short = validate.longest(inside2, np.ones(150, bool), 45, 6)
    assert len(short) == calibrate.MIN_STRETCHES and all(b - a == 52 - 2 * validate.MIN_CONTEXT for a, b in short)
    assert all(not inside2[a - validate.MIN_CONTEXT : b + validate.MIN_CONTEXT].any() for a, b in short)
    inside3 = np.zeros(100, bool)
    inside3[30:70] = True  # 30 frames each side: 20 with the context, under 0.75 x 40
    assert validate.longest(inside3, np.ones(100, bool), 40, 6) == []
    # a damaged interval record (its end not after its start) stands for nothing
    assert validate.stretches(inside, ok, -6, 6) == [] and validate.stretches(inside, ok, 0, 6) == []


def test_auto_weighs_the_candidates_by_their_errors_and_calibrates_the_combination():
    """Two candidates of known error (sd 0.5 and 1.0 deg, independent) on six stretches: the
    weights are 1/MSE^2 (16:1), the combination's band, calibrated leave-one-stretch-out, covers
    fresh errors of the same candidates at about its nominal rate."""
    rng = np.random.default_rng(11)
    L = 40
    spans = [(10 + 60 * k, 10 + 60 * k + L) for k in range(6)]
    val = validate.Validation([(400, 400 + L)], ["occlusion"], [validate.Stretch(0, sp, "occlusion") for sp in spans])
    sd = {"a": 0.5, "b": 1.0}
    d = np.minimum(np.arange(L) + 1, L - np.arange(L))  # frames into the gap
    for k in range(6):
        for c in sd:
            val.record(c, k, rng.normal(0, sd[c], L), np.ones(L), d)
    w, cal = calibrate.blend(val, 0, ["a", "b"])
    assert 0.85 < w["a"] < 0.99 and abs(w["a"] + w["b"] - 1) < 1e-9
    fresh = sum(w[c] * rng.normal(0, sd[c], (4000, L)) for c in sd)  # the combination's error on fresh intervals
    lo, hi = cal.band(np.zeros(L), np.ones(L), d, 0.9, target_var=0.0)
    cover = float(((fresh >= lo) & (fresh <= hi)).mean())
    assert 0.84 <= cover <= 0.96, cover
    assert float(fresh.std()) < 0.5  # better than the better candidate alone
    # too few stretches, or one candidate: no combination (auto takes the single best)
    assert calibrate.blend(val, 0, ["a"]) is None
    few = validate.Validation(val.intervals, val.kinds, val.stretches[:2], val.errors)
    assert calibrate.blend(few, 0, ["a", "b"]) is None


def test_the_kind_an_interval_shows():
    rng = np.random.default_rng(3)
    plate = rng.integers(60, 120, (64, 64, 3)).astype(np.uint8)
    ref = plate.copy()
    ref[26:38, 26:38] = 230  # the block
    assert validate.kind_of("impulse-noise", ref, ref, plate) == "noise"
    assert validate.kind_of("grain", ref, ref, plate) == "gaussian" and validate.kind_of("shake", ref, ref, plate) == "shake"
    assert validate.kind_of("roi-lost", (ref * 0.1).astype(np.uint8), ref, plate) == "lighting"
    assert validate.kind_of("roi-lost", plate.copy(), ref, plate) == "out-of-frame"
    occluded = ref.copy()
    occluded[:, :40] = 30
    assert validate.kind_of("edge-intrusion", occluded, ref, plate) == "occlusion"


def test_the_kalman_and_gp_spread_grows_into_the_gap():
    t = np.arange(150) / 30
    rng = np.random.default_rng(5)
    y = 20 * np.sin(2 * np.pi * 0.3 * t + 0.4 * t**2) + rng.normal(0, 0.15, 150)  # no single period to lock on
    known = np.r_[0:60, 90:150]
    for m in ("kalman", "gp"):
        _, sd = baselines.fill_spread(m, t[known], y[known], t[60:90])
        assert sd[15] > 2 * sd[0]  # the middle of the gap is the least known


@pytest.fixture(scope="module")
def occluded(tmp_path_factory):
    """A 200-frame session (240 px) with a 0.5 s occlusion at frames 120:135, detected and tracked."""
    from dettools.record.sim import SimConfig, record_sim

    d = tmp_path_factory.mktemp("calib")
    raw, inj, fdd, trk = (d / f"{x}.mcap" for x in ("raw", "inj", "fdd", "trk"))
    record_sim(SimConfig(speed="L2", seed=4, seconds=200 / 30, width=240, height=240), raw)
    inject.run(raw, inj, inject.InjectConfig("occlusion", 120, 135, seed=4))
    detect.run(inj, fdd, detect.DEFAULT)
    track.run(fdd, trk, track.TrackConfig())
    return trk


def test_auto_writes_the_chosen_method_with_a_band_calibrated_on_the_log(occluded, tmp_path):
    out = tmp_path / "auto.mcap"
    repair.run(occluded, out, RepairConfig(methods=("auto",), candidates=("linear", "gp", "kalman"), stretches=4))
    with LogReader(out) as r:
        ivs = r.intervals(topics.FDD_INTERVALS)
        par = next(p for p in reversed(r.passes()) if p.get(topics.PROV_TOOL) == "det repair")[topics.PROV_PARAMETERS]
        msgs = [json.loads(m.data) for _, _, m in r.messages([topics.angle("auto")])]
        assert {topics.angle(m) for m in ("linear", "gp", "kalman")} <= set(r.channels())
        cand = {c: {m["frame"]: m["angle_deg"] for _, _, msg in r.messages([topics.angle(c)]) for m in [json.loads(msg.data)]}
                for c in ("linear", "gp", "kalman")}
    v = par["validation"]
    assert len(v) == len(ivs) >= 1
    for iv, rec in zip(ivs, v):
        assert len(rec["stretches"]) >= calibrate.MIN_STRETCHES  # long enough round it to calibrate itself
        # combined by the self-validated errors: weights 1/MSE^2, so the least RMSE weighs most
        assert rec["chosen"] == calibrate.BLEND and abs(sum(rec["weights"].values()) - 1) < 1e-3
        best = min(("linear", "gp", "kalman"), key=lambda m: rec["rmse_deg"][m])
        assert max(rec["weights"], key=rec["weights"].get) == best
        inside = [m for m in msgs if iv.start_frame <= m["frame"] < iv.end_frame]
        assert inside and all(m["method"] == calibrate.BLEND and m["band"] == "log" and m["low_deg"] <= m["angle_deg"] <= m["high_deg"] for m in inside)
        for m in inside:  # the angle written is the weighted mean of the candidates' (to the weights' rounding)
            mix = sum(w * cand[c][m["frame"]] for c, w in rec["weights"].items())
            assert abs(m["angle_deg"] - mix) < 0.01
    outside = [m for m in msgs if not any(iv.start_frame <= m["frame"] < iv.end_frame for iv in ivs)]
    assert all("low_deg" not in m for m in outside)  # a band is a claim about the anomalous frames only
    from dettools.info import info

    assert info(out)["validation"] == v  # det info shows where each band came from


def test_without_stretches_every_band_is_the_references_and_says_so(occluded, tmp_path):
    out = tmp_path / "ref.mcap"
    repair.run(occluded, out, RepairConfig(methods=("gp",), stretches=0))
    with LogReader(out) as r:
        msgs = [json.loads(m.data) for _, _, m in r.messages([topics.angle("gp")])]
    banded = [m for m in msgs if "low_deg" in m]
    assert banded and all(m["band"] == "reference" for m in banded)


def test_auto_is_a_method_with_its_candidates():
    cfg = RepairConfig(methods=("auto",), candidates=("gp", "diffusion"))
    assert cfg.methods == ("gp", "diffusion", "auto") and cfg.frame_methods == ("diffusion",)
    assert registry.AUTO not in registry.METHODS
    with pytest.raises(Exception, match="candidates"):
        RepairConfig(methods=("auto",), candidates=("nope",))


def test_the_shipped_reference_holds_every_candidate_both_ways():
    doc = json.loads(calibrate.REFERENCE.read_text())
    assert doc["command"].startswith("det calibrate")
    for mode in registry.EVIDENCE:
        for m in registry.AUTO_CANDIDATES:  # the shipped one holds auto's candidates (dettools/models/README.md)
            cal = calibrate.reference(m, mode)
            assert cal is not None and cal.source == "reference", (mode, m)
            assert np.isfinite(cal.quantile(0.9)).all()  # enough scores in every bin, pooled where sparse
            assert calibrate.reference_rmse(m, mode) > 0


def test_intervals_of_one_length_and_kind_share_their_stretches(tmp_path):
    """Two occlusions of 15 frames and a frozen stretch of 10: the occlusions have the same
    stretches (stretches() depends on the length alone), degraded by the same kind, so they are
    made and scored once and both intervals take them; the frozen interval has its own."""
    from dettools.record.sim import SimConfig, record_sim

    raw, a, b, c, fdd, trk = (tmp_path / f"{x}.mcap" for x in ("raw", "a", "b", "c", "fdd", "trk"))
    record_sim(SimConfig(speed="L2", seed=6, seconds=300 / 30, width=240, height=240), raw)
    inject.run(raw, a, inject.InjectConfig("occlusion", 60, 75, seed=1))
    inject.run(a, b, inject.InjectConfig("occlusion", 220, 235, seed=2))
    inject.run(b, c, inject.InjectConfig("frozen", 140, 150, seed=3))
    detect.run(c, fdd, detect.DEFAULT)
    track.run(fdd, trk, track.TrackConfig())
    with LogReader(trk) as r:
        _, angle, valid = angles.tracked(r, trk)
        val = validate.prepare(r, angle, valid, 6, evidence=True)
    assert val.intervals == [(60, 75), (140, 150), (220, 235)]
    assert val.kinds == ["occlusion", "frozen", "occlusion"]
    assert val.of(0) == val.of(2) and len(val.of(0)) >= calibrate.MIN_STRETCHES
    assert set(val.of(1)).isdisjoint(val.of(0)) and len(val.stretches) == len(val.of(0)) + len(val.of(1))
    out = tmp_path / "gp.mcap"
    repair.run(trk, out, RepairConfig(methods=("gp",)))
    with LogReader(out) as r:
        msgs = [json.loads(m.data) for _, _, m in r.messages([topics.angle("gp")])]
    for s, e in val.intervals:  # each interval's band calibrated on the log's own stretches
        inside = [m for m in msgs if s <= m.get("frame", -1) < e]
        assert len(inside) == e - s and all(m["band"] == "log" for m in inside)


def test_each_degraded_frame_is_read_once(occluded, monkeypatch):
    """ArUco reads a stretch's degraded frame once: its evidence takes that reading, rather
    than decoding the frame's luma and searching it again."""
    from dettools.log import messages

    real, seen = messages.decode_gray, collections.Counter()

    def counting(data):
        seen[bytes(data)] += 1
        return real(data)

    monkeypatch.setattr(messages, "decode_gray", counting)
    with LogReader(occluded) as r:
        _, angle, valid = angles.tracked(r, occluded)
        val = validate.prepare(r, angle, valid, 4, evidence=True)
    degraded = {bytes(d) for st in val.stretches for i, d in st.jpeg.items() if st.span[0] <= i < st.span[1]}
    assert len(degraded) >= 4 * 15 - 5  # the stretches' frames, degraded and encoded (a few may encode alike)
    assert all(seen[d] == 1 for d in degraded)
    assert any(not np.isnan(st.evidence.angle[st.span[0]:st.span[1]]).all() for st in val.stretches)  # and read


def test_the_frame_repair_scored_by_its_prior_errs_as_its_prior_and_widens_by_its_departure(occluded, tmp_path):
    """--frame-bands prior (the default): the shipped diffusion model (its warp prior the GP) is
    scored on each stretch by its prior's fill, not repaired there, and the band on the interval
    is widened on each side by each repaired frame's departure from its prior (measured there:
    not zero inside, zero outside). The premise, checked against the model's own repair of the
    stretches (--frame-bands model): its departure from the prior there is of the size the pass
    measures on the interval."""
    got = {}
    for by in ("prior", "model"):
        keep: list = []
        out = tmp_path / f"{by}.mcap"
        repair.run(occluded, out, RepairConfig(methods=("diffusion",), stretches=4, frame_bands=by), keep=keep)
        with LogReader(out) as r:
            par = next(p for p in reversed(r.passes()) if p.get(topics.PROV_TOOL) == "det repair")[topics.PROV_PARAMETERS]
            msgs = [json.loads(m.data) for _, _, m in r.messages([topics.angle("diffusion")])]
        assert par["bands_by"] == by
        got[by] = (keep[0], msgs)
    kept_p, kept_m = got["prior"][0], got["model"][0]
    assert set(kept_p.validation.errors["diffusion"]) == set(kept_m.validation.errors["diffusion"])
    diff = np.concatenate([kept_p.validation.errors["diffusion"][k][0] - kept_m.validation.errors["diffusion"][k][0]
                           for k in kept_m.validation.errors["diffusion"]])
    diff = np.abs(diff[np.isfinite(diff)])
    widen = kept_p.fills["diffusion"].widen
    with LogReader(occluded) as r:
        (iv,) = r.intervals(topics.FDD_INTERVALS)
    inside = np.zeros(len(widen), bool)
    inside[iv.start_frame : iv.end_frame] = True
    assert (widen[~inside] == 0).all() and (widen[inside] > 0).any()
    # the departure the pass measures on the interval is of the size the model's repair departs
    # from its prior on the stretches (here 0.46 and 0.41 deg median on 30 px markers)
    assert diff.size >= 40 and 0.5 < np.median(diff) / np.median(widen[inside]) < 2.0
    banded = [m for m in got["prior"][1] if "low_deg" in m]
    assert len(banded) == inside.sum()
    for m in banded:  # centred on the angle, at least the departure wider on each side than the band without it
        h = (m["high_deg"] - m["low_deg"]) / 2
        assert abs((m["high_deg"] + m["low_deg"]) / 2 - m["angle_deg"]) < 1e-6 and h >= widen[m["frame"]]


def test_intervals_of_other_kinds_share_their_spans_frames_decoded_once(tmp_path, monkeypatch):
    """An occlusion and an impulse-noise interval of one length have the same stretch spans,
    degraded each by its own kind: each span's frames are decoded once for both, and every
    stretch's degraded frames and evidence are those of a stretch degraded on its own."""
    from dettools.log import messages
    from dettools.record.sim import SimConfig, record_sim

    raw, a, b, fdd, trk = (tmp_path / f"{x}.mcap" for x in ("raw", "a", "b", "fdd", "trk"))
    record_sim(SimConfig(speed="L2", seed=7, seconds=240 / 30, width=240, height=240), raw)
    inject.run(raw, a, inject.InjectConfig("occlusion", 60, 75, seed=1))
    inject.run(a, b, inject.InjectConfig("noise", 170, 185, seed=2))
    detect.run(b, fdd, detect.DEFAULT)
    track.run(fdd, trk, track.TrackConfig())
    real, decoded = messages.decode_image, collections.Counter()

    def counting(data, scale=1):
        decoded[bytes(data)] += 1
        return real(data, scale)

    with LogReader(trk) as r:
        _, angle, valid = angles.tracked(r, trk)
        monkeypatch.setattr(messages, "decode_image", counting)
        val = validate.prepare(r, angle, valid, 4, evidence=True)
        monkeypatch.setattr(messages, "decode_image", real)
        assert val.kinds == ["occlusion", "noise"] and val.of(0) and val.of(1)
        assert sorted(val.stretches[k].span for k in val.of(0)) == sorted(val.stretches[k].span for k in val.of(1))
        data = r.frame_data({i for st in val.stretches for i in range(*st.span)})
        assert all(decoded[bytes(data[i])] == 1 for i in data)  # the source frames of both kinds' stretches, once
        png, fit = r.attachment(topics.ATTACHMENT_BACKGROUND), validate.evidence_.track_fit(r)
        plate = None if png is None else cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        beside = r.frame_data({i for st in val.stretches for i in (st.span[0] - 1, st.span[1])})
        scene = validate._Scene({**data, **beside}, fit, vision.make_detector(fit["dictionary_used"]), plate, png, r.frame_times(), r.jpeg_quality())
    for k, st in enumerate(val.stretches):  # seed + k, as prepare() gives stretch k
        alone = validate._degrade(validate.Stretch(st.interval, st.span, st.kind), scene, angle, valid, k)
        assert alone.jpeg == st.jpeg
        assert np.array_equal(alone.evidence.angle, st.evidence.angle, equal_nan=True)


def test_a_gp_fit_is_made_once_for_the_same_samples(monkeypatch):
    """baselines._gp_fit keeps its last fits by their samples: the same samples again take the
    same regressor, without fitting; other samples are fitted."""
    made = []
    real = baselines._gp_kernels
    monkeypatch.setattr(baselines, "_gp_kernels", lambda *a: made.append(1) or real(*a))
    monkeypatch.setattr(baselines, "FITS", collections.OrderedDict())
    t = np.arange(60) / 30.0
    y = 10 * np.sin(2 * np.pi * 0.4 * t)
    first = baselines.fill("gp", t, y, t[:5] + 0.01)
    again = baselines.fill("gp", t.copy(), y.copy(), t[:5] + 0.01)
    assert np.array_equal(first, again) and len(made) == 1
    baselines.fill("gp", t, y + 1.0, t[:5] + 0.01)
    assert len(made) == 2
