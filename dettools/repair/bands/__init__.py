"""The calibrated bands and `--method auto` (docs/bands.md): every method's errors on valid
stretches of the log hidden and degraded like each interval, turned into split-conformal bands.

- validate.py: the self-validation stretches per interval, degraded like it, and their
  observations;
- calibrate.py: the bands (split conformal, binned by the distance to the nearest
  observation), auto's blend of the candidates, and the shipped reference calibration;
- reference.py: `det calibrate`, which builds that reference from simulated or tracked logs.
"""
