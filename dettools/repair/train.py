"""`det train`: the learned repair, self-supervised on clean logs (gaps cut at random; the IMU is
never read).

Two phases, one file:
1. the autoencoder E, D on single crops of the block (the crop placed as at repair time: on
   the marker, or off it by up to the centre's interpolation error);
2. the denoiser p_theta (or, with --mode regress, the same network as a regressor) on clips:
   `context` frames of Clip_A, a gap of 3..max_gap frames cut at random, `context` frames of
   Clip_B, with E frozen (every frame's latent is computed once).

A checkpoint (same format as the final file, plus the optimiser state and the step) is written
next to the output every `checkpoint_every` steps; run the same command again to resume.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.nn import functional as F

from dettools import topics, vision
from dettools.errors import InputError, OutputError, check
from dettools.log.reader import LogReader
from dettools.repair import crops as crops_
from dettools.repair.baselines import METHODS
from dettools.repair.model import ModelConfig, RepairModel, blend_prior, load, save
from dettools.track import TrackConfig, markers


@dataclass(frozen=True)
class TrainConfig:
    mode: str = "diffusion"  # or "regress"
    ae_steps: int = 1500
    steps: int = 1500
    ae_batch: int = 24
    batch: int = 4  # clips per denoiser step
    lr: float = 1e-3
    seed: int = 0
    threads: int = 2
    checkpoint_every: int = 250
    jitter: float = 0.1  # crop centre jitter, in crop sides (the interpolated centre's error)
    # the denoiser's condition (video.py): "blend" (the gap's end latents blended, the paper's
    # form) or an angle baseline whose fill of the log's other valid yaws gives the warp prior;
    # with a baseline, prior_share of the batches carry a warp prior (from a pool of
    # prior_pool windows per gap length, fitted once) and the rest the blend
    prior: str = "gp"
    prior_pool: int = 96
    prior_share: float = 0.75
    # a wall-clock budget for the whole run (None: none): the autoencoder stops at ae_share of
    # it, the denoiser at all of it, whichever comes first, the step counts or the clock
    minutes: float | None = None
    ae_share: float = 0.45
    decoder_steps: int = 0  # phase 3: D alone on E's frozen latents (a sharper decoder for a trained model)

    def __post_init__(self):
        check(self.mode in ("diffusion", "regress"), "mode", "'diffusion' or 'regress'", self.mode)
        check(self.ae_steps >= 0 and self.steps >= 0 and self.decoder_steps >= 0, "ae_steps/steps/decoder_steps", ">= 0", (self.ae_steps, self.steps, self.decoder_steps))
        check(self.ae_batch >= 1 and self.batch >= 1, "ae_batch/batch", ">= 1", (self.ae_batch, self.batch))
        check(self.lr > 0, "lr", "> 0", self.lr)
        check(0 <= self.jitter <= 0.5, "jitter", "in [0, 0.5] crop sides", self.jitter)
        check(self.prior == "blend" or self.prior in METHODS, "prior", f"'blend' or one of {', '.join(METHODS)}", self.prior)
        check(self.minutes is None or self.minutes > 0, "minutes", "> 0 or None", self.minutes)
        check(0 < self.ae_share < 1, "ae_share", "in (0, 1)", self.ae_share)
        check(self.prior_pool >= 1 and 0 <= self.prior_share <= 1, "prior_pool/prior_share", ">= 1 and in [0, 1]", (self.prior_pool, self.prior_share))


class Clips:
    """The training logs as a store of crops on disk, so the data set may be larger than memory.

    Each log is read as a stream, twice: once to find the marker on every frame (its centre, its
    side, hence the scale at which the crop side is R px), once to cut, from each frame scaled
    so, the square of side P = R plus the jitter margin around the marker. The squares go to a
    file per log in `cache` (uint8 (n, P, P, 3), about 80 kB a frame at R = 128), read back
    one square at a time (DiskArray), and every crop of training (jittered, on the marker, or
    beside a gap) is one getRectSubPix in a square: the same pixels as a crop of the scaled
    frame. Only the per-frame centres, yaws and times stay in memory (40 bytes a frame); the
    OS's page cache keeps whatever of the store fits."""

    def __init__(self, paths: list[Path], R: int, cache: Path, jitter: float = 0.1, latent_channels: int = 8, progress=None):
        self.R = R
        self.P = R + 2 * int(np.ceil(jitter * R)) + 8  # room for the jittered crop and its interpolation
        self.cache = Path(cache)
        self.patches: list[DiskArray] = []  # per log (n, P, P, 3) uint8
        self.origins: list[np.ndarray] = []  # per log (n, 2) int: each square's top-left, scaled pixels
        self.centres: list[np.ndarray] = []  # per log (n, 2), scaled pixels (NaN where not found)
        self.yaws: list[np.ndarray] = []  # per log (n,) marker yaw deg, one continuous turn (NaN where not found)
        self.times: list[np.ndarray] = []  # per log (n,) seconds from the first frame
        self.cache.mkdir(parents=True, exist_ok=True)
        total = 2 * sum(_frame_count(p) for p in paths)  # each frame is decoded twice
        need = total // 2 * (self.P * self.P * 3 + 4 * latent_channels * (R // 8) ** 2)  # the squares, the float32 latents
        free = shutil.disk_usage(self.cache).free
        if need > free:
            raise OutputError(self.cache, f"the training crop store needs {need / 1e9:.1f} GB of disk, {free / 1e9:.1f} GB free")
        done = 0
        for k, p in enumerate(paths):
            with LogReader(p) as r:
                r.require(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE)
                if topics.TRUTH_ANOMALY in r.channels():
                    raise InputError(p, f"has {topics.TRUTH_ANOMALY}: train on clean logs (before `det inject`)")
                n = r.count(topics.CAMERA_IMAGE)
                times, corners, _, _ = markers(r, topics.CAMERA_IMAGE, TrackConfig(), progress=progress and (lambda d, _: progress(done + d, total)))
                sides = vision.side(corners)
                if np.isnan(sides).all():
                    raise InputError(p, "the marker is never found")
                scale = R / (crops_.CROP_SIDES * np.nanmedian(sides))
                centres = np.asarray(corners.mean(axis=1), float) * scale
                ok = ~np.isnan(centres[:, 0])
                origins = np.zeros((n, 2), np.int64)
                origins[ok] = np.floor(centres[ok]).astype(np.int64) - self.P // 2
                store = DiskArray(self.cache / f"{k}.u8", (self.P, self.P, 3), np.uint8)
                blank = np.zeros((self.P, self.P, 3), np.uint8)
                for i, _, img in r.frames(topics.CAMERA_IMAGE):
                    if ok[i]:
                        small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                        # centred so that every sample falls on a pixel: an exact copy, the frame's
                        # border replicated where the square leaves it (as getRectSubPix does)
                        store.append(cv2.getRectSubPix(small, (self.P, self.P), tuple(float(o + (self.P - 1) / 2) for o in origins[i]))[None])
                    else:
                        store.append(blank[None])
                    if progress:
                        progress(done + n + i + 1, total)
                store.close_writing()
            self.patches.append(store)
            self.origins.append(origins)
            self.centres.append(centres)
            self.yaws.append(vision.unwrap(vision.yaw(corners)))
            self.times.append((np.asarray(times, np.float64) - times[0]) / 1e9)
            done += 2 * n

    def __len__(self) -> int:
        return len(self.patches)

    def frames(self, log: int) -> int:
        return len(self.patches[log])

    def crop(self, log: int, i: int, centre) -> np.ndarray:
        """(R, R, 3) uint8: the crop of frame i centred at `centre` (scaled pixels), within
        jitter * R of the marker's centre."""
        o = self.origins[log][i]
        return cv2.getRectSubPix(self.patches[log][i], (self.R, self.R), (float(centre[0] - o[0]), float(centre[1] - o[1])))

    def random_crops(self, rng: np.random.Generator, n: int, jitter: float) -> torch.Tensor:
        """(n, 3, R, R) crops at random frames with the marker, centre jittered by `jitter` sides."""
        out = []
        while len(out) < n:
            k = int(rng.integers(len(self)))
            i = int(rng.integers(self.frames(k)))
            c = self.centres[k][i]
            if np.isnan(c[0]):
                continue
            out.append(self.crop(k, i, c + rng.uniform(-jitter, jitter, 2) * self.R))
        return to_tensor(np.stack(out))

    def latents(self, encode, batch: int = 64) -> list[DiskArray]:
        """Per log (n, C, h, w) float32, in the cache: E of every frame's crop on its marker
        (zeros where not found)."""
        out = []
        for k in range(len(self)):
            n = self.frames(k)
            z = None
            for j in range(0, n, batch):
                idx = range(j, min(n, j + batch))
                ok = np.array([not np.isnan(self.centres[k][i][0]) for i in idx])
                crops = np.stack([self.crop(k, i, self.centres[k][i]) if ok[m] else np.zeros((self.R, self.R, 3), np.uint8) for m, i in enumerate(idx)])
                with torch.no_grad():
                    zb = encode(to_tensor(crops)).numpy()
                zb[~ok] = 0
                if z is None:
                    z = DiskArray(self.cache / f"{k}.latents.f32", zb.shape[1:], np.float32)
                z.append(zb)
            z.close_writing()
            out.append(z)
        return out

    def random_clip(self, rng: np.random.Generator, z: list[DiskArray], context: int, g: int) -> tuple[torch.Tensor, torch.Tensor, tuple[int, int]] | None:
        """(latents (T, C, h, w), gap (T,) bool, (log, first frame)) of a random window: `context`
        frames, a gap of g frames, `context` frames; None if a frame of the window has no marker. The gap's
        targets are the crops on the marker itself, so the model learns to draw the block
        centred in the window, wherever the interpolated window is at repair time."""
        k = int(rng.integers(len(self)))
        n = self.frames(k)
        T = g + 2 * context
        if T > n:
            return None
        a = int(rng.integers(0, n - T + 1))
        if np.isnan(self.centres[k][a : a + T, 0]).any():
            return None
        gap = torch.zeros(T, dtype=torch.bool)
        gap[context : context + g] = True
        return torch.from_numpy(z[k].rows(a, a + T)), gap, (k, a)

    def warp_prior(self, k: int, s: int, e: int, fill) -> np.ndarray:
        """(e - s, R, R, 3) uint8: the warp prior of gap s..e-1 of log k, as video._warp_prior
        makes it at repair time: the crops of frames s - 1 and e turned to the yaw that `fill`
        gives from the other frames with the marker within crops.PRIOR_SPAN frames of the gap."""
        yaw, t = self.yaws[k], self.times[k]
        use = ~np.isnan(yaw)
        use[s:e] = False
        use[: max(0, s - crops_.PRIOR_SPAN)] = False
        use[e + crops_.PRIOR_SPAN :] = False
        target = fill(t[use], yaw[use], t[s:e])
        mid = np.full(2, (self.R - 1) / 2)  # training crops sit on their marker
        return crops_.warp([(self.crop(k, i, self.centres[k][i]), mid, yaw[i]) for i in (s - 1, e)], target)


class DiskArray:
    """An array of equal rows in a raw file, written by appending and read back a row range at
    a time with os.pread: nothing of it is held or mapped in the process, so its size does not
    count against the process's memory (the OS's page cache keeps what fits)."""

    def __init__(self, path: Path, row_shape: tuple, dtype):
        self.path, self.row_shape, self.dtype = Path(path), tuple(row_shape), np.dtype(dtype)
        self.row_bytes = int(np.prod(self.row_shape)) * self.dtype.itemsize
        self._w = open(self.path, "wb")
        self._fd = None
        self.n = 0

    def append(self, rows: np.ndarray) -> None:  # rows (m, *row_shape)
        assert rows.shape[1:] == self.row_shape, (rows.shape, self.row_shape)
        try:
            self._w.write(np.ascontiguousarray(rows, self.dtype).tobytes())
        except OSError as e:  # the disk filled up after all
            raise OutputError(self.path, f"cannot write the training crop store ({e.strerror})") from None
        self.n += len(rows)

    def close_writing(self) -> None:
        self._w.close()
        self._fd = os.open(self.path, os.O_RDONLY)

    def __len__(self) -> int:
        return self.n

    def rows(self, a: int, b: int) -> np.ndarray:
        """(b - a, *row_shape): rows a..b-1."""
        data = os.pread(self._fd, (b - a) * self.row_bytes, a * self.row_bytes)
        return np.frombuffer(data, self.dtype).reshape(b - a, *self.row_shape).copy()

    def __getitem__(self, i: int) -> np.ndarray:
        return self.rows(i, i + 1)[0]

    def __del__(self):
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _frame_count(path: Path) -> int:
    with LogReader(path) as r:
        r.require(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE)
        return r.count(topics.CAMERA_IMAGE)


def to_tensor(bgr: np.ndarray) -> torch.Tensor:
    """(N, R, R, 3) uint8 BGR -> (N, 3, R, R) float in [-1, 1]."""
    return torch.from_numpy(bgr).permute(0, 3, 1, 2).float() / 127.5 - 1


def to_bgr(x: torch.Tensor) -> np.ndarray:
    """(N, 3, R, R) in [-1, 1] -> (N, R, R, 3) uint8 BGR."""
    return ((x.clamp(-1, 1) + 1) * 127.5).round().byte().permute(0, 2, 3, 1).numpy()


def _checkpoint_path(out: Path) -> Path:
    return out.with_name(out.name + ".ckpt")


def _cache_path(out: Path) -> Path:
    """The crop store of a run (Clips), beside its output; removed when the run ends."""
    return out.with_name(out.name + ".crops")


def train(logs: list[Path], out: Path, cfg: TrainConfig, model_cfg: ModelConfig | None = None, init: Path | None = None,
          keep_denoiser: bool = False, command: str = "", progress=None, log=print) -> dict:
    """Train and write `out` (safetensors). init: a model whose E and D are reused (phase 1
    skipped); keep_denoiser: its denoiser too, as the starting point (its design then wins over
    model_cfg's). progress(phase, done, total, loss)."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    ckpt = _checkpoint_path(out)
    state = {"phase": "ae", "step": 0}
    if init is not None:
        base, _, _ = load(init)
        b = base.cfg  # its autoencoder; the denoiser's design is model_cfg's
        mc = base.cfg if keep_denoiser else (model_cfg or ModelConfig())
        model = RepairModel(replace(mc, resolution=b.resolution, latent_channels=b.latent_channels, ae_width=b.ae_width, latent_scale=b.latent_scale, mode=cfg.mode))
        model.E.load_state_dict(base.E.state_dict())
        model.D.load_state_dict(base.D.state_dict())
        if keep_denoiser:
            model.denoiser.load_state_dict(base.denoiser.state_dict())
        state = {"phase": "denoiser", "step": 0}
    else:
        model = RepairModel(replace(model_cfg or ModelConfig(), mode=cfg.mode))
    opt_tensors = {}
    if ckpt.exists():
        model, extra, opt_tensors = load(ckpt)
        state = extra["state"]
        log(f"resuming from {ckpt}: {state['phase']} step {state['step']}")
    mcfg = model.cfg
    # the clock carries over a resume: state["seconds"] is the time spent before this run
    t_start = time.time() - state.get("seconds", 0.0)
    cache = _cache_path(out)
    try:
        return _train(logs, out, cfg, model, mcfg, state, opt_tensors, t_start, ckpt, cache, command, progress)
    finally:
        shutil.rmtree(cache, ignore_errors=True)


def _train(logs, out, cfg, model, mcfg, state, opt_tensors, t_start, ckpt, cache, command, progress) -> dict:
    rng = np.random.default_rng(cfg.seed)

    def out_of_time(share: float) -> bool:
        return cfg.minutes is not None and time.time() - t_start > share * 60 * cfg.minutes

    clips = Clips(logs, mcfg.resolution, cache, cfg.jitter, mcfg.latent_channels, progress=lambda d, t: progress and progress("read logs", d, t, None))
    t0 = time.time()
    stats = {}

    def checkpoint(opt):
        state["seconds"] = time.time() - t_start
        tensors = {f"optim.{k}": v for k, v in _optim_tensors(opt).items()}
        save(model, ckpt, extra={"state": state, "command": command}, tensors=tensors)

    if state["phase"] == "ae":
        params = list(model.E.parameters()) + list(model.D.parameters())
        opt = torch.optim.Adam(params, lr=cfg.lr)
        _restore_optim(opt, opt_tensors)
        model.train()
        while state["step"] < cfg.ae_steps and not out_of_time(cfg.ae_share):
            x = clips.random_crops(rng, cfg.ae_batch, cfg.jitter)
            y = model.D(model.E(x))
            loss = F.l1_loss(y, x) + F.mse_loss(y, x)
            opt.zero_grad()
            loss.backward()
            opt.step()
            state["step"] += 1
            if progress:
                progress("autoencoder", state["step"], cfg.ae_steps, loss.item())
            if state["step"] % cfg.checkpoint_every == 0:
                checkpoint(opt)
        # latent scale: the latents' std on training crops, so the noise schedule sees unit variance
        with torch.no_grad():
            z = torch.cat([model.E(clips.random_crops(rng, 64, cfg.jitter)) for _ in range(4)])
        model.cfg = mcfg = replace(mcfg, latent_scale=float(z.std()))
        stats["ae_steps"] = state["step"]
        state = {"phase": "denoiser", "step": 0, "seconds": time.time() - t_start}
        opt_tensors = {}
        stats["ae_seconds"] = round(time.time() - t0, 1)
    if state["phase"] == "denoiser":
        # phase 2: E and D frozen
        for p in list(model.E.parameters()) + list(model.D.parameters()):
            p.requires_grad_(False)
        opt = torch.optim.Adam(model.denoiser.parameters(), lr=cfg.lr * 0.5)
        _restore_optim(opt, opt_tensors)
        model.eval()
        Z = clips.latents(model.encode) if state["step"] < cfg.steps else []  # once: E is frozen from here on
        pool = _prior_pool(clips, Z, model, cfg, rng, progress) if Z and cfg.prior != "blend" else {}
        t1 = time.time()
        while state["step"] < cfg.steps and not out_of_time(1.0):
            if pool and rng.random() < cfg.prior_share:
                g = int(rng.choice(list(pool)))
                batch = [pool[g][int(j)] for j in rng.integers(0, len(pool[g]), cfg.batch)]
                z0 = torch.stack([b[0] for b in batch])  # (B, T, C, h, w)
                gap = torch.stack([b[1] for b in batch])  # (B, T)
                prior = torch.stack([b[2] for b in batch])  # (B, T, C, h, w): z0 with the gap's warp prior
            else:
                batch = []
                g = int(rng.integers(3, mcfg.max_gap + 1))  # one gap length per batch: clips stack
                while len(batch) < cfg.batch:
                    c = clips.random_clip(rng, Z, mcfg.context, g)
                    if c is not None:
                        batch.append(c)
                z0 = torch.stack([b[0] for b in batch])
                gap = torch.stack([b[1] for b in batch])
                prior = blend_prior(z0, gap)
            B = z0.shape[0]
            g5 = gap[:, :, None, None, None]
            if mcfg.mode == "regress":
                l = torch.full((B,), mcfg.steps)
                x = torch.where(g5, torch.zeros_like(z0), z0)
            else:
                l = torch.randint(1, mcfg.steps + 1, (B,))
                x = torch.where(g5, model.schedule.noise(z0, l, torch.randn_like(z0)), z0)
            pred = model.denoiser(x, prior, gap, l)
            loss = ((pred - z0) ** 2 * g5).sum() / (g5.sum() * z0[0, 0].numel())
            opt.zero_grad()
            loss.backward()
            opt.step()
            state["step"] += 1
            if progress:
                progress(mcfg.mode, state["step"], cfg.steps, loss.item())
            if state["step"] % cfg.checkpoint_every == 0:
                checkpoint(opt)
        stats["denoiser_seconds"] = round(time.time() - t1, 1)
        stats["denoiser_steps"] = state["step"]
        state = {"phase": "decoder", "step": 0, "seconds": time.time() - t_start}
        opt_tensors = {}
    # phase 3 (--decoder-steps): D alone on E's latents, E and the denoiser frozen: a sharper
    # decoder of the same latents, so a trained model's denoiser stays valid
    if cfg.decoder_steps:
        t2 = time.time()
        opt = torch.optim.Adam(model.D.parameters(), lr=cfg.lr * 0.5)
        for p in model.D.parameters():
            p.requires_grad_(True)
        _restore_optim(opt, opt_tensors)
        model.D.train()
        while state["step"] < cfg.decoder_steps and not out_of_time(1.0):
            x = clips.random_crops(rng, cfg.ae_batch, cfg.jitter)
            with torch.no_grad():
                z = model.E(x)
            y = model.D(z)
            loss = F.l1_loss(y, x) + F.mse_loss(y, x)
            opt.zero_grad()
            loss.backward()
            opt.step()
            state["step"] += 1
            if progress:
                progress("decoder", state["step"], cfg.decoder_steps, loss.item())
            if state["step"] % cfg.checkpoint_every == 0:
                checkpoint(opt)
        model.D.eval()
        for p in model.D.parameters():
            p.requires_grad_(False)
        stats["decoder_steps"] = state["step"]
        stats["decoder_seconds"] = round(time.time() - t2, 1)
    stats["total_seconds"] = round(time.time() - t_start, 1)
    state = {"phase": "done", "step": state["step"]}
    meta = {"command": command, "train": asdict(cfg), "logs": [str(p) for p in logs], **stats}
    tmp = out.with_name(out.name + ".tmp")
    save(model, tmp, extra=meta)
    tmp.replace(out)
    if ckpt.exists():
        ckpt.unlink()
    return meta


POOL_GAPS = (6, 10, 15, 22, 30, 38, 45)  # frames: around the 0.5, 1 and 1.5 s gaps at 30 fps, and shorter


def _prior_pool(clips: Clips, Z: list, model: RepairModel, cfg: TrainConfig, rng, progress) -> dict:
    """{g: [(latents (T, C, h, w), gap (T,), prior (T, C, h, w))]}: prior_pool windows per gap
    length with their warp prior encoded, fitted once (a GP fit per window is too slow per step)."""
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
            with torch.no_grad():
                zp = model.encode(to_tensor(clips.warp_prior(k, s, e, fill)))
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
