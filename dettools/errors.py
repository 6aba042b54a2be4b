"""One exception root for the whole toolkit.

Every error a user can cause is a DetError whose message is one line naming the file (or the
option) and the problem; the CLI prints it and exits non-zero, without a traceback.
"""

from __future__ import annotations

from pathlib import Path


class DetError(Exception):
    """Root of every error dettools raises on purpose."""


class ConfigError(DetError):
    """A configuration value is out of range: says what was expected and what came."""

    def __init__(self, name: str, expected: str, got: object):
        self.name, self.expected, self.got = name, expected, got
        super().__init__(f"`{name}` must be {expected}. Got {got!r}")


class InputError(DetError):
    """An input file (log, video, CSV, device) is unusable: names the file and the problem."""

    def __init__(self, path: str | Path, problem: str):
        self.path, self.problem = str(path), problem
        super().__init__(f"{path}: {problem}")


class LogError(InputError):
    """An MCAP log cannot be read, or lacks what a pass needs."""


class OutputError(DetError):
    """The output cannot be written (exists, same as input, no space)."""

    def __init__(self, path: str | Path, problem: str):
        self.path, self.problem = str(path), problem
        super().__init__(f"{path}: {problem}")


def check(ok: bool, name: str, expected: str, got: object) -> None:
    """Raise ConfigError unless `ok`; used by the config dataclasses' __post_init__."""
    if not ok:
        raise ConfigError(name, expected, got)
