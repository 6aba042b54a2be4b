"""Process-wide settings: the `det` command applies them when it starts (`configure`), and each
batch worker tunes its allocator; a library caller may call either itself. And the worker
processes every parallel pass runs on (`imap`: the logs of a batch, the time spans of one log).

FFmpeg inside OpenCV prints its own complaints ("moov atom not found") to stderr; a bad video is
reported in one line, so they are kept quiet unless the user asks for them (OpenCV reads these
variables when it is first imported, which the commands do lazily).

glibc's malloc takes a block over its mmap threshold straight from the kernel and gives it back
when it is freed, and it gives back the free memory at the top of its heap past its trim
threshold. Both thresholds start low (128 kB) and move with what the process frees, so in a
fresh process a decoded frame (2.7 MB at 1280x720) often comes fresh from the kernel, every page
of it faulted in and zeroed, and is handed back a moment later (docs/performance.md, "The allocator",
has what that costs). With the mmap threshold at MMAP_THRESHOLD and the trim threshold at
TRIM_THRESHOLD a freed frame's memory is kept for the next one.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Callable

from dettools.errors import ConfigError

DEVICES = ("auto", "cpu", "cuda")  # --device: where the learned models run


def torch_device(spec: str) -> str:
    """'cpu' or 'cuda' for a --device spec (DEVICES): auto takes CUDA where torch sees it.
    ConfigError for cuda where torch sees none. Imports torch only where it must look."""
    if spec not in DEVICES:
        raise ConfigError("device", " or ".join(DEVICES), spec)
    if spec == "cpu":
        return "cpu"
    import torch

    if torch.cuda.is_available():
        return "cuda"
    if spec == "cuda":
        raise ConfigError("device", "cuda where torch sees a CUDA GPU (torch.cuda.is_available() is False here)", spec)
    return "cpu"


# mallopt's parameter numbers (glibc's malloc.h)
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MMAP_THRESHOLD = 32 << 20  # bytes: blocks up to this come from the heap (glibc's own ceiling for its moving threshold)
TRIM_THRESHOLD = 64 << 20  # bytes of free memory at the heap's top kept before any is given back


def configure() -> None:
    """OpenCV's and FFmpeg's logging quiet (unless the environment sets it) and the allocator tuned."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    tune_allocator()


def tune_allocator() -> bool:
    """Set glibc's mmap and trim thresholds (module docstring), unless the environment already
    sets either (MALLOC_MMAP_THRESHOLD_, MALLOC_TRIM_THRESHOLD_: the user's choice stands).
    True when both were set; False where the C library has no mallopt (not glibc) or it refused."""
    if "MALLOC_MMAP_THRESHOLD_" in os.environ or "MALLOC_TRIM_THRESHOLD_" in os.environ:
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    if not hasattr(libc, "gnu_get_libc_version"):  # glibc's own symbol: other C libraries' mallopt differ or do nothing
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1


def _init_worker(threads: int) -> None:
    """Split the cores between the workers: OpenCV and torch would each start a thread per core
    in every worker, and N workers x all cores oversubscribes the machine. torch reads
    OMP_NUM_THREADS when a task first imports it (importing it here would cost every worker
    seconds, for passes that never use it)."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import cv2

    cv2.setNumThreads(threads)


def imap(fn: Callable, args: list[tuple], jobs: int = 1, ray: str | None = None):
    """fn(*a) for every a, yielding the results as they finish (any order): in this process
    (jobs 1), in `jobs` spawned processes (the cores split between them), or as Ray tasks of one
    CPU each (ray: auto or an address). fn must be a top-level function, so it can be shipped.
    Every task reads and writes its files by path: on a cluster, the inputs and outputs must be
    on storage every node sees (docs/performance.md)."""
    if ray is not None:
        try:
            import ray as ray_
        except ImportError:
            raise ConfigError("ray", "the optional extra: pip install 'dettools[cluster]'", ray) from None
        if not ray_.is_initialized():
            ray_.init(address=ray, ignore_reinit_error=True, log_to_driver=False)
        remote = ray_.remote(num_cpus=1)(fn)
        pending = [remote.remote(*a) for a in args]
        while pending:
            ready, pending = ray_.wait(pending, num_returns=1)
            yield ray_.get(ready[0])
    elif jobs == 1 or len(args) <= 1:
        for a in args:
            yield fn(*a)
    else:  # the pool imported here: it would cost every command's start-up (multiprocessing, socket, ...)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        threads = max(1, (os.cpu_count() or 1) // jobs)
        with ProcessPoolExecutor(min(jobs, len(args)), mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(threads,)) as pool:
            futures = [pool.submit(fn, *a) for a in args]
            try:
                for f in as_completed(futures):
                    yield f.result()
            finally:  # stopped early (an error, Ctrl-C): do not start the rest
                for f in futures:
                    f.cancel()
