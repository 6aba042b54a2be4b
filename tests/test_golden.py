"""The small fixed pipeline of tests/golden/pipeline.py, run in two processes at once with
different hash seeds: every step's log is byte-identical between the two (determinism across
processes: passes carry no wall-clock time, sampling is seeded, nothing hangs on set or dict
order), and every topic of the repairs (--evidence auto and none) and of the replay matches the
golden digests (a refactor that changes any output fails here; regenerate with
`python -m tests.golden.pipeline --write` only where the change is meant)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from tests.golden.pipeline import GOLDEN

ROOT = Path(__file__).resolve().parents[1]


def test_two_processes_give_the_same_bytes_and_the_golden_topics(tmp_path):
    procs = []
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        procs.append(subprocess.Popen([sys.executable, "-m", "tests.golden.pipeline"], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()[-2000:]
        outs.append(json.loads(out))
    a, b = outs
    assert len(a["files"]) == 9 and a["files"] == b["files"], {k: (a["files"][k], b["files"].get(k)) for k in a["files"] if a["files"][k] != b["files"].get(k)}
    golden = json.loads(GOLDEN.read_text())
    for step, want in golden.items():
        got = a["topics"][step]
        assert set(got) == set(want), (step, sorted(set(got) ^ set(want)))
        changed = sorted(t for t in want if got[t] != want[t])
        assert not changed, f"{step}: these topics changed: {changed}"
