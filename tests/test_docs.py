"""The README's published figures are the committed results: every row of the regenerated
table (``docs/results/table.md``) and of the paired comparisons (``paired.json``) appears in
the README verbatim, and ``docs/results/README.md`` is the README's results section."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RESULTS = ROOT / "docs" / "results"


def _results_section() -> str:
    text = README.read_text()
    start = text.index("## Baselines and results")
    end = text.index("\n## ", start + 1)
    return text[start:end].rstrip() + "\n"


def test_every_published_table_row_is_in_the_readme() -> None:
    readme = README.read_text()
    rows = [ln for ln in (RESULTS / "table.md").read_text().splitlines() if ln.startswith("|")]
    assert len(rows) > 20
    missing = [r for r in rows if r not in readme]
    assert not missing, f"README table rows differ from docs/results/table.md: {missing[:3]}"


def test_every_paired_comparison_row_is_in_the_readme() -> None:
    readme = README.read_text()
    table = json.loads((RESULTS / "paired.json").read_text())["table"]
    rows = [ln for ln in table.splitlines() if ln.startswith("|")]
    assert len(rows) > 5
    missing = [r for r in rows if r not in readme]
    assert not missing, f"README paired rows differ from paired.json: {missing[:3]}"


def test_results_readme_is_the_readme_results_section() -> None:
    """docs/results/README.md is the README's section with its own relative image paths and
    without the source line (regenerate: ``python docs/results/sync_readme.py``)."""
    spec = importlib.util.spec_from_file_location("sync_readme", RESULTS / "sync_readme.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert (RESULTS / "README.md").read_text() == mod.results_readme(_results_section())
