"""LogReader: opens an MCAP log, checks it is whole, and gives the records and our decoded types.

Every failure of the underlying reader becomes a LogError naming the file and the problem.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from zstandard import ZstdError

from dettools import topics
from dettools.errors import LogError
from dettools.log import messages

MAGIC = b"\x89MCAP0\r\n"
DEFAULT_FPS = 30.0  # a log of a single frame has no rate of its own: the paper's 30 FPS
DEFAULT_PERIOD_NS = 33_333_333
DEFAULT_JPEG_QUALITY = 90
SPAN_GAP = 32  # frame_data reads frames fewer than this apart as one span (a 1 MB chunk holds 3-30 frames)
# What a damaged file can make mcap-python raise besides McapError (struct unpacking, bad zstd
# frames, bad UTF-8 in strings, absurd lengths).
_READ_ERRORS = (McapError, OSError, struct.error, ValueError, KeyError, EOFError, OverflowError, MemoryError, UnicodeDecodeError, IndexError,
                ZstdError, RuntimeError)  # RuntimeError: lz4's frame errors


class LogReader:
    """Read one log. A context manager; the file stays open until `close()`."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise LogError(self.path, "no such file" if not self.path.exists() else "not a file")
        self._file = open(self.path, "rb")
        self._times: dict[str, np.ndarray | LogError] = {}  # frame_times (or why not), by topic
        self._angles: dict[str, tuple[np.ndarray, ...] | LogError] = {}  # angles (or why not), by topic
        self._samples: dict[tuple, list[np.ndarray]] = {}  # sample_frames, by its arguments
        try:
            if self._file.read(8) != MAGIC:
                raise LogError(self.path, "not an MCAP file (bad magic)")
            self._file.seek(0)
            self._reader = make_reader(self._file, validate_crcs=True)
            try:
                self.summary = self._reader.get_summary()
            except _READ_ERRORS as e:
                raise LogError(self.path, f"truncated or damaged MCAP ({type(e).__name__})") from None
            if self.summary is None or self.summary.statistics is None:
                raise LogError(self.path, "MCAP has no summary (truncated, or its writer never finished)")
        except BaseException:
            self._file.close()
            raise

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "LogReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- summary --------------------------------------------------------------------------
    @property
    def header(self):
        try:
            return self._reader.get_header()
        except _READ_ERRORS as e:
            raise LogError(self.path, f"damaged MCAP header ({type(e).__name__})") from None

    def channels(self) -> dict[str, Channel]:
        """Channels by topic (the first channel of a topic, if several share it)."""
        out: dict[str, Channel] = {}
        for ch in sorted(self.summary.channels.values(), key=lambda c: c.id):
            out.setdefault(ch.topic, ch)
        return out

    def schema_name(self, channel: Channel) -> str:
        s = self.summary.schemas.get(channel.schema_id)
        return s.name if s else ""

    def count(self, topic: str) -> int:
        counts = self.summary.statistics.channel_message_counts
        return sum(counts.get(c.id, 0) for c in self.summary.channels.values() if c.topic == topic)

    @property
    def start_ns(self) -> int:
        return self.summary.statistics.message_start_time

    @property
    def end_ns(self) -> int:
        return self.summary.statistics.message_end_time

    def require(self, topic: str, schema_name: str) -> Channel:
        """The channel of `topic`, checked to carry `schema_name`, or a LogError saying why not."""
        ch = self.channels().get(topic)
        if ch is None:
            have = ", ".join(sorted(self.channels())) or "none"
            raise LogError(self.path, f"no {topic} channel (channels: {have})")
        if self.schema_name(ch) != schema_name:
            raise LogError(self.path, f"{topic} has schema {self.schema_name(ch)!r}, expected {schema_name!r}")
        if self.count(topic) == 0:
            raise LogError(self.path, f"{topic} has no messages")
        return ch

    # --- records --------------------------------------------------------------------------
    def messages(self, topics_: list[str] | None = None, log_time_order: bool = False, reverse: bool = False,
                 start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """(schema, channel, message) records; file order by default (fastest, and the order
        a copy should keep); reverse: latest first (log-time order only). start_ns, end_ns:
        only the messages with start_ns <= log time < end_ns, reading only the chunks whose
        time range meets that span (the chunk index's)."""
        try:
            yield from self._reader.iter_messages(topics=topics_, starting_at=start_ns, ending_before=end_ns,
                                                  log_time_order=log_time_order or reverse, reverse=reverse)
        except _READ_ERRORS as e:
            raise LogError(self.path, f"damaged MCAP while reading messages ({type(e).__name__}: {str(e)[:80]})") from None

    def attachments(self):
        try:
            return list(self._reader.iter_attachments())
        except _READ_ERRORS as e:
            raise LogError(self.path, f"damaged attachment ({type(e).__name__})") from None

    def metadata(self) -> list[tuple[str, dict]]:
        try:
            return [(m.name, dict(m.metadata)) for m in self._reader.iter_metadata()]
        except _READ_ERRORS as e:
            raise LogError(self.path, f"damaged metadata ({type(e).__name__})") from None

    def session(self) -> dict:
        """The session description record written by record/import ({} if absent); the last
        one, when a recorder wrote what it knew at the start and the whole at the end."""
        found = [data for name, data in self.metadata() if name == topics.META_SESSION]
        return found[-1] if found else {}

    def channel_parameters(self, topic: str) -> dict:
        """The parameters of the pass that made `topic`'s channel (its provenance), {} where the
        topic is absent or they are not a JSON object."""
        ch = self.channels().get(topic)
        try:
            params = json.loads(ch.metadata.get(topics.PROV_PARAMETERS, "{}")) if ch is not None else {}
        except ValueError:
            return {}
        return params if isinstance(params, dict) else {}

    def passes(self) -> list[dict]:
        out = []
        for name, data in self.metadata():
            if name == topics.META_PASS:
                d = dict(data)
                if topics.PROV_PARAMETERS in d:
                    try:
                        d[topics.PROV_PARAMETERS] = json.loads(d[topics.PROV_PARAMETERS])
                    except ValueError:
                        pass
                out.append(d)
        return out

    def attachment(self, name: str) -> bytes | None:
        for att in self.attachments():
            if att.name == name:
                return att.data
        return None

    # --- decoded views ----------------------------------------------------------------------
    def frame_times(self, topic: str = topics.CAMERA_IMAGE) -> np.ndarray:
        """log_time (ns, int64) of every frame of `topic`, in frame order (read once per reader:
        a pass asks several times; by read_through, so the angles come with them). From the
        messages, not the chunks' message indexes, which would be faster but carry no CRC: a
        damaged index would give wrong times silently."""
        if topic not in self._times:
            self.require(topic, topics.SCHEMA_IMAGE)
            for _ in self.read_through([topic]):  # the angles with them: the same chunks
                pass
        got = self._times[topic]
        if isinstance(got, LogError):
            raise got
        return got.copy()

    @staticmethod
    def frame_period_ns(times: np.ndarray) -> int:
        """The frame period of frame times `times` (their median step); one frame: 1/30 s."""
        return int(np.median(np.diff(times))) if len(times) > 1 else DEFAULT_PERIOD_NS

    @staticmethod
    def frame_rate(times: np.ndarray) -> float:
        """Frames per second over frame times `times` (n - 1 steps over the span); one frame: 30."""
        return (len(times) - 1) / ((times[-1] - times[0]) / 1e9) if len(times) > 1 else DEFAULT_FPS

    def jpeg_quality(self) -> int:
        """The JPEG quality the session was recorded at (90 where the session does not say): the
        quality a pass re-encodes frames at, so a repaired frame looks like its neighbours."""
        return int(self.session().get("jpeg_quality", DEFAULT_JPEG_QUALITY) or DEFAULT_JPEG_QUALITY)

    def _ns(self, times: list[int], topic: str) -> np.ndarray:
        """Log times as int64 ns; a time past 2**63 ns (the year 2262) is a damaged stamp."""
        if times and max(times) >= 2**63:
            raise LogError(self.path, f"{topic} has a log time of {max(times)} ns, past the year 2262: a damaged timestamp")
        return np.array(times, np.int64)

    def frame_messages(self, topic: str = topics.CAMERA_IMAGE, reverse: bool = False,
                       start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple[int, Message]]:
        """(frame index, message) in log-time order (or reversed), not decoded. A pass over all
        of them forwards also gives frame_times, which then reads nothing. start_ns, end_ns:
        only the frames with start_ns <= log time < end_ns (messages()), numbered from 0 (a
        span of the log: dettools.log.spans)."""
        self.require(topic, topics.SCHEMA_IMAGE)
        n = self.count(topic)
        whole = start_ns is None and end_ns is None
        times = [] if whole and not reverse and topic not in self._times else None
        for j, (_, _, m) in enumerate(self.messages([topic], log_time_order=True, reverse=reverse, start_ns=start_ns, end_ns=end_ns)):
            if times is not None:
                times.append(m.log_time)
            yield (n - 1 - j if reverse and whole else j), m
        if times is not None:
            self._times[topic] = self._ns(times, topic)

    def frames(self, topic: str = topics.CAMERA_IMAGE, reverse: bool = False, scale: int = 1,
               start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple[int, Message, np.ndarray]]:
        """(frame index, message, BGR image (H, W, 3) uint8) in log-time order (or reversed);
        at 1/scale of the frame's side with a scale (messages.decode_image); start_ns, end_ns as
        in frame_messages."""
        for i, m in self.frame_messages(topic, reverse, start_ns, end_ns):
            img = messages.decode_image(m.data, scale)
            if img is None:
                raise LogError(self.path, f"{topic} frame {i} does not decode as a JPEG/PNG image")
            yield i, m, img

    def frame_data(self, want, topic: str = topics.CAMERA_IMAGE) -> dict[int, bytes]:
        """{frame index: its message's bytes (the JPEG or PNG)} of the frames `want` (indexes
        outside the frames are left out), reading only the chunks that hold them: each run of
        frames (fewer than SPAN_GAP apart) is the time span of its frames (frame_times), so a pass that wants
        the frames round a few intervals reads those, not the whole video. Where two frames
        share a log time, a span would not tell them apart: the whole topic is read instead."""
        want = {int(i) for i in want}
        if not want:
            return {}
        times = self.frame_times(topic)
        want = sorted(i for i in want if 0 <= i < len(times))
        keep = set(want)
        if len(times) > 1 and not (np.diff(times) > 0).all():
            return {i: m.data for i, m in self.frame_messages(topic) if i in keep}
        out: dict[int, bytes] = {}
        # one span for frames fewer than SPAN_GAP apart: their chunks would be read once for each
        spans = np.split(np.array(want, int), np.flatnonzero(np.diff(want) >= SPAN_GAP) + 1) if want else []
        for span in spans:
            a, b = int(span[0]), int(span[-1])
            for _, _, m in self.messages([topic], log_time_order=True, start_ns=int(times[a]), end_ns=int(times[b]) + 1):
                if (i := int(np.searchsorted(times, m.log_time))) in keep:
                    out[i] = m.data
        if len(out) != len(want):
            raise LogError(self.path, f"{topic}: {len(want)} frames asked for, {len(out)} found in their time spans (a damaged chunk index?)")
        return out

    def sample_frames(self, topic: str = topics.CAMERA_IMAGE, count: int = 15, span: int = 900, scale: int = 1) -> list[np.ndarray]:
        """`count` frames spread over the first `span` frames, decoding only those (at 1/scale
        of their side with a scale). Read once per reader (a pass asks twice); copies."""
        key = (topic, count, span, scale)
        if key not in self._samples:
            self._samples[key] = self._sample_frames(topic, count, span, scale)
        return [img.copy() for img in self._samples[key]]

    def _sample_frames(self, topic: str, count: int, span: int, scale: int) -> list[np.ndarray]:
        n = self.count(topic)
        if n == 0:
            return []
        pick = set(np.linspace(0, min(n, span) - 1, min(count, n)).astype(int).tolist())
        out = []
        for i, (_, _, m) in enumerate(self.messages([topic], log_time_order=True)):
            if i in pick:
                img = messages.decode_image(m.data, scale)
                if img is None:
                    raise LogError(self.path, f"{topic} frame {i} does not decode as an image")
                out.append(img)
            if i >= max(pick):
                break
        return out

    def angles(self, topic: str, bands: bool = False) -> tuple[np.ndarray, ...]:
        """(t_ns int64, angle_deg float64) of an angle topic, in log-time order; with `bands`,
        also (low_deg, high_deg), NaN where a message has no band. Read once per reader (a pass
        asks several times), with every other angle topic in the same pass (_read_angles); copies."""
        self.require(topic, topics.SCHEMA_ANGLE)
        if topic not in self._angles:
            self._read_angles()
        got = self._angles[topic]
        if isinstance(got, LogError):  # a damaged message fails only the pass that reads its topic
            raise got
        got = tuple(x.copy() for x in got)
        return got if bands else got[:2]

    def _read_angles(self) -> None:
        """Every angle channel not read yet, in one pass over the log: they share chunks with the
        frames, which a read decompresses and parses whole, and a pass reads two or more (the
        IMU's, the tracked one, the methods')."""
        for _ in self.read_through([]):
            pass

    def read_through(self, topics_: list[str]) -> Iterator[tuple[Schema | None, Channel, Message]]:
        """messages(topics_, log_time_order=True), gathering on the way what angles() and
        frame_times() give: every angle channel not read yet, and the frame times of the image
        topics among topics_. A pass that reads the frames so reads the log once, not once for
        its frames and again for the angles (the IMU's are in every chunk). Kept only from a
        read that runs to its end."""
        chans = self.channels()
        want = [t for t, ch in chans.items() if self.schema_name(ch) == topics.SCHEMA_ANGLE and t not in self._angles and t not in topics_]
        rows: dict[str, list] = {t: [] for t in want}  # topic -> [(t_ns, angle, low, high)] or a LogError
        frame_times: dict[str, list[int]] = {t: [] for t in topics_ if t not in self._times and t in chans and self.schema_name(chans[t]) == topics.SCHEMA_IMAGE}
        for rec in self.messages(list(topics_) + want, log_time_order=True):
            _, ch, m = rec
            got = rows.get(ch.topic)
            if got is None:
                if ch.topic in frame_times:
                    frame_times[ch.topic].append(m.log_time)
                yield rec
            elif not isinstance(got, LogError):
                try:
                    ang = messages.decode_angle(m.data)
                except (ValueError, KeyError, TypeError):
                    rows[ch.topic] = LogError(self.path, f"{ch.topic} has a message that is not a dettools.Angle")
                    continue
                got.append((m.log_time, ang.angle_deg, np.nan if ang.low_deg is None else ang.low_deg, np.nan if ang.high_deg is None else ang.high_deg))
        for t, got in rows.items():
            try:
                if isinstance(got, LogError):
                    raise got
                cols = list(zip(*got)) or [[], [], [], []]
                self._angles[t] = (self._ns(list(cols[0]), t), *(np.array(c, np.float64) for c in cols[1:]))
            except LogError as e:  # a damaged message fails only the pass that reads its topic
                self._angles[t] = e
        for t, ts in frame_times.items():
            try:
                self._times[t] = self._ns(ts, t)
            except LogError as e:  # a damaged stamp: frame_times says so where it is asked
                self._times[t] = e

    def intervals(self, topic: str) -> list[messages.Interval]:
        """Intervals on `topic` ([] when the topic is absent)."""
        if topic not in self.channels():
            return []
        out = []
        for _, _, m in self.messages([topic], log_time_order=True):
            try:
                out.append(messages.decode_interval(m.data))
            except (ValueError, KeyError, TypeError):
                raise LogError(self.path, f"{topic} has a message that is not a dettools.Interval") from None
        return out
