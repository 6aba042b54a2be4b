"""Stage 1, record: sessions into MCAP logs (simulated, live camera + IMU, or imported)."""

# 2026-01-01T00:00:00Z: t = 0 of a sim session and the first frame of an import that gives no
# start time. Here, not in sim.py, so that `det import` does not import the simulation (SciPy's
# signal and interpolate: a second of start-up)
SESSION_EPOCH_NS = 1_767_225_600 * 1_000_000_000
