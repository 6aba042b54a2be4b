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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

from dettools.errors import ConfigError, DetError, InputError, OutputError, check
from dettools.log.writer import file_sha256
from dettools.runtime import imap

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
