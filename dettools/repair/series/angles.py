"""`det repair --method linear|spline|fft|...|gp|csdi`: fill the detected anomalous intervals of
the tracked angle (/angle/camera) and write /angle/<method>, every method in one pass.

Valid samples are frames with a tracked angle outside every /fdd/intervals interval. Every
frame gets a message on /angle/<method>: the tracked angle where valid, the method's fill
elsewhere (inside the intervals and where the marker was not found). csdi draws N fills and
writes their median and N on the filled frames. Every method's message on an anomalous frame carries
its calibrated band (calibrate.py: split conformal on the log's self-validation, validate.py).
Where the log has dropped frames (FDD's gaps), the angle baselines also write their fill at each
missing frame's time, with no frame index and no band."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dettools import registry, topics
from dettools.errors import InputError
from dettools.log import messages
from dettools.log.passes import Pass, Plan
from dettools.models import shipped
from dettools.repair.bands import calibrate, validate
from dettools.repair.config import RepairConfig
from dettools.repair.frames import crops
from dettools.repair.series.baselines import NOISE_MODELS, fill_spread, knots
from dettools.track import valid_mask

DEFAULT_CSDI = shipped("sim-csdi")
MIN_VALID = 5  # the smoothing spline needs five samples; fewer is no basis for any fill
# frames each side of a run of frames to fill whose observations an angle baseline fits: the warp
# prior's span (the whole of a 5 s log at 30 fps), and a bound on a fit's cost (a GP's is cubic
# in its samples) on a long log
SPAN = crops.PRIOR_SPAN
LEARNED_ANGLE = registry.LEARNED_ANGLE_METHODS  # learned fills of the angle series (csdi/): a model file, several draws


def tracked(r, log) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(frame times ns (n,), the tracked angle (n,) deg with NaN where none, valid (n,) bool:
    a tracked angle outside every anomalous interval); an InputError under MIN_VALID valid."""
    times = r.frame_times()
    n = len(times)
    t_cam, a_cam = r.angles(topics.ANGLE_CAMERA)
    angle = np.full(n, np.nan)
    index = {int(t): i for i, t in enumerate(times)}
    for t, a in zip(t_cam, a_cam):
        if int(t) in index:
            angle[index[int(t)]] = a
    valid = ~np.isnan(angle) & valid_mask(r, n)
    if valid.sum() < MIN_VALID:
        raise InputError(log, f"only {int(valid.sum())} valid tracked frames: at least {MIN_VALID} are needed to fill from")
    return times, angle, valid


def windows(query: np.ndarray, fit_on: np.ndarray, span: int = SPAN) -> list[tuple[int, int, np.ndarray]]:
    """[(lo, hi, the query frames (k,) it fills)]: each run [s, e) of query frames (n,) bool is
    filled from the frames [s - span, e + span) of the log (clipped to it; widened, span doubling,
    until it holds MIN_VALID frames of fit_on, the frames whose count bounds a fit), and runs
    whose windows are the same frames share one fit. So a fill costs the same on a long log as
    on a short one, and on a log of at most `span` frames every run sees the whole log."""
    n, out = len(query), {}
    idx = np.flatnonzero(query)
    cuts = np.flatnonzero(np.diff(idx) > 1) + 1
    for run in np.split(idx, cuts) if idx.size else []:
        w = span
        while True:
            lo, hi = max(0, int(run[0]) - w), min(n, int(run[-1]) + 1 + w)
            if fit_on[lo:hi].sum() >= MIN_VALID or (lo == 0 and hi == n):
                break
            w *= 2
        out.setdefault((lo, hi), []).append(run)
    return [(lo, hi, np.concatenate(runs)) for (lo, hi), runs in out.items()]


def _baseline(log, m: str, times: np.ndarray, angle: np.ndarray, valid: np.ndarray, var: np.ndarray | None = None,
              only: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(the angle series with its unobserved frames (~valid) filled by the angle baseline m,
    its spread (n,) deg: the method's own posterior standard deviation where it has one
    (baselines.SPREAD), else 1). var: (n,) the variance of each observation beyond a valid
    frame's (0 there; None: all valid frames). A baseline with a noise model weighs the noisier
    observations by it and gives its estimate on them too (every frame of var > 0 is
    re-estimated); the others take every observation as a knot. Each run of frames to estimate
    is fitted on the observations within SPAN frames of it (`windows`). only: (a, b), estimate
    only the runs that meet frames [a, b) (the others stay as `angle` has them)."""
    ts = (times - times[0]) / 1e9
    out, scale = angle.copy(), np.ones(len(angle))
    noisy = var is not None and m in NOISE_MODELS
    query = ~valid | (var > 0) if noisy else ~valid
    for lo, hi, q in windows(query, valid & (var == 0) if noisy else valid):
        if only is not None and not ((q >= only[0]) & (q < only[1])).any():
            continue
        k = np.flatnonzero(valid[lo:hi]) + lo
        try:
            out[q], sd = fill_spread(m, ts[k], angle[k], ts[q], var[k] if noisy else None)
        except (ValueError, np.linalg.LinAlgError) as e:
            raise InputError(log, f"{m} cannot fill from these samples ({str(e)[:80]})") from None
        if sd is not None:
            scale[q] = np.maximum(sd, 1e-3)
    return out, scale


def _observations(r, cfg: RepairConfig, angle: np.ndarray, valid: np.ndarray, ev=None):
    """(the series the methods fit, the frames they fit it on, each frame's variance beyond a
    valid frame's or None, the Evidence or None): with evidence 'auto', the accepted readings on
    the anomalous frames join the valid frames as observations (repair/evidence/readings.py), with their
    variance; with 'none', the valid frames alone. ev: the Evidence already gathered on this
    log's frames (repair.run, for every pass of one command), or None to gather it here."""
    if cfg.evidence == "none":
        return angle, valid, None, None
    from dettools.repair.evidence.readings import gather

    ev = gather(r, angle, valid) if ev is None else ev
    series = angle.copy()
    series[ev.accepted] = ev.angle[ev.accepted]
    var = np.where(ev.accepted, np.nan_to_num(ev.variance), 0.0)
    return series, valid | ev.accepted, var, ev


def _csdi_path(cfg: RepairConfig) -> Path:
    return Path(cfg.csdi_model) if cfg.csdi_model else DEFAULT_CSDI


def _fill(src, m: str, cfg: RepairConfig, times, series, observed, var, only: tuple[int, int] | None = None):
    """(the series with its unobserved frames filled by method m, its spread (n,) deg (1 where
    the method has none), the frames it took as observed). A method with no noise model takes
    an observation as exact, so it keeps only the readings of variance at most
    baselines.KNOT_VARIANCE as knots. csdi's fill is the median of its draws. only: (a, b), an
    angle baseline fills only the runs that meet frames [a, b) (_baseline)."""
    if var is not None and m not in NOISE_MODELS:
        observed = observed & knots(var)
    if m in LEARNED_ANGLE:
        import torch

        from dettools.repair.series.csdi.checkpoint import load_csdi
        from dettools.repair.series.csdi.pipeline import fill
        from dettools.runtime import torch_device

        net, _ = load_csdi(_csdi_path(cfg))
        net = net.to(torch_device(cfg.device))
        out = fill(net, series, observed, cfg.draws("csdi"), torch.Generator().manual_seed(cfg.seed))
        return out, np.ones(len(out)), observed
    out, scale = _baseline(src, m, times, series, observed, var, only)
    return out, scale, observed


def _write_evidence(w, ev, i: int, t: int) -> None:
    """One /repair/evidence message for each anomalous frame: what it contributed."""
    if ev.inside[i]:
        a = None if np.isnan(ev.angle[i]) else float(ev.angle[i])
        w.write(topics.REPAIR_EVIDENCE, topics.SCHEMA_EVIDENCE,
                messages.evidence(t, i, a, None if a is None else float(ev.variance[i]), ev.source[i], bool(ev.rejected[i])), t, sequence=i)


def gap_times(r) -> np.ndarray:
    """(g,) ns, sorted: the times of the frames the log does not have (FDD's dropped intervals:
    no frame, start_ns the first missing frame's time, missing_frames of them a period apart)."""
    out = []
    for iv in r.intervals(topics.FDD_INTERVALS):
        m = int(iv.detail.get("missing_frames", 0)) if iv.start_frame == iv.end_frame else 0
        if m > 0:
            out += [iv.start_ns + round(k * (iv.end_ns - iv.start_ns) / m) for k in range(m)]
    return np.array(sorted(out), np.int64)


def _at(log, m: str, times, series, observed, var, tq: np.ndarray) -> np.ndarray:
    """(g,) deg: angle baseline m at times tq (ns) between frames, fitted as _fill fits it: each
    gap on the observations within SPAN frames of it."""
    if var is not None and m not in NOISE_MODELS:
        observed = observed & knots(var)
    ts = (times - times[0]) / 1e9
    noisy = var is not None and m in NOISE_MODELS
    pos = np.searchsorted(times, tq)  # (g,) the frame after each missing time
    gaps = np.zeros(len(times) + 1, bool)  # a gap as a run of one slot before its next frame
    gaps[pos] = True
    out = np.empty(len(tq))
    for lo, hi, q in windows(gaps, observed & (var == 0) if noisy else observed):
        k = np.flatnonzero(observed[lo:hi]) + lo
        at = np.isin(pos, q)
        try:
            out[at] = fill_spread(m, ts[k], series[k], (tq[at] - times[0]) / 1e9, var[k] if noisy else None)[0]
        except (ValueError, np.linalg.LinAlgError) as e:
            raise InputError(log, f"{m} cannot fill the dropped frames from these samples ({str(e)[:80]})") from None
    return out


def validation(r, log, cfg: RepairConfig, angle, valid) -> validate.Validation:
    """The log's self-validation stretches (validate.prepare) as cfg asks for them."""
    return validate.prepare(r, angle, valid, cfg.stretches, cfg.evidence != "none", cfg.seed)


def run(src: str | Path, dest: str | Path, cfg: RepairConfig, *, force: bool = False, origin: str | Path | None = None,
        evidence=None, val: validate.Validation | None = None, frames: dict | None = None) -> tuple[list[dict], dict]:
    """Write `dest`: `src` plus /angle/<method> for each of cfg's angle methods, in one pass (and
    /repair/evidence with evidence 'auto'), each message on an anomalous frame with its
    calibrated band (calibrate.py, from the self-validation `val`: every angle method's errors
    are scored here, a frame method's were by its own pass). `auto` combines, per interval, the
    candidates by their self-validated errors (calibrate.auto; a frame method's fill as its
    pass gave it in `frames`, {method: calibrate.Fill}, or else read from `src`). csdi takes
    cfg.csdi_model (default: the shipped one) and draws cfg.draws("csdi") fills. origin: the log
    the provenance names, when `src` is an intermediate of repair.run; evidence, val: what
    repair.run gathered once for every pass. Returns (one dict per method, {method:
    calibrate.Fill} of every method the bands were made for).
    """
    with Pass(src, dest, "det repair", force=force, origin=origin, **claims(cfg)) as p:
        plan, fills = prepare(p, cfg, evidence, val, frames)
        p.write([plan])
    return plan.result, fills


def claims(cfg: RepairConfig) -> dict:
    """What the pass of cfg's angle methods needs and adds (Pass's arguments)."""
    auto = registry.AUTO in cfg.methods
    outs = [m for m in cfg.angle_methods if m != registry.AUTO] + ([registry.AUTO] if auto else [])
    # /fdd/intervals is asked for first: a log without it has no tracked angle either, and detection comes first
    needs = {topics.FDD_INTERVALS: "run `det detect` first", topics.ANGLE_CAMERA: "run `det track` first"}
    return {"needs": needs, "adds": [topics.angle(m) for m in outs] + ([topics.REPAIR_EVIDENCE] if cfg.evidence != "none" else [])}


def prepare(p: Pass, cfg: RepairConfig, evidence=None, val: validate.Validation | None = None, frames: dict | None = None) -> tuple[Plan, dict]:
    """cfg's angle methods on the log of the open pass `p` (run's work before its copy): its
    Plan, writing each method's angles (and the evidence), and {method: calibrate.Fill} of
    every method banded. A frame method that `auto` takes is its Fill in `frames`, where its
    pass of this command gave it, or else read from the log (with no self-validation)."""
    src = p.origin
    methods = [m for m in cfg.angle_methods if m != registry.AUTO]
    auto = registry.AUTO in cfg.methods
    samples = cfg.draws("csdi")
    outs = methods + ([registry.AUTO] if auto else [])
    times, angle, valid = tracked(p.reader, src)
    series, observed, var, ev = _observations(p.reader, cfg, angle, valid, evidence)
    val = validation(p.reader, src, cfg, angle, valid) if val is None else val
    filled, scale, took = {}, {}, {}
    for m in methods:
        filled[m], scale[m], took[m] = _fill(src, m, cfg, times, series, observed, var)
    _score(val, src, cfg, methods, times, angle, valid, (series, observed, var))
    frames = frames or {}
    for m in (c for c in cfg.candidates if auto and c not in methods):  # a frame method, as its pass made it
        if m in frames:
            filled[m], scale[m], took[m] = frames[m].fill, frames[m].scale, frames[m].dist == 0
        else:  # a pass of another command: its angle, read back (no self-validation: a reference band)
            filled[m], scale[m], took[m] = frame_fill(p.reader, m, len(times)), np.ones(len(times)), observed
    fills = {m: frames[m] if m in frames else calibrate.Fill(filled[m], scale[m], calibrate.distance(took[m])) for m in filled}
    bands = {m: calibrate.bands(val, m, fills[m], cfg) for m in filled}
    report = calibrate.summary(val, bands, list(filled), cfg)
    if auto:
        filled[registry.AUTO], bands[registry.AUTO], chosen = calibrate.auto(val, fills, report, cfg, len(times), bands)
    gaps = _Gaps(p.reader, src, methods, times, (series, observed, var))

    def on_frame(w, i, msg):
        gaps.write_before(w, msg.log_time)
        for m in outs:
            if np.isnan(filled[m][i]):  # a frame method's frame with no angle (no marker outside the intervals)
                continue
            lo, hi = bands[m][0][i], bands[m][1][i]
            band = None if np.isnan(lo) else bands[m][2][i]
            w.write_angle(topics.angle(m), messages.Angle(
                msg.log_time, float(filled[m][i]), frame=i, low_deg=None if band is None else float(lo), high_deg=None if band is None else float(hi),
                samples=samples if m in LEARNED_ANGLE and not took[m][i] else None, band=band, method=chosen[i] if m == registry.AUTO else None))
        if ev is not None:
            _write_evidence(w, ev, i, msg.log_time)

    result = [{"method": m, "topic": topics.angle(m), "filled": int((~took[m]).sum()) if m in took else int((~valid).sum()), "valid": int(valid.sum()),
               **({"evidence": int(ev.accepted.sum())} if ev is not None else {}),
               **({"chosen": [v["chosen"] for v in report], "bands": [[b] if (b := bands[m][2][s]) else [] for s, _ in val.intervals]} if m == registry.AUTO else {})}
              for m in outs]
    return Plan(_params(cfg, outs, methods, valid, report, ev, gaps), claims(cfg)["adds"], on_frame, result), fills


def _params(cfg: RepairConfig, outs: list[str], methods: list[str], valid, report: list, ev, gaps) -> dict:
    """The pass record's parameters: the methods, the frames valid and filled, the coverage and
    the self-validation's report, csdi's model and draws, what the evidence gave, the gaps."""
    params = {"methods": outs, "valid_frames": int(valid.sum()), "filled_frames": int((~valid).sum()), "coverage": cfg.coverage,
              "validation": report, "dropped_frames": int(gaps.t.size)}
    if any(m in LEARNED_ANGLE for m in methods):
        params.update({"csdi_model": str(_csdi_path(cfg)), "samples": cfg.draws("csdi"), "seed": cfg.seed})
    if ev is not None:
        params.update({"evidence": cfg.evidence, "evidence_frames": int(ev.accepted.sum()), "evidence_rejected": int(ev.rejected.sum())})
    return params


class _Gaps:
    """Dropped frames (FDD's gaps: no frame): each angle baseline's fill at every missing time
    (t (g,) ns), written in time order before the frame after the gap; no band (nothing
    calibrates one there), and nothing from the frame methods, csdi or auto, which work frame
    by frame. obs: the (series, observed, var) the baselines fit."""

    def __init__(self, r, src, methods: list[str], times, obs: tuple):
        self.t, self.k = gap_times(r), 0
        self.fill = {m: _at(src, m, times, *obs, self.t) for m in methods if m not in LEARNED_ANGLE} if self.t.size else {}

    def write_before(self, w, t_ns: int) -> None:
        """Write the fills of every missing time before t_ns not written yet."""
        while self.k < self.t.size and self.t[self.k] < t_ns:
            for m, vals in self.fill.items():
                w.write_angle(topics.angle(m), messages.Angle(int(self.t[self.k]), float(vals[self.k])))
            self.k += 1


def _score(val, src, cfg: RepairConfig, methods: list[str], times, angle, valid, obs: tuple) -> None:
    """Each method on each self-validation stretch of `val`, as on the real intervals (obs: the
    series, observed frames and variances they fit), its errors against the tracked angle
    recorded in `val`."""
    series, observed, var = obs
    for k, st in enumerate(val.stretches):
        s2, o2, v2 = validate.observations(st, series, observed, var, valid)
        a, b = st.span
        for m in methods:
            f2, sc2, t2 = _fill(src, m, cfg, times, s2, o2, v2, (a, b))
            val.record(m, k, f2[a:b] - angle[a:b], sc2[a:b], calibrate.distance(t2)[a:b])


def frame_fill(r, m: str, n: int) -> np.ndarray:
    """(n,) deg: the frame method m's angle as its pass wrote it (/angle/<m>), on every frame."""
    t, a = r.angles(topics.angle(m))
    times = r.frame_times()
    return np.interp(times, t, a) if len(t) else np.full(n, np.nan)
