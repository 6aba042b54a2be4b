"""The docs' code maps match the tree: docs/repair.md's map names every module and subpackage
of dettools/repair/, and nothing that is not there."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def code_map(doc: Path, top: str) -> set[str]:
    """The paths a doc's code map block lists under `top` (its indentation gives the nesting)."""
    text = doc.read_text()
    block = text[text.index("## Code map"):]
    block = block[block.index("```") + 3:]
    block = block[: block.index("```")]
    paths, stack = set(), []
    for line in block.splitlines():
        m = re.match(r"^( *)(\S+)", line)
        if not m or m[2] == top or m[2].startswith("#"):
            continue
        depth = len(m[1]) // 2 - 1
        stack = stack[:depth] + [m[2].rstrip("/")]
        paths.add("/".join(stack) + ("/" if m[2].endswith("/") else ""))
    return paths


def tree(package: Path) -> set[str]:
    out = set()
    for p in package.rglob("*.py"):
        rel = p.relative_to(package).as_posix()
        if p.name != "__init__.py" or rel == "__init__.py":
            out.add(rel)
    for d in package.rglob("*"):
        if d.is_dir() and (d / "__init__.py").exists():
            out.add(d.relative_to(package).as_posix() + "/")
    return out


def test_repair_code_map_matches_the_tree():
    listed = code_map(ROOT / "docs" / "repair.md", "dettools/repair/")
    have = tree(ROOT / "dettools" / "repair")
    assert listed == have, f"in the tree, not in docs/repair.md: {sorted(have - listed)}; listed, not in the tree: {sorted(listed - have)}"
