"""Stage 5, repair: fill the detected anomalous intervals, with a calibrated band on every
filled frame. The package, by concern (each subpackage's docstring is its map):

- series/: the 1-D methods on the tracked angle (the paper's spline and FFT, the stronger
  baselines, csdi) and their pass, series/angles.py;
- frames/: the frame methods (the learned diffusion repair and its regression twin): the
  block's window, the marker state, the networks and pipeline, and their pass, frames/video.py;
- evidence/: what the anomalous frames still show, read for every method (--evidence auto);
- bands/: the self-validation, the split-conformal bands, auto, and `det calibrate`;
- config.py: RepairConfig and the training configs; this module: run(), which gathers what
  every pass shares once and runs a pass per frame method and one for the angle methods.

    from dettools.repair import RepairConfig, run
    run("tracked.mcap", "repaired.mcap", RepairConfig(methods=("spline", "gp", "diffusion")))

Light at import (no torch): the CLI and batch workers import this module and its config; each
pass imports what it needs when it runs.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from dettools.repair.config import DECODES, DEFAULT_SAMPLES, DEFAULT_STEPS, RepairConfig

__all__ = ["DECODES", "DEFAULT_SAMPLES", "DEFAULT_STEPS", "RepairConfig", "run"]


@dataclass
class Shared:
    """What every pass of one `det repair` shares, gathered once: the evidence inside the
    intervals (evidence.readings.Evidence, None with --evidence none) and the self-validation
    (bands.validate.Validation); None where the log lacks what they need (a pass says why)."""

    evidence: object = None
    validation: object = None


@dataclass
class Kept:
    """What run() hands to `keep` (det calibrate, bench_bands): the self-validation
    (bands.validate.Validation, every method's errors on its stretches) and {method:
    bands.calibrate.Fill}, what each method's band on the log's own frames was made from."""

    validation: object
    fills: dict


def run(src: str | Path, dest: str | Path, cfg: RepairConfig, *, force: bool = False, progress=None, keep: list | None = None) -> list[dict]:
    """Write `dest`: `src` plus /angle/<method> for every method of cfg (and
    /camera/repaired/<method> for the frame methods). Each frame method is one pass over the
    video, then the angle methods one pass; the last frame method's pass and the angle methods'
    share one copy of the log onto `dest` (Pass.write: each its own channels' provenance and its
    own pass record), and every other frame method writes a temporary log beside `dest`. Only
    `dest` remains, and every channel's provenance names `src`, not a temporary.

    Returns one dict per method, in cfg's order of passes: {"method", "topic", "filled",
    "valid"} for an angle method, {"method", "intervals", "frames_repaired", "marker_read",
    "samples", and the alignment fit} for a frame method. keep: a list a Kept is appended to
    (where the log has a self-validation)."""
    from dataclasses import replace

    from dettools.errors import OutputError
    from dettools.log.writer import scratch
    from dettools.repair.frames import video
    from dettools.repair.series import angles

    dest, src = Path(dest), Path(src)
    if dest.exists() and not force:
        raise OutputError(dest, "already exists (use --force to overwrite)")
    if dest.exists() and dest.resolve() == src.resolve():
        raise OutputError(dest, "is the input file; a pass never modifies its input")
    frame, angle = cfg.frame_methods, cfg.angle_methods
    # one reader of src for what every pass shares and for the pass that reads src (None where
    # src does not open: the pass says why)
    r = _open(src) if (frame and angle) or keep is not None else None
    results, temps, step_src = [], [], src
    try:
        shared = _shared(r, src, cfg) if r is not None else Shared()
        ev, val = shared.evidence, shared.validation
        fills = {}  # {method: calibrate.Fill}, as each pass returns it
        angle_cfg = replace(cfg, methods=angle, model=None) if angle else None
        merge = bool(frame and angle) and val is not None  # val None: _shared found the log lacking, and a pass says what
        for m in frame[:-1] if merge else frame:  # each frame method a pass of its own, the last onto dest (or the merged pass's input)
            step_dest = dest if m == frame[-1] and not angle else dest.with_name(f".{dest.name}.{m}.tmp.mcap")
            if step_dest != dest:
                temps.append(step_dest)
            with scratch(*temps):  # the logs between the passes are not fsynced (LogWriter)
                got, fills[m] = video.run(step_src, step_dest, replace(cfg, methods=(m,)), force=True, progress=progress, origin=src, evidence=ev, val=val)
                results.append({"method": m, **got})
            step_src = step_dest
        if merge:  # the last frame method and the angle methods: two passes in one copy of the log
            log = r if step_src == src else step_src  # the reader that gathered what the passes share, where it reads this log
            got, more = _merged(log, dest, replace(cfg, methods=(frame[-1],)), angle_cfg, progress, src, shared, fills)
        elif angle:
            got, more = angles.run(step_src, dest, angle_cfg, force=True, origin=src, evidence=ev, val=val, frames=fills)
        if angle:
            results += got
            fills.update(more)
        if keep is not None and val is not None:
            keep.append(Kept(val, fills))
    finally:
        for t in temps:
            if t.exists():
                os.unlink(t)
        if r is not None:
            r.close()
    return results


def _open(src: Path):
    """A LogReader of src, or None where it does not open (the pass reading it says why)."""
    from dettools.errors import DetError
    from dettools.log.reader import LogReader

    try:
        return LogReader(src)
    except DetError:
        return None


def _merged(log, dest: Path, one: RepairConfig, angle_cfg: RepairConfig, progress, origin: Path, shared: Shared, fills: dict) -> tuple[list[dict], dict]:
    """The pass of frame method `one` and the pass of the angle methods of angle_cfg, from `log`
    (a path, or an open LogReader of it) to `dest` in one copy of it (Pass.write), with what
    _shared gathered and the earlier frame methods' `fills`: (the results, {method:
    calibrate.Fill} of method `one` and of the angle methods)."""
    from dettools.log.passes import Pass
    from dettools.repair.frames import video
    from dettools.repair.series import angles

    ev, val = shared.evidence, shared.validation
    v, a, mod = video.claims(one), angles.claims(angle_cfg), video.model(one)
    with Pass(log, dest, "det repair", reads=v["reads"], needs=v["needs"] | a["needs"], adds=v["adds"] + a["adds"], force=True, origin=origin) as p:
        (method,) = one.frame_methods
        frame_plan, fill = video.prepare(p, one, mod, progress, ev, val)
        angle_plan, more = angles.prepare(p, angle_cfg, ev, val, {**fills, method: fill})
        p.write([frame_plan, angle_plan])
    return [{"method": method, **frame_plan.result}, *angle_plan.result], {method: fill, **more}


def _shared(r, src: Path, cfg: RepairConfig) -> Shared:
    """The Evidence of the log `src` (read by `r`; None with evidence off) and its
    self-validation stretches, gathered once for every pass of one command (each pass would
    otherwise decode the intervals and read the partial views again, and score its methods on
    other stretches than the others'); both None for a log a pass will refuse with its own
    message (no intervals, no tracked angle). A log whose intervals are all empty has no
    evidence and no stretches to share: no evidence and an empty validation, without the read of the whole log
    the tracked angle takes (the passes' own reads give it them)."""
    from dettools import topics
    from dettools.errors import DetError
    from dettools.repair.bands import validate
    from dettools.repair.evidence.readings import gather
    from dettools.repair.series.angles import tracked, validation

    try:
        if not {topics.FDD_INTERVALS, topics.ANGLE_CAMERA} <= set(r.channels()):
            return Shared()
        n = r.count(topics.CAMERA_IMAGE)
        if not any(iv.start_frame < min(iv.end_frame, n) for iv in r.intervals(topics.FDD_INTERVALS)):
            return Shared(None, validate.Validation([], [], [], shared=[]))
        _, angle, valid = tracked(r, src)
        return Shared(None if cfg.evidence == "none" else gather(r, angle, valid), validation(r, src, cfg, angle, valid))
    except DetError:
        return Shared()
