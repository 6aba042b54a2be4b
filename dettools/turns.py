"""Angles on the circle: a yaw moved by whole turns (360 deg) next to a reference, one formula
for every stage that unwraps a reading against a series (track, repair, replay)."""

from __future__ import annotations


def nearest_turn(yaw, ref):
    """`yaw` (deg, a scalar or an array) moved by whole turns to the value nearest `ref`."""
    return ref + (yaw - ref + 180.0) % 360.0 - 180.0


def wrap(d):
    """An angle difference `d` (deg) on [-180, 180): the turn of `d` nearest 0."""
    return (d + 180.0) % 360.0 - 180.0
