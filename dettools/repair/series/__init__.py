"""The 1-D methods: each fills the tracked angle series /angle/camera inside the anomalous
intervals (the paper's spline and FFT, and the stronger baselines and csdi), in one pass over
the log for all of them.

- baselines.py: linear, spline, fft, fft-iterative, smoothing-spline (GCV), kalman (RTS), gp
  (Matern or quasi-periodic by marginal likelihood), each fill(t, y, tq) with its spread;
- gp_lml.py: the GP's log marginal likelihood and gradient, fast, for scikit-learn's optimizer;
- csdi/: the CSDI-style diffusion imputer on the angle alone (the learned 1-D reference);
- causal.py: det live's causal fill (the kalman model forwards, a fixed-lag smoother);
- angles.py: the pass, `det repair --method <angle method>|auto`: every method onto
  /angle/<method> with its band, and /angle/auto.
"""
