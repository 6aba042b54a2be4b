"""`det train --mode csdi`: the csdi imputer trained on clean logs' ArUco angles (never the IMU):
windows of `context` frames, a gap of 3..max_gap frames cut at random, `context` frames, with
random sign and time reversal (a turn to the left is as likely as one to the right); the loss is
the squared error of the predicted z^0 on the gap."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from dettools import topics
from dettools.errors import InputError
from dettools.log.reader import LogReader
from dettools.log.writer import file_sha256
from dettools.repair.config import CsdiTrainConfig
from dettools.repair.frames.diffusion.data import require_windows
from dettools.repair.frames.diffusion.nets import blend_prior
from dettools.repair.frames.diffusion.scheduler import Scheduler
from dettools.repair.series.csdi.checkpoint import save_csdi
from dettools.repair.series.csdi.net import SCALE_DEG, CsdiConfig, CsdiModel
from dettools.runtime import torch_device
from dettools.track import TrackConfig, marker_yaws


def series(path: Path) -> np.ndarray:
    """The unwrapped ArUco yaw of a clean log's frames (NaN where not found). deg, (n,)."""
    with LogReader(path) as r:
        r.require(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE)
        if topics.TRUTH_ANOMALY in r.channels():
            raise InputError(path, f"has {topics.TRUTH_ANOMALY}: train on clean logs (before `det inject`)")
        _, yaw, _, _, _ = marker_yaws(r, topics.CAMERA_IMAGE, TrackConfig())
    return yaw


def _batch(data: list[np.ndarray], rng: np.random.Generator, cfg: CsdiConfig, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(x (B, T) normalised, gap (B, T) bool): B windows with one gap length g, T = g + 2 context."""
    K = cfg.context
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
    return torch.tensor(x, dtype=torch.float32), torch.from_numpy(gap)


def train(logs: list[Path], out: Path, cfg: CsdiTrainConfig | None = None, *, net: CsdiConfig | None = None, command: str = "",
          progress=None) -> dict:
    """Train a csdi model on `logs` and write `out`; returns the metadata written in its header.
    cfg: the run (default CsdiTrainConfig()); net: the network's design (default CsdiConfig()).
    progress(phase, done, total, loss)."""
    cfg, net = cfg or CsdiTrainConfig(), net or CsdiConfig()
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    data = []
    for k, p in enumerate(logs):
        data.append(series(p))
        if progress:
            progress("read logs", k + 1, len(logs), None)
    if cfg.steps:
        require_windows(logs, data, 2 * net.context + net.max_gap)
    dev = torch_device(cfg.device)
    model = CsdiModel(net).to(dev)
    scheduler = Scheduler(net.steps).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    for step in range(cfg.steps):
        x, gap = (v.to(dev) for v in _batch(data, rng, net, cfg.batch))
        # l and the noise drawn on the CPU's generator and moved: a seed trains on the same draws on every device
        l = torch.randint(1, net.steps + 1, (cfg.batch,)).to(dev)
        noisy = scheduler.add_noise(x, l, torch.randn(x.shape).to(dev))
        pred = model(torch.where(gap, noisy, x), blend_prior(x, gap), gap, l)
        loss = ((pred - x) ** 2)[gap].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if progress:
            progress("csdi", step + 1, cfg.steps, float(loss.detach()))
    run = {k: v for k, v in asdict(cfg).items() if k != "device"}  # not in the file: the CPU's weights are the same whatever the setting
    meta = {"command": command, "data_sha256": [file_sha256(p) for p in logs], **run, "logs": [str(p) for p in logs]}
    tmp = out.with_name(out.name + ".tmp")
    save_csdi(model.cpu(), tmp, meta)
    tmp.replace(out)
    return meta
