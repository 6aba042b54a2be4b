"""Inference of the learned frame repair: the frames around an anomalous interval in, the
interval's repaired frames and ArUco's yaws on them out. No log I/O (video.py is the pass that
reads and writes the log) and no training code.

For one interval (S, E) of a log (FramePipeline):
1. the block's window (crops.Window, in MarkerState): the marker's centre on valid frames,
   interpolated across the interval; the crops v_t of Clip_A's last K frames and Clip_B's first
   K frames, K = the model's context;
2. the prior of the gap: the blend of the gap's end latents (the paper's form), or the warp
   prior: the nearest valid crops turned to the yaw an angle baseline fills in (warp_prior);
3. z_t = E(v_t) on the context frames, the denoiser fills the gap's latents on the scheduler's
   timesteps (sample_latents: N draws for diffusion, one prediction for regress), D decodes them:
   with --decode residual as the warp prior's pixels plus what the model changed in them,
   warp + D(z) - D(E(warp)), so D's own round-trip error cancels where the model keeps the
   prior (fill);
4. each repaired crop is pasted back over a background made from frames S-1 and E with their
   blocks inpainted away (crops.py), and ArUco reads each draw's yaw in a box round the crop.
Then `draw_angles` (marker.py, with MarkerState) turns every frame's yaws into the angle in the IMU's
convention, with a 5-95% band over the draws.

An interval at the very start (no Clip_A) or end (no Clip_B) of the log takes the missing side's
context from the other side's nearest frame repeated: the model has only seen two-sided gaps,
so such a repair holds the last seen pose (docs/repair.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import torch

from dettools import vision
from dettools.repair.frames import crops as crops_
from dettools.repair.frames.diffusion.data import to_bgr, to_tensor
from dettools.repair.frames.diffusion.nets import RepairModel, blend_prior
from dettools.repair.frames.diffusion.scheduler import Scheduler, ancestral
from dettools.repair.frames.marker import MarkerState, prior_yaw
from dettools.repair.series.baselines import METHODS

DECODE_BATCH = 8  # crops D decodes at once (decode); docs/repair.md, "Speed and the defaults"


@dataclass(frozen=True)
class Sampling:
    """How the pipeline fills a gap: N = samples draws on `steps` timesteps, the chain started
    at strength * L; prior 'blend' or an angle baseline (baselines.METHODS) for the warp prior;
    residual: decode as warp + D(z) - D(E(warp)) rather than D(z) alone."""

    samples: int = 1
    steps: int = 10
    strength: float = 1.0
    prior: str = "blend"
    residual: bool = True

    @property
    def fill(self) -> Callable | None:
        """The angle baseline of the warp prior (None: the blend)."""
        return None if self.prior == "blend" else METHODS[self.prior]


@torch.no_grad()
def sample_latents(model: RepairModel, z: torch.Tensor, gap: torch.Tensor, generator: torch.Generator | None = None, steps: int = 20,
                   prior: torch.Tensor | None = None, strength: float = 1.0) -> torch.Tensor:
    """Fill the gap latents of z (B, T, C, h, w) (gap frames' values are ignored); gap (B, T).

    diffusion: ancestral sampling on `steps` of the L timesteps (scheduler.ancestral: every
    draw is a sample of p_theta, so several show the spread). regress: one deterministic
    prediction at l = L from an empty gap. `prior` (B, T, C, h, w) replaces the straight blend
    of the gap's ends the denoiser is conditioned on (the warp prior); with strength < 1 the
    chain also starts from it (SDEdit)."""
    prior = blend_prior(z, gap) if prior is None else torch.where(gap[:, :, None, None, None], prior, z)
    g = gap[:, :, None, None, None]
    B = z.shape[0]
    if model.cfg.mode == "regress":
        x = torch.where(g, torch.zeros_like(z), z)
        return torch.where(g, model.denoiser(x, prior, gap, torch.full((B,), model.cfg.steps, device=z.device)), z)
    return ancestral(lambda x, l: model.denoiser(x, prior, gap, l), z, g, Scheduler(model.cfg.steps), steps, generator,
                     start=prior, strength=strength)


class WarpPrior(NamedTuple):
    """The warp prior of a gap of g frames, twice: crops (g, R, R, 3) uint8 from the R x R crops
    (what E encodes) and full (g, P, P, 3) uint8 from the same squares at the frame's own
    resolution, P = the window's side in pixels (what residual decoding adds the change to)."""

    crops: np.ndarray
    full: np.ndarray | None = None


def fill(model, clip_a: list[np.ndarray], clip_b: list[np.ndarray], g: int, sampling: Sampling, generator,
         warp: WarpPrior | None = None) -> list:
    """Repaired crops of a gap of g frames between clip_a and clip_b (each a list of (R, R, 3)
    uint8 crops, one side possibly empty), one entry per draw: (g, R, R, 3) uint8, or with
    residual decoding of a warp prior a Composite (crop j by index).

    residual: each crop is warp + D(z) - D(E(warp)), the prior's own pixels plus what the model
    changed in them: where z keeps the prior, D's round-trip error cancels and the marker is the
    valid crop's, turned exactly; where z moves away, the change is D's. With warp.full the
    crops are P x P: warp.full plus the change resized to P, so the prior's marker is not
    resampled to R and back before ArUco reads it. docs/repair.md."""
    K, N = model.cfg.context, sampling.samples
    device = model.device
    # a missing side (both cannot be: the window found a valid frame): the other side's nearest frame, repeated
    clip_a = clip_a or [clip_b[0]] * K
    clip_b = clip_b or [clip_a[-1]] * K
    with torch.no_grad():  # the gap frames' own latents are ignored (sample_latents): zeros, not E of the anomaly
        zc = model.encode(to_tensor(np.stack(clip_a + clip_b)).to(device))  # (2K, C, h, w)
        z = torch.cat([zc[: len(clip_a)], zc.new_zeros(g, *zc.shape[1:]), zc[len(clip_a) :]])  # (T, C, h, w)
    gap = torch.zeros(len(z), dtype=torch.bool, device=device)
    gap[len(clip_a) : len(clip_a) + g] = True
    zb = z[None].expand(N, *z.shape).clone()
    gb = gap[None].expand(N, -1).clone()
    prior = None
    if warp is not None:
        with torch.no_grad():
            zw = model.encode(to_tensor(warp.crops).to(device))  # (g, C, h, w): E(warp)
            prior = z.clone()
            prior[gap] = zw
        prior = prior[None].expand(N, *z.shape)
    filled = sample_latents(model, zb, gb, generator, sampling.steps, prior, sampling.strength)  # (N, T, C, h, w)
    x = decode(model, filled[:, gap].reshape(-1, *z.shape[1:]))  # (N g, 3, R, R), draw-major
    if warp is not None and sampling.residual:
        change = (x - decode(model, zw).repeat(N, 1, 1, 1)) * 127.5  # D(z) - D(E(warp)), (N g, 3, R, R), grey levels
        change = change.permute(0, 2, 3, 1).cpu().numpy()  # (N g, R, R, 3)
        base = warp.crops if warp.full is None else warp.full
        return [Composite(base, change[k * g : (k + 1) * g]) for k in range(N)]
    return [to_bgr(x[k * g : (k + 1) * g]) for k in range(N)]


class Composite:
    """One draw's repaired crops at the frame's resolution, made one at a time (fill): crop j is
    warp_full[j] (P, P, 3) uint8 plus change[j] (R, R, 3) float32, grey levels, resized to P
    (P = R without a full-resolution prior). Lazily, so N draws of P x P crops over a gap are
    never all held at once."""

    def __init__(self, warp_full: np.ndarray, change: np.ndarray):
        self.warp_full, self.change = warp_full, change

    def __len__(self) -> int:
        return len(self.change)

    def __getitem__(self, j: int) -> np.ndarray:
        P = self.warp_full.shape[1]
        up = cv2.resize(self.change[j], (P, P), interpolation=cv2.INTER_LINEAR)
        return cv2.add(self.warp_full[j], up, dtype=cv2.CV_8U)  # saturating, rounded


def decode(model, z: torch.Tensor) -> torch.Tensor:
    """D on (M, C, h, w) latents -> (M, 3, R, R), DECODE_BATCH at a time: D's full-resolution
    activations of a whole gap's draws at once run out of cache."""
    with torch.no_grad():
        z = z.contiguous(memory_format=torch.channels_last)  # as RepairModel.to_channels_last's D runs fastest
        return torch.cat([model.decode(z[k : k + DECODE_BATCH]) for k in range(0, len(z), DECODE_BATCH)])


def read_yaw(det, frame: np.ndarray, marker_id: int | None) -> float:
    """ArUco's yaw (deg) of the marker in a BGR image; NaN where it is not read."""
    m = vision.detect(det, cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), marker_id)
    return np.nan if m is None else m.angle_deg


class FramePipeline:
    """The learned repair of one log's intervals, one interval per call, in order (the draws
    of every interval come from one generator, so the same seed gives the same frames).

    evidence: None, or the readings inside the intervals (repair/evidence/readings.py) as (yaw on screen
    (n,) deg, variance (n,) deg^2), NaN where there is none: the warp prior's angle baseline
    then fills the gap from the valid yaws and these together (baselines.fill), so the prior
    shows what the frames still showed."""

    def __init__(self, model: RepairModel, track: MarkerState, sampling: Sampling, generator: torch.Generator,
                 evidence: tuple[np.ndarray, np.ndarray] | None = None):
        self.model, self.track, self.sampling, self.generator = model, track, sampling, generator
        self.evidence = evidence
        self.priors: dict[int, np.ndarray] = {}  # S -> the warp prior's yaw (e - s,) deg on each gap it drew from one

    def __call__(self, frames: dict[int, np.ndarray], s: int, e: int, observed: dict[int, np.ndarray] | None = None,
                 whole: bool = True) -> Iterator[tuple[int, np.ndarray | None, np.ndarray]]:
        """(frame i, repaired BGR frame (draw 0), yaws (N,) deg with NaN where ArUco read nothing)
        for each i in s..e-1. frames: the decoded frames of Clip_A's and Clip_B's context
        (MarkerState.context) that the log has, and S-1 and E among them. observed: the restored
        anomalous frames whose evidence was accepted; in the box round the block each repaired
        frame keeps their pixels wherever they show the scene (crops.keep_observed). whole
        False: the yaws alone (None for the frame), every draw composed in the box ArUco reads
        (the self-validation, which writes no frame)."""
        tr, win, R = self.track, self.track.window, self.model.cfg.resolution
        crop = {i: win.crop(img, i, R) for i, img in frames.items()}
        plates = {i: crops_.without_block(frames[i], tr.corners[i] if tr.ok[i] else None, win.side) for i in (s - 1, e) if i in frames}
        wp = None if self.sampling.fill is None else self.warp_prior(crop, frames, s, e)
        before, after = tr.context(s, e, self.model.cfg.context)
        out = fill(self.model, [crop[i] for i in before], [crop[i] for i in after], e - s, self.sampling, self.generator, wp)
        bg_a = plates.get(s - 1, plates.get(e))
        bg_b = plates.get(e, bg_a)
        for j, i in enumerate(range(s, e)):
            w = (j + 1) / (e - s + 1)
            x0, y0, x1, y1 = crops_.around(win.centre[i], win.side, bg_a.shape)
            # the background blended in the box ArUco reads, round the pasted crop (the rest of
            # the frame is the same for every draw), and on the whole frame only to write it
            box = cv2.addWeighted(bg_a[y0:y1, x0:x1], 1 - w, bg_b[y0:y1, x0:x1], w, 0)
            at = win.centre[i] - (x0, y0)
            seen = observed.get(i) if observed else None
            seen = None if seen is None else seen[y0:y1, x0:x1]
            # what the block should show there: the warp prior at the fused angle, pasted in
            expected = None if seen is None or wp is None or wp.full is None else crops_.paste(box, wp.full[j], at, win.side)

            def kept(b: np.ndarray, seen=seen, expected=expected) -> np.ndarray:
                return b if seen is None else crops_.keep_observed(b, seen, expected)

            draws = [kept(crops_.paste(box, out[k][j], at, win.side)) for k in range(len(out))]
            yaws = np.array([read_yaw(tr.detector, d, tr.marker_id) for d in draws])
            full = None
            if whole:  # draw 0 on the whole frame, to write (paste places a crop the same in a box as in the frame)
                full = cv2.addWeighted(bg_a, 1 - w, bg_b, w, 0)
                full[y0:y1, x0:x1] = draws[0]
            yield i, full, yaws

    def warp_prior(self, crop: dict, frames: dict, s: int, e: int) -> WarpPrior | None:
        """The warp prior of gap s..e-1: for each gap frame, the nearest valid crops before and
        after the gap (within the context) turned about their marker to the yaw that the
        sampling's angle baseline fills in (marker.prior_yaw, kept in self.priors[s]), blended
        by the frame's place in the gap. None where there is no basis (prior_yaw)."""
        tr, win, K, R = self.track, self.track.window, self.model.cfg.context, self.model.cfg.resolution
        target = prior_yaw(tr, self.evidence, self.sampling.prior, s, e, K)  # (e - s,) deg, the prior's yaw
        if target is None:
            return None
        self.priors[s] = target
        src = [i for i in range(s - 1, max(-1, s - K - 1), -1) if i in crop and tr.okv[i]][:1]
        src += [i for i in range(e, e + K) if i in crop and tr.okv[i]][:1]
        P = crops_.side_px(win.side)

        def turned(size: int, crop_of) -> np.ndarray:
            return crops_.warp([(crop_of(i), crops_.in_crop(tr.corners[i].mean(axis=0), win.centre[i], win.side, size), tr.yaw_valid[i]) for i in src], target)

        return WarpPrior(turned(R, crop.get), turned(P, lambda i: win.crop(frames[i], i, P)))
