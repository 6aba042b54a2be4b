"""Crash-safe recording and `det recover`: a recording killed at random moments keeps every
message older than the flush window; damaged files give back every complete message."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from dettools.cli import main
from dettools.errors import LogError
from dettools.log import LogReader
from dettools.log.recover import recover
from dettools.log.writer import partial_path
from dettools.record.sim import SimConfig, record_sim

REC = dict(seconds=3.0, width=96, height=96, seed=3)
FLUSH_S = 1.0  # det record's default
SLACK_S = 0.5  # scheduling on a loaded machine: the recorder may run this far behind the clock


def _messages(path):
    with LogReader(path) as r:
        return [(c.topic, m.log_time, m.data) for _, c, m in r.messages()]


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """The same session recorded to the end (a seed always gives the same bytes)."""
    out = tmp_path_factory.mktemp("full") / "full.mcap"
    record_sim(SimConfig(**REC), out)
    with LogReader(out) as r:
        t0 = r.summary.statistics.message_start_time
    return out, _messages(out), t0


def test_sigkill_at_random_moments_loses_at_most_the_flush_window(full, tmp_path):
    _, ref, t0 = full
    rng = random.Random(7)
    kept_any = 0
    for trial in range(20):
        out = tmp_path / f"k{trial}.mcap"
        part = partial_path(out)
        cmd = [sys.executable, "-m", "dettools", "record", "--source", "sim", "--realtime", "--seconds", str(REC["seconds"]), "--width", "96",
               "--height", "96", "--seed", str(REC["seed"]), "-o", str(out)]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 60
        while not part.exists():
            assert time.monotonic() < deadline and proc.poll() is None, "the recorder never started"
            time.sleep(0.002)
        opened = time.monotonic()
        delay = rng.uniform(0.2, 2.6)
        time.sleep(max(0.0, opened + delay - time.monotonic()))
        os.kill(proc.pid, signal.SIGKILL)
        elapsed = time.monotonic() - opened
        proc.wait()
        assert not out.exists()  # never a half-written file under the final name
        fixed = tmp_path / f"r{trial}.mcap"
        try:
            recover(part, fixed)
        except LogError:  # killed before the first flush: everything lost was inside the window
            assert elapsed < FLUSH_S + SLACK_S
            continue
        got = _messages(fixed)
        assert got == ref[: len(got)]  # a prefix of the real session: nothing changed, no holes
        # every message older than the window at the kill is there
        must = sum(1 for _, t, _ in ref if (t - t0) / 1e9 <= elapsed - FLUSH_S - SLACK_S)
        assert len(got) >= must, (trial, elapsed, len(got), must)
        kept_any += 1
    assert kept_any >= 10  # most kills came after at least one flush


def test_a_finished_recording_leaves_no_part_file_and_recovers_whole(full, tmp_path):
    path, ref, _ = full
    assert not partial_path(path).exists()
    r = recover(path, tmp_path / "same.mcap")
    assert r["complete"] and r["messages"] == len(ref) and _messages(tmp_path / "same.mcap") == ref
    with LogReader(tmp_path / "same.mcap") as rd:
        assert rd.session()["seed"] == str(REC["seed"]) and rd.attachment("background.png") is not None


def test_truncated_anywhere_gives_back_a_prefix(full, tmp_path):
    path, ref, _ = full
    data = path.read_bytes()
    rng = random.Random(1)
    for k in range(12):
        cut = rng.randrange(len(data) // 20, len(data))
        broken = tmp_path / f"t{k}.mcap"
        broken.write_bytes(data[:cut])
        try:
            recover(broken, tmp_path / f"t{k}.fixed.mcap")
        except LogError as e:
            assert "no complete message" in str(e)
            continue
        got = _messages(tmp_path / f"t{k}.fixed.mcap")
        assert got == ref[: len(got)]


def test_a_damaged_chunk_is_skipped_and_the_rest_kept(full, tmp_path):
    path, ref, _ = full
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside some chunk's compressed data
    broken = tmp_path / "flip.mcap"
    broken.write_bytes(bytes(data))
    r = recover(broken, tmp_path / "flip.fixed.mcap")
    got = _messages(tmp_path / "flip.fixed.mcap")
    assert r["chunks"] + r["records"] >= 1 and 0 < len(got) < len(ref)
    assert set(got) <= set(ref) and got[-1] == ref[-1]  # the chunks after the damage are kept


def test_cli_says_what_was_lost_and_refuses_a_non_mcap(full, tmp_path):
    path, _, _ = full
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) * 2 // 3])
    res = CliRunner().invoke(main, ["recover", str(tmp_path / "cut.mcap"), "-o", str(tmp_path / "ok.mcap")])
    assert res.exit_code == 0 and "lost: " in res.stdout and "/camera/image" in res.stdout
    (tmp_path / "junk.mcap").write_bytes(b"hello")
    res = CliRunner().invoke(main, ["recover", str(tmp_path / "junk.mcap"), "-o", str(tmp_path / "no.mcap")])
    assert res.exit_code == 1 and res.stderr.startswith("error: ") and "bad magic" in res.stderr and not (tmp_path / "no.mcap").exists()
