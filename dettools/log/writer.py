"""LogWriter: writes a new MCAP log atomically, registering schemas and channels on first write.

A pass never modifies its input: it opens a LogWriter on a new path, copies every record of the
input through it (`copy`, `copy_attachments_and_metadata`), and adds its own channels. The file
is written under a temporary name beside the target and renamed into place by `finish()`; an
exception inside `with LogWriter(...)` removes the temporary file, so no partial output is left.

Importing this module sets the zstd level mcap's Writer compresses chunks at (ZSTD_LEVEL, by
replacing the `zstandard` its module calls), for every mcap Writer in the process.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import mcap.writer
import zstandard
from mcap.records import Channel, Message, Schema
from mcap.writer import CompressionType, Writer

from dettools import __version__, topics
from dettools.errors import DetError, OutputError
from dettools.log import messages

_SERIAL = itertools.count()  # temporary names stay unique within a process
CHUNK_SIZE = 1 << 20  # bytes of messages per chunk (a chunk is the unit of compression and of a crash's loss)
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
# zstd's level for a chunk. Nearly all of a log is JPEG bytes, which no level compresses; what zstd
# does find there is a frame stored twice in one chunk (a repaired channel outside its intervals,
# an injected log's /truth copy), and its fastest levels find that as well as level 3 does, at a
# fraction of the time (docs/log-format.md, "Chunks").
ZSTD_LEVEL = -1


class _ChunkZstd:
    """What mcap's Writer calls to compress a chunk (its module's `zstandard.compress`, which it
    calls at zstd's default level 3: it has no option for the level), at ZSTD_LEVEL."""

    @staticmethod
    def compress(data: bytes) -> bytes:
        return zstandard.compress(data, level=ZSTD_LEVEL)


mcap.writer.zstandard = _ChunkZstd

# The outputs of a longer command that it reads back and deletes before it ends (`det process`'s
# logs between its stages, `det repair`'s between its passes): not fsynced, since no one may
# keep them; a crash reruns the command. Set by `scratch`.
_SCRATCH: ContextVar[frozenset[Path]] = ContextVar("scratch", default=frozenset())


@contextmanager
def scratch(*paths: str | Path) -> Iterator[None]:
    """Within this block a LogWriter onto one of `paths` is a scratch log: written and renamed
    into place as any other, but not fsynced."""
    token = _SCRATCH.set(_SCRATCH.get() | {Path(p).absolute() for p in paths})
    try:
        yield
    finally:
        _SCRATCH.reset(token)


@dataclass(frozen=True)
class SchemaSpec:
    name: str
    encoding: str  # schema encoding: "protobuf" or "jsonschema"
    data: bytes
    message_encoding: str  # "protobuf" or "json"


@cache
def schema_spec(name: str) -> SchemaSpec:
    """The schema of one of the message types dettools writes, by its schema name."""
    if name in messages.PROTOBUF_TYPES:
        return SchemaSpec(name, topics.ENCODING_PROTOBUF, messages.proto_schema(name), topics.ENCODING_PROTOBUF)
    return SchemaSpec(name, topics.ENCODING_JSONSCHEMA, messages.json_schema(name), topics.ENCODING_JSON)


def partial_path(path: str | Path) -> Path:
    """Where a recording to `path` lives until it is finished."""
    path = Path(path)
    return path.with_name(path.name + ".part")


_HASHED: dict[tuple, str] = {}  # file_sha256's answers, by the file's path, inode, size and modification time


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file, read once a process while it is unchanged: the steps of `det
    process` each name the same input log in their provenance."""
    st = os.stat(path)
    key = (str(Path(path).resolve()), st.st_ino, st.st_size, st.st_mtime_ns)
    if key not in _HASHED:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            while block := f.read(1 << 20):
                h.update(block)
        _HASHED[key] = h.hexdigest()
    return _HASHED[key]


def provenance(tool: str, parameters: dict, inputs: list[str | Path] = ()) -> dict[str, str]:
    """Channel metadata recording which tool made a channel, with what, from which files (their
    file_sha256)."""
    meta = {
        topics.PROV_TOOL: tool,
        topics.PROV_VERSION: __version__,
        topics.PROV_PARAMETERS: json.dumps(parameters, sort_keys=True, default=str),
    }
    if inputs:
        meta[topics.PROV_INPUT] = ",".join(Path(p).name for p in inputs)
        meta[topics.PROV_INPUT_SHA256] = ",".join(file_sha256(p) for p in inputs)
    return meta


class LogWriter:
    """Write one MCAP log. Use as a context manager; `finish()` is idempotent.

    provenance: channel metadata given to every channel this writer creates (copied channels
    keep their own). inputs: files this log is derived from; the output may not be one of them.
    expected_bytes: free space to insist on before starting (the input's size, for a pass).
    partial: a recording: the file being written is OUT.part (not a hidden temporary), so that
    after a crash `det recover OUT.part -o OUT` finds it. flush_s: end the chunk in progress and
    put it on disk (fsync) whenever this much log time has passed since the last flush, so a
    crash loses at most that much; None: chunks end by size only (a pass, which a crash simply
    reruns). By log time, not by the clock, so the same session gives the same bytes.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        force: bool = False,
        provenance: dict[str, str] | None = None,
        inputs: list[str | Path] = (),
        expected_bytes: int = 0,
        compression: str = "zstd",
        partial: bool = False,
        flush_s: float | None = None,
    ):
        self.path = Path(path)
        if self.path.exists() and not force:
            raise OutputError(self.path, "already exists (use --force to overwrite)")
        if self.path.is_dir():
            raise OutputError(self.path, "is a directory")
        for p in inputs:
            if self.path.exists() and Path(p).exists() and os.path.samefile(p, self.path):
                raise OutputError(self.path, "is the input file; a pass never modifies its input")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            free = shutil.disk_usage(self.path.parent).free
        except OSError as e:
            raise OutputError(self.path, f"cannot create its folder ({e.strerror or e})") from None
        if free < expected_bytes * 1.5 + (16 << 20):
            raise OutputError(self.path, f"not enough free disk ({free >> 20} MiB free, about {int(expected_bytes * 1.5) >> 20} MiB needed)")
        self.provenance = dict(provenance or {})
        self.topic_provenance: dict[str, dict[str, str]] = {}  # a topic's own, where one pass of several writes it (Pass.write)
        if partial:
            self._tmp = partial_path(self.path)
            if self._tmp.exists() and not force:
                raise OutputError(self._tmp, "exists: a recording that did not finish? `det recover` it first, or use --force")
        else:
            self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.{next(_SERIAL)}.tmp")
        if flush_s is not None and not flush_s > 0:
            raise OutputError(self.path, f"flush window must be > 0 s, got {flush_s}")
        self._flush_ns = None if flush_s is None else int(flush_s * 1e9)
        self._flushed_at: int | None = None  # log time of the last flush (None: none yet)
        try:
            self._file = open(self._tmp, "wb")
        except OSError as e:
            raise OutputError(self.path, f"cannot be written ({e.strerror or e})") from None
        self._mcap = Writer(self._file, chunk_size=CHUNK_SIZE, compression=_COMPRESSION[compression])
        self._mcap.start(profile=topics.PROFILE, library=f"dettools/{__version__}; mcap-python")
        self._schema_ids: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, schema name)
        self._copied: dict[int, int] = {}  # input channel id -> our channel id
        self._done = False

    # --- channels -------------------------------------------------------------------------
    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        if not name:  # schemaless channel (schema id 0 in MCAP)
            return 0
        key = (name, encoding, data)
        if key not in self._schema_ids:
            self._schema_ids[key] = self._mcap.register_schema(name=name, encoding=encoding, data=data)
        return self._schema_ids[key]

    def _channel(self, topic: str, schema_name: str, schema_id: int, message_encoding: str, metadata: dict) -> int:
        if topic in self._channels:
            cid, have = self._channels[topic]
            if have != schema_name:
                raise DetError(f"{self.path}: topic {topic} has type {have}; cannot write {schema_name} to it")
            return cid
        cid = self._mcap.register_channel(topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata=metadata)
        self._channels[topic] = (cid, schema_name)
        return cid

    # --- writing our own messages ---------------------------------------------------------
    def declare(self, topic: str, schema_name: str, metadata: dict[str, str] | None = None) -> None:
        """Create `topic` now, even if no message follows: an empty /fdd/intervals says
        detection ran and found nothing, which an absent channel cannot. metadata: the
        channel's (default: this writer's provenance)."""
        if topic not in self._channels:
            spec = schema_spec(schema_name)
            self._channel(topic, spec.name, self._schema_id(spec.name, spec.encoding, spec.data), spec.message_encoding,
                          self.topic_provenance.get(topic, self.provenance) if metadata is None else metadata)

    def write(self, topic: str, schema_name: str, data: bytes, log_time: int, sequence: int = 0, publish_time: int | None = None) -> None:
        """Write one serialized message; the channel is created with this writer's provenance
        (or the topic's own, topic_provenance) on first use, and refuses a second type later."""
        known = self._channels.get(topic)
        if known is None:
            spec = schema_spec(schema_name)
            sid = self._schema_id(spec.name, spec.encoding, spec.data)
            cid = self._channel(topic, spec.name, sid, spec.message_encoding, self.topic_provenance.get(topic, self.provenance))
        elif known[1] != schema_name:
            raise DetError(f"{self.path}: topic {topic} has type {known[1]}; cannot write {schema_name} to it")
        else:
            cid = known[0]
        self._mcap.add_message(cid, log_time=log_time, data=data, publish_time=log_time if publish_time is None else publish_time, sequence=sequence)
        if self._flush_ns is not None:
            if self._flushed_at is None:
                self._flushed_at = log_time
            elif log_time - self._flushed_at >= self._flush_ns:
                self.flush()
                self._flushed_at = log_time

    def flush(self) -> None:
        """Put everything written so far on disk: the chunk in progress is ended (mcap
        Writer.flush) and the file fsynced. A crash after this loses nothing written before."""
        self._mcap.flush()
        os.fsync(self._file.fileno())

    def write_angle(self, topic: str, a: messages.Angle) -> None:
        self.write(topic, topics.SCHEMA_ANGLE, a.encode(), a.t_ns, sequence=a.frame or 0)

    def write_interval(self, topic: str, iv: messages.Interval) -> None:
        self.write(topic, topics.SCHEMA_INTERVAL, iv.encode(), iv.start_ns)

    def write_image(self, topic: str, t_ns: int, data: bytes, frame: int) -> None:
        """data: a serialized foxglove.CompressedImage; frame: its index, kept as the sequence."""
        self.write(topic, topics.SCHEMA_IMAGE, data, t_ns, sequence=frame)

    def add_metadata(self, name: str, data: dict) -> None:
        self._mcap.add_metadata(name, {str(k): "" if v is None else str(v) for k, v in data.items()})

    def add_pass(self, provenance: dict[str, str]) -> None:
        """Record that a pass ran on this log (det info lists these). No wall-clock time: the
        same input and parameters give the same bytes (docs/reliability.md), which is what lets
        a rerun tell an output is current by its hash."""
        self.add_metadata(topics.META_PASS, dict(provenance))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        self._mcap.add_attachment(create_time=log_time, log_time=log_time, name=name, media_type=media_type, data=data)

    # --- copying an input log forward -----------------------------------------------------
    def copy_channels(self, reader, rename: dict[str, str] | None = None, skip: set[str] = frozenset()) -> None:
        """Register every channel of the input now, with its schema and metadata, so channels
        without messages (an empty /fdd/intervals: "detection ran, found nothing") survive.
        rename: topic -> new topic; skip: topics not to copy (a pass rewriting them)."""
        rename = rename or {}
        for ch in sorted(reader.summary.channels.values(), key=lambda c: c.id):
            if ch.topic in skip or ch.id in self._copied:
                continue
            schema = reader.summary.schemas.get(ch.schema_id)
            sid = self._schema_id(schema.name, schema.encoding, schema.data) if schema else 0
            self._copied[ch.id] = self._channel(rename.get(ch.topic, ch.topic), schema.name if schema else "", sid, ch.message_encoding, dict(ch.metadata))

    def copy(self, schema: Schema | None, channel: Channel, message: Message) -> None:
        """Copy one message record unchanged (data, log_time, publish_time, sequence), with its
        channel's schema and metadata (registered here unless copy_channels did it, renamed)."""
        cid = self._copied.get(channel.id)
        if cid is None:
            sid = self._schema_id(schema.name, schema.encoding, schema.data) if schema else 0
            cid = self._channel(channel.topic, schema.name if schema else "", sid, channel.message_encoding, dict(channel.metadata))
            self._copied[channel.id] = cid
        self._mcap.add_message(cid, log_time=message.log_time, data=message.data, publish_time=message.publish_time, sequence=message.sequence)

    def copy_forward(self, reader, on_frame=None, frame_topic: str = topics.CAMERA_IMAGE, rename: dict[str, str] | None = None, skip: set[str] = frozenset()) -> None:
        """The copy every pass makes: all channels, then every message in log-time order, then
        attachments and metadata. on_frame(i, message) runs after each message of frame_topic
        (i = its frame index), so a pass writes its own per-frame messages in time order
        beside the frames. rename and skip as in copy_channels."""
        self.copy_channels(reader, rename, skip)
        i = 0
        for schema, channel, msg in reader.messages(log_time_order=True):
            if channel.topic not in skip:
                self.copy(schema, channel, msg)
            if on_frame is not None and channel.topic == frame_topic:
                on_frame(i, msg)
                i += 1
        self.copy_attachments_and_metadata(reader)

    def copy_attachments_and_metadata(self, reader) -> None:
        for att in reader.attachments():
            self._mcap.add_attachment(create_time=att.create_time, log_time=att.log_time, name=att.name, media_type=att.media_type, data=att.data)
        for name, data in reader.metadata():
            self._mcap.add_metadata(name, dict(data))

    # --- lifecycle ------------------------------------------------------------------------
    def finish(self) -> Path:
        """Write the summary, fsync (not a scratch log), and rename the temporary file onto the target."""
        if not self._done:
            durable = self.path.absolute() not in _SCRATCH.get()
            try:
                self._mcap.finish()
                self._file.flush()
                if durable:
                    os.fsync(self._file.fileno())
                self._file.close()
                os.replace(self._tmp, self.path)
            except BaseException:
                self.abort()
                raise
            self._done = True
            if not durable:
                return self.path
            # make the rename itself durable
            fd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        return self.path

    def abort(self) -> None:
        """Drop the temporary file; the target is left as it was."""
        if not self._done:
            self._done = True
            self._file.close()
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.finish()
        else:
            self.abort()
