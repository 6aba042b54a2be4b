"""The repair stage's import rules, in fresh interpreters: `dettools.repair` and its configs are
light (the CLI and batch workers import them; no torch), and the inference passes load no
training module, directly or through anything they import (tests/test_code_shape.py checks the
direct imports statically; this follows them all, function-level ones included, by running
the passes' imports)."""

from __future__ import annotations

import subprocess
import sys


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", f"import sys\n{code}\nprint('\\n'.join(sys.modules))"], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_the_stage_and_its_config_import_no_torch():
    mods = _modules_after("import dettools.repair, dettools.repair.config\nfrom dettools.repair import RepairConfig, run")
    assert "torch" not in mods and "numpy" not in mods


def test_inference_loads_no_training_module():
    code = "\n".join([
        "import dettools.repair.video, dettools.repair.angles",
        "import dettools.repair.diffusion.pipeline, dettools.repair.csdi.pipeline, dettools.repair.csdi.checkpoint",
    ])
    mods = _modules_after(code)
    assert "torch" in mods  # the passes did load their models' code
    assert not [m for m in mods if m.startswith("dettools") and m.rsplit(".", 1)[-1] == "train"]
