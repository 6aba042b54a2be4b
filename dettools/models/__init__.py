"""Model weights shipped with dettools (safetensors); README.md here says how each was made."""

from pathlib import Path


def shipped(name: str) -> Path:
    """The path of a shipped model file, e.g. shipped("sim-diffusion")."""
    return Path(__file__).resolve().parent / f"{name}.safetensors"
