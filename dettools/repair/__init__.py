"""Stage 5, repair: fill the anomalous intervals, in angle space (baselines.py) or, later, in
pixels (the diffusion model)."""
