"""The learned frame repair, in the pieces diffusers keeps apart:

- nets.py: the networks, E and D (the paper's encoder and decoder) and the denoiser p_theta;
- scheduler.py: the noise schedule beta_l and the reverse-process step;
- pipeline.py: inference only, frames and intervals in, repaired frames and ArUco's yaws out
  (no log I/O);
- data.py: the crop store of training and the tensor conversions both sides use;
- checkpoint.py: a model's safetensors file (weights, config, the training command and data);
- train.py: the training loop (every phase); never imported by inference;
- the log pass, `det repair --method diffusion|regress`, is repair/frames/video.py: the pipeline over a log.
"""
