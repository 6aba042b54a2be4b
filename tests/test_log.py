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
