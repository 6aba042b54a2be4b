"""`det repair --method linear|spline|fft|...|gp|csdi`: fill the detected anomalous intervals of
the tracked angle (/angle/camera) and write /angle/<method>, every method in one pass.

Valid samples are frames with a tracked angle outside every /fdd/intervals interval. Every
frame gets a message on /angle/<method>: the tracked angle where valid, the method's fill
elsewhere (inside the intervals and where the marker was not found). csdi draws N fills and
writes their median, with the 5-95% band and N on the filled frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dettools import registry, topics
from dettools.errors import InputError
from dettools.log import messages
from dettools.log.passes import Pass
from dettools.models import shipped
from dettools.repair.baselines import KNOT_VARIANCE, METHODS, NOISE_MODELS
from dettools.repair.config import RepairConfig
from dettools.track import valid_mask

DEFAULT_CSDI = shipped("sim-csdi")
MIN_VALID = 5  # the smoothing spline needs five samples; fewer is no basis for any fill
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


def _baseline(log, m: str, times: np.ndarray, angle: np.ndarray, valid: np.ndarray, var: np.ndarray | None = None) -> np.ndarray:
    """The angle series with its unobserved frames (~valid) filled by the angle baseline m. var:
    (n,) the variance of each observation beyond a valid frame's (0 there; None: all valid
    frames). A baseline with a noise model weighs the noisier observations by it and gives its
    estimate on them too (every frame of var > 0 is re-estimated); the others take every
    observation as a knot."""
    ts = (times - times[0]) / 1e9
    out = angle.copy()
    noisy = var is not None and m in NOISE_MODELS
    query = ~valid | (var > 0) if noisy else ~valid
    if query.any():
        try:
            if noisy:
                out[query] = NOISE_MODELS[m](ts[valid], angle[valid], ts[query], var=var[valid])
            else:
                out[query] = METHODS[m](ts[valid], angle[valid], ts[query])
        except (ValueError, np.linalg.LinAlgError) as e:
            raise InputError(log, f"{m} cannot fill from these samples ({str(e)[:80]})") from None
    return out


def _observations(r, cfg: RepairConfig, angle: np.ndarray, valid: np.ndarray, ev=None):
    """(the series the methods fit, the frames they fit it on, each frame's variance beyond a
    valid frame's or None, the Evidence or None): with evidence 'auto', the accepted readings on
    the anomalous frames join the valid frames as observations (repair/evidence.py), with their
    variance; with 'none', the valid frames alone. ev: the Evidence already gathered on this
    log's frames (repair.run, for every pass of one command), or None to gather it here."""
    if cfg.evidence == "none":
        return angle, valid, None, None
    from dettools.repair.evidence import gather

    ev = gather(r, angle, valid) if ev is None else ev
    series = angle.copy()
    series[ev.accepted] = ev.angle[ev.accepted]
    var = np.where(ev.accepted, np.nan_to_num(ev.variance), 0.0)
    return series, valid | ev.accepted, var, ev


def _csdi_path(cfg: RepairConfig) -> Path:
    return Path(cfg.csdi_model) if cfg.csdi_model else DEFAULT_CSDI


def _fill(src, m: str, cfg: RepairConfig, times, series, observed, var):
    """(the series with its unobserved frames filled by method m, its band or None, the frames
    it took as observed). A method with no noise model takes an observation as exact, so it
    keeps only the readings of variance at most baselines.KNOT_VARIANCE as knots."""
    if var is not None and m not in NOISE_MODELS:
        observed = observed & (var <= KNOT_VARIANCE)
    if m in LEARNED_ANGLE:
        import torch

        from dettools.repair.csdi.checkpoint import load_csdi
        from dettools.repair.csdi.pipeline import fill

        net, _ = load_csdi(_csdi_path(cfg))
        out, lo, hi = fill(net, series, observed, cfg.draws("csdi"), torch.Generator().manual_seed(cfg.seed))
        return out, (lo, hi), observed
    return _baseline(src, m, times, series, observed, var), None, observed


def _write_evidence(w, ev, i: int, t: int) -> None:
    """One /repair/evidence message for each anomalous frame: what it contributed."""
    if ev.inside[i]:
        a = None if np.isnan(ev.angle[i]) else float(ev.angle[i])
        w.write(topics.REPAIR_EVIDENCE, topics.SCHEMA_EVIDENCE,
                messages.evidence(t, i, a, None if a is None else float(ev.variance[i]), ev.source[i], bool(ev.rejected[i])), t, sequence=i)


def run(src: str | Path, dest: str | Path, cfg: RepairConfig, *, force: bool = False, progress=None, origin: str | Path | None = None,
        evidence=None) -> list[dict]:
    """Write `dest`: `src` plus /angle/<method> for each of cfg's angle methods, in one pass (and
    /repair/evidence with evidence 'auto'). csdi takes cfg.csdi_model (default: the shipped one)
    and draws cfg.draws("csdi") fills. origin: the log the provenance names, when `src` is an
    intermediate of repair.run; evidence: the Evidence repair.run gathered once for every pass.
    """
    methods = list(cfg.angle_methods)
    samples = cfg.draws("csdi")
    # /fdd/intervals is asked for first: a log without it has no tracked angle either, and detection comes first
    needs = {topics.FDD_INTERVALS: "run `det detect` first", topics.ANGLE_CAMERA: "run `det track` first"}
    adds = [topics.angle(m) for m in methods] + ([topics.REPAIR_EVIDENCE] if cfg.evidence != "none" else [])
    with Pass(src, dest, "det repair", needs=needs, adds=adds, force=force, origin=origin) as p:
        times, angle, valid = tracked(p.reader, src)
        series, observed, var, ev = _observations(p.reader, cfg, angle, valid, evidence)
        filled, band, took = {}, {}, {}
        for m in methods:
            filled[m], b, took[m] = _fill(src, m, cfg, times, series, observed, var)
            if b is not None:
                band[m] = b
        params = {"methods": methods, "valid_frames": int(valid.sum()), "filled_frames": int((~valid).sum())}
        if band:
            params.update({"csdi_model": str(_csdi_path(cfg)), "samples": samples, "seed": cfg.seed})
        if ev is not None:
            params.update({"evidence": cfg.evidence, "evidence_frames": int(ev.accepted.sum()), "evidence_rejected": int(ev.rejected.sum())})
        with p.writer(params) as w:
            def on_frame(i, msg):
                for m in methods:
                    lo, hi = (band[m][0][i], band[m][1][i]) if m in band and not took[m][i] else (None, None)
                    w.write_angle(topics.angle(m), messages.Angle(msg.log_time, float(filled[m][i]), frame=i,
                                                                  low_deg=lo, high_deg=hi, samples=samples if lo is not None else None))
                if ev is not None:
                    _write_evidence(w, ev, i, msg.log_time)

            w.copy_forward(p.reader, on_frame)
    return [{"method": m, "topic": topics.angle(m), "filled": int((~took[m]).sum()), "valid": int(valid.sum()),
             **({"evidence": int(ev.accepted.sum())} if ev is not None else {})} for m in methods]
