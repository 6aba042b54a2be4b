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
        "import dettools.repair.frames.video, dettools.repair.series.angles",
        "import dettools.repair.frames.diffusion.pipeline, dettools.repair.series.csdi.pipeline, dettools.repair.series.csdi.checkpoint",
    ])
    mods = _modules_after(code)
    assert "torch" in mods  # the passes did load their models' code
    assert not [m for m in mods if m.startswith("dettools") and m.rsplit(".", 1)[-1] == "train"]


def test_a_frame_repair_with_nothing_to_repair_imports_no_torch(sim_log, tmp_path):
    """A clean log (no interval, so no self-validation stretch): the diffusion pass reads its
    model's header alone, loads no weights and imports no torch, and its repaired channel is the
    original frames."""
    from dettools import detect, topics, track
    from dettools.log import LogReader

    fdd, trk, out = tmp_path / "f.mcap", tmp_path / "t.mcap", tmp_path / "r.mcap"
    assert detect.run(sim_log, fdd, detect.DEFAULT) == []
    track.run(fdd, trk)
    code = f"from dettools import repair\nfrom dettools.repair import RepairConfig\nrepair.run({str(trk)!r}, {str(out)!r}, RepairConfig(methods=('diffusion',)))"
    assert "torch" not in _modules_after(code)
    with LogReader(out) as r:
        repaired = [m.data for _, _, m in r.messages([topics.repaired_image("diffusion")], log_time_order=True)]
        frames = [m.data for _, _, m in r.messages([topics.CAMERA_IMAGE], log_time_order=True)]
    assert len(frames) == 100 and repaired == frames
