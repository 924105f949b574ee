"""How much of the length error with exact inputs is the image's resolution, not the measurement.

A toy crack's centreline is a random walk with 1 mm steps and heading kinks every 4 mm
(``damagemap.synth.cracks.random_walk``): wiggles a 2 mm pixel cannot show. For each case this
synthesises a scene, runs ``extract`` on its TRUE masks and TRUE depth, and compares each measured
length with the true polyline smoothed along its arc (``damagemap.evaluate.length_at_scale``) at
0.5, 1 and 2 ground-sampling distances (GSD). ``sigma*`` is the smoothing at which the smoothed
truth equals the measured length (``resolved_scale``): if it stays near a fixed number of GSDs
while the GSD changes, the length deficit is the resolution limit, not a bias of the measurement.

    nice -n 10 .venv/bin/python benchmarks/bench_length_scale.py [--cases NAME ...] [--work DIR]

Scenes and outputs are cached under ``--work`` (default /tmp/damagemap_length_scale).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

CASES = {  # name: make_scene arguments
    "pier 2 mm/px": {"kind": "pier", "seed": 0},
    "pier 1 mm/px": {"kind": "pier", "seed": 0, "gsd_m": 0.001, "size": (960, 720), "supersample": 2},
    "pier 4 mm/px": {"kind": "pier", "seed": 0, "gsd_m": 0.004},
    "wall 2 mm/px": {"kind": "wall", "seed": 0},
    "pier 2 mm/px, seed 10": {"kind": "pier", "seed": 10},
}


def run_case(name: str, args: dict, work: Path) -> list[dict]:
    from damagemap.evaluate import evaluate_files, length_at_scale, resolved_scale
    from damagemap.extract import extract
    from damagemap.synth import make_scene

    folder = work / name.replace(" ", "_").replace("/", "").replace(",", "")
    scene, out = folder / "scene", folder / "out"
    t0 = time.perf_counter()
    if not (scene / "gt.json").exists():
        make_scene(scene, **args)
    if not (out / "cracks.json").exists():
        extract(scene, out)
    gt = json.loads((scene / "gt.json").read_text())
    gsd = float(gt["gsd_m"])
    ev = evaluate_files(out / "cracks.json", scene / "gt.json", max_distance_m=max(0.01, 2 * gsd))
    truth = {int(c["id"]): np.asarray(c["polyline"]) for c in gt["cracks"]}
    rows = []
    for m in ev.matches:
        if m.length_m is None:
            rows.append({"case": name, "id": m.true_id, "missed": True})
            continue
        poly, true_len = truth[m.true_id], m.true_length_m
        smoothed = {k: length_at_scale(poly, k * gsd) for k in (0.5, 1.0, 2.0)}
        star = resolved_scale(poly, m.length_m, sigma_max=8 * gsd)
        rows.append({"case": name, "id": m.true_id, "gsd_mm": gsd * 1e3, "true_mm": true_len * 1e3,
                     "err_pct": 100 * (m.length_m / true_len - 1),
                     **{f"err_vs_{k:g}gsd_pct": 100 * (m.length_m / v - 1) for k, v in smoothed.items()},
                     **{f"smooth_{k:g}gsd_pct": 100 * (v / true_len - 1) for k, v in smoothed.items()},
                     "sigma_star_gsd": None if star is None else star / gsd})
    print(f"  {name}: {time.perf_counter() - t0:.0f} s", flush=True)
    return rows


def _med(rows, key):
    v = [r[key] for r in rows if r.get(key) is not None]
    return float(np.median(v)) if v else float("nan")


def _med_abs(rows, key):
    v = [abs(r[key]) for r in rows if r.get(key) is not None]
    return float(np.median(v)) if v else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="*", default=list(CASES), help=f"subset of: {', '.join(CASES)}")
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_length_scale"))
    ap.add_argument("--per-crack", action="store_true", help="also print every crack's row")
    a = ap.parse_args()
    unknown = [c for c in a.cases if c not in CASES]
    if unknown:
        raise SystemExit(f"unknown case(s) {unknown}; known: {list(CASES)}")
    a.work.mkdir(parents=True, exist_ok=True)
    all_rows = {c: run_case(c, CASES[c], a.work) for c in a.cases}
    print("\n| case | cracks | truth smoothed at 0.5 / 1 / 2 GSD (median %) | measured vs truth: median err % "
          "(median abs) | vs truth at 1 GSD: median err % (median abs) | sigma* (GSD): median, range |")
    print("|---|---|---|---|---|---|")
    for c, rows in all_rows.items():
        found = [r for r in rows if not r.get("missed")]
        stars = [r["sigma_star_gsd"] for r in found if r["sigma_star_gsd"] is not None]
        rng = f"{min(stars):.2f}-{max(stars):.2f}" if stars else "-"
        print(f"| {c} | {len(found)}/{len(rows)} | {_med(found, 'smooth_0.5gsd_pct'):+.2f} / "
              f"{_med(found, 'smooth_1gsd_pct'):+.2f} / {_med(found, 'smooth_2gsd_pct'):+.2f} | "
              f"{_med(found, 'err_pct'):+.2f} ({_med_abs(found, 'err_pct'):.2f}) | "
              f"{_med(found, 'err_vs_1gsd_pct'):+.2f} ({_med_abs(found, 'err_vs_1gsd_pct'):.2f}) | "
              f"{_med(found, 'sigma_star_gsd'):.2f}, {rng} ({len(stars)} of {len(found)}) |")
    if a.per_crack:
        print("\n| case | crack | true mm | err % | vs 0.5 / 1 / 2 GSD % | sigma* (GSD) |")
        print("|---|---|---|---|---|---|")
        for rows in all_rows.values():
            for r in rows:
                if r.get("missed"):
                    print(f"| {r['case']} | {r['id']} | missed | | | |")
                    continue
                s = "-" if r["sigma_star_gsd"] is None else f"{r['sigma_star_gsd']:.2f}"
                print(f"| {r['case']} | {r['id']} | {r['true_mm']:.1f} | {r['err_pct']:+.2f} | "
                      f"{r['err_vs_0.5gsd_pct']:+.2f} / {r['err_vs_1gsd_pct']:+.2f} / {r['err_vs_2gsd_pct']:+.2f} | {s} |")


if __name__ == "__main__":
    main()
