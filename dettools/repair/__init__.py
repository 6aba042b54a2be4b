"""Stage 5, repair: fill the anomalous intervals, in angle space (baselines.py, angles.py) or in
pixels (the learned frame repair: crops.py, model.py, train.py, video.py)."""

from __future__ import annotations

import os
from pathlib import Path


# Draws per gap when none is asked for. The frame repair's samples barely differ once the warp
# prior fixes the turn (their 5-95% band held the truth on 2% of gap frames, docs/repair.md),
# and on the tuning logs one draw of 10 steps scored the same RMSE as the median of 8 draws of
# 20, at an eighth of the cost; the 1-D csdi imputer is cheap and its draws do differ.
DEFAULT_SAMPLES = {"diffusion": 1, "csdi": 8}
DEFAULT_STEPS = 10  # diffusion sampling steps (of the L = 100 of a full chain)
# How the frame models turn a filled gap's latents into pixels (video._fill), the default first:
# residual = the warp prior plus D(z) - D(E(warp)); direct = D(z) alone.
DECODES = ("residual", "direct")


def repair(log, methods: list[str], out, force: bool = False, model=None, csdi_model=None, samples: int | None = None, seed: int = 0,
           steps: int = DEFAULT_STEPS, prior: str | None = None, strength: float = 1.0, decode: str = DECODES[0],
           progress=None) -> list[dict]:
    """Every method in one command: each learned method is one pass over the video (a temporary
    log beside `out`), then the angle baselines in one pass onto `out`. Only `out` remains, and
    every channel's provenance names `log`, not a temporary. samples None: DEFAULT_SAMPLES."""
    from dettools.errors import ConfigError, OutputError
    from dettools.repair.angles import repair_angles
    from dettools.repair.video import LEARNED, repair_video

    learned = [m for m in methods if m in LEARNED]
    angles = [m for m in methods if m not in LEARNED]
    if len(set(methods)) != len(methods):
        raise ConfigError("method", "each method once", methods)
    if model is not None and len(learned) != 1:
        raise ConfigError("model", "with exactly one learned method (diffusion or regress)", model)
    out = Path(out)
    if out.exists() and not force:
        raise OutputError(out, "already exists (use --force to overwrite)")
    if out.exists() and out.resolve() == Path(log).resolve():
        raise OutputError(out, "is the input file; a pass never modifies its input")
    results, temps, src = [], [], Path(log)
    try:
        for k, m in enumerate(learned):
            last = k == len(learned) - 1 and not angles
            dest = out if last else out.with_name(f".{out.name}.{m}.tmp.mcap")
            if not last:
                temps.append(dest)
            results.append({"method": m, **repair_video(src, m, dest, model_path=model, samples=samples or DEFAULT_SAMPLES["diffusion"], seed=seed, steps=steps,
                                                           prior=prior, strength=strength, decode=decode, force=True, progress=progress, origin=log)})
            src = dest
        if angles:
            results += repair_angles(src, angles, out, force=True, model=csdi_model, samples=samples or DEFAULT_SAMPLES["csdi"], seed=seed, origin=log)
    finally:
        for t in temps:
            if t.exists():
                os.unlink(t)
    return results
