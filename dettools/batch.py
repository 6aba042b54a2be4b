"""Batches: one pass over many logs, each log one task, on this machine (`--jobs N`, processes)
or on a Ray cluster (`--ray auto|ADDRESS`, the optional `dettools[cluster]` extra: Ray is the
engine, not a home-made scheduler).

A task reads one input log and writes one output log, atomically (the stages' LogWriter). One
task failing with a DetError is reported and the others go on. A rerun skips an output that is
complete and current: the folder's manifest (OUT/.dettools-batch.json) records, per output, the
sha256 of the input, of any model the pass reads, of the output itself, and the pass's
parameters; the output is skipped when all four still match.

The stages are not imported here: a task is a stage's entry point, `stage.run(src, dest, cfg,
force=...)` with cfg its frozen config dataclass (a top-level function and a picklable value, so
processes and Ray can ship them), given by the caller.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from dettools.errors import ConfigError, DetError, InputError, OutputError, check
from dettools.log.writer import file_sha256

MANIFEST = ".dettools-batch.json"


@dataclass(frozen=True)
class BatchConfig:
    jobs: int = 1  # processes on this machine
    ray: str | None = None  # None: local; "auto" or a cluster address: Ray

    def __post_init__(self):
        check(1 <= self.jobs <= 256, "jobs", "in [1, 256]", self.jobs)
        check(self.ray is None or bool(self.ray.strip()), "ray", "auto or a cluster address (host:port or ray://host:port)", self.ray)


def _key(src: Path, cfg, models: list[str]) -> dict:
    return {"input": src.name, "input_sha256": file_sha256(src), "parameters": json.dumps(asdict(cfg), sort_keys=True, default=str),
            "models": {str(m): file_sha256(m) for m in models if m}}


def _current(entry: dict | None, key: dict, dest: Path) -> bool:
    if not entry or not dest.exists():
        return False
    same = all(entry.get(k) == v for k, v in key.items())
    return same and entry.get("output_sha256") == file_sha256(dest)


def _call(task: Callable, src: str, dest: str, cfg) -> tuple[str, str | None]:
    """Run one task (it replaces `dest` atomically: an old output stays until the new one is
    whole); a DetError comes back as its one-line message (other errors are bugs)."""
    from dettools import runtime

    runtime.tune_allocator()  # as the det command does: a spawned or Ray worker starts with glibc's defaults
    try:
        task(Path(src), Path(dest), cfg, force=True)
        return src, None
    except DetError as e:
        return src, str(e)


def _init_worker(threads: int) -> None:
    """Split the cores between the workers: OpenCV and torch would each start a thread per core
    in every worker, and N workers x all cores oversubscribes the machine. torch reads
    OMP_NUM_THREADS when a task first imports it (importing it here would cost every worker
    seconds, for passes that never use it)."""
    os.environ["OMP_NUM_THREADS"] = str(threads)
    import cv2

    cv2.setNumThreads(threads)


def _check(inputs: list[Path], out_dir: Path) -> None:
    """Inputs that exist, with distinct names, and an output folder that holds none of them."""
    names = [p.name for p in inputs]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ConfigError("inputs", "logs with different file names (each becomes OUT/<name>)", dup)
    for p in inputs:
        if not p.is_file():
            raise InputError(p, "no such file" if not p.exists() else "not a file")
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(out_dir, "is a file; a batch writes into a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    for p in inputs:
        if p.resolve().parent == out_dir.resolve():
            raise OutputError(out_dir, f"holds the input {p.name}; a pass never writes over its input")


def run(task: Callable, inputs: list[Path], out_dir: Path, cfg, batch: BatchConfig = BatchConfig(), models: list[str] = (),
        force: bool = False, progress=None) -> dict:
    """task(src, out_dir/<src name>, cfg, force=True) for every input: a stage's `run` and its
    config. Returns {"done", "skipped", "failed": [(input, why)], "out"}. models: files the
    pass reads besides its input (an output is current only while they are unchanged);
    force: redo current outputs too."""
    inputs, out_dir = [Path(p) for p in inputs], Path(out_dir)
    _check(inputs, out_dir)
    manifest_path = out_dir / MANIFEST
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    keys = {p.name: _key(p, cfg, list(models)) for p in inputs}
    todo = [p for p in inputs if force or not _current(manifest.get(p.name), keys[p.name], out_dir / p.name)]
    skipped = len(inputs) - len(todo)
    failed, done = [], 0
    if progress:
        progress(skipped, len(inputs))

    def finished(src: str, err: str | None) -> None:
        nonlocal done
        name = Path(src).name
        if err:
            failed.append((src, err))
            manifest.pop(name, None)
        else:
            done += 1
            manifest[name] = {**keys[name], "output_sha256": file_sha256(out_dir / name)}
        tmp = manifest_path.with_name(manifest_path.name + ".tmp")
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
        tmp.replace(manifest_path)  # the manifest is never half-written
        if progress:
            progress(skipped + done + len(failed), len(inputs))

    for result in imap(_call, [(task, str(p), str(out_dir / p.name), cfg) for p in todo], batch.jobs, batch.ray):
        finished(*result)
    return {"done": done, "skipped": skipped, "failed": failed, "out": str(out_dir)}


def imap(fn: Callable, args: list[tuple], jobs: int = 1, ray: str | None = None):
    """fn(*a) for every a, yielding the results as they finish (any order): in this process
    (jobs 1), in `jobs` spawned processes (the cores split between them), or as Ray tasks of one
    CPU each (ray: auto or an address). fn must be a top-level function, so it can be shipped.
    Every task reads and writes its files by path: on a cluster, the inputs and outputs must be
    on storage every node sees (docs/scale.md)."""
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
    else:
        import multiprocessing as mp

        threads = max(1, (os.cpu_count() or 1) // jobs)
        with ProcessPoolExecutor(min(jobs, len(args)), mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(threads,)) as pool:
            futures = [pool.submit(fn, *a) for a in args]
            try:
                for f in as_completed(futures):
                    yield f.result()
            finally:  # stopped early (an error, Ctrl-C): do not start the rest
                for f in futures:
                    f.cancel()
