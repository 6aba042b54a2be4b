"""`det calibrate`: the reference calibration shipped with dettools (calibrate.REFERENCE), the
band a log takes where it is too short round an interval to calibrate on its own stretches.

It is the same self-validation (validate.py) pooled over many logs long enough to have
stretches: `logs` simulated sessions of `seconds` (seeds from `seed`, none of them a benchmark's),
each with one anomaly of the registry's kinds x speeds x the paper's three durations, in turn,
injected at the middle, detected and tracked with the defaults; every method's errors on the
stretches of both evidence modes (every method of registry.METHODS, with its shipped model),
binned and normalised as calibrate.py does, and each method's RMSE over them (auto's choice
where a log has no stretch). A user with a real rig
builds their own from their own logs (`--logs`), the same way.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from dettools import registry

DURATIONS = (0.5, 1.0, 1.5)


def _cells(logs: int) -> list[tuple[str, str, float]]:
    """(kind, speed, duration) of each reference log: the kinds and durations in turn (every
    pair in 12 logs), the speeds every third log."""
    K, S = registry.KINDS, registry.SPEEDS
    return [(K[i % len(K)], S[(i // 3) % len(S)], DURATIONS[i % len(DURATIONS)]) for i in range(logs)]


def sim_log(k: int, seed: int, seconds: float, tmp: Path, logs: int) -> Path:
    """Reference log k: recorded, injected at its middle, detected and tracked (tmp/k-trk.mcap)."""
    from dettools import detect, inject
    from dettools import track as track_
    from dettools.record.sim import SimConfig, record_sim

    kind, speed, dur = _cells(logs)[k]
    n, L = int(round(seconds * 30)), int(round(dur * 30))
    s = n // 2 - L // 2
    raw, inj, fdd, trk = (tmp / f"{k}-{x}.mcap" for x in ("raw", "inj", "fdd", "trk"))
    record_sim(SimConfig(speed=speed, seed=seed + k, seconds=seconds), raw)
    inject.run(raw, inj, inject.InjectConfig(kind=kind, start_frame=s, end_frame=s + L, seed=seed + k))
    detect.run(inj, fdd, detect.DEFAULT)
    track_.run(fdd, trk, track_.TrackConfig())
    for p in (raw, inj, fdd):
        p.unlink()
    return trk


def _errors(job: tuple) -> dict:
    """{mode: {method: (err, scale, dist)}} of one tracked log's self-validation."""
    from dettools import repair

    path, cfg, tmp, sim = job
    if sim is not None:  # (k, seed, seconds, logs): the simulated reference log k, made here
        path = sim_log(sim[0], sim[1], sim[2], Path(tmp), sim[3])
    out = {}
    for mode in registry.EVIDENCE:
        keep: list = []
        repair.run(path, Path(tmp) / f"{Path(path).stem}-{mode}.mcap", replace(cfg, evidence=mode), force=True, keep=keep)
        Path(tmp, f"{Path(path).stem}-{mode}.mcap").unlink()
        val = keep[0].validation if keep else None
        out[mode] = {} if val is None else {m: [np.concatenate([e[k][x] for k in e]) for x in range(3)] for m, e in val.errors.items() if e}
    return out


def build(out: str | Path, *, logs: int = 12, seed: int = 35000, seconds: float = 8.0, paths: list | None = None, jobs: int = 1,
          command: str = "", progress=None) -> dict:
    """Write the reference calibration `out` (JSON) from `paths` (tracked logs) or, without
    them, from `logs` simulated sessions; returns its summary {mode: {method: (scores, RMSE)}}."""
    from concurrent.futures import ProcessPoolExecutor

    from dettools.repair.bands.calibrate import Calibration
    from dettools.repair.config import RepairConfig

    cfg = RepairConfig(methods=registry.METHODS)  # every method, so every method's band has a reference
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if paths is None:
            jobs_ = [(None, cfg, str(tmp), (k, seed, seconds, logs)) for k in range(logs)]
        else:
            jobs_ = [(str(p), cfg, str(tmp), None) for p in paths]
        results = []
        if jobs > 1:
            with ProcessPoolExecutor(jobs) as ex:
                for r in ex.map(_errors, jobs_):
                    results.append(r)
                    if progress:
                        progress(len(results), len(jobs_))
        else:
            for j in jobs_:
                results.append(_errors(j))
                if progress:
                    progress(len(results), len(jobs_))
    doc = {"command": command, "logs": len(results), "seed": seed, "seconds": seconds, "calibrations": {}, "rmse": {}}
    for mode in registry.EVIDENCE:
        methods = sorted({m for r in results for m in r[mode]})
        for m in methods:
            parts = [r[mode][m] for r in results if m in r[mode]]
            err, scale, dist = (np.concatenate([p[x] for p in parts]) for x in range(3))
            doc["calibrations"].setdefault(mode, {})[m] = Calibration.from_errors(err, scale, dist).to_json()
            doc["rmse"].setdefault(mode, {})[m] = round(float(np.sqrt(np.nanmean(err**2))), 4)
    Path(out).write_text(json.dumps(doc, indent=1) + "\n")
    return doc
