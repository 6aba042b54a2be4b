"""Stage 7, report: the DET paper's metrics on every anomalous window of every log, per log and
aggregated (mean and standard deviation across logs), as the paper's tables, in rich tables,
markdown, CSV and JSON.

    result = score(logs)            # every number: rows, aggregate, tables, detection, provenance
    print_tables(result, console)   # the console tables
    write(result, folder)           # report.md, metrics.csv, detection.csv, metrics.json

The parts, one module each: scoring.py (one log: a row per window and method, a row per
injected interval), aggregate.py (statistics across logs and the paper's table forms),
render.py (markdown, CSV, JSON and console tables), provenance.py (the code and the logs the
numbers came from), figures.py (plots like the paper's Fig. 3).
"""

from __future__ import annotations

from pathlib import Path

from dettools.errors import DetError
from dettools.report.aggregate import (
    DIMENSIONS,
    ENTITIES,
    METHOD_ORDER,
    METRICS,
    aggregate,
    detection_summary,
    group_key,
    method_order,
    pivot,
    shown_dimensions,
    stats,
    summarize,
    tables,
)
from dettools.report.provenance import code_version, log_provenance, made_here
from dettools.report.render import METRIC_LABEL, fmt, group_label, markdown, markdown_table, print_tables, table_blocks, write
from dettools.report.scoring import ROBOT, score_log, scored_topics
from dettools.runtime import imap

__all__ = ["DIMENSIONS", "ENTITIES", "METHOD_ORDER", "METRICS", "METRIC_LABEL", "ROBOT", "aggregate", "code_version", "detection_summary",
           "fmt", "group_key", "group_label", "log_provenance", "markdown", "markdown_table", "method_order", "pivot", "print_tables",
           "report", "score", "score_log", "scored_topics", "shown_dimensions", "stats", "summarize", "table_blocks", "tables", "write"]


def _score_one(i: int, path: str) -> tuple[int, tuple[list[dict], list[dict], dict | None, str | None]]:
    """(i, (rows, detection, provenance, None)) for one log, or (i, ([], [], None, why it was
    skipped)). Top level, so that processes and Ray can ship it."""
    try:
        rows, det = score_log(path)
        return i, (rows, det, log_provenance(Path(path)), None)
    except (LookupError, DetError) as e:  # nothing to score, or a log that cannot be read: the others go on
        return i, ([], [], None, str(e))


def score(logs: list[Path], progress=None, jobs: int = 1, ray: str | None = None) -> dict:
    """Every number of a report over `logs`: rows, aggregate, tables, detection, provenance.
    jobs > 1 scores logs in that many processes, ray (auto or an address) as Ray tasks; the
    result is the same, in the logs' order."""
    results: list = [None] * len(logs)
    for k, (i, r) in enumerate(imap(_score_one, [(i, str(p)) for i, p in enumerate(logs)], jobs, ray)):
        results[i] = r
        if progress:
            progress(k + 1, len(logs))
    rows, det, skipped, prov = [], [], [], []
    for a, b, p, why in results:
        if why:
            skipped.append(why)
            continue
        rows += a
        det += b
        prov.append(p)
    return {"code": made_here(), "logs": [str(p) for p in logs], **summarize(rows, det), "skipped": skipped, "provenance": prov}


def report(logs: list[Path], out: Path | None = None, console=None, *, command: str | None = None, progress=None, jobs: int = 1,
           ray: str | None = None) -> dict:
    """Score `logs`; print the tables on `console`; write the report files to `out`."""
    result = score(logs, progress, jobs, ray)
    result["command"] = command
    if console is not None and (result["rows"] or result["detection"]):
        print_tables(result, console)
    if out is not None:
        write(result, Path(out))
    return result
