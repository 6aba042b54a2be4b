"""Results files: each benchmark writes results/<name>.md, its table beside where it came from
(dettools version, commit, date, the command, the machine), so that README.md copies its
figures from files a named command wrote (benchmarks/readme.py, `make readme`) instead of
having them typed.

A results file is Markdown:

    # <title>
    - dettools 0.2.0, commit <sha>            (report.provenance.header_lines)
    - made <date> on <cores>, <CPU model>
    - command: `<the command line>`
    <the table>
    <notes>
    ## Headline                               (the rows README's headline table takes)
    | figure | value |
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

from dettools.report.provenance import header_lines, made_here

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
HEADLINE = "## Headline"


def command() -> str:
    """The command line that is running, as a user would type it from the repository root."""
    script = os.path.relpath(os.path.abspath(sys.argv[0]), ROOT)
    return " ".join([".venv/bin/python", script, *map(shlex.quote, sys.argv[1:])])


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table (pipes in cells escaped)."""
    def line(cells):
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"

    return [line(header), "|" + "---|" * len(header), *map(line, rows)]


def write(name: str, title: str, header: list[str], rows: list[list[str]], notes: list[str] = (),
          headline: list[tuple[str, str]] = (), more: list[tuple[str, list[str], list[list[str]]]] = ()) -> Path:
    """results/<name>.md: the title, where it came from, the table, the further tables `more`
    (title, header, rows), the notes, and the headline rows (figure, value) that README's
    headline table copies. Returns the path."""
    lines = [f"# {title}", "", *header_lines(made_here(), command()), "", *markdown_table(header, rows), ""]
    for sub, h, r in more:
        lines += [f"### {sub}", "", *markdown_table(h, r), ""]
    if notes:
        lines += [*notes, ""]
    if headline:
        lines += [HEADLINE, "", *markdown_table(["figure", "value"], [list(h) for h in headline]), ""]
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{name}.md"
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines))
    tmp.replace(path)  # whole or not at all
    print(f"wrote {os.path.relpath(path, ROOT)}")
    return path


def from_rich(table) -> tuple[list[str], list[list[str]]]:
    """A rich Table's header and rows (its cells as plain text), for write()."""
    cols = [[str(c) for c in col.cells] for col in table.columns]
    return [str(col.header) for col in table.columns], [list(r) for r in zip(*cols)]
