"""Write ``docs/results/README.md`` from the README's "Baselines and results" section:
``python docs/results/sync_readme.py`` (a test checks that the two agree)."""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def results_readme(section: str) -> str:
    """The section as this folder's README: its images relative to this folder, without the
    line that names this file as the source."""
    lines = [ln for ln in section.splitlines() if not ln.startswith("*(Source: ")]
    text = "\n".join(lines).replace("](docs/results/", "](")
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return text.rstrip() + "\n"


def main() -> int:
    text = (ROOT / "README.md").read_text()
    start = text.index("## Baselines and results")
    end = text.index("\n## ", start + 1)
    out = HERE / "README.md"
    out.write_text(results_readme(text[start:end].rstrip() + "\n"))
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
