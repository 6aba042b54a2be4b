"""The noise schedule and the reverse-process step of the DET paper's latent diffusion, as a small
object in the manner of diffusers' DDIMScheduler: `set_timesteps(steps)` picks the subsequence of
l = L..1 to sample on, then one `step(...)` per timestep, in order, each returning a StepOutput.

Paper symbols: z^0 the clean latents, z^l after l of L forward-noising steps,
q(z^l | z^{l-1}) = N(sqrt(1 - beta_l) z^{l-1}, beta_l I), abar_l = prod_{k <= l} (1 - beta_k).
The schedule of abar is the cosine one of Nichol and Dhariwal (2021; the paper gives none).
The denoiser predicts z^0 (not the noise); a step is DDIM's with eta = 1 (an ancestral, DDPM-like
draw: every chain is a fresh sample).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

COSINE_OFFSET = 0.008  # s of the cosine schedule: keeps beta_1 from vanishing
MAX_BETA = 0.999  # beta_l's clamp near l = L, where the cosine's abar reaches 0


@dataclass(frozen=True)
class StepOutput:
    prev_sample: torch.Tensor  # z^{l'} at the next (smaller) timestep l'; z^0 after the last step
    pred_original_sample: torch.Tensor  # the denoiser's z^0 this step was given


class Scheduler:
    """beta_l and abar_l for l = 1..L, forward noising (add_noise), and the reverse steps."""

    def __init__(self, L: int):
        t = torch.linspace(0, L, L + 1, dtype=torch.float64)
        f = torch.cos(((t / L) + COSINE_OFFSET) / (1 + COSINE_OFFSET) * math.pi / 2) ** 2
        abar = f / f[0]
        beta = (1 - abar[1:] / abar[:-1]).clamp(max=MAX_BETA)
        self.L = L
        self.beta = beta.float()  # (L,): beta_1..beta_L at index 0..L-1
        self.abar = torch.cumprod(1 - self.beta, 0)  # (L,): abar_l at index l-1
        self.timesteps: torch.Tensor | None = None  # (S,) long, from set_timesteps
        self._next = 0  # index into timesteps of the step expected next

    def to(self, device) -> Scheduler:
        """beta and abar on `device` (the model's), in place."""
        self.beta, self.abar = self.beta.to(device), self.abar.to(device)
        return self

    def add_noise(self, z0: torch.Tensor, l: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """z^l = sqrt(abar_l) z^0 + sqrt(1 - abar_l) eps; z0 (B, ...), l (B,) in 1..L."""
        a = self.abar[l - 1].view(-1, *([1] * (z0.dim() - 1)))
        return a.sqrt() * z0 + (1 - a).sqrt() * eps

    def set_timesteps(self, steps: int, strength: float = 1.0) -> None:
        """The timesteps to sample on: about `steps` of l_0..1, evenly spaced and rounded, where
        l_0 = strength * L (strength < 1: SDEdit, Meng et al. 2022, starts part-way down)."""
        l0 = self.start_step(strength)
        count = max(1, min(round(steps * l0 / self.L), l0))
        self.timesteps = torch.linspace(l0, 1, count).round().long().unique_consecutive()
        self._next = 0

    def start_step(self, strength: float) -> int:
        """l_0, the timestep a chain of this strength starts at (at least 1)."""
        return max(1, int(round(strength * self.L)))

    def step(self, z0: torch.Tensor, l: torch.Tensor | int, x: torch.Tensor, generator: torch.Generator | None = None,
             noise: torch.Tensor | None = None) -> StepOutput:
        """One reverse step from z^l = x, given the denoiser's z^0 prediction z0, to the next
        timestep l' (DDIM, eta = 1):
            eps = (z^l - sqrt(abar_l) z^0) / sqrt(1 - abar_l)
            sigma = sqrt((1 - abar_l') / (1 - abar_l) * (1 - abar_l / abar_l'))
            z^l' = sqrt(abar_l') z^0 + sqrt(1 - abar_l' - sigma^2) eps + sigma * noise
        noise: N(0, I) of x's shape (None: drawn from `generator`). The last step returns z0."""
        if self.timesteps is None:
            raise RuntimeError("Scheduler.step before set_timesteps")
        i = self._next
        if i >= len(self.timesteps):
            raise RuntimeError(f"Scheduler.step after the last of {len(self.timesteps)} timesteps")
        if int(l) != int(self.timesteps[i]):
            raise RuntimeError(f"Scheduler.step at l = {int(l)}, expected {int(self.timesteps[i])} (step {i})")
        self._next += 1
        if i == len(self.timesteps) - 1:
            return StepOutput(z0, z0)
        a_t, a_s = self.abar[self.timesteps[i] - 1], self.abar[self.timesteps[i + 1] - 1]
        eps = (x - a_t.sqrt() * z0) / (1 - a_t).sqrt()
        sigma = ((1 - a_s) / (1 - a_t) * (1 - a_t / a_s)).clamp(min=0).sqrt()  # eta = 1
        if noise is None:
            noise = torch.randn(x.shape, generator=generator).to(x.device)  # drawn on the generator's CPU: the same draws on any device
        prev = a_s.sqrt() * z0 + (1 - a_s - sigma**2).clamp(min=0).sqrt() * eps + sigma * noise
        return StepOutput(prev, z0)


def ancestral(denoise, known: torch.Tensor, gap: torch.Tensor, scheduler: Scheduler, steps: int, generator=None,
              start: torch.Tensor | None = None, strength: float = 1.0) -> torch.Tensor:
    """Sample the gap of `known` (its gap values ignored) on `steps` timesteps:
    1. z^{l_0} ~ N(0, I); with `start` and strength < 1, `start` noised to l_0 instead (SDEdit);
    2. for each timestep l: z^0 = denoise(known outside the gap and z^l inside, l), then the
       scheduler's step to the next timestep (the last gives z^0);
    3. the known values outside the gap, the sample inside.
    denoise(x, l (B,)) -> predicted z^0 of x's shape; gap broadcasts against known."""
    scheduler.to(known.device)
    scheduler.set_timesteps(steps, strength)
    l0 = scheduler.start_step(strength)
    x = torch.randn(known.shape, generator=generator).to(known.device)  # drawn on the CPU generator (step())
    if start is not None and l0 < scheduler.L:
        x = scheduler.add_noise(start, torch.full((known.shape[0],), l0, device=known.device), x)
    for l in scheduler.timesteps:
        z0 = denoise(torch.where(gap, x, known), l.repeat(known.shape[0]).to(known.device))
        x = scheduler.step(z0, l, x, generator).prev_sample
    return torch.where(gap, x, known)
