"""The networks of the learned frame repair: the autoencoder (the paper's E and D) and the latent
denoiser p_theta conditioned on the valid frames around a gap, small enough to train and run on
2 CPU cores. No sampling here (pipeline.py, scheduler.py) and no training (train.py).

Paper symbols: v_t a frame (here the block's crop, dettools.repair.frames.crops), z_t = E(v_t) its
latent, z_t^l the latent after l of L forward-noising steps, p_theta the reverse process,
v^_t = D(z^_t^0) the repaired crop.

Shapes: crops (B, 3, R, R) in [-1, 1]; latents (B, C, R/8, R/8); a clip of latents for the
denoiser (B, T, C, h, w) with T frames: Clip_A's last `context` frames, the gap, Clip_B's first
`context` frames (the denoiser's receptive field in time covers the whole window).

The denoiser predicts z^0 (the clean latents) from the noisy ones; the same network trained
with the gap always empty (no noise input, l fixed at L) is the deterministic regressor
reference (`--method regress`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from dettools.registry import VIDEO_METHODS


@dataclass(frozen=True)
class ModelConfig:
    resolution: int = 128  # R: crop side fed to E
    latent_channels: int = 8  # C
    ae_width: int = 32  # channels of E's first stage (doubling once)
    width: int = 32  # denoiser channels
    blocks: int = 6  # denoiser blocks; temporal dilations 1, 2, 4, 8, 16, 1, ...
    context: int = 12  # frames of Clip_A and of Clip_B the denoiser sees
    max_gap: int = 48  # longest gap (frames) trained on
    steps: int = 100  # L, forward-noising steps
    latent_scale: float = 1.0  # latents are divided by this (their std on the training crops)
    mode: str = "diffusion"  # or "regress" (registry.VIDEO_METHODS)

    def __post_init__(self):
        from dettools.errors import check

        check(self.resolution % 8 == 0 and self.resolution >= 32, "resolution", "a multiple of 8, >= 32", self.resolution)
        check(self.mode in VIDEO_METHODS, "mode", "'diffusion' or 'regress'", self.mode)
        check(self.context >= 1 and self.max_gap >= 1 and self.steps >= 2, "context/max_gap/steps", ">= 1, >= 1, >= 2", (self.context, self.max_gap, self.steps))


def _act():
    return nn.SiLU()


class Encoder(nn.Module):
    """E: (B, 3, R, R) -> (B, C, R/8, R/8). Strided from the first layer: no full-resolution
    conv, which would cost more than the rest of the network on a CPU."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        w = cfg.ae_width
        self.net = nn.Sequential(
            nn.Conv2d(3, w, 4, stride=2, padding=1), _act(),  # R/2
            nn.Conv2d(w, 2 * w, 4, stride=2, padding=1), _act(),  # R/4
            nn.Conv2d(2 * w, 2 * w, 3, padding=1), _act(),
            nn.Conv2d(2 * w, 2 * w, 4, stride=2, padding=1), _act(),  # R/8
            nn.Conv2d(2 * w, 2 * w, 3, padding=1), _act(),
            nn.Conv2d(2 * w, cfg.latent_channels, 1),
        )

    def forward(self, x):
        return self.net(x)


class Decoder(nn.Module):
    """D: (B, C, R/8, R/8) -> (B, 3, R, R) in [-1, 1]."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        w = cfg.ae_width
        self.net = nn.Sequential(
            nn.Conv2d(cfg.latent_channels, 2 * w, 3, padding=1), _act(),
            nn.Conv2d(2 * w, 2 * w, 3, padding=1), _act(),
            nn.ConvTranspose2d(2 * w, 2 * w, 4, stride=2, padding=1), _act(),  # R/4
            nn.Conv2d(2 * w, 2 * w, 3, padding=1), _act(),
            nn.ConvTranspose2d(2 * w, w, 4, stride=2, padding=1), _act(),  # R/2
            nn.ConvTranspose2d(w, w // 2, 4, stride=2, padding=1), _act(),  # R
            nn.Conv2d(w // 2, 3, 3, padding=1), nn.Tanh(),
        )

    def forward(self, z):
        return self.net(z)


def timestep_embedding(l: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of the noise step l (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=l.device) / half)
    a = l.float()[:, None] * freqs[None]
    return torch.cat([a.sin(), a.cos()], dim=1)


class Block(nn.Module):
    """Residual: norm, FiLM from the step embedding, a 3x3 conv within each frame, then a
    dilated conv along time at each latent position. x (B, W, T, h, w)."""

    def __init__(self, width: int, dilation: int, emb: int):
        super().__init__()
        self.norm = nn.GroupNorm(8, width)
        self.film = nn.Linear(emb, 2 * width)
        self.space = nn.Conv2d(width, width, 3, padding=1)
        self.time = nn.Conv1d(width, width, 3, padding=dilation, dilation=dilation)
        # the whole window at once: its mean over time, at each position, added to every frame
        # (the dilated convs reach 32 frames each way; this reaches all of Clip_A and Clip_B)
        self.whole = nn.Conv2d(width, width, 1)
        for m in (self.time, self.whole):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def forward(self, x, e):
        B, W, T, h, w = x.shape
        scale, shift = self.film(e).chunk(2, dim=1)
        y = self.norm(x) * (1 + scale[:, :, None, None, None]) + shift[:, :, None, None, None]
        y = F.silu(y)
        y = self.space(y.permute(0, 2, 1, 3, 4).reshape(B * T, W, h, w))  # (B*T, W, h, w)
        y = F.silu(y).reshape(B, T, W, h, w).permute(0, 3, 4, 2, 1).reshape(B * h * w, W, T)
        y = self.time(y).reshape(B, h, w, W, T).permute(0, 3, 4, 1, 2)  # (B, W, T, h, w)
        return x + y + self.whole(y.mean(dim=2))[:, :, None]


class Denoiser(nn.Module):
    """p_theta: predicts the clean gap latents z^0 from
    x (B, T, C, h, w): clean latents at context frames, z^l (noisy) at gap frames;
    prior (B, T, C, h, w): the latents of the gap's two ends blended linearly over the gap
      (the clean latents at context frames);
    gap (B, T) bool; l (B,) noise steps.
    Works at h/2 x w/2 on 2 x 2 patches of the latent (4x fewer positions)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        C, W = cfg.latent_channels, cfg.width
        self.emb_dim = 4 * W
        self.emb = nn.Sequential(nn.Linear(W, self.emb_dim), _act(), nn.Linear(self.emb_dim, self.emb_dim))
        self.stem = nn.Conv2d(4 * (2 * C + 2), W, 3, padding=1)
        dil = [1, 2, 4, 8, 16]
        self.blocks = nn.ModuleList(Block(W, dil[i % len(dil)], self.emb_dim) for i in range(cfg.blocks))
        self.head = nn.Sequential(nn.GroupNorm(8, W), _act(), nn.Conv2d(W, 4 * C, 3, padding=1))
        self.width = W

    def forward(self, x, prior, gap, l):
        B, T, C, h, w = x.shape
        g = gap.float()[:, :, None, None, None].expand(B, T, 1, h, w)
        # where in the gap (0 at its start, 1 at its end): tells the network how far from each clip
        pos = gap_position(gap)[:, :, None, None, None].expand(B, T, 1, h, w)
        inp = torch.cat([x, prior, g, pos], dim=2).reshape(B * T, 2 * C + 2, h, w)
        inp = F.pixel_unshuffle(inp, 2)  # (B*T, 4*(2C+2), h/2, w/2)
        y = self.stem(inp)
        y = y.reshape(B, T, self.width, h // 2, w // 2).permute(0, 2, 1, 3, 4)  # (B, W, T, h/2, w/2)
        e = self.emb(timestep_embedding(l, self.width))
        for blk in self.blocks:
            y = blk(y, e)
        y = y.permute(0, 2, 1, 3, 4).reshape(B * T, self.width, h // 2, w // 2)
        out = F.pixel_shuffle(self.head(y), 2).reshape(B, T, C, h, w)
        return prior + out  # a correction to the linear blend: zero at initialisation


def gap_position(gap: torch.Tensor) -> torch.Tensor:
    """(B, T) float: for gap frames their fraction of the way through the gap, else 0."""
    g = gap.float()
    idx = torch.cumsum(g, dim=1)
    n = g.sum(dim=1, keepdim=True).clamp(min=1)
    return g * idx / (n + 1)


def blend_prior(z: torch.Tensor, gap: torch.Tensor) -> torch.Tensor:
    """z (B, T, C, h, w) with gap frames replaced by the linear blend of the latents just
    before and just after the gap (one gap per clip; the window holds both ends)."""
    out = z.clone()
    for b in range(z.shape[0]):
        idx = torch.nonzero(gap[b]).flatten()
        if len(idx) == 0:
            continue
        s, e = int(idx[0]), int(idx[-1]) + 1
        a, c = z[b, max(s - 1, 0)], z[b, min(e, z.shape[1] - 1)]
        w = (torch.arange(1, e - s + 1, dtype=z.dtype, device=z.device) / (e - s + 1)).view(-1, *([1] * (z.dim() - 2)))
        out[b, s:e] = a[None] * (1 - w) + c[None] * w
    return out


class RepairModel(nn.Module):
    """E, D and p_theta of one model; latents are divided by cfg.latent_scale (their std on the
    training crops) so the noise schedule sees unit variance."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.E = Encoder(cfg)
        self.D = Decoder(cfg)
        self.denoiser = Denoiser(cfg)

    @property
    def device(self) -> torch.device:
        """Where the weights are (cpu or cuda): what the pipeline puts its tensors on."""
        return next(self.parameters()).device

    def encode(self, crops: torch.Tensor) -> torch.Tensor:
        """z = E(v) / latent_scale: (B, 3, R, R) -> (B, C, R/8, R/8)."""
        return self.E(crops) / self.cfg.latent_scale

    def to_channels_last(self) -> RepairModel:
        """This model with E's and D's weights channels-last (NHWC), for inference: oneDNN's CPU
        convolutions are faster on them, with channels-last inputs (pipeline.decode; to_tensor's
        crops are so already); the values are the same to float rounding. Training keeps NCHW."""
        self.E.to(memory_format=torch.channels_last)
        self.D.to(memory_format=torch.channels_last)
        return self

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """v = D(z * latent_scale): (B, C, R/8, R/8) -> (B, 3, R, R) in [-1, 1]."""
        return self.D(z * self.cfg.latent_scale)
