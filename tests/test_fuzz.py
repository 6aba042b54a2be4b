"""Malformed input through info, detect, track and repair: random byte flips and truncations
of real logs, and well-formed MCAP files with broken content (JPEGs that do not decode,
timestamps huge, zero, repeated or backwards, duplicate and missing channels, IMU series with
gaps and non-finite values). Every case must end in success or one DetError naming the file:
no other exception (a traceback at the CLI), no partial or temporary file, the input unchanged.
A hang is not timed here: a case that never ends stops the suite, and a guard of HANG_GUARD_S a
case (far beyond what any case takes on a loaded machine) turns it into a failure that names
the pass instead of a silent stall.

Hypothesis draws the cases; derandomized, so CI runs the same ones each time. `make fuzz`
(DET_FUZZ=full) runs 10,000 cases in all (N_BYTES and N_CONTENT per pass below); `make test`
runs a small profile of the same tests. Each test counts the cases that ran."""

from __future__ import annotations

import hashlib
import os
import signal
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from dettools import detect, inject, repair, topics, track
from dettools.detect import DEFAULT
from dettools.errors import DetError
from dettools.info import info
from dettools.inject import InjectConfig
from dettools.log import LogReader, messages
from dettools.log.writer import schema_spec
from dettools.record.sim import SimConfig, record_sim
from dettools.repair.config import RepairConfig
from dettools.track import TrackConfig

FULL = os.environ.get("DET_FUZZ") == "full"  # make fuzz
N_BYTES = 1400 if FULL else 60  # byte-level cases per pass (flips and truncations)
N_CONTENT = 1100 if FULL else 50  # well-formed files with broken content, per pass
HANG_GUARD_S = 600  # a case still running after this is stuck, however busy the machine


def _case_settings(n: int):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    report_multiple_bugs=False, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large])


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A tiny session (12 frames, 120 px), and the same after inject, detect and track."""
    d = tmp_path_factory.mktemp("fuzzbase")
    raw, inj, fdd, trk = (d / f"{n}.mcap" for n in ("raw", "inj", "fdd", "trk"))
    record_sim(SimConfig(seconds=12 / 30, width=120, height=120, seed=1), raw)
    inject.run(raw, inj, InjectConfig(kind="occlusion", start_frame=4, end_frame=8))
    detect.run(inj, fdd, DEFAULT)
    track.run(fdd, trk, TrackConfig())
    return {"raw": raw.read_bytes(), "trk": trk.read_bytes()}


PASSES = {
    "info": lambda src, out: info(src),
    "detect": lambda src, out: detect.run(src, out, DEFAULT),
    "track": lambda src, out: track.run(src, out, TrackConfig()),
    "repair": lambda src, out: repair.run(src, out, RepairConfig(methods=("linear", "spline"))),
}
INPUT = {"info": "raw", "detect": "raw", "track": "raw", "repair": "trk"}


class _Hang(Exception):
    pass


def _alarm(*_):
    raise _Hang()


def run_case(name: str, data: bytes, folder: Path) -> bool:
    """One case: write `data`, run the pass, check the outcome; True if the pass succeeded."""
    for p in folder.iterdir():
        p.unlink()
    src, out = folder / "in.mcap", folder / "out.mcap"
    src.write_bytes(data)
    before = hashlib.sha256(data).digest()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(HANG_GUARD_S)
    try:
        PASSES[name](src, out)
        ok = True
    except DetError as e:
        msg = str(e)
        assert "\n" not in msg and msg.strip(), msg
        assert "in.mcap" in msg or "out.mcap" in msg or "`" in msg, f"the error names neither the file nor the option: {msg}"
        ok = False
    except _Hang:
        pytest.fail(f"{name} is stuck: still running after the {HANG_GUARD_S} s guard")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert hashlib.sha256(src.read_bytes()).digest() == before, "the input was modified"
    left = sorted(p.name for p in folder.iterdir() if p.name not in ("in.mcap", "out.mcap"))
    assert not left, f"temporary files left: {left}"
    if name == "info":
        return ok
    if ok:
        with LogReader(out):  # whole: summary written
            pass
    else:
        assert not out.exists(), "a partial output was left after an error"
    return ok


# --- byte-level damage ---------------------------------------------------------------------
@st.composite
def damaged(draw, data: bytes):
    if draw(st.booleans()):  # truncated anywhere
        return data[: draw(st.integers(0, len(data) - 1))]
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 8))):  # flipped bytes anywhere
        i = draw(st.integers(0, len(b) - 1))
        b[i] ^= draw(st.integers(1, 255))
    return bytes(b)


@pytest.mark.parametrize("name", list(PASSES))
def test_damaged_bytes(name, base, tmp_path):
    data = base[INPUT[name]]
    outcomes = []

    @_case_settings(N_BYTES)
    @given(st.data())
    def case(d):
        outcomes.append(run_case(name, d.draw(damaged(data)), tmp_path))

    case()
    assert len(outcomes) == N_BYTES  # every case ran
    assert set(outcomes) == {True, False}  # some damage is survived and some refused: the cases reach the pass


# --- well-formed MCAP, broken content ------------------------------------------------------
TIMES = st.one_of(st.integers(0, 2**64 - 1), st.sampled_from([0, 1, 2**63 - 1, 2**64 - 1]))
ANGLES = st.one_of(st.floats(-1e3, 1e3), st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308]))


@st.composite
def broken_content(draw, frames: list[bytes], repair_inputs: bool = False):
    """(mcap bytes): a log written by the official writer whose channels and payloads are wrong.
    repair_inputs: with /fdd/intervals and /angle/camera too (intervals out of range, reversed
    or empty, angles non-finite or missing), so that repair gets past its input check; one case
    in four then has sound frames and angles (one camera channel, every JPEG whole, times
    increasing, the tracked angles finite), so that its broken intervals and missing angles
    reach the repair itself."""
    import io

    f = io.BytesIO()
    w = Writer(f, chunk_size=draw(st.sampled_from([1024, 1 << 20])))
    w.start(profile="", library="fuzz")

    def channel(topic, schema_name):
        spec = schema_spec(schema_name)
        sid = w.register_schema(spec.name, spec.encoding, spec.data)
        return w.register_channel(topic, spec.message_encoding, sid)

    sound = repair_inputs and draw(st.sampled_from([True, False, False, False]))
    img_topic = topics.CAMERA_IMAGE if sound else draw(st.sampled_from([topics.CAMERA_IMAGE, topics.CAMERA_IMAGE, "/camera/other"]))
    img_schema = topics.SCHEMA_IMAGE if sound else draw(st.sampled_from([topics.SCHEMA_IMAGE, topics.SCHEMA_IMAGE, topics.SCHEMA_ANGLE]))
    cams = [channel(img_topic, img_schema) for _ in range(1 if sound else draw(st.integers(0, 2)))]  # none, one, or a duplicate
    imus = [channel(topics.IMU_ANGLE, topics.SCHEMA_ANGLE if sound else draw(st.sampled_from([topics.SCHEMA_ANGLE, topics.SCHEMA_ANGLE, topics.SCHEMA_IMAGE])))
            for _ in range(draw(st.integers(0, 1 if sound else 2)))]
    angles = [channel(topics.ANGLE_CAMERA, topics.SCHEMA_ANGLE)] if repair_inputs else []
    intervals = [channel(topics.FDD_INTERVALS, topics.SCHEMA_INTERVAL)] if repair_inputs else []
    n = draw(st.integers(len(frames) // 2 if sound else 0, len(frames)))
    order = "increasing" if sound else draw(st.sampled_from(["increasing", "repeated", "backwards", "random"]))
    t0 = draw(st.integers(0, 2**60)) if sound else draw(TIMES)
    for i in range(n):
        t = {"increasing": t0 + i * 33_333_333, "repeated": t0, "backwards": t0 - i * 33_333_333}.get(order) if order != "random" else draw(TIMES)
        t = int(t) % 2**64
        kind = "good" if sound else draw(st.sampled_from(["good", "good", "garbage", "empty", "truncated", "not-protobuf"]))
        if kind == "good":
            msg = frames[i]
        elif kind == "not-protobuf":
            msg = draw(st.binary(max_size=48))
        else:  # a CompressedImage whose JPEG does not decode
            jpeg = {"garbage": draw(st.binary(min_size=1, max_size=64)), "empty": b"", "truncated": _jpeg(frames[i])[:40]}[kind]
            msg = messages.image_message(t % 2**62, jpeg)
        for c in cams:
            w.add_message(c, log_time=t, publish_time=t, data=msg, sequence=i)
        for c in imus:
            for k in range(draw(st.integers(0, 3))):  # gaps: 0 samples for some frames
                body = messages.Angle(t, draw(ANGLES)).encode() if draw(st.booleans()) else draw(st.binary(max_size=24))
                w.add_message(c, log_time=(t + k) % 2**64, publish_time=t, data=body)
        for c in angles:
            if draw(st.integers(0, 4)):  # a frame without a tracked angle now and then
                if sound:  # finite angles: the intervals are what is broken
                    body = messages.Angle(t, draw(st.floats(-1e3, 1e3)), frame=i).encode()
                else:
                    body = messages.Angle(t, draw(ANGLES), frame=i).encode() if draw(st.integers(0, 20)) else draw(st.binary(max_size=24))
                w.add_message(c, log_time=t, publish_time=t, data=body)
    for c in intervals:
        for _ in range(draw(st.integers(0, 3))):
            s, e = draw(st.integers(-3, n + 3)), draw(st.integers(-3, n + 3))
            body = messages.Interval(s, e, t0 % 2**63, t0 % 2**63, "fuzz").encode() if draw(st.integers(0, 5)) else draw(st.binary(max_size=24))
            w.add_message(c, log_time=t0 % 2**64, publish_time=t0 % 2**64, data=body)
    w.finish()
    return f.getvalue()


def _jpeg(image_message: bytes) -> bytes:
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    return CompressedImage.FromString(image_message).data


@pytest.fixture(scope="module")
def frames(base, tmp_path_factory):
    """The base session's image messages (serialized foxglove.CompressedImage), for reuse."""
    p = tmp_path_factory.mktemp("frames") / "raw.mcap"
    p.write_bytes(base["raw"])
    with LogReader(p) as r:
        return [m.data for _, _, m in r.messages([topics.CAMERA_IMAGE], log_time_order=True)]


@pytest.mark.parametrize("name", list(PASSES))
def test_broken_content(name, frames, tmp_path):
    outcomes = []

    @_case_settings(N_CONTENT)
    @given(st.data())
    def case(d):
        outcomes.append(run_case(name, d.draw(broken_content(frames, repair_inputs=name == "repair")), tmp_path))

    case()
    assert len(outcomes) == N_CONTENT  # every case ran
    # every pass gets through some of the broken logs (not only refuses them at the door); info
    # describes anything well-formed, the others refuse some
    assert True in outcomes
    assert name == "info" or False in outcomes


def test_the_good_frames_decode_so_the_passes_are_reached(frames):
    assert len(frames) == 12 and all(messages.decode_image(f) is not None for f in frames)
    assert messages.decode_image(messages.image_message(0, _jpeg(frames[0])[:40])) is None


@pytest.mark.parametrize("cmd", [["info"], ["detect"], ["track"], ["repair", "--method", "spline"]])
def test_the_cli_gives_one_line_and_status_1(cmd, base, tmp_path):
    """The same damage through `det`: an error is one line on stderr, exit status 1, no traceback
    (CliRunner re-raises anything that is not handled)."""
    from click.testing import CliRunner

    from dettools.cli import main

    data = base["trk" if cmd[0] == "repair" else "raw"]

    @_case_settings(40)
    @given(st.data())
    def case(d):
        src, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
        out.unlink(missing_ok=True)
        src.write_bytes(d.draw(damaged(data)))
        args = [cmd[0], str(src), *cmd[1:]] + ([] if cmd[0] == "info" else ["-o", str(out)])
        res = CliRunner().invoke(main, args, catch_exceptions=False)
        assert res.exit_code in (0, 1)
        if res.exit_code == 1:
            lines = res.stderr.strip().splitlines()  # a progress bar may come first, then the one error line
            assert lines[-1].startswith("error: ") and sum(x.startswith("error: ") for x in lines) == 1 and "Traceback" not in res.output

    case()
