"""`make readme`: copy the results into README.md, so that every figure there is one a named
command wrote (results/<name>.md from the benchmarks, reports/experiments/ from
`make experiments`), never typed by hand.

README.md marks each copied block:

    <!-- copy: results/bench.md -->            the first table of that file
    <!-- copy: FILE#Some heading -->           the first table after the heading "Some heading"
    <!-- copy: headline -->                    one table of every results file's "## Headline" rows
    ...                                        (replaced on every run)
    <!-- end copy -->

Each copied table is followed by a line naming its file, version, commit and command.

    .venv/bin/python benchmarks/readme.py            # rewrite README.md
    .venv/bin/python benchmarks/readme.py --check    # exit 1 if README.md is not what it would write
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BLOCK = re.compile(r"(<!-- copy: (?P<spec>[^>]+?) -->\n)(?P<body>.*?)(<!-- end copy -->)", re.S)
PROVENANCE = re.compile(r"^- dettools (?P<version>\S+), commit (?P<commit>[0-9a-f]{40})", re.M)
COMMAND = re.compile(r"^- command: `(?P<command>[^`]*)`", re.M)


class CopyError(Exception):
    """A copy block names a file or heading that is not there."""


def tables(text: str) -> list[tuple[int, list[str]]]:
    """Every Markdown table in `text`: (offset of its first line, its lines)."""
    out, cur, start, pos = [], [], 0, 0
    for line in text.splitlines(keepends=True):
        if line.startswith("|"):
            if not cur:
                start = pos
            cur.append(line.rstrip("\n"))
        elif cur:
            out.append((start, cur))
            cur = []
        pos += len(line)
    if cur:
        out.append((start, cur))
    return out


def source(rel: str) -> tuple[str, str]:
    """The text of a results file and the line that says where it came from."""
    path = ROOT / rel
    if not path.is_file():
        raise CopyError(f"README.md: copy block names {rel}, which does not exist")
    text = path.read_text()
    p, c = PROVENANCE.search(text), COMMAND.search(text)
    if not p:
        raise CopyError(f"{rel}: no '- dettools VERSION, commit SHA' line")
    where = f"dettools {p['version']}, commit {p['commit'][:7]}" + (f", `{c['command']}`" if c else "")
    return text, f"*From [{rel}]({rel}): {where}.*"


def copy(spec: str) -> str:
    """The body of one copy block."""
    if spec == "headline":
        return headline()
    rel, _, heading = spec.partition("#")
    text, where = source(rel)
    at = 0
    if heading:
        m = re.search(rf"^#+ {re.escape(heading)}\s*$", text, re.M)
        if not m:
            raise CopyError(f"{rel}: no heading '{heading}'")
        at = m.end()
    found = [t for off, t in tables(text) if off >= at]
    if not found:
        raise CopyError(f"{rel}: no table" + (f" after '{heading}'" if heading else ""))
    return "\n".join([*found[0], "", where]) + "\n"


def headline() -> str:
    """Every results file's headline rows in one table: figure, value, and the command and file."""
    rows = ["| figure | value | made by |", "|---|---|---|"]
    for path in sorted((ROOT / "results").glob("*.md")):
        text = path.read_text()
        m = re.search(r"^## Headline\s*$", text, re.M)
        if not m:
            continue
        rel = path.relative_to(ROOT).as_posix()
        c = COMMAND.search(text)
        for line in [t for off, t in tables(text) if off >= m.end()][0][2:]:
            figure, value = [x.strip() for x in line.strip("|").split(" | ")][:2]
            rows.append(f"| {figure} | {value} | `{c['command'] if c else '?'}` ([{path.name}]({rel})) |")
    return "\n".join(rows) + "\n"


def render(readme: str) -> str:
    """README.md with every copy block's body made afresh."""
    return BLOCK.sub(lambda m: m.group(1) + copy(m["spec"].strip()) + m.group(4), readme)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="exit 1 if README.md differs from what this would write")
    a = ap.parse_args()
    old = README.read_text()
    try:
        new = render(old)
    except CopyError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.check:
        if new != old:
            print("README.md: its copied tables differ from the results files; run `make readme`", file=sys.stderr)
            return 1
        return 0
    if new != old:
        README.write_text(new)
        print("README.md: copied tables updated")
    else:
        print("README.md: up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
