"""Inference of the csdi imputer: fill the invalid runs of an angle series from the valid frames
around each, N draws at a time, and keep their median and 5-95% band. No log I/O (angles.py)."""

from __future__ import annotations

import numpy as np
import torch

from dettools.errors import InputError
from dettools.repair.frames.diffusion.nets import blend_prior
from dettools.repair.frames.diffusion.scheduler import Scheduler, ancestral
from dettools.repair.series.csdi.net import SCALE_DEG, CsdiModel


@torch.no_grad()
def sample(model: CsdiModel, x: torch.Tensor, gap: torch.Tensor, generator=None, steps: int = 50) -> torch.Tensor:
    """x (B, T) normalised series (gap values ignored) -> filled (B, T): ancestral sampling
    conditioned on the linear blend across the gap."""
    prior = blend_prior(x, gap)
    return ancestral(lambda z, l: model(z, prior, gap, l), x, gap, Scheduler(model.cfg.steps), steps, generator)


def _runs(valid: np.ndarray):
    """(s, e) of each run of invalid frames, in order."""
    n, i = len(valid), 0
    while i < n:
        if valid[i]:
            i += 1
            continue
        s = i
        while i < n and not valid[i]:
            i += 1
        yield s, i


def fill(model: CsdiModel, angle: np.ndarray, valid: np.ndarray, samples: int, generator, steps: int = 50) -> np.ndarray:
    """(n,) deg: the valid angles kept, each invalid run filled with the median of `samples`
    draws, each from up to `context` valid frames on each side (a run at the log's edge: the one
    side it has, its nearest frame twice). The band comes from the self-validation (bands/), not
    from the draws' spread."""
    n = len(angle)
    med = angle.copy()
    K = model.cfg.context
    for s, e in _runs(valid):
        before = [j for j in range(max(0, s - K), s) if valid[j]]
        after = [j for j in range(e, min(n, e + K)) if valid[j]]
        if not before and not after:
            raise InputError("angle series", "no valid sample to fill from")
        before = before or [after[0]] * 2
        after = after or [before[-1]] * 2
        order = before + list(range(s, e)) + after
        x = np.array([angle[j] if j not in range(s, e) else 0.0 for j in order])
        obs = np.array([j not in range(s, e) for j in order])
        mu = x[obs].mean()
        device = next(model.parameters()).device
        xt = torch.tensor((x - mu) / SCALE_DEG, dtype=torch.float32, device=device)[None].repeat(samples, 1)  # (N, T)
        gap = torch.from_numpy(~obs).to(device)[None].repeat(samples, 1)
        out = sample(model, xt, gap, generator=generator, steps=steps).cpu().numpy()[:, ~obs] * SCALE_DEG + mu  # (N, e - s)
        med[s:e] = np.median(out, axis=0)
    return med
