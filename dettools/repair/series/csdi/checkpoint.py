"""A csdi model's file: safetensors weights, its CsdiConfig ("dettools.csdi") and `extra` (the
training command, the sha256 of each training log, the training config; "dettools.extra") in
the header. Files written before the data hash was recorded load the same."""

from __future__ import annotations

import json
from dataclasses import asdict

from dettools.errors import InputError
from dettools.models import load_weights, read_safetensors
from dettools.repair.series.csdi.net import CsdiConfig, CsdiModel


def save_csdi(model: CsdiModel, path, extra: dict | None = None) -> None:
    """Write `model` to `path`, its config and `extra` in the header."""
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path),
              metadata={"dettools.csdi": json.dumps(asdict(model.cfg)), "dettools.extra": json.dumps(extra or {})})


def load_csdi(path) -> tuple[CsdiModel, dict]:
    """(model in eval mode, extra metadata); a one-line InputError naming a file that is not one."""
    meta, tensors = read_safetensors(path)
    if "dettools.csdi" not in meta:
        raise InputError(path, "not a dettools csdi model (no dettools.csdi metadata)")
    try:
        model = CsdiModel(CsdiConfig(**json.loads(meta["dettools.csdi"])))
    except (TypeError, ValueError) as e:
        raise InputError(path, f"bad model config ({str(e)[:80]})") from None
    load_weights(path, model, tensors)
    model.eval()
    return model, json.loads(meta.get("dettools.extra", "{}"))
