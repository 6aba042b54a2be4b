"""`det repair --method csdi`: a CSDI-style diffusion imputer on the 1-D angle series alone (Tashiro
et al., 2021: a denoiser conditioned on the observed values, trained by hiding observed values
at random). The learned reference that says what the pixels add: it sees the tracked angle
around a gap, never an image.

- net.py: the network (CsdiModel) and its config;
- checkpoint.py: its safetensors file;
- pipeline.py: inference, the fill of a series' invalid runs (median and 5-95% band of N draws);
- train.py: training on clean logs' ArUco angles; never imported by inference.

Differences from CSDI as published, chosen for 2 CPU cores and one series: dilated 1-D
convolutions over time instead of its temporal and feature transformers (one feature only),
and the same x0-predicting denoiser, schedule and sampler as the frame model (diffusion/).
"""

