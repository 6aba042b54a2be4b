"""The small fixed pipeline of tests/golden/pipeline.py, run in a process with another hash seed
than the one the golden file was written under: every step's log is byte-identical to the golden
one (determinism across processes: passes carry no wall-clock time, sampling is seeded, nothing
hangs on set or dict order), and every topic of the repairs (--evidence auto and none) and of the
replay matches the golden digests (a refactor that changes any output fails here; regenerate
with `python -m tests.golden.pipeline --write` only where the change is meant; a new mcap
library that compresses the same messages otherwise changes the files, not the topics)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.golden.pipeline import GOLDEN

ROOT = Path(__file__).resolve().parents[1]


def test_another_process_gives_the_golden_bytes_and_topics():
    golden = json.loads(GOLDEN.read_text())
    seed = "2" if golden["hashseed"] != "2" else "3"
    p = subprocess.run([sys.executable, "-m", "tests.golden.pipeline"], cwd=ROOT, env={**os.environ, "PYTHONHASHSEED": seed},
                       capture_output=True, timeout=300)
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    got = json.loads(p.stdout)
    assert len(got["files"]) == 9
    for step, want in golden["topics"].items():
        have = got["topics"][step]
        assert set(have) == set(want), (step, sorted(set(have) ^ set(want)))
        changed = sorted(t for t in want if have[t] != want[t])
        assert not changed, f"{step}: these topics changed: {changed}"
    differ = {k: (v, got["files"].get(k)) for k, v in golden["files"].items() if got["files"].get(k) != v}
    assert not differ, f"these steps' logs are not the golden bytes: {differ}"
