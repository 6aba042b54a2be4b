"""The csdi imputer's network: x0-predicting, conditioned on the observed values of a window.

Series are normalised per window: minus the mean of its observed values, divided by SCALE_DEG
(the paper's amplitude A), in training and at inference alike.
Shapes: x, prior (B, T) with T = context + gap + context frames; gap (B, T) bool; l (B,).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from dettools.errors import check
from dettools.repair.frames.diffusion.nets import gap_position, timestep_embedding

SCALE_DEG = 20.0  # A: the normalised series is (angle - mean of the observed) / A


@dataclass(frozen=True)
class CsdiConfig:
    width: int = 64
    blocks: int = 8  # dilations 1, 2, 4, ..., 32, 1, 2
    context: int = 32  # frames each side
    max_gap: int = 48
    steps: int = 50  # L

    def __post_init__(self):
        check(self.width % 8 == 0 and self.width >= 8, "width", "a multiple of 8", self.width)
        check(self.context >= 1 and self.max_gap >= 1 and self.steps >= 2, "context/max_gap/steps", ">= 1, >= 1, >= 2", (self.context, self.max_gap, self.steps))


class _Block(nn.Module):
    """Residual: norm, FiLM from the step embedding, a dilated conv along time. x (B, W, T)."""

    def __init__(self, w: int, dilation: int, emb: int):
        super().__init__()
        self.norm = nn.GroupNorm(8, w)
        self.film = nn.Linear(emb, 2 * w)
        self.conv = nn.Conv1d(w, w, 3, padding=dilation, dilation=dilation)
        self.out = nn.Conv1d(w, w, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x, e):  # x (B, W, T)
        scale, shift = self.film(e).chunk(2, dim=1)
        y = F.silu(self.norm(x) * (1 + scale[:, :, None]) + shift[:, :, None])
        return x + self.out(F.silu(self.conv(y)))


class CsdiModel(nn.Module):
    """x (B, T): observed values at context frames, z^l at gap frames; prior (B, T): linear
    blend across the gap; gap (B, T) bool; l (B,). Returns the predicted clean series (B, T)."""

    def __init__(self, cfg: CsdiConfig):
        super().__init__()
        self.cfg = cfg
        W = cfg.width
        self.emb = nn.Sequential(nn.Linear(W, 4 * W), nn.SiLU(), nn.Linear(4 * W, 4 * W))
        self.stem = nn.Conv1d(4, W, 3, padding=1)
        self.blocks = nn.ModuleList(_Block(W, 2 ** (i % 6), 4 * W) for i in range(cfg.blocks))
        self.head = nn.Conv1d(W, 1, 1)

    def forward(self, x, prior, gap, l):
        y = self.stem(torch.stack([x, prior, gap.float(), gap_position(gap)], dim=1))  # (B, W, T)
        e = self.emb(timestep_embedding(l, self.cfg.width))
        for b in self.blocks:
            y = b(y, e)
        return prior + self.head(y)[:, 0]
