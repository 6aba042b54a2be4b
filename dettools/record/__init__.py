"""Stage 1, record: sessions into MCAP logs (simulated, live camera + IMU, or imported)."""
