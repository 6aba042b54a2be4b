"""Scoring one log: the DET paper's metrics on every anomalous window, one row per (window,
method), and FDD's detection of the injected intervals, one row per interval.

Windows are the injected intervals (/truth/anomaly); the truth is the IMU resampled at the frame
times. Scored: every /angle/<method> topic (method <method>), /angle/camera (raw tracking where
the marker was found: the "no repair" reference), and every robot replay /robot/<name>/angle
(method robot/<name>); a method repaired with the evidence inside the intervals is named
<method>+evidence. Detection is scored when /fdd/intervals is present: IoU, start and end
error against each injected interval, and intervals that match none; on a clean log (no
/truth/anomaly) every detected interval is a false one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dettools import metrics, topics
from dettools.log.reader import LogReader

ROBOT = "robot/"  # method-name prefix of a robot replay's angle
LIVE = "live"  # det live's angle, scored beside the offline methods
EVIDENCE = "+evidence"  # method-name suffix of a repair that took the evidence inside the intervals


def scored_topics(channels) -> dict[str, str]:
    """method name -> angle topic, for every topic a report scores."""
    out = {t[len("/angle/"):]: t for t in channels if t.startswith("/angle/")}
    for t in channels:  # det live's: /live/angle -> live, /live/angle/lagN -> live+lagN
        if t == topics.LIVE_ANGLE:
            out[LIVE] = t
        elif t.startswith(topics.LIVE_ANGLE + "/lag"):
            out[f"{LIVE}+{t.rsplit('/', 1)[1]}"] = t
    for t in channels:
        parts = t.split("/")
        if len(parts) == 4 and parts[1] == "robot" and parts[3] == "angle":
            out[ROBOT + parts[2]] = t
    return dict(sorted(out.items()))


def method_name(r: LogReader, name: str, topic: str) -> str:
    """The name a report gives the method on `topic`: `name`, or name+evidence where the pass
    that wrote it ran with `det repair --evidence auto` (its channel's provenance says so), so
    logs repaired both ways are reported side by side."""
    return name + EVIDENCE if r.channel_parameters(topic).get("evidence", "none") != "none" else name


def duration(frames: int, fps: float) -> float:
    """A window's length in seconds, to the hundredth (the report's grouping by duration)."""
    return round(frames / fps, 2)


def series_on_frames(r: LogReader, topic: str, times: np.ndarray) -> np.ndarray:
    """An angle topic on the frame grid, (3, n): angle, band low, band high (NaN where none)."""
    t, *cols = r.angles(topic, bands=True)
    out = np.full((3, len(times)), np.nan)
    idx = np.searchsorted(times, t)
    ok = (idx < len(times)) & (times[np.minimum(idx, len(times) - 1)] == t)
    for k, c in enumerate(cols):
        out[k, idx[ok]] = c[ok]
    return out


def window_metrics(x: np.ndarray, series: np.ndarray, s: int, e: int) -> dict:
    """One method on the window [s, e): x the truth on the frame grid (n,), series its
    (angle, band low, band high) on the same grid (3, n), NaN where the method has no value.

    RMSE needs two covered frames; SSI needs every frame of the window; ESI needs the frames
    either side of the window too. A repair's calibrated band (docs/bands.md) gives
    band_coverage (how often it holds the truth, nominally the pass's --coverage), band_width
    (deg) and banded (the frames that carry one)."""
    y, lo, hi = series
    win = y[s:e]
    ok = ~np.isnan(win)
    row = {"frames": int(e - s), "covered": int(ok.sum())}
    if ok.sum() >= 2:
        row["rmse"] = metrics.rmse(x[s:e][ok], win[ok])
        row["ssi"] = metrics.ssi(x[s:e][ok], win[ok]) if ok.all() else None
        row["ssi_cosine"] = metrics.ssi_cosine(x[s:e][ok], win[ok]) if ok.all() else None
        around = y[max(s - 1, 0) : min(e + 1, len(y))]
        row["esi"] = metrics.esi(y, s, e) if not np.isnan(around).any() else None
    banded = ~np.isnan(lo[s:e]) & ~np.isnan(hi[s:e])
    if banded.any():
        xt = x[s:e][banded]
        row["band_coverage"] = float(np.mean((lo[s:e][banded] <= xt) & (xt <= hi[s:e][banded])))
        row["band_width"] = float(np.mean(hi[s:e][banded] - lo[s:e][banded]))
        row["banded"] = int(banded.sum())
    return row


def _clean_detection(log: str, found) -> dict:
    """The detection row of a log with no injected anomaly: every detected interval is false."""
    return {"log": log, "kind": "clean", "truth": "", "found": " ".join(f"{f.start_frame}:{f.end_frame}" for f in found),
            "iou": None, "start_error": None, "end_error": None, "false_intervals": len(found)}


def _detection_rows(log: str, truth, found_ivs, speed: str, period: float, t0: int = 0) -> list[dict]:
    """One row per injected interval: the detected interval that matches it best, and the false
    intervals of the whole log; matched in frame slots of time (metrics.slots), so dropped
    frames, which the log has no frame of, are matched by their gap."""
    found = [metrics.slots(f, t0, period) for f in found_ivs]
    tr = [metrics.slots(t, t0, period) for t in truth]
    false = metrics.false_intervals(tr, found)
    rows = []
    for m, iv in zip(metrics.match_intervals(tr, found), truth):
        # in slots, so dropped frames (no frame in the log) have the duration of their gap
        rows.append({"log": log, "kind": iv.kind, "speed": speed, "duration": duration(m["truth"][1] - m["truth"][0], 1e9 / period),
                     "truth": f"{m['truth'][0]}:{m['truth'][1]}", "found": "" if m["found"] is None else f"{m['found'][0]}:{m['found'][1]}",
                     "iou": m["iou"], "start_error": m["start_error"], "end_error": m["end_error"], "false_intervals": false})
    return rows


def _metric_rows(r: LogReader, log: str, truth, speed: str, times: np.ndarray) -> list[dict]:
    """One row per (injected window, scored method), in the windows' order, methods sorted."""
    fps = LogReader.frame_rate(times)
    ti, ai = r.angles(topics.IMU_ANGLE)
    x = np.interp(times, ti, ai)
    series = {method_name(r, name, t): series_on_frames(r, t, times) for name, t in scored_topics(r.channels()).items()}
    rows = []
    for iv in truth:
        s, e = iv.start_frame, min(iv.end_frame, len(times))
        if e <= s:  # dropped frames: no frame of the log to score (the repair fills no missing time yet)
            continue
        for name, ys in series.items():
            rows.append({"log": log, "kind": iv.kind, "speed": speed, "duration": duration(e - s, fps), "window": f"{s}:{e}", "method": name,
                         **window_metrics(x, ys, s, e)})
    return rows


def score_log(path: str | Path) -> tuple[list[dict], list[dict]]:
    """(metric rows, detection rows) for one log; a LookupError says why there is nothing."""
    log = Path(path).name
    with LogReader(path) as r:
        truth = r.intervals(topics.TRUTH_ANOMALY)
        has_fdd = topics.FDD_INTERVALS in r.channels()
        if not truth and has_fdd:
            return [], [_clean_detection(log, r.intervals(topics.FDD_INTERVALS))]
        if not truth:
            raise LookupError(f"{path}: no {topics.TRUTH_ANOMALY} and no {topics.FDD_INTERVALS}, nothing to score")
        if topics.IMU_ANGLE not in r.channels():
            raise LookupError(f"{path}: no {topics.IMU_ANGLE} to score against")
        speed = r.session().get("speed", "")
        times = r.frame_times()
        rows = _metric_rows(r, log, truth, speed, times)
        det = []
        if has_fdd:
            det = _detection_rows(log, truth, r.intervals(topics.FDD_INTERVALS), speed, LogReader.frame_period_ns(times), int(times[0]))
    return rows, det
