"""The live angle's band, calibrated: split conformal on the causal fill's normalised errors.

On an anomalous frame the fill's band is angle -+ q_L sqrt(sd^2 + TRACK_VARIANCE), sd the
filter's (or the fixed-lag smoother's) standard deviation and q_L the conformal quantile, at the
coverage, of the scores |angle - IMU| / sqrt(sd^2 + TRACK_VARIANCE) pooled over the anomalous
frames of simulated sessions (the four paper anomalies and the frozen stream, the four speeds,
0.5-1.5 s), per lag L. A filter's own variance assumes its model, and a constant-acceleration
model extrapolated over a second of a turning hand is not right: the scores measure by how much.
build() makes the file (dettools/models/live-calibration.json, by `det calibrate --live`); a
lag it has no scores for gets no band (a band is a claim).
"""

from __future__ import annotations

import functools
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from dettools.models import shipped

REFERENCE = shipped("live-calibration").with_suffix(".json")
KINDS = ("occlusion", "lighting", "noise", "out-of-frame", "frozen")
SPEEDS = ("L1", "L2", "L3", "L4")
DURATIONS = (0.5, 1.0, 1.5)
LAGS = (0, 5, 15, 30)


def cells(n: int) -> list[tuple[str, str, float]]:
    """The first n (kind, speed, duration) cells, cycling through each list at its own pace."""
    return [(KINDS[k % len(KINDS)], SPEEDS[(k // len(KINDS)) % len(SPEEDS)], DURATIONS[k % len(DURATIONS)]) for k in range(n)]


def session(cell: tuple[str, str, float] | None, seed: int, seconds: float, tmp: Path, lags=LAGS, calibration: str | None = None,
            keep: bool = False) -> dict:
    """One simulated session (cell None or of kind "clean": no anomaly) played through the live
    chain unpaced: its anomaly [S, E) (None when clean), the intervals FDD closed, each frame's
    online FDD flag, and per lag the anomalous frames' (error deg, half-width deg; NaN where
    none) against the IMU, the band as `calibration` makes it. keep: leave the played log
    (its path in "log"; the caller removes it)."""
    from dettools import inject, topics
    from dettools.live import OnlineConfig, run
    from dettools.log.messages import decode_angle
    from dettools.log.reader import LogReader
    from dettools.record.sim import SimConfig, record_sim

    raw, inj, live = (tmp / f"{seed}-{x}.mcap" for x in ("raw", "inj", "live"))
    clean = cell is None or cell[0] == "clean"
    speed = cell[1] if cell else SPEEDS[seed % len(SPEEDS)]
    record_sim(SimConfig(speed=speed, seed=seed, seconds=seconds), raw, force=True)
    span = None
    if not clean:
        n, L = int(round(seconds * 30)), int(round(cell[2] * 30))
        span = (n // 2 - L // 2, n // 2 - L // 2 + L)
        inject.run(raw, inj, inject.InjectConfig(kind=cell[0], start_frame=span[0], end_frame=span[1], seed=seed), force=True)
    src = raw if clean else inj
    res = run(OnlineConfig(source=f"log:{src}", lags=tuple(x for x in lags if x), serve=None, pace=False, calibration=calibration),
              live, force=True)
    out = {"cell": cell, "seed": seed, "span": span, "intervals": [(iv.start_frame, iv.end_frame) for iv in res["intervals"]], "lags": {}}
    with LogReader(live) as r:
        ft = r.frame_times()
        ti, ai = r.angles(topics.IMU_ANGLE)
        imu = np.interp(ft, ti, ai)
        out["flagged"] = [json.loads(m.data)["anomalous"] for _, _, m in r.messages([topics.LIVE_FDD_SCORE])]
        for lag in lags:
            got = {a.frame: a for a in (decode_angle(m.data) for _, _, m in r.messages([topics.live_angle(lag)]))}
            frames = range(*span) if span else range(len(ft))
            err = [got[i].angle_deg - imu[i] if i in got else np.nan for i in frames]
            half = [np.nan if i not in got or got[i].low_deg is None else (got[i].high_deg - got[i].low_deg) / 2 for i in frames]
            out["lags"][lag] = {"err": err, "half": half}
    if keep:
        out["log"] = src
    for p in (raw, inj, live):
        if not (keep and p == src):
            p.unlink(missing_ok=True)
    return out


def build(out: str | Path, *, logs: int = 20, seed: int = 36000, seconds: float = 5.0, command: str = "", progress=None) -> dict:
    """Write the calibration `out` (JSON): per lag the sorted scores of `logs` sessions
    (cells(logs), seeds seed, seed + 1, ...), their bands made at q = 1."""
    scores: dict[int, list] = {lag: [] for lag in LAGS}
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "raw-calibration.json"
        raw.write_text(json.dumps({"raw": True}))
        for k, cell in enumerate(cells(logs)):
            got = session(cell, seed + k, seconds, Path(tmp), calibration=str(raw))
            for lag, v in got["lags"].items():
                e, h = np.array(v["err"]), np.array(v["half"])
                ok = np.isfinite(e) & np.isfinite(h) & (h > 0)
                scores[lag] += (np.abs(e[ok]) / h[ok]).tolist()
            if progress:
                progress(k + 1, logs)
    doc = {"command": command, "logs": logs, "seed": seed, "seconds": seconds,
           "lags": {str(lag): sorted(round(float(x), 4) for x in s) for lag, s in scores.items()}}
    Path(out).write_text(json.dumps(doc) + "\n")
    return doc


@functools.cache
def _load(path: str) -> dict:
    return json.loads(Path(path).read_text())


def quantiles(path: str | None, coverage: float) -> dict[int, float]:
    """{lag: q_L} at `coverage` from the calibration at `path` (None: the shipped one); a file
    {"raw": true} gives q = 1 for every lag (the calibration's own runs)."""
    doc = _load(str(REFERENCE if path is None else path))
    if doc.get("raw"):
        return {lag: 1.0 for lag in range(301)}
    out = {}
    for lag, s in doc.get("lags", {}).items():
        m = len(s)
        k = math.ceil((m + 1) * coverage)  # the split-conformal rank
        if m and k <= m:
            out[int(lag)] = float(s[k - 1])
    return out
