"""Measurement accuracy on synthetic scenes: synth -> fusion (true masks + true depth) -> measure.

    nice -n 10 .venv/bin/python benchmarks/bench_measure.py [--kinds pier wall] [--seeds 0 1 2]
        [--cache DIR]

For each scene (full 480x360, 35 views, 2 mm per pixel, cracks 3-9 mm wide) prints true vs
measured length and mean width per crack (damagemap.evaluate), then the medians over all cracks
and the time of each stage. Scenes (and their fused cloud + votes, ``cloud_votes.pkl``) are written under ``--cache``
(default: a temp dir) and reused by later runs.
"""

from __future__ import annotations

import argparse
import json
import pickle
import tempfile
import time
from pathlib import Path

import numpy as np


def run_scene(folder: Path, kind: str, seed: int) -> tuple[list, dict]:
    from damagemap.evaluate import evaluate_cracks, format_table
    from damagemap.fusion import load_views, points_from_depth, vote
    from damagemap.measure import measure_cracks
    from damagemap.scene import load_scene
    from damagemap.synth import make_scene

    t = {}
    t0 = time.perf_counter()
    if not (folder / "gt.json").exists():
        make_scene(folder, kind=kind, seed=seed)
    t["synth"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    views = load_views(load_scene(folder))
    cached = folder / "cloud_votes.pkl"
    if cached.exists():  # fusion is not what this benchmark measures: reuse it between runs
        cloud, votes = pickle.loads(cached.read_bytes())
    else:
        cloud = points_from_depth(views)
        t["points"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        votes = vote(cloud.points, cloud.normals, views)
        t["vote"] = time.perf_counter() - t0
        cached.write_bytes(pickle.dumps((cloud, votes)))
    t0 = time.perf_counter()
    result = measure_cracks(cloud, votes, views)
    t["measure"] = time.perf_counter() - t0
    truth = json.loads((folder / "gt.json").read_text())["cracks"]
    ev = evaluate_cracks([c.to_dict() for c in result.cracks], truth)
    print(f"\n## {kind} seed {seed}: {len(cloud.points)} points, spacing {cloud.spacing_m * 1e3:.2f} mm; "
          f"found {ev.found}/{len(truth)}, false {len(ev.false_ids)}; "
          + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()))
    print(format_table(ev))
    rows = []
    for m in ev.matches:
        edge = next(c["crosses_edge"] for c in truth if c["id"] == m.true_id)
        rows.append((kind, seed, m, edge))
    return rows, {"found": ev.found, "n": len(truth), "false": len(ev.false_ids), **t}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kinds", nargs="+", default=["pier", "wall"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--cache", type=Path, default=None)
    args = ap.parse_args()
    cache = args.cache or Path(tempfile.mkdtemp(prefix="bench_measure_"))
    rows, scenes = [], []
    for seed in args.seeds:
        for kind in args.kinds:
            r, s = run_scene(cache / f"{kind}{seed}", kind, seed)
            rows += r
            scenes.append((kind, seed, s))
    ok = [r for r in rows if r[2].measured_id is not None]
    le = np.array([r[2].length_error_rel for r in ok])
    we = np.array([r[2].mean_width_error_m for r in ok])
    me = np.array([r[2].max_width_m - r[2].true_max_width_m for r in ok])
    edge = np.array([r[3] for r in ok])
    print("\n## summary")
    print(f"cracks {len(rows)}, found {len(ok)}, false {sum(s['false'] for *_, s in scenes)}")
    print(f"length error: median |rel| {np.median(np.abs(le)) * 100:.2f} %, median signed {np.median(le) * 100:+.2f} %,"
          f" max |rel| {np.max(np.abs(le)) * 100:.2f} %")
    print(f"mean width error: median |abs| {np.median(np.abs(we)) * 1e3:.3f} mm, median signed "
          f"{np.median(we) * 1e3:+.3f} mm, max |abs| {np.max(np.abs(we)) * 1e3:.3f} mm")
    print(f"max width error: median |abs| {np.median(np.abs(me)) * 1e3:.3f} mm")
    if edge.any():
        print(f"over an edge ({edge.sum()}): median |length err| {np.median(np.abs(le[edge])) * 100:.2f} %, "
              f"median |width err| {np.median(np.abs(we[edge])) * 1e3:.3f} mm")
    if (~edge).any():
        print(f"one face ({(~edge).sum()}): median |length err| {np.median(np.abs(le[~edge])) * 100:.2f} %, "
              f"median |width err| {np.median(np.abs(we[~edge])) * 1e3:.3f} mm")


if __name__ == "__main__":
    main()
