"""`det repair --method diffusion|regress`: the learned frame repair as a log pass. Reads the
frames and the marker, hands each detected interval to the pipeline (diffusion/pipeline.py, where
the steps are), and writes what it returns.

Writes /camera/repaired/<method> (foxglove.CompressedImage, every frame: the original JPEG bytes
outside the intervals, draw 0's reconstruction inside, at the session's JPEG quality) and
/angle/<method>, ArUco's angle on the repaired frames in the IMU's convention (the sign and
offset fitted on valid frames, as `det track` does). With N > 1 draws ArUco reads every draw;
inside the intervals the angle is the median over the draws where the marker was read, with
the count; never an average of pixels. A repaired frame on which ArUco reads no draw gets the
interpolation of the method's own angles on either side, with samples = 0, so every frame has
an angle and the score covers the interval. Every anomalous frame's angle carries the
calibrated band (low_deg, high_deg; calibrate.py): the method also repairs each
self-validation stretch (validate.py) and is scored there.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dettools import registry, topics, vision
from dettools.errors import ConfigError, InputError
from dettools.log import messages
from dettools.log.passes import Pass, Plan
from dettools.models import shipped
from dettools.repair.bands import calibrate
from dettools.repair.config import RepairConfig
from dettools.repair.evidence.readings import track_fit
from dettools.repair.frames.diffusion.checkpoint import header
from dettools.repair.frames.marker import MarkerState, draw_angles, prior_yaw
from dettools.runtime import torch_device
from dettools.track import Alignment, TrackConfig, align, markers, valid_mask
from dettools.turns import wrap

LEARNED = registry.VIDEO_METHODS
DEFAULT_MODELS = {m: shipped(f"sim-{m}") for m in LEARNED}
# A restored frame's pixels are kept (crops.keep_observed) only where its reading is as precise
# as a valid frame's (variance, deg^2, evidence.VARIANCE, at most this): the raw readings, the
# marker in view as it is. A restoration's pixels carry its noise (a gain amplifies the read
# noise; a median erodes the marker's cells), and ArUco reading them again would put that error
# back into the repaired frame, which the fused angle the model draws from has averaged away
# with the neighbouring readings (docs/repair.md has the measurement).
TRUST_VARIANCE = 0.03


@dataclass
class Parts:
    """What a FramePipeline draws with besides the marker: the network (RepairModel), its
    Sampling settings and the torch.Generator of its noise."""

    model: object
    sampling: object
    generator: object


class _Model:
    """A frame method's model file: its header (the config, the training metadata, the prior)
    read at once, without torch; its weights, the sampler and a generator on first use
    (parts()), so a pass with nothing to repair (no interval, no stretch) loads no model and
    imports no torch. cfg.model or the shipped one, checked to be a `method` model; the prior is
    cfg's or what the model was trained with."""

    def __init__(self, method: str, cfg: RepairConfig):
        self.path = Path(cfg.model) if cfg.model else DEFAULT_MODELS[method]
        fields, self.meta = header(self.path)
        self.prior = cfg.prior or self.meta.get("train", {}).get("prior", "blend")  # a model without one was trained on the blend
        if self.prior not in registry.PRIORS:
            raise ConfigError("prior", f"'blend' or one of {', '.join(registry.ANGLE_METHODS)}", self.prior)
        try:
            mode, self.context = fields["mode"], int(fields["context"])  # K, the frames of Clip_A and of Clip_B the model sees
        except (KeyError, TypeError, ValueError):
            raise InputError(self.path, "bad model config (no mode or context)") from None
        if mode != method:
            raise InputError(self.path, f"is a {mode} model, not {method}")
        self.samples = 1 if method == "regress" else cfg.draws(method)  # regress is deterministic: one prediction
        self.cfg, self._model = cfg, None

    def parts(self, seed_offset: int = 0) -> Parts:
        """The model, its Sampling and a torch.Generator seeded cfg.seed + seed_offset."""
        import torch

        from dettools.repair.frames.diffusion.checkpoint import load
        from dettools.repair.frames.diffusion.pipeline import Sampling

        if self._model is None:
            self._model = load(self.path)[0].to_channels_last().to(torch_device(self.cfg.device))
        c = self.cfg
        sampling = Sampling(samples=self.samples, steps=c.steps, strength=c.strength, prior=self.prior, residual=c.decode == "residual")
        return Parts(self._model, sampling, torch.Generator().manual_seed(c.seed + seed_offset))  # a CPU generator on every device (scheduler.py)


def run(src: str | Path, dest: str | Path, cfg: RepairConfig, *, force: bool = False, progress=None, origin: str | Path | None = None,
        evidence=None, val=None) -> tuple[dict, calibrate.Fill]:
    """Write `dest`: `src` plus /camera/repaired/<method> and /angle/<method> for cfg's one frame
    method, its angle on each anomalous frame with the calibrated band (calibrate.py: the
    method repairs each self-validation stretch of `val` too, and is scored there). origin: the
    log the provenance names, when `src` is an intermediate of repair.run; evidence, val: the
    Evidence and the validate.Validation repair.run gathered once for every pass (None:
    gathered here). progress(done, total) over the two passes through the frames (read, write).
    Returns (what the pass reports, the method's calibrate.Fill: what `auto` combines)."""
    mod = model(cfg)  # a bad model is refused before the log is read
    with Pass(src, dest, "det repair", force=force, origin=origin, **claims(cfg)) as p:
        plan, fill = prepare(p, cfg, mod, progress, evidence, val)
        p.write([plan])
    return plan.result, fill


def model(cfg: RepairConfig) -> _Model:
    """The model of cfg's one frame method, its header read and checked."""
    (method,) = cfg.frame_methods
    return _Model(method, cfg)


def claims(cfg: RepairConfig) -> dict:
    """What the pass of cfg's one frame method reads, needs and adds (Pass's arguments)."""
    (method,) = cfg.frame_methods
    needs = {topics.FDD_INTERVALS: "run `det detect` first"}
    if cfg.evidence != "none":  # the evidence is read in det track's convention (repair/evidence/readings.py)
        needs[topics.ANGLE_CAMERA] = "run `det track` first"
    return {"reads": {topics.CAMERA_IMAGE: topics.SCHEMA_IMAGE}, "needs": needs, "adds": [topics.repaired_image(method), topics.angle(method)]}


def prepare(p: Pass, cfg: RepairConfig, mod: _Model, progress=None, evidence=None, val=None) -> tuple[Plan, calibrate.Fill]:
    """The repair of cfg's one frame method with its model `mod` (model()) on the log of the open
    pass `p` (run's work before its copy): its Plan, writing the repaired frames and their
    angles, and the Fill its bands were made from."""
    (method,) = cfg.frame_methods
    img_topic, ang_topic = topics.repaired_image(method), topics.angle(method)
    r = p.reader
    n = r.count(topics.CAMERA_IMAGE)
    intervals = [(iv.start_frame, min(iv.end_frame, n)) for iv in r.intervals(topics.FDD_INTERVALS) if iv.start_frame < min(iv.end_frame, n)]
    inside = cfg.evidence != "none"
    if val is None and not intervals:  # no stretch to keep frames for: the scan first, whose read gives the validation its times and angles
        track, yaw, kept, ids = _scan(p, intervals, mod.context, progress, inside=inside)
        val = _validation(r, p.log, cfg, intervals)
    else:
        val = _validation(r, p.log, cfg, intervals) if val is None else val
        track, yaw, kept, ids = _scan(p, intervals + [st.span for st in val.stretches], mod.context, progress, inside=inside)
    fit = align(r, track.times, vision.unwrap(yaw), track.corners)  # one turn, as det track fits it
    readings, ev = _evidence(p, fit, kept, track, evidence) if cfg.evidence != "none" else (None, None)
    written, yaw_s, priors = _repair(mod, intervals, track, kept, readings, ev, r.jpeg_quality())
    ang = draw_angles(yaw, yaw_s, fit, track.centres, track.window.centre)
    seen = track.valid if ev is None else track.valid | ev.accepted
    values = np.array([np.nan if a is None else a.angle for a in ang])
    # the bands: from the warp prior's fill of each stretch, widened by how far the repaired
    # frames read from their prior (by_prior), where every interval and stretch has a warp
    # prior; else the model repairs every stretch and is scored there (_validate)
    by = cfg.frame_bands
    widen = _departure(values, priors, intervals, fit, track) if by == "prior" and val.stretches else None
    if widen is None or not _validate_by_prior(val, method, mod, track, fit, ang):
        by, widen = "model", None
        if val.stretches:
            _validate(val, method, mod.parts(seed_offset=1), track, kept, yaw, fit, ang)
    kept.clear()
    fill = calibrate.Fill(values, np.ones(n), calibrate.distance(seen), widen)
    lo, hi, band = calibrate.bands(val, method, fill, cfg)
    ang = [None if a is None else replace(a, low=None if np.isnan(lo[i]) else float(lo[i]), high=None if np.isnan(hi[i]) else float(hi[i]), band=band[i])
           for i, a in enumerate(ang)]
    params = {"method": method, "model": str(mod.path), "model_command": mod.meta.get("command", ""), "samples": mod.samples, "seed": cfg.seed,
              "steps": cfg.steps, "prior": mod.prior, "strength": cfg.strength, "decode": cfg.decode, "window_side_px": round(track.window.side, 1),
              "bands_by": by if val.stretches else None,
              "dictionary_used": ids[0], "marker_id_used": ids[1], "coverage": cfg.coverage,
              "validation": calibrate.summary(val, {method: (lo, hi, band)}, [method], replace(cfg, candidates=(method,))), **fit}
    if ev is not None:
        params.update({"evidence": cfg.evidence, "evidence_frames": int(ev.accepted.sum()), "evidence_rejected": int(ev.rejected.sum())})
    inside = [i for s, e in intervals for i in range(s, e)]
    read = sum(1 for i in inside if ang[i] is not None and ang[i].count != 0)
    result = {"intervals": len(intervals), "frames_repaired": len(inside), "marker_read": read, "samples": mod.samples, **fit}
    return Plan(params, (img_topic, ang_topic), _writes((img_topic, ang_topic), written, ang, progress), result, models=(mod.path,), size_factor=2), fill


def _repair(mod: _Model, intervals: list, track: MarkerState, kept: dict, readings, ev, quality: int) -> tuple[dict, dict, dict]:
    """({frame: its /camera/repaired/<method> message (draw 0)}, {frame: (N,) yaw deg, NaN where
    ArUco read nothing}, {S: the warp prior's yaw (E - S,) deg on each interval drawn from one}):
    the pipeline over each interval in turn, on one generator; the model loaded only where there
    is an interval."""
    written: dict[int, bytes] = {}
    yaw_s: dict[int, np.ndarray] = {}
    if not intervals:
        return written, yaw_s, {}
    from dettools.repair.frames.diffusion.pipeline import FramePipeline

    parts = mod.parts()
    pipe = FramePipeline(parts.model, track, parts.sampling, parts.generator, readings)
    for s, e in intervals:
        before, after = track.context(s, e, mod.context)
        frames = {i: messages.decode_image(kept[i]) for i in [*before, *after] if i in kept}
        for i, full, yaws in pipe(frames, s, e, _observed(ev, kept, s, e)):
            written[i] = messages.encode_image(int(track.times[i]), full, quality)
            yaw_s[i] = yaws
    return written, yaw_s, pipe.priors


def _validation(r, log, cfg: RepairConfig, intervals: list):
    """The log's self-validation stretches (validate.prepare), where the log has the tracked
    angle they are scored against; else none (every band from the reference)."""
    from dettools.repair.bands import validate

    if topics.ANGLE_CAMERA not in r.channels():
        return validate.Validation(intervals, ["" for _ in intervals], [])
    from dettools.repair.series.angles import tracked, validation

    _, angle, valid = tracked(r, log)
    return validation(r, log, cfg, angle, valid)


def _departure(values: np.ndarray, priors: dict, intervals: list, fit: dict, track: MarkerState) -> np.ndarray | None:
    """(n,) deg: on each interval's frames, how far the repaired frames' angle (values (n,))
    reads from the angle of the warp prior it was drawn from (priors: _repair's), 0 elsewhere;
    None where an interval had no warp prior (the blend: nothing to derive the band from)."""
    if any(s not in priors for s, _ in intervals):
        return None
    al, out = Alignment.of(fit), np.zeros(len(values))
    for s, e in intervals:
        d = values[s:e] - al.angle(priors[s], track.window.centre[s:e])
        out[s:e] = np.abs(wrap(np.nan_to_num(d)))
    return out


def _validate_by_prior(val, method: str, mod: _Model, track: MarkerState, fit: dict, ang: list) -> bool:
    """Score each self-validation stretch of `val` by the warp prior's fill of it (marker.prior_yaw,
    from the stretch's evidence as the readings), in the IMU's convention at the window's centre,
    against the tracked angle there; recorded as `method`'s errors. The frame method's angle is
    ArUco's read of its prior's marker turned to that yaw, so its error is the prior's plus the
    read's departure from it, which the pass measures on the real frames (_departure) and adds to
    the band (docs/bands.md). False, recording nothing, where a stretch has no warp prior."""
    al, K, got = Alignment.of(fit), mod.context, []
    for st in val.stretches:
        a, b = st.span
        tr = MarkerState(track.corners, st.observed(track.valid), track.times, track.detector, track.marker_id)
        ev = st.evidence
        readings = None if ev is None else (_screen_yaws(ev, fit, track), np.where(ev.accepted, ev.variance, np.nan))
        y = prior_yaw(tr, readings, mod.prior, a, b, K)
        if y is None:
            return False
        truth = np.array([np.nan if ang[i] is None else ang[i].angle for i in range(a, b)])
        seen = tr.valid if ev is None else tr.valid | ev.accepted
        got.append((al.angle(y, tr.window.centre[a:b]) - truth, np.ones(b - a), calibrate.distance(seen)[a:b]))
    for k, g in enumerate(got):
        val.record(method, k, *g)
    return True


def _validate(val, method: str, parts: Parts, track: MarkerState, kept: dict, yaw: np.ndarray, fit: dict, ang: list) -> None:
    """Repair each self-validation stretch of `val` as a hidden interval (the stretch's
    evidence as the readings, its degraded frames as the observed ones) and record the error
    of its angle against the tracked angle there (ang: the pass's own angles, the tracked ones
    on valid frames). track: the log's marker; parts: what the pipeline draws with."""
    from dettools.repair.frames.diffusion.pipeline import FramePipeline

    K = parts.model.cfg.context
    for k, st in enumerate(val.stretches):
        a, b = st.span
        tr = MarkerState(track.corners, st.observed(track.valid), track.times, track.detector, track.marker_id)
        ev = st.evidence
        readings = None if ev is None else (_screen_yaws(ev, fit, track), np.where(ev.accepted, ev.variance, np.nan))
        before, after = tr.context(a, b, K)
        frames = {i: messages.decode_image(kept[i]) for i in [*before, *after] if i in kept}
        observed = None if ev is None else {i: messages.decode_image(st.jpeg[i]) for i in range(a, b)
                                            if ev.accepted[i] and ev.variance[i] <= TRUST_VARIANCE and i in st.jpeg}
        yaw_s = {i: yaws for i, _, yaws in FramePipeline(parts.model, tr, parts.sampling, parts.generator, readings)(frames, a, b, observed, whole=False)}
        got = draw_angles(yaw, yaw_s, fit, track.centres, tr.window.centre)
        truth = np.array([np.nan if ang[i] is None else ang[i].angle for i in range(a, b)])
        fill = np.array([np.nan if got[i] is None else got[i].angle for i in range(a, b)])
        seen = tr.valid if ev is None else tr.valid | ev.accepted
        val.record(method, k, fill - truth, np.ones(b - a), calibrate.distance(seen)[a:b])


def _evidence(p: Pass, fit: dict, kept: dict, track: MarkerState, ev=None) -> tuple[tuple[np.ndarray, np.ndarray] | None, object]:
    """(the accepted readings as (yaw on screen (n,) deg, variance (n,) deg^2), NaN elsewhere,
    for the warp prior; the Evidence): `ev` as repair.run gathered it for every pass, or
    gathered here from the frames and markers the scan already holds."""
    if ev is None:
        from dettools.repair.evidence.readings import gather
        from dettools.repair.series.angles import tracked

        _, angle, valid = tracked(p.reader, p.log)
        ev = gather(p.reader, angle, valid, jpeg=kept, corners=track.corners)
    return (_screen_yaws(ev, fit, track), np.where(ev.accepted, ev.variance, np.nan)), ev


def _screen_yaws(ev, fit: dict, track: MarkerState) -> np.ndarray:
    """(n,) the accepted readings as screen yaws (deg, NaN elsewhere) of the block at the
    window's centre: where the repaired crop is pasted and its yaw is read back (draw_angles()), so
    the warp prior turns the crops to the yaw the block shows there. Not at the place each
    reading was made: through a lens the same angle is another screen yaw elsewhere, and a block
    read as it slides out of the frame (out-of-frame) is far from the window."""
    return np.where(ev.accepted, Alignment.of(fit).yaw(ev.angle, track.window.centre), np.nan)


def _observed(ev, kept: dict, s: int, e: int) -> dict[int, np.ndarray] | None:
    """The anomalous frames of s..e-1 whose reading was accepted with a variance of at most
    TRUST_VARIANCE (the raw readings: the frame as it is), decoded."""
    if ev is None:
        return None
    return {i: messages.decode_image(kept[i]) for i in range(s, e) if ev.accepted[i] and ev.variance[i] <= TRUST_VARIANCE and i in kept}


def _scan(p: Pass, intervals: list, K: int, progress, inside: bool = False) -> tuple[MarkerState, np.ndarray, dict, tuple]:
    """One decoding pass: the marker on every frame (the window, and the angle outside the
    intervals), and the JPEG bytes of the frames each interval needs (its context, its two
    plates; its own frames only with `inside`, for the evidence; without it the model ignores
    them): compressed, so memory grows by a JPEG a kept frame, not a decoded image. Returns
    (MarkerState, yaw (n,) deg, {frame: JPEG bytes}, (dictionary, marker id))."""
    r = p.reader
    n = r.count(topics.CAMERA_IMAGE)
    need = set()
    for s, e in intervals:
        need.update(range(max(0, s - K), s), range(e, min(n, e + K)), {s - 1, e})
        if inside:
            need.update(range(s, e))
    kept: dict[int, bytes] = {}

    def keep(i, msg):
        if i in need:
            kept[i] = msg.data
        if progress:
            progress(i + 1, 2 * n)

    # the marker det track followed (its pass record), which the tracked angle is of: not looked for again
    fit = track_fit(r)
    known = fit.get("dictionary_used") is not None and fit.get("marker_id_used") is not None
    follow = TrackConfig(dictionary=fit["dictionary_used"], marker_id=int(fit["marker_id_used"])) if known else TrackConfig()
    times, corners, dictionary, marker_id = markers(r, topics.CAMERA_IMAGE, follow, on_frame=keep)
    try:
        track = MarkerState(corners, valid_mask(r, n), times, vision.make_detector(dictionary), marker_id)
    except ValueError:
        raise InputError(p.log, "the marker is never found on a valid frame") from None
    return track, vision.yaw(corners), kept, (dictionary, marker_id)


def _writes(out_topics: tuple[str, str], written: dict, ang: list, progress):
    """on_frame(w, i, msg) of the copy: the repaired image (or the original's bytes) and the
    angle of every frame."""
    img_topic, ang_topic = out_topics
    n = len(ang)

    def on_frame(w, i, msg):
        t = msg.log_time
        if i in written:
            w.write_image(img_topic, t, written[i], frame=i)
        else:
            w.write(img_topic, topics.SCHEMA_IMAGE, msg.data, t, sequence=i)
        if ang[i] is not None:
            a = ang[i]
            w.write_angle(ang_topic, messages.Angle(t, a.angle, frame=i, low_deg=a.low, high_deg=a.high, samples=a.count, band=a.band))
        if progress:
            progress(n + i + 1, 2 * n)

    return on_frame
