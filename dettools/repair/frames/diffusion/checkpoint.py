"""A frame model's file: safetensors weights, with the model's config (ModelConfig) and `extra`
(for a trained model: the training command, the sha256 of each training log, the TrainConfig)
as JSON in the header's metadata, so loading needs no flags. Any other tensors (a training
checkpoint's optimiser state) travel beside the weights.

Header keys: "dettools.model" (the config), "dettools.extra" (the rest). Files written before
the data hash was recorded load the same: nothing in `extra` is required.
"""

from __future__ import annotations

import json
from dataclasses import asdict

from dettools.errors import InputError
from dettools.models import load_weights, read_safetensors


def save(model, path, extra: dict | None = None, tensors: dict | None = None) -> None:
    """Write `model` to `path`: its weights and `tensors`, its config and `extra` in the header."""
    from safetensors.torch import save_file

    meta = {"dettools.model": json.dumps(asdict(model.cfg)), "dettools.extra": json.dumps(extra or {})}
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}  # a model trained on a GPU is written from the CPU
    state.update({k: v.detach().cpu().contiguous() for k, v in (tensors or {}).items()})
    save_file(state, str(path), metadata=meta)


def header(path) -> tuple[dict, dict]:
    """(the model's config as a dict (ModelConfig's fields), its extra metadata) from a file written
    by save(), without its weights and without torch: what a pass needs of a model it may not run;
    a one-line InputError naming the file if it is not one."""
    return _fields(path, read_safetensors(path, tensors=False)[0])


def _fields(path, meta: dict) -> tuple[dict, dict]:
    """header() of a file's metadata `meta`."""
    if "dettools.model" not in meta:
        raise InputError(path, "not a dettools repair model (no dettools.model metadata)")
    try:
        cfg = json.loads(meta["dettools.model"])
    except ValueError as e:
        raise InputError(path, f"bad model config ({str(e)[:80]})") from None
    if not isinstance(cfg, dict):
        raise InputError(path, "bad model config (not a JSON object)")
    return cfg, json.loads(meta.get("dettools.extra", "{}"))


def load(path):
    """(RepairModel in eval mode, extra metadata, the other tensors) from a file written by save();
    a one-line InputError naming the file if it is not one, or its weights do not fit its config."""
    from dettools.repair.frames.diffusion.nets import ModelConfig, RepairModel

    meta, tensors = read_safetensors(path)
    fields, extra = _fields(path, meta)
    try:
        cfg = ModelConfig(**fields)
    except (TypeError, ValueError) as e:
        raise InputError(path, f"bad model config ({str(e)[:80]})") from None
    model = RepairModel(cfg)
    load_weights(path, model, tensors)
    model.eval()
    own = model.state_dict()
    return model, extra, {k: v for k, v in tensors.items() if k not in own}
