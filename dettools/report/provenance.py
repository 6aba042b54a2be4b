"""Where a report's numbers came from: the code that computed them and every log they were
computed on (its sha256, session and chain of passes)."""

from __future__ import annotations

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


def log_provenance(path: Path) -> dict:
    """A log's name, size, sha256, session and the chain of passes that made it."""
    path = Path(path)
    with LogReader(path) as r:
        session, passes = r.session(), r.passes()
    return {"log": path.name, "path": str(path), "bytes": path.stat().st_size, "sha256": file_sha256(path), "session": session,
            "passes": [{"tool": p.get(topics.PROV_TOOL), "parameters": p.get(topics.PROV_PARAMETERS)} for p in passes]}
