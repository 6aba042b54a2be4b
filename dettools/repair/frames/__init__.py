"""The frame methods: the anomalous frames rebuilt from the valid video around them (the DET
paper's diffusion repair, and its regression twin), the angle read on them by ArUco.

- crops.py: the block's window (the square crop the models see), pasting, rotation, warps;
- marker.py: what the frame repair knows of a log's marker frame by frame (MarkerState), and
  the angles its repaired frames read (draw_angles); no torch;
- diffusion/: the networks E, p_theta and D, the scheduler, the inference pipeline, the crop
  store, checkpoints and training;
- video.py: the pass, `det repair --method diffusion|regress`: /camera/repaired/<method> and
  /angle/<method>.
"""
