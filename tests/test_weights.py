"""Weights are data, never code: no pickle-based loading anywhere in the package."""

from __future__ import annotations

import re
from pathlib import Path

import dettools


def test_no_pickle_anywhere():
    src = Path(dettools.__file__).parent
    bad = re.compile(r"\btorch\.load\(|\bimport pickle\b|\bpickle\.loads?\(|\bnp\.load\(.*allow_pickle=True|\bjoblib\.load\(|PPO\.load\(")
    found = [f"{p.relative_to(src)}:{i + 1}" for p in src.rglob("*.py") for i, line in enumerate(p.read_text().splitlines()) if bad.search(line)]
    assert not found, f"pickle-based loading in: {found}"
    shipped = sorted(p.name for p in (src / "models").iterdir() if p.is_file() and p.name != "__init__.py")
    assert {Path(n).suffix for n in shipped} <= {".safetensors", ".md", ".json"}, shipped  # .json: the bands' reference, read by json.loads (data)
    # the models the stages load by default are all there (an empty folder would pass the line above)
    assert {"sim-diffusion.safetensors", "sim-regress.safetensors", "sim-csdi.safetensors", "sim-policy.safetensors",
            "sim-policy-in-hand.safetensors", "sim-calibration.json"} <= set(shipped), shipped
