"""Model weights shipped with dettools (safetensors; README.md here says how each was made), and
the reading of any weights file, shared by every stage that loads a model."""

from pathlib import Path

from dettools.errors import InputError


def shipped(name: str) -> Path:
    """The path of a shipped model file, e.g. shipped("sim-diffusion")."""
    return Path(__file__).resolve().parent / f"{name}.safetensors"


def read_safetensors(path, tensors: bool = True) -> tuple[dict, dict]:
    """(header metadata, tensors) of a safetensors file; a one-line InputError if it is not one.
    tensors False: the header alone ({} for the tensors), read without torch."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt" if tensors else "numpy") as f:
            return f.metadata() or {}, {k: f.get_tensor(k) for k in f.keys()} if tensors else {}
    except FileNotFoundError:
        raise InputError(path, "no such model file") from None
    except Exception as e:  # safetensors raises its own error types for a bad header
        raise InputError(path, f"not a safetensors model ({str(e)[:80]})") from None


def load_weights(path, module, tensors: dict) -> None:
    """Load `tensors` into `module`, refusing a missing weight or a wrong shape (InputError)."""
    own = module.state_dict()
    for k, v in own.items():
        if k not in tensors:
            raise InputError(path, f"missing weight {k}")
        if tensors[k].shape != v.shape:
            raise InputError(path, f"weight {k} has shape {tuple(tensors[k].shape)}, expected {tuple(v.shape)}")
    module.load_state_dict({k: tensors[k] for k in own})
