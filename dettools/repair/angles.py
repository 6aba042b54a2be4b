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
from dettools.repair.baselines import METHODS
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


def _baseline(log, m: str, times: np.ndarray, angle: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The angle series with its invalid frames filled by the angle baseline m."""
    ts = (times - times[0]) / 1e9
    out = angle.copy()
    if (~valid).any():
        try:
            out[~valid] = METHODS[m](ts[valid], angle[valid], ts[~valid])
        except (ValueError, np.linalg.LinAlgError) as e:
            raise InputError(log, f"{m} cannot fill from these samples ({str(e)[:80]})") from None
    return out


def run(src: str | Path, dest: str | Path, cfg: RepairConfig, *, force: bool = False, progress=None, origin: str | Path | None = None) -> list[dict]:
    """Write `dest`: `src` plus /angle/<method> for each of cfg's angle methods, in one pass. csdi
    takes cfg.csdi_model (default: the shipped one) and draws cfg.draws("csdi") fills.
    origin: the log the provenance names, when `src` is an intermediate of repair.run."""
    methods = list(cfg.angle_methods)
    samples = cfg.draws("csdi")
    # /fdd/intervals is asked for first: a log without it has no tracked angle either, and detection comes first
    needs = {topics.FDD_INTERVALS: "run `det detect` first", topics.ANGLE_CAMERA: "run `det track` first"}
    with Pass(src, dest, "det repair", needs=needs, adds=[topics.angle(m) for m in methods], force=force, origin=origin) as p:
        times, angle, valid = tracked(p.reader, src)
        filled, band = {}, {}
        csdi_path = Path(cfg.csdi_model) if cfg.csdi_model else DEFAULT_CSDI
        for m in methods:
            if m in LEARNED_ANGLE:
                import torch

                from dettools.repair.csdi.checkpoint import load_csdi
                from dettools.repair.csdi.pipeline import fill

                net, _ = load_csdi(csdi_path)
                filled[m], lo, hi = fill(net, angle, valid, samples, torch.Generator().manual_seed(cfg.seed))
                band[m] = (lo, hi)
            else:
                filled[m] = _baseline(src, m, times, angle, valid)
        params = {"methods": methods, "valid_frames": int(valid.sum()), "filled_frames": int((~valid).sum())}
        if band:
            params.update({"csdi_model": str(csdi_path), "samples": samples, "seed": cfg.seed})
        with p.writer(params) as w:
            def on_frame(i, msg):
                for m in methods:
                    lo, hi = (band[m][0][i], band[m][1][i]) if m in band and not valid[i] else (None, None)
                    w.write_angle(topics.angle(m), messages.Angle(msg.log_time, float(filled[m][i]), frame=i,
                                                                  low_deg=lo, high_deg=hi, samples=samples if lo is not None else None))

            w.copy_forward(p.reader, on_frame)
    return [{"method": m, "topic": topics.angle(m), "filled": int((~valid).sum()), "valid": int(valid.sum())} for m in methods]
