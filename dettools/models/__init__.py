"""Model weights shipped with dettools (safetensors); README.md here says how each was made."""
