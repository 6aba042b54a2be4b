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
            "validation": _validation(r.passes()),
            "attachments": [{"name": a.name, "media_type": a.media_type, "bytes": len(a.data)} for a in r.attachments()],
            "metadata": [name for name, _ in r.metadata()],
        }


# --- rendering: sized for an 80-column terminal ----------------------------------------------
# Topic names are never cut (their column does not wrap); a long schema name folds onto a second
# line; each pass's parameters are one wrapped line of key=value, values shortened (the full
# set is in `det info --json`).
SESSION_KEYS = ("source", "speed", "trajectory", "gamma", "seed", "width", "height", "fps", "frames", "video", "imu")
VALUE_CHARS = 40  # a parameter's value is cut to this many characters ("…" marks the cut)


def short_value(v, limit: int = VALUE_CHARS) -> str:
    """A parameter value for one line: JSON's spelling of null/true/false, floats in %g, a path
    to a file by its name, a list joined with commas (up to twice `limit`, then how many more),
    a string with spaces in quotes; anything else cut to `limit` characters."""
    if isinstance(v, (list, tuple)):
        text = ""
        for k, part in enumerate(short_value(x, limit) for x in v):
            longer = f"{text},{part}" if k else part
            if len(longer) > 2 * limit:
                return f"{text},…(+{len(v) - k})"
            text = longer
        return text
    if v is None or isinstance(v, bool):
        text = json.dumps(v)
    elif isinstance(v, float):
        text = f"{v:g}"
    elif isinstance(v, dict):
        text = json.dumps(v, sort_keys=True)
    else:
        text = str(v)
        if " " in text:  # quoted, the cut inside the quotes
            return '"' + _cut(text, limit - 2) + '"'
        if "/" in text and "." in Path(text).name:  # a file: its name says which
            text = Path(text).name
    return _cut(text, limit)


def _cut(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


# parameters a table of their own shows (render), named in the pass's line only
OWN_TABLE = {"validation": "(the bands table)"}


def parameter_line(params) -> str:
    """A pass's parameters as `key=value key=value`, keys sorted."""
    if not isinstance(params, dict):
        return short_value(params)
    return " ".join(f"{k}={OWN_TABLE[k] if k in OWN_TABLE else short_value(params[k])}" for k in sorted(params))


def _pass_of_channel(d: dict) -> dict[str, int]:
    """topic -> number (from 1) of the pass that made it: the pass whose tool, input and
    parameters the channel's provenance metadata names."""
    def key(tool, inp, params) -> tuple:
        return tool or "", inp or "", json.dumps(params, sort_keys=True)

    number = {key(p.get("tool"), p.get("input"), p.get("parameters", {})): i for i, p in enumerate(d["passes"], 1)}
    out = {}
    for c in d["channels"]:
        meta = c["metadata"]
        try:
            params = json.loads(meta.get(topics.PROV_PARAMETERS, "{}"))
        except ValueError:
            continue
        k = key(meta.get(topics.PROV_TOOL), meta.get("input"), params)
        if k in number:
            out[c["topic"]] = number[k]
    return out


def _channels_table(d: dict):
    from rich.table import Table

    made_by = _pass_of_channel(d)
    title = "channels" + ("" if d["rates_exact"] else " (rates from the chunk index, approximate)")
    t = Table(title=title, title_justify="left", show_edge=False)
    t.add_column("topic", no_wrap=True)
    t.add_column("schema", overflow="fold")
    t.add_column("msgs", justify="right", no_wrap=True)
    t.add_column("Hz", justify="right", no_wrap=True)
    t.add_column("pass", justify="right", no_wrap=True)
    for c in d["channels"]:
        rate = "" if c["rate_hz"] is None else f"{c['rate_hz']:.2f}"
        t.add_row(c["topic"], c["schema"], str(c["messages"]), rate, str(made_by.get(c["topic"], "")))
    return t


def _encodings_line(d: dict) -> str:
    counts: dict[str, int] = {}
    for c in d["channels"]:
        counts[c["message_encoding"]] = counts.get(c["message_encoding"], 0) + 1
    return "message encodings: " + ", ".join(f"{e} ({n} channel{'' if n == 1 else 's'})" for e, n in counts.items())


def _passes_table(d: dict):
    """A numbered line per pass (tool, version, inputs), its parameters wrapped beneath it."""
    from rich.table import Table
    from rich.text import Text

    t = Table.grid(padding=(0, 1))
    t.add_column(justify="right", no_wrap=True)
    t.add_column(overflow="fold")
    for i, p in enumerate(d["passes"], 1):
        inputs = [x for x in str(p.get("input", "") or "").split(",") if x]
        head = Text(" ".join(x for x in (p.get("tool", ""), p.get("version", "")) if x), style="bold")
        if inputs:
            head.append(" on " + ", ".join(inputs))
        t.add_row(str(i), Text.assemble(head, "\n", parameter_line(p.get("parameters", {}))))
    return t


def _validation(passes: list[dict]) -> list[dict]:
    """The last repair pass's self-validation (docs/bands.md): per interval its kind, stretches,
    each method's RMSE over them, where each band was calibrated and auto's choice."""
    for p in reversed(passes):
        par = p.get(topics.PROV_PARAMETERS)
        if p.get(topics.PROV_TOOL) == "det repair" and isinstance(par, dict) and par.get("validation"):
            return par["validation"]
    return []


def _validation_table(d: dict):
    from rich.table import Table

    t = Table(title="repair bands: self-validation per interval (docs/bands.md)", title_justify="left", show_edge=False)
    for col in ("frames", "kind", "stretches", "band", "best (RMSE deg)", "auto"):
        t.add_column(col)
    for v in d["validation"]:
        src = sorted({b for b in v["band"].values() if b})
        band = " and ".join(src) if src else "none"
        if src == ["reference"]:
            band = "reference (too short to calibrate)"
        scored = {m: r for m, r in v["rmse_deg"].items() if r is not None}
        best = min(scored, key=scored.get) if scored else None
        a, b = v["interval"]
        t.add_row(f"{a}:{b}", v.get("kind", ""), str(len(v["stretches"])), band,
                  f"{best} ({scored[best]:.2f})" if best else "-", _auto_cell(v))
    return t


def _auto_cell(v: dict) -> str:
    """What auto took on an interval: the blend's three heaviest weights, or the one candidate."""
    if v.get("weights"):
        top = sorted(v["weights"].items(), key=lambda x: -x[1])[:3]
        return f"{v['chosen']} of " + ", ".join(f"{m} {w:.2f}" for m, w in top)
    return f"{v['chosen']} (by {v['chosen_by']})" if v.get("chosen") else "-"


def _intervals_table(d: dict):
    from rich.table import Table

    t = Table(title="anomaly intervals [start_frame, end_frame)", title_justify="left", show_edge=False)
    for col in ("topic", "kind", "frames", "seconds"):
        t.add_column(col, no_wrap=col == "topic")
    for iv in d["intervals"]:
        frames = f"{iv['start_frame']}:{iv['end_frame']}"
        if iv["start_frame"] == iv["end_frame"]:  # dropped frames: none of the log's, a gap before this one
            missing = iv.get("detail", {}).get("missing_frames", iv.get("detail", {}).get("dropped_frames"))
            frames += f" (a gap: {missing} frames dropped)"
        t.add_row(iv["topic"], iv["kind"], frames, f"{iv['start_s']:.3f}-{iv['end_s']:.3f}")
    return t


def show(d: dict, as_json: bool = False) -> None:
    """Print `info()` on stdout: as JSON (for scripts), or as render() draws it."""
    if as_json:
        import json

        print(json.dumps(d, indent=2))
    else:
        from rich.console import Console

        render(d, Console())


def render(d: dict, console) -> None:
    """Print `info()` on a rich Console: a header, the session, then channels, passes and
    anomaly intervals as tables (every channel names the pass that made it)."""
    from rich.markup import escape

    console.print(f"[bold]{escape(d['file'])}[/]  {d['size_bytes'] / 1e6:.1f} MB  {escape(str(d['library']))}")
    console.print(f"duration {d['duration_s']:.3f} s   {d['start']} .. {d['end']}   {d['messages']} messages in {d['chunks']} chunks")
    s = d["session"]
    if s:
        console.print(escape("session: " + "  ".join(f"{k}={s[k]}" for k in SESSION_KEYS if s.get(k) not in (None, ""))))
    console.print(_channels_table(d))
    if d["channels"]:
        console.print(_encodings_line(d))
    if d["passes"]:
        console.print("passes (every parameter: det info --json)")
        console.print(_passes_table(d))
    if d["intervals"]:
        console.print(_intervals_table(d))
    else:
        console.print("anomaly intervals: none")
    if d.get("validation"):
        console.print(_validation_table(d))
    if d["attachments"]:
        console.print(escape("attachments: " + ", ".join(f"{a['name']} ({a['media_type']}, {a['bytes']} B)" for a in d["attachments"])))
