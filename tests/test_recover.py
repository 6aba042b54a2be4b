"""Crash-safe recording and `det recover`: a recording killed at random moments gives back every
message up to its last flush (a flush every second of log time); damaged files give back every
complete message. No assertion depends on how fast the machine is: what was kept is compared with
the flush boundaries in log time and with the bytes on disk before the kill."""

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
FLUSH_NS = 1_000_000_000  # det record's default --flush-seconds, in log time


def _messages(path):
    with LogReader(path) as r:
        return [(c.topic, m.log_time, m.data) for _, c, m in r.messages()]


def flush_boundaries(ref) -> set[int]:
    """The message counts at which the recorder ends a chunk and puts it on disk: the writer's
    rule (LogWriter's flush_s), replayed on the log times of the finished session. The session
    is smaller than one chunk, so these are its only chunk ends, and the finished file ends a
    chunk after its last message."""
    out, flushed_at = {len(ref)}, None
    for i, (_, t, _) in enumerate(ref):
        if flushed_at is None:
            flushed_at = t
        elif t - flushed_at >= FLUSH_NS:
            out.add(i + 1)
            flushed_at = t
    return out


def _recovered(part, fixed) -> list:
    """The messages `det recover` gives back from `part` ([] when none is complete)."""
    try:
        recover(part, fixed, force=True)
    except LogError:  # nothing complete yet (or not even the file's magic)
        return []
    return _messages(fixed)


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """The same session recorded to the end (a seed always gives the same bytes)."""
    out = tmp_path_factory.mktemp("full") / "full.mcap"
    record_sim(SimConfig(**REC), out)
    ref = _messages(out)
    return out, ref, flush_boundaries(ref)


def test_the_flush_boundaries_are_a_flush_window_apart_in_log_time(full):
    _, ref, bounds = full
    inner = sorted(bounds - {len(ref)})
    assert len(inner) == 2  # 3 s of log: a flush after 1 s and after 2 s of log time
    times = [ref[0][1]] + [ref[b - 1][1] for b in inner]
    assert all(b - a >= FLUSH_NS for a, b in zip(times, times[1:]))
    assert all(b - a < FLUSH_NS + 50_000_000 for a, b in zip(times, times[1:]))  # within a frame period of it


def test_sigkill_at_random_moments_keeps_every_message_up_to_the_last_flush(full, tmp_path):
    """Killed anywhere, the recording gives back exactly the messages up to a flush boundary
    (in log time), never fewer than what was on disk just before the kill, in order, with
    nothing changed. Half the kills wait until the file has grown past its first flush. The
    trials run four at a time (each mostly waits on the recorder's real-time pacing)."""
    from concurrent.futures import ThreadPoolExecutor

    _, ref, bounds = full
    rng = random.Random(7)
    waits = [rng.uniform(0.0, 1.5) for _ in range(8)]

    def trial(k: int) -> bool:
        """One recording killed at waits[k]: whether it kept something."""
        d = tmp_path / f"t{k}"
        d.mkdir()
        out = d / "k.mcap"
        part = partial_path(out)
        cmd = [sys.executable, "-m", "dettools", "record", "--source", "sim", "--realtime", "--seconds", str(REC["seconds"]), "--width", "96",
               "--height", "96", "--seed", str(REC["seed"]), "-o", str(out)]
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while not part.exists():
            assert proc.poll() is None, "the recorder ended before it opened its file"
            time.sleep(0.002)
        if k % 2:  # wait until the first flush is on disk
            while proc.poll() is None and not _recovered(_snapshot(part, d), d / "snap.fixed.mcap"):
                time.sleep(0.05)
        time.sleep(waits[k])
        snap = _snapshot(part, d)  # what was on disk just before the kill
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        if out.exists():  # the recording finished before the kill
            assert _messages(out) == ref and not part.exists()
            return True
        before = _recovered(snap, d / "snap.fixed.mcap")
        got = _recovered(part, d / "r.mcap")
        assert got == ref[: len(got)]  # a prefix of the real session: nothing changed, no holes
        assert len(got) in bounds | {0}, (k, len(got), sorted(bounds))  # it ends at a flush
        assert len(got) >= len(before), (k, len(got), len(before))  # nothing on disk was lost
        return len(got) > 0

    with ThreadPoolExecutor(4) as pool:
        kept = sum(pool.map(trial, range(8)))
    assert kept >= 4  # every kill after the first flush (half of them) kept something


def _snapshot(part, tmp_path):
    """A copy of the bytes of `part` on disk now (empty if it is gone: the recording finished)."""
    snap = tmp_path / "snap.mcap"
    try:
        snap.write_bytes(part.read_bytes())
    except FileNotFoundError:
        snap.write_bytes(b"")
    return snap


def test_a_finished_recording_leaves_no_part_file_and_recovers_whole(full, tmp_path):
    path, ref, _ = full
    assert not partial_path(path).exists()
    r = recover(path, tmp_path / "same.mcap")
    assert r["complete"] and r["messages"] == len(ref) and _messages(tmp_path / "same.mcap") == ref
    with LogReader(tmp_path / "same.mcap") as rd:
        assert rd.session()["seed"] == str(REC["seed"]) and rd.attachment("background.png") is not None


def test_truncated_anywhere_gives_back_a_prefix(full, tmp_path):
    path, ref, bounds = full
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
        assert got == ref[: len(got)] and len(got) in bounds  # a prefix that ends at a chunk end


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
