"""Rebuild docs/benchmarks.md: the headline table (docs/benchmarks/_summary.md) followed by every
stage's benchmark page (docs/benchmarks/<stage>.md), headings demoted one level and relative
image links re-pointed into docs/benchmarks/.

    .venv/bin/python benchmarks/collect_docs.py
"""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "docs"
ORDER = ["extract", "measure", "compare", "fusion", "valid", "synth", "segment", "field", "consensus", "sfm", "mesh",
         "trade", "scaling", "tidy"]
IMAGE = re.compile(r"(!\[[^\]]*\]\()(?!https?:|/)([^)]+\))")  # a relative image link of a page


def main() -> None:
    parts = [(ROOT / "benchmarks" / "_summary.md").read_text().rstrip() + "\n"]
    pages = sorted(p for p in (ROOT / "benchmarks").glob("*.md") if not p.name.startswith("_"))
    pages.sort(key=lambda p: ORDER.index(p.stem) if p.stem in ORDER else len(ORDER))
    for page in pages:
        lines = page.read_text().rstrip().splitlines()
        body = ["#" + ln if ln.startswith("#") else IMAGE.sub(r"\1benchmarks/\2", ln) for ln in lines]
        if not body or not body[0].startswith("##"):
            body.insert(0, f"## {page.stem}")
        parts.append(f"\n<!-- from docs/benchmarks/{page.name} -->\n" + "\n".join(body) + "\n")
    (ROOT / "benchmarks.md").write_text("\n".join(parts))


if __name__ == "__main__":
    main()
