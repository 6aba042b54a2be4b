"""The evidence inside the intervals (`det repair --evidence auto`): what each anomalous frame
still shows of the block, read for every method to use as observations.

- readings.py: gather and collect, per anomalous frame the first reading that holds: the
  marker as ArUco reads it (raw, or restored by a gain or a median), else the block's yaw by
  render and compare; each with its variance, misreads rejected (/repair/evidence);
- partial.py: render and compare: the yaw of a block whose marker ArUco cannot decode,
  against a template cut from the frames either side of the interval.
"""
