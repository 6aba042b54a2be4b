"""`det train --mode diffusion|regress`: the learned frame repair, self-supervised on clean logs
(gaps cut at random; the IMU is never read). Never imported by inference.

Three phases, one loop (_loop: batch, loss, Adam step, progress, checkpoint):
1. "autoencoder": E, D on single crops of the block, the crop placed as at repair time (on the
   marker, or off it by up to the centre's interpolation error, TrainConfig.jitter); then the
   latent scale, the latents' std, so the noise schedule sees unit variance;
2. the denoiser p_theta (phase "diffusion"; "regress": the same network as a regressor) on
   clips: `context` frames of Clip_A, a gap of 3..max_gap frames cut at random, `context`
   frames of Clip_B, with E frozen (every frame's latent is computed once). The loss is the
   squared error of the predicted z^0 on the gap; the condition is the blend of the gap's end
   latents or, for prior_share of the batches, a warp prior (_prior_pool);
3. "decoder" (decoder_steps > 0): D alone on E's frozen latents, E and the denoiser frozen: a
   sharper decoder of the same latents, so a trained model's denoiser stays valid.

A checkpoint (the model's file format plus the optimiser state and the phase and step) is
written next to the output every `checkpoint_every` steps; the same command resumes it. The
final file's header records the command, the TrainConfig and the sha256 of every training log.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from dettools.log.writer import file_sha256
from dettools.repair.config import TrainConfig
from dettools.repair.frames.diffusion.checkpoint import load, save
from dettools.repair.frames.diffusion.data import Clips, require_windows, to_tensor
from dettools.repair.frames.diffusion.nets import ModelConfig, RepairModel, blend_prior
from dettools.repair.frames.diffusion.scheduler import Scheduler
from dettools.repair.series.baselines import METHODS
from dettools.runtime import torch_device

POOL_GAPS = (6, 10, 15, 22, 30, 38, 45)  # frames: around the 0.5, 1 and 1.5 s gaps at 30 fps, and shorter


def _checkpoint_path(out: Path) -> Path:
    return out.with_name(out.name + ".ckpt")


def _cache_path(out: Path) -> Path:
    """The crop store of a run (Clips), beside its output; removed when the run ends."""
    return out.with_name(out.name + ".crops")


@dataclass
class _Run:
    """One training run's state: the model, its data, the phase and step (resumable), the clock."""

    cfg: TrainConfig
    model: RepairModel
    state: dict  # {"phase": "ae" | "denoiser" | "decoder" | "done", "step": int, "seconds": float}
    opt_tensors: dict  # a resumed optimiser's state (empty: a fresh one)
    t_start: float  # the clock's start (time.time()), less the seconds spent before a resume
    ckpt: Path
    command: str
    progress: object = None
    clips: Clips | None = None
    rng: np.random.Generator | None = None

    def out_of_time(self, share: float) -> bool:
        return self.cfg.minutes is not None and time.time() - self.t_start > share * 60 * self.cfg.minutes

    def checkpoint(self, opt) -> None:
        self.state["seconds"] = time.time() - self.t_start
        tensors = {f"optim.{k}": v for k, v in _optim_tensors(opt).items()}
        save(self.model, self.ckpt, extra={"state": self.state, "command": self.command}, tensors=tensors)

    def next_phase(self, phase: str) -> None:
        self.state = {"phase": phase, "step": 0, "seconds": time.time() - self.t_start}
        self.opt_tensors = {}


def _loop(run: _Run, name: str, params, lr: float, total: int, share: float, loss_fn) -> None:
    """The one training loop: Adam on `params` at `lr`, one batch's loss_fn() a step, until
    `total` steps or `share` of the time budget; progress and checkpoints on the way."""
    opt = torch.optim.Adam(params, lr=lr)
    _restore_optim(opt, run.opt_tensors)
    while run.state["step"] < total and not run.out_of_time(share):
        loss = loss_fn()
        opt.zero_grad()
        loss.backward()
        opt.step()
        run.state["step"] += 1
        if run.progress:
            run.progress(name, run.state["step"], total, loss.item())
        if run.state["step"] % run.cfg.checkpoint_every == 0:
            run.checkpoint(opt)


def _start(cfg: TrainConfig, model_cfg: ModelConfig | None, ckpt: Path, log) -> tuple[RepairModel, dict, dict]:
    """(model, state, optimiser tensors) to train from: a fresh model, cfg.init's autoencoder
    (and with keep_denoiser its denoiser), or the checkpoint of an interrupted run."""
    state = {"phase": "ae", "step": 0}
    if cfg.init is not None:
        base, _, _ = load(cfg.init)
        b = base.cfg  # its autoencoder; the denoiser's design is model_cfg's
        mc = base.cfg if cfg.keep_denoiser else (model_cfg or ModelConfig())
        model = RepairModel(replace(mc, resolution=b.resolution, latent_channels=b.latent_channels, ae_width=b.ae_width, latent_scale=b.latent_scale, mode=cfg.mode))
        model.E.load_state_dict(base.E.state_dict())
        model.D.load_state_dict(base.D.state_dict())
        if cfg.keep_denoiser:
            model.denoiser.load_state_dict(base.denoiser.state_dict())
        state = {"phase": "denoiser", "step": 0}
    else:
        model = RepairModel(replace(model_cfg or ModelConfig(), mode=cfg.mode))
    opt_tensors = {}
    if ckpt.exists():
        model, extra, opt_tensors = load(ckpt)
        state = extra["state"]
        log(f"resuming from {ckpt}: {state['phase']} step {state['step']}")
    return model, state, opt_tensors


def train(logs: list[Path], out: Path, cfg: TrainConfig, *, model: ModelConfig | None = None, command: str = "", progress=None, log=print) -> dict:
    """Train and write `out` (safetensors); returns the metadata written in its header (steps
    and seconds of each phase). model: the network's design (default ModelConfig()).
    progress(phase, done, total, loss); log(line) for the resume notice."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    ckpt = _checkpoint_path(out)
    net, state, opt_tensors = _start(cfg, model, ckpt, log)
    net.to(torch_device(cfg.device))  # the batches follow the weights (RepairModel.device); Adam's resumed state too
    # the clock carries over a resume: state["seconds"] is the time spent before this run
    run = _Run(cfg, net, state, opt_tensors, time.time() - state.get("seconds", 0.0), ckpt, command, progress)
    cache = _cache_path(out)
    try:
        return _train(run, logs, out, cache)
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def _train(run: _Run, logs: list[Path], out: Path, cache: Path) -> dict:
    cfg, mcfg = run.cfg, run.model.cfg
    run.rng = np.random.default_rng(cfg.seed)
    run.clips = Clips(logs, mcfg.resolution, cache, cfg.jitter, mcfg.latent_channels, progress=lambda d, t: run.progress and run.progress("read logs", d, t, None))
    if cfg.steps:  # the denoiser's clips: context, gap, context frames with the marker
        require_windows(logs, [c[:, 0] for c in run.clips.centres], 2 * mcfg.context + mcfg.max_gap)
    stats = {}
    if run.state["phase"] == "ae":
        stats.update(_autoencoder(run))
    if run.state["phase"] == "denoiser":
        stats.update(_denoiser(run))
    if cfg.decoder_steps:
        stats.update(_decoder(run))
    stats["total_seconds"] = round(time.time() - run.t_start, 1)
    train = {k: v for k, v in asdict(cfg).items() if k != "device"}  # not in the file: the CPU's weights are the same whatever the setting
    meta = {"command": run.command, "data_sha256": [file_sha256(p) for p in logs], "train": {**train, "init": str(cfg.init) if cfg.init else None},
            "logs": [str(p) for p in logs], **stats}
    tmp = out.with_name(out.name + ".tmp")
    save(run.model, tmp, extra=meta)
    tmp.replace(out)
    if run.ckpt.exists():
        run.ckpt.unlink()
    return meta


def _autoencoder(run: _Run) -> dict:
    """Phase 1: E and D on single crops (L1 + L2 reconstruction), then the latent scale."""
    cfg, model, t0 = run.cfg, run.model, time.time()

    def loss():
        x = run.clips.random_crops(run.rng, cfg.ae_batch, cfg.jitter).to(model.device)  # (B, 3, R, R)
        y = model.D(model.E(x))
        return F.l1_loss(y, x) + F.mse_loss(y, x)

    model.train()
    _loop(run, "autoencoder", list(model.E.parameters()) + list(model.D.parameters()), cfg.lr, cfg.ae_steps, cfg.ae_share, loss)
    # latent scale: the latents' std on training crops, so the noise schedule sees unit variance
    with torch.no_grad():
        z = torch.cat([model.E(run.clips.random_crops(run.rng, 64, cfg.jitter).to(model.device)) for _ in range(4)])
    model.cfg = replace(model.cfg, latent_scale=float(z.std()))
    stats = {"ae_steps": run.state["step"]}
    run.next_phase("denoiser")
    stats["ae_seconds"] = round(time.time() - t0, 1)
    return stats


def _denoiser(run: _Run) -> dict:
    """Phase 2: p_theta on clips of E's latents, E and D frozen."""
    cfg, model = run.cfg, run.model
    for p in list(model.E.parameters()) + list(model.D.parameters()):
        p.requires_grad_(False)
    model.eval()
    Z = run.clips.latents(lambda x: model.encode(x.to(model.device)).cpu()) if run.state["step"] < cfg.steps else []  # once: E is frozen from here on
    pool = _prior_pool(run.clips, Z, model, cfg, run.rng, run.progress) if Z and cfg.prior != "blend" else {}
    scheduler = Scheduler(model.cfg.steps).to(model.device)
    t1 = time.time()
    _loop(run, model.cfg.mode, model.denoiser.parameters(), cfg.lr * 0.5, cfg.steps, 1.0,
          lambda: _denoiser_loss(model, scheduler, *(x.to(model.device) for x in _clip_batch(run, Z, pool))))
    stats = {"denoiser_seconds": round(time.time() - t1, 1), "denoiser_steps": run.state["step"]}
    run.next_phase("decoder")
    return stats


def _clip_batch(run: _Run, Z: list, pool: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(z0 (B, T, C, h, w), gap (B, T), prior (B, T, C, h, w)): batch clips with one gap length
    (so they stack); from the warp-prior pool for prior_share of the batches, else cut at random
    with the blend prior."""
    cfg, rng, mcfg = run.cfg, run.rng, run.model.cfg
    if pool and rng.random() < cfg.prior_share:
        g = int(rng.choice(list(pool)))
        batch = [pool[g][int(j)] for j in rng.integers(0, len(pool[g]), cfg.batch)]
        return torch.stack([b[0] for b in batch]), torch.stack([b[1] for b in batch]), torch.stack([b[2] for b in batch])
    batch = []
    g = int(rng.integers(3, mcfg.max_gap + 1))
    while len(batch) < cfg.batch:
        c = run.clips.random_clip(rng, Z, mcfg.context, g)
        if c is not None:
            batch.append(c)
    z0 = torch.stack([b[0] for b in batch])
    gap = torch.stack([b[1] for b in batch])
    return z0, gap, blend_prior(z0, gap)


def _denoiser_loss(model: RepairModel, scheduler: Scheduler, z0: torch.Tensor, gap: torch.Tensor, prior: torch.Tensor) -> torch.Tensor:
    """The squared error of p_theta's z^0 on the gap frames: from z^l = add_noise(z^0, l, eps) at
    a random l (diffusion), or from an empty gap at l = L (regress)."""
    B, mcfg = z0.shape[0], model.cfg
    g5 = gap[:, :, None, None, None]
    # l and the noise drawn on the CPU's generator and moved (as the pipeline draws: scheduler.py),
    # so a seed trains on the same draws on every device
    if mcfg.mode == "regress":
        l = torch.full((B,), mcfg.steps, device=z0.device)
        x = torch.where(g5, torch.zeros_like(z0), z0)
    else:
        l = torch.randint(1, mcfg.steps + 1, (B,)).to(z0.device)
        x = torch.where(g5, scheduler.add_noise(z0, l, torch.randn(z0.shape, dtype=z0.dtype).to(z0.device)), z0)
    pred = model.denoiser(x, prior, gap, l)
    return ((pred - z0) ** 2 * g5).sum() / (g5.sum() * z0[0, 0].numel())


def _decoder(run: _Run) -> dict:
    """Phase 3: D alone on E's latents (L1 + L2 reconstruction), E and the denoiser frozen."""
    cfg, model, t2 = run.cfg, run.model, time.time()
    for p in model.D.parameters():
        p.requires_grad_(True)

    def loss():
        x = run.clips.random_crops(run.rng, cfg.ae_batch, cfg.jitter).to(model.device)
        with torch.no_grad():
            z = model.E(x)
        y = model.D(z)
        return F.l1_loss(y, x) + F.mse_loss(y, x)

    model.D.train()
    _loop(run, "decoder", model.D.parameters(), cfg.lr * 0.5, cfg.decoder_steps, 1.0, loss)
    model.D.eval()
    for p in model.D.parameters():
        p.requires_grad_(False)
    return {"decoder_steps": run.state["step"], "decoder_seconds": round(time.time() - t2, 1)}


def _prior_pool(clips: Clips, Z: list, model: RepairModel, cfg: TrainConfig, rng, progress) -> dict:
    """{g: [(latents (T, C, h, w), gap (T,), prior (T, C, h, w))]}: prior_pool windows per gap
    length with their warp prior encoded, fitted once (an angle fit per window is too slow per step)."""
    fill, K = METHODS[cfg.prior], model.cfg.context
    gaps = [g for g in POOL_GAPS if g <= model.cfg.max_gap]
    pool, total = {}, len(gaps) * cfg.prior_pool
    for g in gaps:
        got = []
        while len(got) < cfg.prior_pool:
            c = clips.random_clip(rng, Z, K, g)
            if c is None:
                continue
            z, gap, (k, a) = c
            s, e = a + K, a + K + g
            with torch.no_grad():  # the pool on the CPU, each batch moved as it is drawn
                zp = model.encode(to_tensor(clips.warp_prior(k, s, e, fill)).to(model.device)).cpu()
            prior = z.clone()
            prior[gap] = zp
            got.append((z, gap, prior))
            if progress:
                progress(f"{cfg.prior} priors", sum(map(len, pool.values())) + len(got), total, None)
        pool[g] = got
    return pool


def _optim_tensors(opt: torch.optim.Optimizer) -> dict:
    out = {}
    for i, st in opt.state_dict()["state"].items():
        for k, v in st.items():
            out[f"{i}.{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
    return out


def _restore_optim(opt: torch.optim.Optimizer, tensors: dict) -> None:
    if not tensors:
        return
    sd = opt.state_dict()
    state: dict = {}
    for name, v in tensors.items():
        _, i, k = name.split(".", 2)
        state.setdefault(int(i), {})[k] = v
    sd["state"] = state
    opt.load_state_dict(sd)
