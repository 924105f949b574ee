"""The docs' benchmark commands run: every ``benchmarks/X.py [SUB] --flag`` that README.md and the
docs/ sources show names a script that exists and a flag its ``--help`` lists.

``damagemap VERB --flag`` is checked by tests/test_docs_commands.py (in process, fast); this runs
each script's ``--help`` in a subprocess (each imports torch: ~1-3 min for all), so it is a
benchmark, not a test. A word after the script name is taken for a sub-command when
``X.py WORD --help`` succeeds. Scripts named under /tmp in the docs are session scratch, not
kept, and are skipped. Prints one line per mismatch and exits 1 when there is any.

    .venv/bin/python benchmarks/docs_check.py
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = re.compile(r"(?<![\w./-])([\w./-]*/)?([a-z][a-z0-9_]*\.py)([^`|#&\n]*)")
FLAG = re.compile(r"(?<![\w-])--[a-z0-9][a-z0-9-]*")


def doc_files() -> list[Path]:
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "docs" / "benchmarks").glob("*.md"))]
    return [d for d in docs if d.name != "benchmarks.md"]  # collected from docs/benchmarks/


def uses() -> dict[tuple[str, str | None], list[tuple[str, set[str]]]]:
    """(script, first word after it) -> [(where, flags)] for every kept script the docs name."""
    kept = {p.name for p in (ROOT / "benchmarks").glob("*.py")}
    found: dict[tuple[str, str | None], list[tuple[str, set[str]]]] = {}
    for doc in doc_files():
        for number, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
            for m in SCRIPT.finditer(line.replace("\\|", "|")):
                prefix = m.group(1) or ""
                if prefix.startswith("/tmp") or (prefix and not prefix.endswith("benchmarks/")) or m.group(2) not in kept:
                    continue  # a /tmp scratch script, or a package module (export/mesh.py, bench_run.py)
                word = re.match(r"\s+([a-z][a-z_-]*)", m.group(3))
                key = (m.group(2), word.group(1) if word else None)
                found.setdefault(key, []).append((f"{doc.relative_to(ROOT)}:{number}", set(FLAG.findall(m.group(3)))))
    return found


def help_flags(script: str, sub: str | None) -> set[str] | None:
    """The flags ``script [sub] --help`` prints (None when it fails)."""
    for args in ([sub, "--help"], ["--help"]) if sub else (["--help"],):
        r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], capture_output=True,
                           text=True, cwd=ROOT, timeout=300)
        if r.returncode == 0 or (r.stderr.startswith("usage:") and "Traceback" not in r.stderr):
            return set(FLAG.findall(r.stdout + r.stderr)) | {"--help"}
    return None


def main() -> int:
    import argparse

    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    bad = 0
    found = uses()
    for (script, sub), where_flags in sorted(found.items(), key=str):
        have = help_flags(script, sub)
        if have is None:
            print(f"{where_flags[0][0]}: {script} --help fails")
            bad += 1
            continue
        for where, flags in where_flags:
            if flags - have:
                print(f"{where}: {script} takes no {', '.join(sorted(flags - have))}")
                bad += 1
    print(f"{sum(map(len, found.values()))} commands of {len({s for s, _ in found})} scripts checked, {bad} mismatch(es)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
