"""Shared fixtures: small simulated sessions with known answers (seeded, so stable)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from dettools.record.sim import SimConfig, record_sim

# Small but real: 100 frames (the paper's default interval 60:90 fits), 240 x 240 pixels.
SMALL = dict(seconds=100 / 30, width=240, height=240)


@pytest.fixture(scope="session")
def sim_log(tmp_path_factory) -> Path:
    """A 100-frame L2 session (gamma 0.01), seed 0."""
    out = tmp_path_factory.mktemp("sim") / "session.mcap"
    record_sim(SimConfig(speed="L2", seed=0, **SMALL), out)
    return out


@pytest.fixture(scope="session")
def sim_log_720(tmp_path_factory) -> Path:
    """An 80-frame L2 session at 720 x 720, seed 0: big enough for detect's half-size decode."""
    out = tmp_path_factory.mktemp("sim720") / "session.mcap"
    record_sim(SimConfig(speed="L2", seed=0, seconds=80 / 30, width=720, height=720), out)
    return out


@pytest.fixture(scope="session")
def sim_log_l4(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim4") / "l4.mcap"
    record_sim(SimConfig(speed="L4", seed=5, **SMALL), out)
    return out


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture
def blank_log(tmp_path) -> Path:
    """Five black 64 x 64 frames: a camera topic with no marker on it."""
    import numpy as np

    from dettools import topics
    from dettools.log import LogWriter, messages

    log = tmp_path / "blank.mcap"
    with LogWriter(log) as w:
        for i in range(5):
            w.write_image(topics.CAMERA_IMAGE, i * 33_000_000, messages.encode_image(i * 33_000_000, np.zeros((64, 64, 3), np.uint8), 90), i)
    return log
