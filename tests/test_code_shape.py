"""The package's layout rules (docs/log-format.md), read off the source with ast (fast: imports nothing it checks).

- no function in dettools/ over 60 lines (ruff checks arguments, branches and statements; it has
  no rule for length);
- data flows one way: a stage imports only itself, earlier stages and the layers below them all;
- no module imports another's private name (`from dettools.x import _y`);
- inference never imports a training module;
- cli.py stays thin (under 350 lines).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dettools"
MAX_LINES = 60
# The pipeline in order; a module belongs to the first stage whose prefix it has.
STAGES = ["dettools.record", "dettools.inject", "dettools.detect", "dettools.track", "dettools.repair", "dettools.replay",
          "dettools.process", "dettools.live", "dettools.report", "dettools.experiment"]
# Above every stage: the command line and the batch runner's callers.
TOP = ("dettools.cli", "dettools.__main__")


def _modules() -> dict[str, ast.Module]:
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = p.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = ast.parse(p.read_text(encoding="utf-8"), filename=str(p))
    return out


MODULES = _modules()


def _imports(name: str, tree: ast.Module) -> list[tuple[str, list[str]]]:
    """(module imported, names taken from it) for every import in `tree`, relative ones resolved."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name.split(".")[: len(name.split(".")) - node.level + (1 if _is_package(name) else 0)]
                base = ".".join(pkg + ([base] if base else []))
            out.append((base, [a.name for a in node.names]))
    return out


def _is_package(name: str) -> bool:
    return (PACKAGE.parent / Path(*name.split(".")) / "__init__.py").exists()


def _stage(name: str) -> int | None:
    for k, s in enumerate(STAGES):
        if name == s or name.startswith(s + "."):
            return k
    return None


def test_no_function_is_longer_than_60_lines():
    long = []
    for name, tree in MODULES.items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_LINES:
                    long.append(f"{name}.{node.name}: {n} lines")
    assert not long, "functions over 60 lines: " + "; ".join(long)


def test_data_flows_one_way():
    wrong = []
    for name, tree in MODULES.items():
        if name.startswith(TOP):
            continue
        mine = _stage(name)
        for mod, _ in _imports(name, tree):
            theirs = _stage(mod)
            if theirs is not None and (mine is None or theirs > mine):
                wrong.append(f"{name} imports {mod}")
    assert not wrong, "imports against the pipeline's order: " + "; ".join(wrong)


def test_no_module_imports_another_modules_private_name():
    wrong = []
    for name, tree in MODULES.items():
        for mod, names in _imports(name, tree):
            if mod.startswith("dettools") and mod != name:
                wrong += [f"{name} takes {mod}.{n}" for n in names if n.startswith("_") and not n.startswith("__")]
    assert not wrong, "; ".join(wrong)


def test_inference_imports_no_training_module():
    wrong = []
    for name, tree in MODULES.items():
        if not name.startswith("dettools.repair") or "train" in name.rsplit(".", 1)[-1]:
            continue
        for mod, names in _imports(name, tree):
            taken = [mod] + [f"{mod}.{n}" for n in names]
            if any("train" in t.rsplit(".", 1)[-1] for t in taken if t.startswith("dettools.repair")):
                wrong.append(f"{name} imports {mod} {names}")
    assert not wrong, "; ".join(wrong)


@pytest.mark.parametrize("path,limit", [("cli.py", 350)])
def test_the_cli_is_thin(path, limit):
    n = len((PACKAGE / path).read_text(encoding="utf-8").splitlines())
    assert n < limit, f"{path} has {n} lines"
