"""Run the headline benchmarks (what `make bench` runs) and log each one's output and time.

    .venv/bin/python benchmarks/run_all.py [--full] [--only NAME ...] [--out bench_out] [--list]

The default *quick* suite runs a small version of each stage's benchmark (about 12 min on the
2-core CPU): its tables show the same columns as docs/benchmarks.md on fewer scenes, so a user can
check a machine or a change without the hours the full set takes. ``--full`` runs the commands
that made the headline figures in docs/benchmarks.md (several hours; CrackForest ones need
``../shared/data/crackforest`` and are skipped without it). Each benchmark's stdout and stderr go
to ``OUT/NAME.log``; a summary table (name, exit status, wall seconds, log) is printed at the end
and written to ``OUT/summary.md``. The exit status is 1 when any benchmark failed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CF = ROOT.parent / "shared" / "data" / "crackforest"

# (name, script and arguments, needs CrackForest). One line per stage, in pipeline order.
QUICK = [
    ("synth", "bench_synth.py --quick", False),
    ("sfm", "bench_sfm.py --kind pier --views 20 --size 480x360 --seed 1", False),
    ("segment", "bench_segment.py --methods strnet,classical --toy-small --no-tiled --speed-threads 2", True),
    ("segment_ceiling", "bench_segment_ceiling.py", True),
    ("fusion", "bench_fusion.py --scene wall --points 1000000 --no-reference", False),
    ("extract", "bench_extract.py --kinds pier --seeds 10", False),
    ("mesh", "mesh.py --sizes 20000", False),
]
FULL = [
    ("synth", "bench_synth.py", False),
    ("sfm", "bench_sfm.py --kind pier --views 35 --size 480x360 --seed 21 22 23", False),
    ("segment", "bench_segment.py --threads 1 --methods strnet,tta,classical --toy-small --tta-toy", True),
    ("segment_scale", "bench_segment_scale.py --zooms 1,2,3,4,6,8 --upscale 1,auto", True),
    ("segment_ceiling", "bench_segment_ceiling.py", True),
    ("fusion", "bench_fusion.py --scene wall --points 1000000 4000000", False),
    ("extract", "bench_extract.py --kinds pier wall --seeds 10 11 12", False),
    ("extremes", "bench_extremes.py", False),
    ("compare", "bench_compare.py --kinds pier wall --seeds 0 1", False),
    ("register", "bench_register.py --kinds pier wall --seeds 0 1", False),
    ("register-sfm", "bench_register_sfm.py --kinds pier wall --seeds 0", False),
    ("mesh", "mesh.py", False),
    ("trade_presets", "trade.py --settings presets --seeds 60 61 62", False),
]


def plan(full: bool, only: list[str] | None) -> list[tuple[str, str, bool]]:
    """The benchmarks to run: the chosen suite, filtered by name (unknown names are an error)."""
    suite = FULL if full else QUICK
    if only:
        names = {n for n, _, _ in suite}
        unknown = sorted(set(only) - names)
        if unknown:
            raise SystemExit(f"run_all.py: unknown benchmark {', '.join(unknown)} (have: {', '.join(sorted(names))})")
        suite = [s for s in suite if s[0] in only]
    return suite


def run_one(name: str, cmd: str, out: Path) -> tuple[int, float]:
    """Run ``benchmarks/<cmd>`` with this interpreter, output to ``out/name.log``; (exit status, wall s)."""
    script, *args = cmd.split()
    t0 = time.perf_counter()
    with open(out / f"{name}.log", "w") as log:
        log.write(f"$ {Path(sys.executable).name} benchmarks/{cmd}\n")
        log.flush()
        rc = subprocess.call([sys.executable, str(ROOT / "benchmarks" / script), *args],
                             cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    return rc, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the headline commands (hours) instead of the quick suite")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run only these benchmarks")
    ap.add_argument("--out", type=Path, default=ROOT / "bench_out", help="folder for the logs [bench_out]")
    ap.add_argument("--list", action="store_true", help="print the suite and exit")
    a = ap.parse_args(argv)
    suite = plan(a.full, a.only)
    if a.list:
        for name, cmd, cf in suite:
            print(f"{name:16s} benchmarks/{cmd}" + ("   (needs CrackForest)" if cf else ""))
        return 0
    a.out.mkdir(parents=True, exist_ok=True)
    rows, failed = [], False
    for i, (name, cmd, needs_cf) in enumerate(suite, 1):
        if needs_cf and not CF.is_dir():
            rows.append((name, "skipped (no ../shared/data/crackforest)", 0.0))
            print(f"[{i}/{len(suite)}] {name}: skipped, {CF} is absent", flush=True)
            continue
        print(f"[{i}/{len(suite)}] {name}: benchmarks/{cmd}", flush=True)
        rc, wall = run_one(name, cmd, a.out)
        failed |= rc != 0
        rows.append((name, "ok" if rc == 0 else f"FAILED (exit {rc})", wall))
        print(f"    {rows[-1][1]} in {wall:.0f} s, log {a.out / (name + '.log')}", flush=True)
    table = ["| benchmark | status | wall s | log |", "|---|---|---|---|"]
    table += [f"| {n} | {s} | {w:.0f} | {n}.log |" for n, s, w in rows]
    (a.out / "summary.md").write_text("\n".join(table) + "\n")
    print("\n" + "\n".join(table))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
