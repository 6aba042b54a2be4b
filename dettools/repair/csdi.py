"""`det repair --method csdi`: a CSDI-style diffusion imputer on the 1-D angle series alone (Tashiro
et al., 2021: a denoiser conditioned on the observed values, trained by hiding observed values
at random). The learned reference that says what the pixels add: it sees the tracked angle
around a gap, never an image.

Differences from CSDI as published, chosen for 2 CPU cores and one series: dilated 1-D
convolutions over time instead of its temporal and feature transformers (one feature only),
and the same x0-predicting denoiser, schedule and sampler as the frame model (model.py).

Series are normalised per window: minus the mean of its observed values, divided by 20 deg (the
paper's amplitude A). Training windows are cut from clean logs' ArUco angles (never the IMU),
with random sign and time reversal (a turn to the left is as likely as one to the right).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from dettools import topics
from dettools.errors import InputError, check
from dettools.log.reader import LogReader
from dettools.models import load_weights, read_safetensors
from dettools.repair.model import Schedule, ancestral, blend_prior, gap_position, timestep_embedding
from dettools.track import TrackConfig, marker_yaws

SCALE_DEG = 20.0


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
        self.schedule = Schedule(cfg.steps)

    def forward(self, x, prior, gap, l):
        y = self.stem(torch.stack([x, prior, gap.float(), gap_position(gap)], dim=1))
        e = self.emb(timestep_embedding(l, self.cfg.width))
        for b in self.blocks:
            y = b(y, e)
        return prior + self.head(y)[:, 0]

    @torch.no_grad()
    def sample(self, x: torch.Tensor, gap: torch.Tensor, generator=None, steps: int = 50) -> torch.Tensor:
        """x (B, T) normalised series (gap values ignored) -> filled (B, T); ancestral sampling."""
        prior = blend_prior(x, gap)
        return ancestral(lambda z, l: self(z, prior, gap, l), x, gap, self.schedule, steps, generator)


def series(path: Path) -> np.ndarray:
    """The unwrapped ArUco yaw of a clean log's frames (NaN where not found). deg, (n,)."""
    with LogReader(path) as r:
        r.require(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE)
        if topics.TRUTH_ANOMALY in r.channels():
            raise InputError(path, f"has {topics.TRUTH_ANOMALY}: train on clean logs (before `det inject`)")
        _, yaw, _, _ = marker_yaws(r, topics.CAMERA_IMAGE, TrackConfig())
    return yaw


def train_csdi(logs: list[Path], out: Path, cfg: CsdiConfig = CsdiConfig(), steps: int = 3000, batch: int = 64, lr: float = 1e-3,
               seed: int = 0, command: str = "", progress=None) -> dict:
    from safetensors.torch import save_file

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    data = []
    for k, p in enumerate(logs):
        data.append(series(p))
        if progress:
            progress("read logs", k + 1, len(logs), None)
    model = CsdiModel(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    K = cfg.context
    for step in range(steps):
        g = int(rng.integers(3, cfg.max_gap + 1))
        T = g + 2 * K
        xs = []
        while len(xs) < batch:
            y = data[int(rng.integers(len(data)))]
            if len(y) < T:
                continue
            a = int(rng.integers(0, len(y) - T + 1))
            w = y[a : a + T]
            if np.isnan(w).any():
                continue
            w = w * (1 if rng.random() < 0.5 else -1)
            w = w[::-1] if rng.random() < 0.5 else w
            xs.append(w)
        x = np.stack(xs)
        gap = np.zeros((batch, T), bool)
        gap[:, K : K + g] = True
        x = (x - np.where(gap, 0, x).sum(1, keepdims=True) / (~gap).sum(1, keepdims=True)) / SCALE_DEG
        x, gap = torch.tensor(x, dtype=torch.float32), torch.from_numpy(gap)
        l = torch.randint(1, cfg.steps + 1, (batch,))
        noisy = model.schedule.noise(x, l, torch.randn_like(x))
        pred = model(torch.where(gap, noisy, x), blend_prior(x, gap), gap, l)
        loss = ((pred - x) ** 2)[gap].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if progress:
            progress("csdi", step + 1, steps, float(loss.detach()))
    meta = {"command": command, "steps": steps, "batch": batch, "lr": lr, "seed": seed, "logs": [str(p) for p in logs]}
    tmp = out.with_name(out.name + ".tmp")
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(tmp),
              metadata={"dettools.csdi": json.dumps(asdict(cfg)), "dettools.extra": json.dumps(meta)})
    tmp.replace(out)
    return meta


def load_csdi(path) -> tuple[CsdiModel, dict]:
    meta, tensors = read_safetensors(path)
    if "dettools.csdi" not in meta:
        raise InputError(path, "not a dettools csdi model (no dettools.csdi metadata)")
    try:
        model = CsdiModel(CsdiConfig(**json.loads(meta["dettools.csdi"])))
    except (TypeError, ValueError) as e:
        raise InputError(path, f"bad model config ({str(e)[:80]})") from None
    load_weights(path, model, tensors)
    model.eval()
    return model, json.loads(meta.get("dettools.extra", "{}"))


def fill(model: CsdiModel, angle: np.ndarray, valid: np.ndarray, samples: int, generator, steps: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(median, 5%, 95%) per frame: the valid angles kept, each invalid run filled from up to
    `context` valid frames on each side (a run at the log's edge: the one side it has)."""
    n = len(angle)
    med, lo, hi = angle.copy(), np.full(n, np.nan), np.full(n, np.nan)
    K = model.cfg.context
    i = 0
    while i < n:
        if valid[i]:
            i += 1
            continue
        s = i
        while i < n and not valid[i]:
            i += 1
        e = i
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
        xt = torch.tensor((x - mu) / SCALE_DEG, dtype=torch.float32)[None].repeat(samples, 1)
        gap = torch.from_numpy(~obs)[None].repeat(samples, 1)
        out = model.sample(xt, gap, generator=generator, steps=steps).numpy()[:, ~obs] * SCALE_DEG + mu  # (samples, e - s)
        med[s:e] = np.median(out, axis=0)
        lo[s:e] = np.quantile(out, 0.05, axis=0)
        hi[s:e] = np.quantile(out, 0.95, axis=0)
    return med, lo, hi
