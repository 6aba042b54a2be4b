"""`det process`: a raw log to a repaired one in one command: detect, track and repair (and, with
a replay target, replay), the stages' own passes in that order, each onto a temporary log beside
the output; only the output remains, and a failed step leaves nothing.

    from dettools.process import ProcessConfig, run
    run("raw.mcap", "repaired.mcap", ProcessConfig())

The output has the messages the separate commands write (tests/test_process.py checks them
channel by channel); its pass records name the temporary logs as each pass's input, where the
separate commands name the files a user gave them. What each frame costs: detect decodes every
frame once at half its side (its backward pass takes what the forward pass compared, decoding
only the frames it compares anew); track decodes every frame once whole, for the marker, and
writes what it read on each (/camera/image/marker); repair takes the marker from there
(decoding nothing for it) and decodes only the frames its intervals need (their context, and
the anomalous frames for the evidence). With `--decode-scale 1` detect reads the full frames
and writes the markers, and track decodes nothing.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from dettools import detect, repair, replay, track
from dettools.detect import FddConfig
from dettools.errors import ConfigError, OutputError
from dettools.log.writer import scratch
from dettools.repair import RepairConfig
from dettools.replay import ReplayConfig
from dettools.track import TrackConfig

# The methods of a `det process` without --method: the learned frame repair (the paper's, and
# the one that writes repaired frames) and the Gaussian process, the classical method that
# leads the grids without the evidence and stays within 0.05 deg of the best with it (docs/camera.md).
DEFAULT_METHODS = ("gp", "diffusion")
SHARE = 1000  # progress units per stage


@dataclass(frozen=True)
class ProcessConfig:
    """Each stage's own configuration; replay None: no replay."""

    detect: FddConfig = field(default_factory=lambda: detect.DEFAULT)
    track: TrackConfig = field(default_factory=TrackConfig)
    repair: RepairConfig = field(default_factory=lambda: RepairConfig(methods=DEFAULT_METHODS))
    replay: ReplayConfig | None = None

    def __post_init__(self):
        for name, kind in (("detect", FddConfig), ("track", TrackConfig), ("repair", RepairConfig)):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(name, f"a {kind.__name__}", type(getattr(self, name)).__name__)
        if self.replay is not None and not isinstance(self.replay, ReplayConfig):
            raise ConfigError("replay", "a ReplayConfig or None", type(self.replay).__name__)


def run(src: str | Path, dest: str | Path, cfg: ProcessConfig, *, force: bool = False, progress=None, jobs: int = 1,
        ray: str | None = None) -> dict:
    """Write `dest`: `src` through detect, track, repair (and replay). Returns {"intervals": the
    detected ones, "track": track's fit, "repair": repair's results, "replay": replay's or None}.
    progress(done, total) over the whole run, each stage an equal share of it. jobs (ray):
    processes (Ray tasks) for detect's and track's passes over the frames (their own)."""
    src, dest = Path(src), Path(dest)
    if dest.exists() and not force:
        raise OutputError(dest, "already exists (use --force to overwrite)")
    if dest.exists() and dest.resolve() == src.resolve():
        raise OutputError(dest, "is the input file; a pass never modifies its input")
    steps = ["detect", "track"] + (["repair", "replay"] if cfg.replay is not None else ["repair"])
    temps = {s: dest.with_name(f".{dest.name}.{s}.tmp.mcap") for s in steps[:-1]}
    out = {s: temps.get(s, dest) for s in steps}

    def step(name):  # stage k's (done, total) as a share of the run's SHARE * len(steps)
        k = steps.index(name)
        return None if progress is None else (lambda done, total: progress(SHARE * k + SHARE * done // max(total, 1), SHARE * len(steps)))

    try:
        with scratch(*temps.values()):  # the logs between the stages are not fsynced (LogWriter)
            found = detect.run(src, out["detect"], cfg.detect, force=True, progress=step("detect"), jobs=jobs, ray=ray)
            fit = track.run(out["detect"], out["track"], cfg.track, force=True, progress=step("track"), jobs=jobs, ray=ray)
            results = repair.run(out["track"], out["repair"], cfg.repair, force=True, progress=step("repair"))
            played = replay.run(out["repair"], dest, cfg.replay, force=True, progress=step("replay")) if cfg.replay is not None else None
    finally:
        for t in temps.values():
            if t.exists():
                os.unlink(t)
    return {"intervals": found, "track": fit, "repair": results, "replay": played}
