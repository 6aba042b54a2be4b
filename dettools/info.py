"""`det info`: what `mcap info` says, plus what this domain needs: the session, the passes that
ran on the log with their parameters, and the anomaly intervals present."""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

from dettools import topics
from dettools.log.reader import LogReader


def _iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


EXACT_SPANS_BELOW = 2 << 30  # bytes: smaller logs are read through for exact per-channel rates


def _channel_spans(r: LogReader) -> tuple[dict[int, tuple[int, int]], bool]:
    """((first, last) log time per channel id, exact?). Logs under EXACT_SPANS_BELOW are read
    through; larger ones are bounded by the chunks that hold each channel, from the chunk index
    without decompressing (exact to within the chunk edges)."""
    spans: dict[int, tuple[int, int]] = {}
    if r.path.stat().st_size < EXACT_SPANS_BELOW:
        for _, ch, m in r.messages():
            a, b = spans.get(ch.id, (m.log_time, m.log_time))
            spans[ch.id] = (min(a, m.log_time), max(b, m.log_time))
        return spans, True
    for ci in r.summary.chunk_indexes:
        for cid in ci.message_index_offsets:
            a, b = spans.get(cid, (ci.message_start_time, ci.message_end_time))
            spans[cid] = (min(a, ci.message_start_time), max(b, ci.message_end_time))
    return spans, False


def info(path: str | Path) -> dict:
    """A JSON-ready description of the log at `path`."""
    path = Path(path)
    with LogReader(path) as r:
        st = r.summary.statistics
        spans, exact = _channel_spans(r)
        channels = []
        for ch in sorted(r.summary.channels.values(), key=lambda c: c.id):
            n = st.channel_message_counts.get(ch.id, 0)
            a, b = spans.get(ch.id, (0, 0))
            rate = (n - 1) / ((b - a) / 1e9) if n > 1 and b > a else None
            channels.append({
                "topic": ch.topic,
                "schema": r.schema_name(ch),
                "message_encoding": ch.message_encoding,
                "messages": n,
                "rate_hz": None if rate is None else round(rate, 2),
                "metadata": dict(ch.metadata),
            })
        schemas = [{"id": s.id, "name": s.name, "encoding": s.encoding} for s in sorted(r.summary.schemas.values(), key=lambda s: s.id)]
        intervals = []
        for topic in (topics.TRUTH_ANOMALY, topics.FDD_INTERVALS):
            for iv in r.intervals(topic):
                intervals.append({"topic": topic, "kind": iv.kind, "start_frame": iv.start_frame, "end_frame": iv.end_frame,
                                  "start_s": round((iv.start_ns - st.message_start_time) / 1e9, 4),
                                  "end_s": round((iv.end_ns - st.message_start_time) / 1e9, 4), "detail": iv.detail})
        header = r.header
        return {
            "file": str(path),
            "size_bytes": path.stat().st_size,
            "library": header.library,
            "profile": header.profile,
            "messages": st.message_count,
            "start": _iso(st.message_start_time) if st.message_count else None,
            "end": _iso(st.message_end_time) if st.message_count else None,
            "duration_s": round((st.message_end_time - st.message_start_time) / 1e9, 4),
            "chunks": st.chunk_count,
            "rates_exact": exact,
            "channels": channels,
            "schemas": schemas,
            "session": r.session(),
            "passes": r.passes(),
            "intervals": intervals,
            "attachments": [{"name": a.name, "media_type": a.media_type, "bytes": len(a.data)} for a in r.attachments()],
            "metadata": [name for name, _ in r.metadata()],
        }


def render(d: dict, console) -> None:
    """Print `info()` as tables on a rich Console."""
    from rich.table import Table

    console.print(f"[bold]{d['file']}[/]  {d['size_bytes'] / 1e6:.1f} MB  {d['library']}")
    console.print(f"duration {d['duration_s']:.3f} s   {d['start']} .. {d['end']}   {d['messages']} messages in {d['chunks']} chunks")
    s = d["session"]
    if s:
        keys = ["source", "speed", "trajectory", "gamma", "seed", "width", "height", "fps", "frames", "video", "imu"]
        console.print("session: " + "  ".join(f"{k}={s[k]}" for k in keys if s.get(k) not in (None, "")))
    def table(title, columns, rows, right=()):
        t = Table(title=title, title_justify="left")
        for col in columns:
            t.add_column(col, justify="right" if col in right else "left")
        for row in rows:
            t.add_row(*row)
        console.print(t)

    rate = lambda c: "" if c["rate_hz"] is None else f"{c['rate_hz']:.2f}"  # noqa: E731
    table("channels" + ("" if d["rates_exact"] else " (rates from the chunk index, approximate)"),
          ("topic", "schema", "encoding", "messages", "rate Hz", "made by"),
          [(c["topic"], c["schema"], c["message_encoding"], str(c["messages"]), rate(c), c["metadata"].get(topics.PROV_TOOL, "")) for c in d["channels"]],
          right=("messages", "rate Hz"))
    if d["passes"]:
        table("passes", ("tool", "version", "input", "parameters"),
              [(p.get("tool", ""), p.get("version", ""), p.get("input", ""), json.dumps(p.get("parameters", {}), sort_keys=True)) for p in d["passes"]])
    if d["intervals"]:
        table("anomaly intervals [start_frame, end_frame)", ("topic", "kind", "frames", "seconds"),
              [(iv["topic"], iv["kind"], f"{iv['start_frame']}:{iv['end_frame']}", f"{iv['start_s']:.3f}-{iv['end_s']:.3f}") for iv in d["intervals"]])
    else:
        console.print("anomaly intervals: none")
    if d["attachments"]:
        console.print("attachments: " + ", ".join(f"{a['name']} ({a['media_type']}, {a['bytes']} B)" for a in d["attachments"]))
