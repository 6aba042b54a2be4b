"""The committed results: every results file and experiment report names the package's version
and the commit it ran on, and README.md's tables are the copies `make readme` makes of them
(benchmarks/readme.py)."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

from dettools import __version__

ROOT = Path(__file__).resolve().parents[1]


def _readme_module():
    spec = importlib.util.spec_from_file_location("det_readme", ROOT / "benchmarks" / "readme.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


readme = _readme_module()


def committed_results() -> list[Path]:
    return sorted((ROOT / "results").glob("*.md")) + sorted((ROOT / "reports" / "experiments").glob("*/report.md"))


def test_every_committed_result_names_this_version_and_its_commit():
    files = committed_results()
    assert len(files) >= 4, files  # the three experiment reports and make bench's at least
    for f in files:
        m = readme.PROVENANCE.search(f.read_text())
        assert m, f"{f}: no '- dettools VERSION, commit SHA' line"
        assert m["version"] == __version__, f"{f.relative_to(ROOT)} was made by dettools {m['version']}, the package is {__version__}: rerun its command"
        assert re.search(r"^- made \d{4}-\d\d-\d\d on \d+ cores, ", f.read_text(), re.M), f"{f}: no date and machine"


def test_the_experiment_reports_have_the_evidence_and_auto_columns():
    for f in sorted((ROOT / "reports" / "experiments").glob("*/report.md")):
        text = f.read_text()
        assert "+evidence" in text and "| auto |" in text and "| auto+evidence |" in text, f


def test_readme_tables_are_the_results_files_copied():
    text = (ROOT / "README.md").read_text()
    assert len(readme.BLOCK.findall(text)) >= 4  # the headline and the paper's three tables at least
    assert readme.render(text) == text, "README.md's copied tables differ from the results files: run `make readme`"


def test_a_copy_block_takes_the_table_after_its_heading_and_names_where_it_came_from(tmp_path, monkeypatch):
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "x.md").write_text(
        "# X\n\n- dettools 9.9.9, commit " + "a" * 40 + "\n- made 2026-01-01 on 2 cores, cpu\n- command: `make x`\n\n"
        "| a | b |\n|---|---|\n| 1 | 2 |\n\n### second\n\n| c |\n|---|\n| 3 |\n\n## Headline\n\n| figure | value |\n|---|---|\n| speed | 2x |\n")
    monkeypatch.setattr(readme, "ROOT", tmp_path)
    doc = "top\n<!-- copy: results/x.md#second -->\nstale\n<!-- end copy -->\n<!-- copy: headline -->\n<!-- end copy -->\n"
    out = readme.render(doc)
    assert "| c |\n|---|\n| 3 |\n\n*From [results/x.md](results/x.md): dettools 9.9.9, commit aaaaaaa, `make x`.*\n" in out and "stale" not in out
    assert "| speed | 2x | `make x` ([x.md](results/x.md)) |" in out
    assert readme.render(out) == out  # a second run changes nothing
    with pytest.raises(readme.CopyError, match="no heading 'third'"):
        readme.render("<!-- copy: results/x.md#third -->\n<!-- end copy -->\n")
    with pytest.raises(readme.CopyError, match="does not exist"):
        readme.render("<!-- copy: results/y.md -->\n<!-- end copy -->\n")
