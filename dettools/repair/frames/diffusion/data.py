"""The data side of the frame models: tensor conversion (inference and training alike) and the
crop store training reads its clips from (Clips, on disk in DiskArray files)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import torch

from dettools import topics, vision
from dettools.errors import InputError, OutputError
from dettools.log.reader import LogReader
from dettools.repair.frames import crops as crops_
from dettools.track import TrackConfig, markers


def longest_run(ok: np.ndarray) -> int:
    """The length of the longest run of True in `ok` (n,) bool."""
    best = run = 0
    for v in ok:
        run = run + 1 if v else 0
        best = max(best, run)
    return best


def require_windows(logs: list[Path], series: list[np.ndarray], frames: int) -> None:
    """Training cuts windows of up to `frames` consecutive frames with the marker on every one;
    an InputError naming the logs when none of them holds such a window (training would
    otherwise draw windows forever). series: per log (n,) with NaN where the marker is lost."""
    have = max((longest_run(~np.isnan(y)) for y in series), default=0)
    if have < frames:
        names = ", ".join(Path(p).name for p in logs[:3]) + (", ..." if len(logs) > 3 else "")
        raise InputError(names, f"training needs {frames} consecutive frames with the marker; the longest run in these logs is {have} "
                                "(record longer clean logs)")

def to_tensor(bgr: np.ndarray) -> torch.Tensor:
    """(N, R, R, 3) uint8 BGR -> (N, 3, R, R) float in [-1, 1]."""
    return torch.from_numpy(bgr).permute(0, 3, 1, 2).float() / 127.5 - 1


def to_bgr(x: torch.Tensor) -> np.ndarray:
    """(N, 3, R, R) in [-1, 1] -> (N, R, R, 3) uint8 BGR."""
    return ((x.clamp(-1, 1) + 1) * 127.5).round().byte().permute(0, 2, 3, 1).cpu().numpy()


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


class Clips:
    """The training logs as a store of crops on disk, so the data set may be larger than memory.

    Each log is read as a stream, twice: once to find the marker on every frame (its centre, its
    side, hence the scale at which the crop side is R px), once to cut, from each frame scaled
    so, the square of side P = R plus the jitter margin around the marker. The squares go to a
    file per log in `cache` (uint8 (n, P, P, 3)), read back one square at a time (DiskArray),
    and every crop of training (jittered, on the marker, or beside a gap) is one getRectSubPix
    in a square: the same pixels as a crop of the scaled frame. Only the per-frame centres, yaws
    and times stay in memory; the OS's page cache keeps whatever of the store fits."""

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
            done += 2 * self._store(k, p, done, total, progress)

    def _store(self, k: int, p: Path, done: int, total: int, progress) -> int:
        """Read log k (path p) into the store: its squares on disk, its centres, yaws and times
        in memory. Returns its frame count."""
        with LogReader(p) as r:
            r.require(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE)
            if topics.TRUTH_ANOMALY in r.channels():
                raise InputError(p, f"has {topics.TRUTH_ANOMALY}: train on clean logs (before `det inject`)")
            n = r.count(topics.CAMERA_IMAGE)
            times, corners, _, _ = markers(r, topics.CAMERA_IMAGE, TrackConfig(), progress=progress and (lambda d, _: progress(done + d, total)))
            sides = vision.side(corners)
            if np.isnan(sides).all():
                raise InputError(p, "the marker is never found")
            scale = self.R / (crops_.CROP_SIDES * np.nanmedian(sides))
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
        return n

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
        frames, a gap of g frames, `context` frames; None if a frame of the window has no marker.
        The gap's targets are the crops on the marker itself, so the model learns to draw the
        block centred in the window, wherever the interpolated window is at repair time."""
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
        """(e - s, R, R, 3) uint8: the warp prior of gap s..e-1 of log k, as the pipeline makes it
        at repair time (pipeline.warp_prior): the crops of frames s - 1 and e turned to the yaw
        that `fill` gives from the other frames with the marker within crops.PRIOR_SPAN frames
        of the gap."""
        yaw, t = self.yaws[k], self.times[k]
        use = ~np.isnan(yaw)
        use[s:e] = False
        use[: max(0, s - crops_.PRIOR_SPAN)] = False
        use[e + crops_.PRIOR_SPAN :] = False
        target = fill(t[use], yaw[use], t[s:e])
        mid = np.full(2, (self.R - 1) / 2)  # training crops sit on their marker
        return crops_.warp([(self.crop(k, i, self.centres[k][i]), mid, yaw[i]) for i in (s - 1, e)], target)
