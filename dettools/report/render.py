"""Rendering a report's result: report.md (the paper's table forms, then provenance), the CSV
files, metrics.json, and the console tables (methods as rows, sized for an 80-column terminal:
method and group names are never cut, the numbers wrap inside their cells)."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from dettools.report.aggregate import DIMENSIONS, ENTITIES, METRICS
from dettools.report.provenance import header_lines
from dettools.report.scoring import ROBOT

METRIC_LABEL = {"rmse": "RMSE (deg)", "ssi": "SSI", "esi": "ESI"}
CSV_KEYS = ["log", "kind", "speed", "duration", "window", "method", "frames", "covered", "rmse", "ssi", "ssi_cosine", "esi", "band_coverage", "band_width",
            "banded"]
DETECTION_KEYS = ["log", "kind", "speed", "duration", "truth", "found", "iou", "start_error", "end_error", "false_intervals"]
PER_LOG_TABLES_UP_TO = 5  # logs; for more, metrics.csv has every row
Block = tuple[str, list[str], list[list[str]]]  # (title, header, rows) of one table


def fmt(s: dict | None) -> str:
    """A stats dict as 'mean ± std', '-' where there is no value."""
    return "-" if not s or s["mean"] is None else f"{s['mean']:.2f} ± {s['std']:.2f}"


def group_label(dim: str, g) -> str:
    """A grouping's value as a table shows it ('1.5 s' for a duration)."""
    return f"{g:g} s" if dim == "duration" else (str(g) or "-")


# --- report.md -------------------------------------------------------------------------------
def table_blocks(result: dict) -> list[Block]:
    """(title, header, rows) of every table report.md shows, in order, in the paper's forms
    (the console shows the same numbers with methods as rows: print_tables)."""
    t, blocks = result["tables"], []
    for dim in result["dimensions"]:
        ent = t.get(f"entities_by_{dim}")
        if ent:
            who = t.get("entities", ENTITIES)
            header = [DIMENSIONS[dim], "logs"] + [f"{e} {METRIC_LABEL[k]}" for e in who for k in METRICS]
            body = [[group_label(dim, g[dim]), str(g["logs"])] + [fmt(g[m][k]) for m in who.values() for k in METRICS] for g in ent]
            form = {"kind": "Table I", "speed": "Table II"}.get(dim, "Table I/II")
            blocks.append((f"{form} form: Human / Robot / GT-Robot by {DIMENSIONS[dim]}", header, body))
        meth = t[f"methods_by_{dim}"]
        methods = [m for m in meth[0] if m not in (dim, "logs")] if meth else []
        for k in METRICS:
            header = [DIMENSIONS[dim], "logs"] + methods
            body = [[group_label(dim, g[dim]), str(g["logs"])] + [fmt(g[m][k]) for m in methods] for g in meth]
            blocks.append((f"Table III form: {METRIC_LABEL[k]} of every method by {DIMENSIONS[dim]}", header, body))
    if result.get("bands"):
        blocks.append(bands_block(result))
    if result["detection_summary"]:
        blocks.append(detection_block(result))
    return blocks


def bands_block(result: dict) -> Block:
    """Each method's calibrated band against the truth, pooled over the anomalous frames."""
    header = ["method", "windows", "frames", "coverage", "mean width (deg)"]
    body = [[b["method"], str(b["windows"]), str(b["frames"]), f"{b['coverage']:.2f}", f"{b['width']:.2f}"] for b in result["bands"]]
    return "Calibrated bands: the share of anomalous frames whose band holds the IMU (nominal: the repair's --coverage)", header, body


def detection_block(result: dict) -> Block:
    """FDD's detection summary as (title, header, rows)."""
    header = ["anomaly type", "logs", "IoU", "|start error| (frames)", "|end error| (frames)", "missed", "false intervals"]
    body = [[d["kind"], str(d["logs"]), fmt(d["iou"]), fmt(d["start_error"]), fmt(d["end_error"]), str(d["missed"]), str(d["false_intervals"])]
            for d in result["detection_summary"]]
    return "FDD detection against the injected intervals", header, body


def markdown_table(header: list[str], body: list[list[str]]) -> list[str]:
    """A markdown table's lines."""
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(row) + " |" for row in body]


def pass_label(p: dict) -> str:
    """A pass in one short phrase: the tool and the parameters that tell passes apart."""
    params = p["parameters"] if isinstance(p["parameters"], dict) else {}
    tool = (p["tool"] or "?").replace("det ", "")
    keep = {"inject": ("kind", "start_frame", "end_frame", "seed"), "repair": ("method", "methods"), "replay": ("target", "controller")}
    for name, keys in keep.items():
        if tool.startswith(name):
            return tool + "(" + ", ".join(f"{k}={params[k]}" for k in keys if k in params) + ")"
    return tool


def _provenance_lines(result: dict) -> list[str]:
    """report.md's closing section: the code, the command, the parameters, every log."""
    v = {"date": "?", "machine": "?", **result["code"]}
    lines = ["## Where these numbers come from", "", *header_lines(v, result.get("command") or "det report")]
    if result.get("parameters"):
        lines.append(f"- parameters: `{json.dumps(result['parameters'], sort_keys=True)}`")
    lines += ["- `det report` on the logs below reproduces every table (metrics.json `tables`); metrics.csv has every row, "
              "metrics.json every number and each log's full pass parameters.", ""]
    if result["skipped"]:
        lines += ["Skipped:", "", *[f"- {s}" for s in result["skipped"]], ""]
    lines += markdown_table(["log", "sha256", "session", "passes"],
                            [[p["log"], p["sha256"][:12], " ".join(f"{k}={p['session'][k]}" for k in ("speed", "seed") if k in p["session"]),
                              " → ".join(pass_label(q) for q in p["passes"])] for p in result["provenance"]])
    return lines


def markdown(result: dict, title: str = "dettools report", figures: list[tuple[str, str]] = (), preamble: list[str] = ()) -> str:
    """report.md: the tables, the figures (caption, relative path), then where it all came from."""
    lines = [f"# {title}", "", *preamble]
    lines += [f"Mean ± standard deviation across logs; RMSE in degrees against the IMU on the injected window; SSI = 100 (1 - cosine) and ESI "
              f"as in docs/metrics.md (lower is better for both). camera is the raw tracking (no repair), scored on the frames where ArUco still read "
              f"the marker (metrics.csv: covered). {len(result['logs'])} logs.", ""]
    for name, header, body in table_blocks(result):
        lines += [f"### {name}", "", *markdown_table(header, body), ""]
    for caption, rel in figures:
        lines += [f"![{caption}]({rel})", "", f"*{caption}*", ""]
    lines += _provenance_lines(result)
    return "\n".join(lines) + "\n"


# --- files -----------------------------------------------------------------------------------
def csv_text(rows: list[dict], keys: list[str]) -> str:
    """`rows` as CSV with the columns `keys` (other keys left out, missing ones empty)."""
    f = io.StringIO()
    w = csv.DictWriter(f, keys, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return f.getvalue()


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write(result: dict, out: Path, *, title: str = "dettools report", figures: list[tuple[str, str]] = (), preamble: list[str] = (),
          command: str | None = None) -> None:
    """report.md, metrics.csv, detection.csv and metrics.json into the folder `out`; `command`,
    the command line that made the report, is recorded in metrics.json and report.md."""
    if command is not None:
        result = {**result, "command": command}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _atomic(out / "metrics.json", json.dumps(result, indent=1, default=str))
    _atomic(out / "metrics.csv", csv_text(result["rows"], CSV_KEYS))
    if result["detection"]:
        _atomic(out / "detection.csv", csv_text(result["detection"], DETECTION_KEYS))
    _atomic(out / "report.md", markdown(result, title, figures, preamble))


# --- console ---------------------------------------------------------------------------------
def _table(title: str, columns: list[str], rows: list[list[str]]):
    """A rich Table without its outer edge (two columns more for the numbers): the first column
    (names) kept whole, the others right-aligned, their cells wrapping when the console is narrow."""
    from rich.table import Table

    t = Table(title=title, show_edge=False)
    for i, c in enumerate(columns):
        if i == 0:
            t.add_column(c, no_wrap=True)
        else:
            t.add_column(c, justify="right", overflow="fold")
    for row in rows:
        t.add_row(*row)
    return t


def _num(row: dict, k: str) -> str:
    return "-" if row.get(k) is None else f"{row[k]:.2f}"


def per_log_tables(result: dict) -> list:
    """One table per log: every window and method, with the frames it covers."""
    by_log: dict[str, list[dict]] = {}
    for row in result["rows"]:
        by_log.setdefault(row["log"], []).append(row)
    out = []
    for log, rows in by_log.items():
        body = [[row["method"], row["kind"], row["window"], f"{row['covered']}/{row['frames']}", _num(row, "rmse"), _num(row, "ssi"), _num(row, "esi")]
                for row in rows]
        out.append(_table(log, ["method", "kind", "window", "covered", "RMSE", "SSI", "ESI"], body))
    return out


def _stats_by_method(result: dict, dim: str) -> tuple[dict[str, dict], list[tuple]]:
    """({method: {group: {metric: stats}}}, [(group, logs)]) of one grouping: the methods
    table's methods, then the entity table's robot replays."""
    stats_of: dict[str, dict] = {}
    groups = []
    for form in ("methods", "entities"):
        for g in result["tables"].get(f"{form}_by_{dim}", []):
            if form == "methods":
                groups.append((g[dim], g["logs"]))
            for m, v in g.items():
                if m not in (dim, "logs"):
                    stats_of.setdefault(m, {})[g[dim]] = v
    names = [m for m in stats_of if not m.startswith(ROBOT)] + [m for m in stats_of if m.startswith(ROBOT)]
    return {m: stats_of[m] for m in names}, groups


def _entities_caption(names, who: dict) -> str | None:
    shown = [f"{e} = {m}" for e, m in who.items() if m in names]
    return "; ".join(shown) if shown else None


def dimension_tables(result: dict, dim: str) -> list:
    """The across-logs tables of one grouping, methods as rows: one table of the three metrics
    when the logs form one group, else one table per metric with a column per group."""
    stats_of, groups = _stats_by_method(result, dim)
    n = len(result["provenance"])
    where = f" ({n} log{'' if n == 1 else 's'}, mean ± std)"
    if len(groups) == 1:
        g = groups[0][0]
        body = [[m, *[fmt(stats_of[m][g][k]) for k in METRICS]] for m in stats_of]
        tabs = [_table(f"{DIMENSIONS[dim]} {group_label(dim, g)}{where}", ["method", *[METRIC_LABEL[k] for k in METRICS]], body)]
    else:
        tabs = []
        for k in METRICS:
            body = [[m, *[fmt(stats_of[m][g][k]) for g, _ in groups]] for m in stats_of]
            tabs.append(_table(f"{METRIC_LABEL[k]} by {DIMENSIONS[dim]}{where}", ["method", *[f"{group_label(dim, g)} ({c})" for g, c in groups]], body))
    caption = _entities_caption(stats_of, result["tables"].get("entities", ENTITIES))
    for t in tabs:
        t.caption = caption
    return tabs


def detection_table(result: dict):
    """FDD's detection summary, the errors in frames."""
    _, _, body = detection_block(result)
    header = ["anomaly type", "logs", "IoU", "|start err|", "|end err|", "missed", "false"]
    return _table("FDD detection against the injected intervals (errors in frames)", header, body)


def print_tables(result: dict, console) -> None:
    """The report's tables on a rich Console: per log (for a few logs), then across logs for
    every grouping shown, then detection."""
    tabs = per_log_tables(result) if len(result["logs"]) <= PER_LOG_TABLES_UP_TO and result["rows"] else []
    for dim in result["dimensions"]:
        tabs += dimension_tables(result, dim)
    if result.get("bands"):
        title, header, body = bands_block(result)
        tabs.append(_table("Calibrated bands against the IMU, pooled over the anomalous frames", header, body))
    if result["detection_summary"]:
        tabs.append(detection_table(result))
    for t in tabs:
        console.print(t)
