"""The log I/O layer: atomic writes, refusals, copying records forward unchanged."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from dettools import topics
from dettools.errors import DetError, LogError, OutputError
from dettools.log import Angle, Interval, LogReader, LogWriter, decode_angle, decode_interval
from dettools.log.reader import MAGIC


def test_angle_and_interval_round_trip():
    a = Angle(1_767_225_600_123_456_789, -12.5, frame=7)
    assert decode_angle(a.encode()) == a
    iv = Interval(60, 90, 2_000_000_000, 3_000_000_000, "occlusion", {"seed": 1})
    assert decode_interval(iv.encode()) == iv
    assert json.loads(iv.encode())["timestamp"] == {"sec": 2, "nsec": 0}


def test_writer_is_atomic_and_leaves_nothing_on_error(tmp_path):
    out = tmp_path / "x.mcap"
    with pytest.raises(RuntimeError):
        with LogWriter(out) as w:
            w.write_angle(topics.IMU_ANGLE, Angle(1, 1.0))
            raise RuntimeError("boom")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_writer_refuses_overwrite_and_type_change(tmp_path):
    out = tmp_path / "x.mcap"
    with LogWriter(out) as w:
        w.write_angle(topics.IMU_ANGLE, Angle(1, 1.0))
        with pytest.raises(DetError, match="has type dettools.Angle"):
            w.write_interval(topics.IMU_ANGLE, Interval(0, 1, 1, 2, "x"))
        w.finish()
        w.finish()  # idempotent
    with pytest.raises(OutputError, match="already exists"):
        LogWriter(out)
    with LogWriter(out, force=True) as w:
        w.write_angle(topics.IMU_ANGLE, Angle(5, 2.0))
    with LogReader(out) as r:
        t, a = r.angles(topics.IMU_ANGLE)
        assert list(t) == [5] and list(a) == [2.0]


def test_writer_refuses_to_write_over_its_input(tmp_path, sim_log):
    with pytest.raises(OutputError, match="is the input"):
        LogWriter(sim_log, force=True, inputs=[sim_log])


def test_copy_keeps_every_record_including_foreign_channels(tmp_path):
    """A channel written by another tool (its own schema, publish_time, sequence, metadata),
    an attachment and a metadata record survive a copy unchanged."""
    src = tmp_path / "foreign.mcap"
    with open(src, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="other-tool")
        sid = w.register_schema("other.Thing", "jsonschema", b'{"type":"object"}')
        cid = w.register_channel("/other/thing", "json", sid, {"owner": "them"})
        raw = w.register_channel("/other/raw", "application/octet-stream", 0)
        for i in range(5):
            w.add_message(cid, log_time=100 + i, publish_time=50 + i, sequence=1000 + i, data=json.dumps({"i": i}).encode())
        w.add_message(raw, log_time=200, publish_time=200, data=b"\x00\x01")
        w.add_attachment(1, 2, "notes.txt", "text/plain", b"hello")
        w.add_metadata("their.meta", {"k": "v"})
        w.finish()
    out = tmp_path / "copy.mcap"
    with LogReader(src) as r, LogWriter(out) as w:
        for schema, channel, msg in r.messages():
            w.copy(schema, channel, msg)
        w.copy_attachments_and_metadata(r)
    with open(src, "rb") as a, open(out, "rb") as b:
        ra, rb = make_reader(a), make_reader(b)
        ma = [(c.topic, c.metadata, s.name if s else None, m.log_time, m.publish_time, m.sequence, m.data) for s, c, m in ra.iter_messages()]
        mb = [(c.topic, c.metadata, s.name if s else None, m.log_time, m.publish_time, m.sequence, m.data) for s, c, m in rb.iter_messages()]
        assert ma == mb
        assert [(x.name, x.data) for x in rb.iter_attachments()] == [("notes.txt", b"hello")]
        assert [(x.name, x.metadata) for x in rb.iter_metadata()] == [("their.meta", {"k": "v"})]


def test_reader_errors_name_the_file(tmp_path, sim_log):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello world, not an mcap")
    with pytest.raises(LogError, match=r"bad.mcap: not an MCAP file"):
        LogReader(bad)
    trunc = tmp_path / "trunc.mcap"
    trunc.write_bytes(sim_log.read_bytes()[: sim_log.stat().st_size // 2])
    with pytest.raises(LogError, match=r"trunc.mcap: .*(truncated|summary)"):
        LogReader(trunc)
    magic_only = tmp_path / "magic.mcap"
    magic_only.write_bytes(MAGIC)
    with pytest.raises(LogError, match="magic.mcap"):
        LogReader(magic_only)
    with pytest.raises(LogError, match="no such file"):
        LogReader(tmp_path / "missing.mcap")
    with LogReader(sim_log) as r:
        with pytest.raises(LogError, match=r"no /fdd/score channel \(channels: /camera/image, /imu/angle\)"):
            r.require(topics.FDD_SCORE, topics.SCHEMA_ANGLE)


def test_ahead_keeps_the_order_raises_where_the_iterator_did_and_stops_with_its_caller():
    import threading

    from dettools.log.ahead import ahead

    assert list(ahead(iter(range(100)), depth=3)) == list(range(100))

    def failing():
        yield 1
        yield 2
        raise ValueError("frame 2 is damaged")

    got = []
    with pytest.raises(ValueError, match="frame 2 is damaged"):
        for x in ahead(failing()):
            got.append(x)
    assert got == [1, 2]  # every item before the failure, then the failure itself
    made = []

    def endless():
        k = 0
        while True:
            made.append(k)
            yield k
            k += 1

    it = ahead(endless(), depth=2)
    assert [next(it) for _ in range(5)] == [0, 1, 2, 3, 4]
    it.close()  # the caller stops: the thread stops too, a few items on at most
    assert not any(t.name == "dettools-ahead" for t in threading.enumerate()) and len(made) <= 5 + 2 + 2


def test_angle_topics_are_read_in_one_pass_and_a_damaged_one_fails_alone(tmp_path, monkeypatch):
    """LogReader.angles reads every angle topic in the pass that reads the first; a message
    that is not a dettools.Angle fails its own topic only, with its name."""
    out = tmp_path / "a.mcap"
    with LogWriter(out) as w:
        for i in range(5):
            w.write_angle(topics.IMU_ANGLE, Angle(10 * i, float(i)))
            w.write_angle(topics.ANGLE_CAMERA, Angle(10 * i + 1, 2.0 * i))
            w.write("/angle/bad", topics.SCHEMA_ANGLE, b"{not json" if i == 3 else json.dumps({"angle_deg": 1.0}).encode(), 10 * i + 2)
    with LogReader(out) as r:
        passes, real = [], r.messages
        monkeypatch.setattr(r, "messages", lambda *a, **k: passes.append(a) or real(*a, **k))
        t, a = r.angles(topics.IMU_ANGLE)
        t2, a2 = r.angles(topics.ANGLE_CAMERA)
        assert list(t) == [0, 10, 20, 30, 40] and list(a2) == [0.0, 2.0, 4.0, 6.0, 8.0] and list(t2) == [1, 11, 21, 31, 41]
        with pytest.raises(LogError, match="/angle/bad has a message that is not a dettools.Angle"):
            r.angles("/angle/bad")
        assert len(passes) == 1


def test_a_read_through_the_frames_gathers_the_angles_and_frame_times_only_when_whole(tmp_path, monkeypatch):
    """LogReader.read_through gives the frames, and the angles and frame times come with them:
    after a whole read neither angles() nor frame_times() reads the log again, and they equal
    a fresh reader's; a read stopped early keeps nothing (a later ask reads them itself)."""
    from dettools.log import messages

    out = tmp_path / "f.mcap"
    with LogWriter(out) as w:
        for i in range(6):
            w.write_image(topics.CAMERA_IMAGE, 100 * i, messages.image_message(100 * i, b"\xff\xd8 not a real jpeg"), frame=i)
            w.write_angle(topics.IMU_ANGLE, Angle(100 * i + 5, 3.0 * i))
    with LogReader(out) as fresh:
        times, (_, ai) = fresh.frame_times(), fresh.angles(topics.IMU_ANGLE)
    assert list(times) == [0, 100, 200, 300, 400, 500] and list(ai) == [0.0, 3.0, 6.0, 9.0, 12.0, 15.0]
    with LogReader(out) as r:
        got = [m.log_time for _, ch, m in r.read_through([topics.CAMERA_IMAGE])]
        assert got == list(times)  # the frames only
        monkeypatch.setattr(r, "messages", lambda *a, **k: pytest.fail("read the log again"))
        assert list(r.frame_times()) == list(times) and list(r.angles(topics.IMU_ANGLE)[1]) == list(ai)
    with LogReader(out) as r:
        for _ in r.read_through([topics.CAMERA_IMAGE]):
            break
        assert topics.CAMERA_IMAGE not in r._times and topics.IMU_ANGLE not in r._angles
        assert list(r.frame_times()) == list(times) and list(r.angles(topics.IMU_ANGLE)[1]) == list(ai)


def test_ahead_map_keeps_the_order_and_raises_at_its_item():
    """ahead_map gives fn of every item in the items' order on several threads, and raises the
    exception fn raised where it raised it."""
    import time

    from dettools.log.ahead import ahead_map

    def slow(x):
        time.sleep(0.002 * (x % 3))  # later items finish first
        if x == 7:
            raise ValueError("seven")
        return x * x

    assert list(ahead_map(slow, range(7), workers=3, depth=4)) == [x * x for x in range(7)]
    assert list(ahead_map(slow, range(5), workers=1)) == [x * x for x in range(5)]
    got = []
    with pytest.raises(ValueError, match="seven"):
        for y in ahead_map(slow, range(20), workers=2, depth=3):
            got.append(y)
    assert got == [x * x for x in range(7)]


def _frames_log(path, n: int, size: int = 60_000, seed: int = 0, twice: bool = False):
    """A log of n incompressible 'frames' (random bytes, size each) at 10 ms steps; twice: each
    also on a second topic, as a repaired channel carries the original frame."""
    import numpy as np

    rng = np.random.default_rng(seed)
    data = [rng.integers(0, 256, size, dtype=np.uint8).tobytes() for _ in range(n)]
    with LogWriter(path) as w:
        for i, d in enumerate(data):
            w.write_image(topics.CAMERA_IMAGE, 10_000_000 * (i + 1), d, i)
            if twice:
                w.write_image("/camera/repaired/x", 10_000_000 * (i + 1), d, i)
    return data


def test_frame_data_reads_only_the_chunks_of_the_frames_it_is_asked_for(tmp_path, monkeypatch):
    """frame_data gives the bytes of the frames asked for (none past the end), and reads those
    frames' chunks only: far less of the file than a pass over the topic."""
    out = tmp_path / "f.mcap"
    data = _frames_log(out, 120)  # about 7 MB, 1 MB chunks
    with LogReader(out) as r:
        r.frame_times()  # the read every pass makes first (cached)
        read, real = [0], r._file.read
        monkeypatch.setattr(r._file, "read", lambda *a: (lambda b: read.__setitem__(0, read[0] + len(b)) or b)(real(*a)))
        got = r.frame_data([3, 4, 5, 60, 119, 500, -1])
        assert r.frame_data([]) == {}
        assert got == {i: data[i] for i in (3, 4, 5, 60, 119)}
        assert read[0] < 0.4 * out.stat().st_size, read[0]


def test_frame_data_with_repeated_times_reads_the_topic_in_frame_order(tmp_path):
    """Two frames at one log time are told apart by their order, as a pass over the topic does."""
    out = tmp_path / "d.mcap"
    with LogWriter(out) as w:
        for i, t in enumerate([10, 20, 20, 30]):
            w.write_image(topics.CAMERA_IMAGE, t, bytes([i]) * 10, i)
    with LogReader(out) as r:
        assert r.frame_data([1, 2, 3]) == {1: b"\x01" * 10, 2: b"\x02" * 10, 3: b"\x03" * 10}


def test_chunks_still_find_a_frame_stored_twice(tmp_path):
    """The chunks' fast zstd level (writer.ZSTD_LEVEL) still finds a frame written on two
    channels in one chunk: the log is about half the size of its frames' bytes."""
    import mcap.writer

    from dettools.log import writer

    assert mcap.writer.zstandard is writer._ChunkZstd  # what mcap's Writer compresses with
    out = tmp_path / "t.mcap"
    data = _frames_log(out, 40, size=30_000, twice=True)
    assert out.stat().st_size < 0.6 * 2 * sum(map(len, data))


def test_scratch_logs_are_not_fsynced(tmp_path, monkeypatch):
    """A LogWriter onto a path of `scratch` writes and renames its log without fsync; any other
    fsyncs the file and its folder."""
    import os

    from dettools.log import writer

    synced = []
    monkeypatch.setattr(writer.os, "fsync", lambda fd: synced.append(fd))
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with writer.scratch(a):
        for p in (a, b):
            with LogWriter(p) as w:
                w.write_angle(topics.IMU_ANGLE, Angle(1, 1.0))
            assert len(synced) == (0 if p == a else 2)
    assert a.exists() and b.exists() and os.path.getsize(a) == os.path.getsize(b)
    with LogWriter(tmp_path / "c.mcap", force=True) as w:  # outside the block: fsynced again
        w.write_angle(topics.IMU_ANGLE, Angle(1, 1.0))
    assert len(synced) == 4


def test_two_plans_share_one_copy_each_with_its_provenance_and_pass_record(tmp_path):
    """Pass.write: every input message copied once, each plan's messages beside every frame,
    each plan's topics made with its own parameters, and a pass record for each, in order."""
    from dettools.log.passes import Pass, Plan

    src, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    _frames_log(src, 5, size=1000)
    plans = [Plan({"step": k}, [f"/angle/p{k}"], lambda w, i, msg, k=k: w.write_angle(f"/angle/p{k}", Angle(msg.log_time, float(10 * k + i), frame=i)))
             for k in (1, 2)]
    with Pass(src, out, "det test", adds=[p.topics[0] for p in plans]) as p:
        p.write(plans)
    with LogReader(out) as r:
        assert r.count(topics.CAMERA_IMAGE) == 5
        for k in (1, 2):
            assert list(r.angles(f"/angle/p{k}")[1]) == [10.0 * k + i for i in range(5)]
            assert json.loads(r.channels()[f"/angle/p{k}"].metadata[topics.PROV_PARAMETERS]) == {"step": k}
        assert [d[topics.PROV_PARAMETERS] for d in r.passes() if d[topics.PROV_TOOL] == "det test"] == [{"step": 1}, {"step": 2}]


def test_decode_gray_is_the_jpegs_luma_close_to_the_colour_decodes_conversion():
    """messages.decode_gray gives the JPEG's own grey (its Y plane), the frame's size, within a
    few grey levels of the colour decode converted; None for a payload that is not an image."""
    import cv2
    import numpy as np

    from dettools.log import messages

    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 256, (96, 128, 3), dtype=np.uint8), (7, 7), 2)
    cv2.rectangle(img, (30, 20), (70, 60), (20, 200, 90), -1)
    data = messages.encode_image(0, img, 90)
    gray = messages.decode_gray(data)
    conv = cv2.cvtColor(messages.decode_image(data), cv2.COLOR_BGR2GRAY)
    assert gray.shape == (96, 128) and gray.dtype == np.uint8
    assert np.abs(gray.astype(int) - conv).max() <= 3
    assert messages.decode_gray(b"not a message") is None and messages.decode_gray(messages.image_message(0, b"")) is None


def test_mcaps_crcs_are_zlib_ngs_and_the_same_as_zlibs(tmp_path):
    """dettools.log.crc hands mcap-python's modules zlib-ng for their CRC-32: a log written here has
    chunk CRCs that the standard library's zlib computes too (any MCAP reader checks the same)."""
    import zlib

    import mcap.writer
    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from dettools.log import crc

    assert mcap.writer.zlib is crc.zlib_ng and crc.crc32(b"dettools") == zlib.crc32(b"dettools")
    path = tmp_path / "a.mcap"
    with LogWriter(path) as w:
        for i in range(50):
            w.write_angle("/a", Angle(i * 1_000_000, float(i), frame=i))
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, skip_magic=False, emit_chunks=True, validate_crcs=False).records if isinstance(r, Chunk)]
    assert chunks and all(zlib.crc32(zstandard.decompress(c.data, c.uncompressed_size)) == c.uncompressed_crc != 0 for c in chunks)
    with LogReader(path) as r:  # and our reader, which checks every chunk, reads it
        assert len(list(r.messages(["/a"]))) == 50


def test_a_files_hash_is_read_once_while_it_is_unchanged(tmp_path, monkeypatch):
    """writer.file_sha256: the same unchanged file is hashed once a process (det process's steps
    each name the input log); a changed file is hashed again."""
    import hashlib
    import os

    from dettools.log import writer

    f = tmp_path / "a.bin"
    f.write_bytes(b"x" * 5000)
    made = []
    real = hashlib.sha256
    monkeypatch.setattr(writer.hashlib, "sha256", lambda *a: made.append(1) or real(*a))
    assert writer.file_sha256(f) == writer.file_sha256(str(f)) == real(b"x" * 5000).hexdigest() and len(made) == 1
    f.write_bytes(b"y" * 5000)
    os.utime(f, ns=(1, 2))
    assert writer.file_sha256(f) == real(b"y" * 5000).hexdigest() and len(made) == 2
