"""Names that several places list: repair methods, anomaly kinds, FDD presets, operator speeds,
replay controllers. Light on purpose (no numpy, no stage): the CLI imports it for its choices,
and the stages, benchmarks and tests take their lists from here."""

# --- repair methods (det repair --method): each writes /angle/<method> -------------------------
# angle baselines: fills of the tracked angle series (repair/series/baselines.py)
ANGLE_METHODS = ("linear", "spline", "fft", "fft-iterative", "smoothing-spline", "kalman", "gp")
# learned frame repair: reconstructs the frames (also writes /camera/repaired/<method>)
VIDEO_METHODS = ("diffusion", "regress")
# learned fill of the angle series (repair/csdi): a model file, several draws
LEARNED_ANGLE_METHODS = ("csdi",)
LEARNED_METHODS = VIDEO_METHODS + LEARNED_ANGLE_METHODS
METHODS = ANGLE_METHODS + LEARNED_METHODS  # every method, in the order the README lists them
# per interval, the candidates combined by their self-validated errors (repair/bands/calibrate.py): /angle/auto
AUTO = "auto"
# auto's candidates by default: the angle baselines and the frame repair
AUTO_CANDIDATES = ANGLE_METHODS + ("diffusion",)
# the frame models' conditioning (det repair/train --prior): 'blend' or an angle baseline's fill
PRIORS = ("blend", *ANGLE_METHODS)
# how a frame model turns its filled latents into pixels, the default first (repair/diffusion)
DECODES = ("residual", "direct")
FRAME_BANDS = ("prior", "model")  # how a frame method's stretches are scored (RepairConfig.frame_bands)
TRAIN_MODES = ("diffusion", "regress", "csdi")  # det train --mode
# what the anomalous frames themselves contribute (det repair --evidence): nothing (the paper's
# protocol: the interval is lost), or the readings on them, their restorations and partial views
# (repair/evidence/readings.py; the default, RepairConfig)
EVIDENCE = ("none", "auto")

# --- anomalies (det inject --kind) ---------------------------------------------------------------
KINDS = ("occlusion", "lighting", "noise", "out-of-frame")  # the DET paper's four (its experiments, the grids)
# the anomalies real cameras and scenes have (inject/real.py): a stalled stream, dropped
# frames, a partial shadow, glare, a hand with its shadow, a motion-blur burst, Gaussian noise, JPEG
# blocking, shake
REAL_KINDS = ("frozen", "dropped", "shadow", "glare", "hand", "blur", "gaussian", "blocking", "shake")
INJECT_KINDS = KINDS + REAL_KINDS

# --- detection presets (det detect --preset) -----------------------------------------------------
PRESETS = ("default", "paper")

# --- the simulated operator's speeds (det record --speed): the paper's L1-L3, and L4 random -----
SPEEDS = ("L1", "L2", "L3", "L4")  # the paper's (its experiments, the grids)
HUMAN = "human"  # minimum-jerk moves between waypoints, dwells, overshoot and correction, lifts
RECORD_SPEEDS = SPEEDS + (HUMAN,)

# --- replay controllers (det replay --controller) ------------------------------------------------
CONTROLLERS = ("policy", "hold", "feed-forward", "pi")

# --- the paper's experiments (det experiment NAME) -----------------------------------------------
EXPERIMENTS = ("anomaly-types", "speeds", "durations")
