"""`det repair --method linear|spline|fft|smoothing-spline|kalman|gp`: fill the detected
anomalous intervals of the tracked angle (/angle/camera) and write /angle/<method>.

Valid samples are frames with a tracked angle outside every /fdd/intervals interval. Every
frame gets a message on /angle/<method>: the tracked angle where valid, the method's fill
elsewhere (inside the intervals and where the marker was not found)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dettools import topics
from dettools.errors import ConfigError, InputError
from dettools.log import messages
from dettools.log.reader import LogReader
from dettools.log.writer import LogWriter, provenance
from dettools.models import shipped
from dettools.repair.baselines import METHODS
from dettools.track import valid_mask

DEFAULT_CSDI = shipped("sim-csdi")
MIN_VALID = 5  # the smoothing spline needs five samples; fewer is no basis for any fill


LEARNED_ANGLE = ("csdi",)  # learned fills of the angle series (csdi.py): a model file, several samples


def repair_angles(log: str | Path, methods: list[str], out: str | Path, force: bool = False, model: str | Path | None = None,
                  samples: int = 16, seed: int = 0, origin: str | Path | None = None) -> list[dict]:
    """Write `out`: `log` plus /angle/<method> for each method, in one pass. csdi takes `model`
    (default: the shipped one) and draws `samples` fills: the median, with a 5-95% band.
    origin: the log the provenance names, when `log` is an intermediate of `repair()`."""
    methods = list(methods)
    for m in methods:
        if m not in METHODS and m not in LEARNED_ANGLE:
            raise ConfigError("method", f"one of {', '.join([*METHODS, *LEARNED_ANGLE])}", m)
    if len(set(methods)) != len(methods):
        raise ConfigError("method", "each method once", methods)
    with LogReader(log) as r:
        if topics.FDD_INTERVALS not in r.channels():
            raise InputError(log, f"no {topics.FDD_INTERVALS}: run `det detect` first")
        r.require(topics.ANGLE_CAMERA, topics.SCHEMA_ANGLE)
        for m in methods:
            if topics.angle(m) in r.channels():
                raise InputError(log, f"already has {topics.angle(m)}")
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
        ts = (times - times[0]) / 1e9
        filled = {}
        band = {}
        csdi_path = Path(model) if model else DEFAULT_CSDI
        for m in methods:
            filled[m] = angle.copy()
            if m == "csdi":
                import torch

                from dettools.repair.csdi import fill, load_csdi

                net, _ = load_csdi(csdi_path)
                filled[m], lo, hi = fill(net, angle, valid, samples, torch.Generator().manual_seed(seed))
                band[m] = (lo, hi)
                continue
            if (~valid).any():
                try:
                    filled[m][~valid] = METHODS[m](ts[valid], angle[valid], ts[~valid])
                except (ValueError, np.linalg.LinAlgError) as e:
                    raise InputError(log, f"{m} cannot fill from these samples ({str(e)[:80]})") from None
        params = {"methods": methods, "valid_frames": int(valid.sum()), "filled_frames": int((~valid).sum())}
        if band:
            params.update({"csdi_model": str(csdi_path), "samples": samples, "seed": seed})
        prov = provenance("det repair", params, [origin or log])
        with LogWriter(out, force=force, provenance=prov, inputs=[log], expected_bytes=Path(log).stat().st_size) as w:
            def on_frame(i, msg):
                for m in methods:
                    lo, hi = (band[m][0][i], band[m][1][i]) if m in band and not valid[i] else (None, None)
                    w.write_angle(topics.angle(m), messages.Angle(msg.log_time, float(filled[m][i]), frame=i,
                                                                  low_deg=lo, high_deg=hi, samples=samples if lo is not None else None))

            w.copy_forward(r, on_frame)
            w.add_pass(prov)
    return [{"method": m, "topic": topics.angle(m), "filled": int((~valid).sum()), "valid": int(valid.sum())} for m in methods]
