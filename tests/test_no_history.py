"""The tree speaks of the project as it is: no numbered session or issue, no commit hash used as
history and no record of rejected attempts in README.md, docs/, dettools/, benchmarks/ or
tests/ (CHANGELOG.md is where versions are told apart; git has the rest)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ["README.md", "docs", "dettools", "benchmarks", "tests"]
SUFFIXES = {".py", ".md", ".json", ".toml", ".sh", ".ts", ".js", ".txt"}
HISTORY = [
    (re.compile(r"\b(session|issue)s?\s+#?\d+", re.I), "a numbered session or issue"),
    (re.compile(r"\b(since|before|until|till|after|prior to|up to)\s+(commit\s+)?[0-9a-f]{7,40}\b", re.I), "a commit hash used as history"),
    (re.compile(r"\btried\b[^\n]{0,120}\bnot kept\b|^#+ *tried\b|\bkept for the record\b", re.I), "a record of rejected attempts"),
]


def scanned_files() -> list[Path]:
    out = []
    for name in SCANNED:
        p = ROOT / name
        files = [p] if p.is_file() else [f for f in p.rglob("*") if f.is_file() and f.suffix in SUFFIXES and "node_modules" not in f.parts]
        out += [f for f in files if f != Path(__file__).resolve()]  # this file spells the patterns out
    return out


def history_lines(text: str) -> list[tuple[int, str, str]]:
    return [(n, what, line.strip()) for n, line in enumerate(text.splitlines(), 1) for rx, what in HISTORY if rx.search(line)]


def test_the_patterns_catch_history_and_pass_the_present():
    # the examples are split so that this file does not read as history itself
    assert history_lines("Session" + " 17 made detect faster") and history_lines("as in issue" + " 4's grid")
    assert history_lines("the half-size decode (si" + "nce cb1a6dc)") and history_lines("an L1 loss was tri" + "ed and n" + "ot kept")
    assert history_lines("### Tri" + "ed and n" + "ot kept") and history_lines("the old table, kept for the rec" + "ord")
    assert not history_lines("a session of 5 s, seed 40000; measured on commit 72ff9f5 (results/bench.md)")
    assert not history_lines("copies of the frames n" + "ot kept; detail() for the rec" + "ord")


def test_no_history_in_the_tree():
    files = scanned_files()
    assert len(files) > 100
    found = [f"{f.relative_to(ROOT)}:{n}: {what}: {line[:100]}" for f in files for n, what, line in history_lines(f.read_text(errors="replace"))]
    assert not found, "\n".join(found)
