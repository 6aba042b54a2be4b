"""The causal fill (dettools/repair/series/causal.py) on a known signal: a sine sampled at 30
FPS, an anomalous interval with no measurement, and frames the camera dropped inside it."""

from __future__ import annotations

import numpy as np

from dettools.repair.series.causal import CausalFill

DT = 1 / 30


def _angle(tick):
    return 20.0 * np.sin(2 * np.pi * 0.4 * np.asarray(tick) * DT)


def _run(skip: bool, drop=range(100, 110), interval=range(90, 125), n=160) -> dict:
    """Frame by frame at lag 0: clean frames measured exactly, none inside `interval`, the frames
    at ticks `drop` never delivered (skip: the fill told of them). {tick: estimate}."""
    fill, out, frame_tick = CausalFill(DT), {}, []
    for t in range(n):
        if t in drop:
            if skip and t == drop[0]:
                fill.skip(len(drop))
            continue
        frame_tick.append(t)
        inside = t in interval
        e = fill.push(None if inside else float(_angle(t)), 0.0, not inside)
        if e is not None:
            out[frame_tick[e.i]] = e
    return out


def test_dropped_frames_keep_the_fills_clock():
    told, untold = _run(skip=True), _run(skip=False)
    after = [t for t in range(110, 125)]  # the interval's frames after the dropped ones
    err = {k: float(np.sqrt(np.mean([(d[t].angle - _angle(t)) ** 2 for t in after]))) for k, d in (("told", told), ("untold", untold))}
    held = float(np.sqrt(np.mean((_angle(89) - _angle(after)) ** 2)))  # the last clean angle held
    assert err["told"] < 0.5 * err["untold"] and err["told"] < 0.5 * held, (err, held)
    assert all(told[t].tracked and told[t].angle == _angle(t) for t in range(125, 160))  # a clean frame: its own angle
    assert all(told[t].sd > 0 and not told[t].tracked for t in after)


def test_frame_indices_count_frames_not_periods():
    fill = CausalFill(DT, lag=5)
    got = []
    for t in range(60):
        if t == 30:
            fill.skip(4)
        e = fill.push(float(_angle(t)), 0.0, True)
        if e is not None:
            got.append(e.i)
    assert got == list(range(55))  # every pushed frame once, by its index, lag 5 behind
