"""`det recover`: salvage every complete message of a damaged or unfinished MCAP log (like the
Go CLI's `mcap recover`), into a new, whole log.

The file is walked record by record from the start, never trusting its summary or indexes.
Each record's length is checked against the bytes left before anything is read, so a damaged
length cannot ask for an absurd allocation (foxglove/mcap #1198, #1220). A chunk whose CRC or
compression fails is skipped and the walk goes on at the next record, its messages counted as
lost; a record cut off by the end of the file ends the walk (an unfinished recording: the
chunk in progress at the crash). Channels and schemas are taken wherever they appear, the
summary section included; messages of a channel whose definition was lost everywhere cannot be
placed and are counted as lost too.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from dettools.errors import LogError
from dettools.log.reader import MAGIC
from dettools.log.writer import LogWriter, provenance

_MAX_RATIO = 64  # a chunk whose uncompressed size claims more than this times its bytes is damaged


def _parse(op: int, body: bytes):
    s = ReadDataStream(io.BytesIO(body))
    if op == Opcode.SCHEMA:
        return Schema.read(s)
    if op == Opcode.CHANNEL:
        return Channel.read(s)
    if op == Opcode.MESSAGE:
        return Message.read(s, len(body))
    if op == Opcode.CHUNK:
        return Chunk.read(s)
    if op == Opcode.ATTACHMENT:
        return Attachment.read(s)
    if op == Opcode.METADATA:
        return Metadata.read(s)
    return None


def _records(f, size: int, lost: dict, summary: bool = False):
    """Every readable record in file order (chunks opened), until the data section ends or the
    file does. Fills `lost` with what could not be read. summary: the records outside chunks
    only (chunks are skipped unread), on through the summary section, whose schemas and
    channels stand in for definitions lost with a damaged chunk."""
    pos = len(MAGIC)
    f.seek(pos)
    while pos < size:
        head = f.read(9)
        if len(head) < 9:
            lost["cut"] = f"a record header cut off at byte {pos}"
            return
        op, length = struct.unpack("<BQ", head)
        if length > size - pos - 9:
            lost["cut"] = f"a record of {length} bytes at byte {pos}, with {size - pos - 9} left: truncated (or a damaged length)"
            return
        if summary and op == Opcode.CHUNK:
            f.seek(length, 1)
            pos += 9 + length
            continue
        body = f.read(length)
        pos += 9 + length
        if op == Opcode.FOOTER or (op == Opcode.DATA_END and not summary):
            lost["complete"] = True
            return
        if op == Opcode.DATA_END:
            continue
        try:
            rec = _parse(op, body)
        except Exception as e:  # noqa: BLE001 - any failure of a damaged record is counted, never fatal
            lost["records"] += 1
            lost["why"].append(f"{Opcode(op).name if op in Opcode._value2member_map_ else op} at byte {pos - 9 - length}: {type(e).__name__}")
            continue
        if isinstance(rec, Chunk):
            if rec.uncompressed_size > _MAX_RATIO * max(len(rec.data), 1) + (1 << 20):
                lost["chunks"] += 1
                lost["why"].append(f"chunk at byte {pos - 9 - length}: claims {rec.uncompressed_size} bytes uncompressed")
                continue
            try:
                inner = breakup_chunk(rec, validate_crc=True)
            except Exception as e:  # noqa: BLE001
                lost["chunks"] += 1
                lost["why"].append(f"chunk at byte {pos - 9 - length}: {type(e).__name__}")
                continue
            yield from inner
        elif rec is not None:
            yield rec


def _new_lost() -> dict:
    return {"records": 0, "chunks": 0, "orphan_messages": 0, "cut": None, "complete": False, "why": []}


class _Salvage:
    """The records found so far: the definitions (schemas, channels) by id, the messages kept
    per topic, the latest log time."""

    def __init__(self, w: LogWriter):
        self.w = w
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.kept: dict[str, int] = {}
        self.last_ns: int | None = None

    def define(self, rec) -> bool:
        """Keep a schema or channel (the first of an id); False for any other record."""
        if isinstance(rec, Schema):
            self.schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            self.channels.setdefault(rec.id, rec)
        else:
            return False
        return True

    def add(self, rec, lost: dict) -> None:
        """Copy one record to the new log: a message whose channel (and schema) is known, an
        attachment, a metadata record; a message of an unknown channel is counted as lost."""
        if self.define(rec):
            return
        if isinstance(rec, Message):
            ch = self.channels.get(rec.channel_id)
            if ch is None or (ch.schema_id and ch.schema_id not in self.schemas):
                lost["orphan_messages"] += 1
                return
            self.w.copy(self.schemas.get(ch.schema_id), ch, rec)
            self.kept[ch.topic] = self.kept.get(ch.topic, 0) + 1
            self.last_ns = rec.log_time if self.last_ns is None else max(self.last_ns, rec.log_time)
        elif isinstance(rec, Attachment):
            self.w.add_attachment(rec.name, rec.media_type, rec.data, rec.log_time)
        elif isinstance(rec, Metadata):
            self.w.add_metadata(rec.name, dict(rec.metadata))


def recover(broken: str | Path, out: str | Path, force: bool = False, progress=None) -> dict:
    """Write `out` with every complete message of `broken` (never modified); return what was
    kept and what was lost."""
    broken = Path(broken)
    if not broken.is_file():
        raise LogError(broken, "no such file" if not broken.exists() else "not a file")
    size = broken.stat().st_size
    lost = _new_lost()
    params = {"source": broken.name}
    with open(broken, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise LogError(broken, "not an MCAP file (bad magic): nothing to recover")
        with LogWriter(out, force=force, provenance=provenance("det recover", params, [broken]), inputs=[broken], expected_bytes=size) as w:
            found = _Salvage(w)
            # the definitions outside chunks first (the summary section's, if it survived), so a
            # damaged chunk that defined a channel does not orphan every later message of it
            for rec in _records(f, size, _new_lost(), summary=True):
                found.define(rec)
            for rec in _records(f, size, lost):
                found.add(rec, lost)
                if progress and isinstance(rec, Message):
                    progress(f.tell(), size)
            if progress:
                progress(size, size)
            if not found.kept:
                raise LogError(broken, "no complete message to recover" + (f" ({lost['cut']})" if lost["cut"] else ""))
            summary = {"messages": sum(found.kept.values()), "topics": found.kept, "last_log_time_ns": found.last_ns,
                       **{k: v for k, v in lost.items() if k != "why"}, "why": lost["why"][:20]}
            w.add_pass({**w.provenance, "recovered": str(summary["messages"]), "damaged_chunks": str(lost["chunks"]),
                        "damaged_records": str(lost["records"]), "orphan_messages": str(lost["orphan_messages"]), "cut": lost["cut"] or ""})
    summary["bytes"] = size
    summary["path"] = str(out)
    return summary


def describe(r: dict, out: str | Path) -> list[str]:
    """The two lines `det recover` prints for a result of recover(): what was written, and
    what was lost."""
    from datetime import datetime, timezone

    span = ""
    if r["last_log_time_ns"] is not None:
        t = datetime.fromtimestamp(r["last_log_time_ns"] / 1e9, timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")
        span = f", up to log time {t}"
    lost = []
    if r["cut"]:
        lost.append(f"the tail ({r['cut']})")
    if r["chunks"]:
        lost.append(f"{r['chunks']} damaged chunks")
    if r["records"]:
        lost.append(f"{r['records']} damaged records")
    if r["orphan_messages"]:
        lost.append(f"{r['orphan_messages']} messages whose channel was lost")
    if not r["complete"] and not r["cut"]:
        lost.append("whatever followed the last complete chunk (the file ends without a summary: an unfinished recording)")
    topics_ = ", ".join(f"{t} {n}" for t, n in sorted(r["topics"].items()))
    return [f"wrote {out}: {r['messages']} messages on {len(r['topics'])} topics{span} ({topics_})",
            "lost: " + ("; ".join(lost) if lost else "nothing (the file was whole)")]
