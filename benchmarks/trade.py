"""The speed/accuracy trade of extract, measured end to end on toy scenes with exact ground truth.

A thin wrapper of :mod:`damagemap.bench` (the same as ``damagemap bench trade``), kept for the
commands recorded in docs/benchmarks/trade.md. Prints the table; ``--out DIR`` writes trade.md,
trade.csv, trade.json and trade.png there; ``--md`` / ``--png`` / ``--json`` write single files.

    nice -n 10 .venv/bin/python benchmarks/trade.py --scenes 3 --md /tmp/trade.md --png docs/benchmarks/trade.png
    .venv/bin/python benchmarks/trade.py --settings presets --seeds 40 41 42   # unseen seeds
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from damagemap.bench import GRID, evaluate_run, pareto, run_child, summarise, table  # noqa: E402,F401
from damagemap.bench import usage as _usage  # noqa: E402,F401  (bench_scaling.py's import-only baseline)


def main(argv=None) -> None:
    from damagemap.bench import run_trade, settings_from, write_outputs

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=3, help="number of toy scenes (seeds seed0, seed0+1, ...)")
    ap.add_argument("--seed0", type=int, default=20)
    ap.add_argument("--seeds", type=int, nargs="*", help="explicit seeds (overrides --scenes)")
    ap.add_argument("--kind", default="pier")
    ap.add_argument("--views", type=int, default=35)
    ap.add_argument("--size", type=int, nargs=2, default=(480, 360))
    ap.add_argument("--settings", default="grid", help="grid | strnet | presets | field | a JSON file with a list of settings")
    ap.add_argument("--budget", type=float, default=None, help="stop starting new settings after this many seconds")
    ap.add_argument("--no-run", action="store_true", help="only tabulate the finished runs (WORK/rows.jsonl)")
    ap.add_argument("--tol-mm", type=float, default=2.0, help="IoU tolerance (default: one pixel of the scene)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_trade"))
    ap.add_argument("--out", type=Path, help="folder for trade.md, trade.csv, trade.json, trade.png")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--md", type=Path)
    ap.add_argument("--png", type=Path)
    args = ap.parse_args(argv)
    seeds = args.seeds or list(range(args.seed0, args.seed0 + args.scenes))
    result = run_trade(seeds=seeds, settings=settings_from(args.settings), work=args.work, kind=args.kind,
                       views=args.views, size=tuple(args.size), budget_s=args.budget, tol_mm=args.tol_mm,
                       no_run=args.no_run, log=lambda line: print(line, flush=True))
    print(table(result["summary"]))
    if result["skipped"]:
        print(f"not run (budget or --no-run): {', '.join(result['skipped'])}")
    command = "nice -n 10 .venv/bin/python benchmarks/trade.py " + " ".join(argv if argv is not None else sys.argv[1:])
    out = args.out or Path(tempfile.mkdtemp(prefix="trade-"))
    files = write_outputs(out, result, command=command)
    for key, dest in (("md", args.md), ("png", args.png), ("json", args.json)):
        if dest is not None and key in files:
            shutil.copyfile(files[key], dest)
    if args.out is None:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
