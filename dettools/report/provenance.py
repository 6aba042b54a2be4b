"""Where a report's numbers came from: the code that computed them and every log they were
computed on (its sha256, session and chain of passes)."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path

from dettools import __version__, topics
from dettools.log.reader import LogReader
from dettools.log.writer import file_sha256


def code_version() -> dict:
    """The dettools version and, when it runs from a git checkout, the commit (and whether the
    tree had uncommitted changes): what a number in a report came from."""
    here = Path(__file__).resolve().parent
    info = {"dettools": __version__, "commit": None, "dirty": None}

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", *args], cwd=here, capture_output=True, text=True, timeout=10)

    try:
        head = git("rev-parse", "HEAD")
        if head.returncode == 0:
            info["commit"] = head.stdout.strip()
            # the package's own files only: regenerated reports elsewhere in the tree do not make the code dirty
            info["dirty"] = bool(git("status", "--porcelain", "--untracked-files=no", "--", str(here.parent)).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def machine() -> str:
    """The machine a figure was measured on, in words: its cores and CPU model (Linux's
    /proc/cpuinfo; the platform's processor string elsewhere)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cores} cores, {model}"


def made_here() -> dict:
    """code_version() with the date (UTC) and the machine: the header of every results file."""
    return {**code_version(), "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d"), "machine": machine()}


def header_lines(info: dict, command: str) -> list[str]:
    """A results file's provenance as Markdown bullets: version, commit, date, command, machine.
    The version line is `- dettools VERSION, commit HASH` (tests/test_results.py reads it)."""
    commit = (info["commit"] or "not a git checkout") + (" (with uncommitted changes)" if info["dirty"] else "")
    return [f"- dettools {info['dettools']}, commit {commit}", f"- made {info['date']} on {info['machine']}", f"- command: `{command}`"]


def log_provenance(path: Path) -> dict:
    """A log's name, size, sha256, session and the chain of passes that made it."""
    path = Path(path)
    with LogReader(path) as r:
        session, passes = r.session(), r.passes()
    return {"log": path.name, "path": str(path), "bytes": path.stat().st_size, "sha256": file_sha256(path), "session": session,
            "passes": [{"tool": p.get(topics.PROV_TOOL), "parameters": p.get(topics.PROV_PARAMETERS)} for p in passes]}
