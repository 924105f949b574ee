"""Ghost cracks from floaters: a plate in front of every crack, in the depth maps but not the masks.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/bench_ghosts.py [--cache DIR]
        [--plates 15:10,30:20,60:30] [--tilt 45]

A radiance field's floater is density in front of the surface that the images do not show: it is
in the rendered depth maps, not in the masks, so its cloud points take the probability of the
crack behind it. Here the toy pier (seed 0, 35 views, TRUE masks and depth) gets one square plate
per true crack: centred ``gap`` mm in front of the crack's middle along the surface normal, side
``2 x half`` mm, its normal turned ``--tilt`` degrees about the crack's direction, rendered into
every view's depth map where it lies in front. Then fusion and the measure stage as for a field
(``sweep_rel`` 0.03), with the two ghost rules off (``min_path_support=0, ghost_share=None``)
and at their defaults. Each row: found / false against gt.json, the median |length error| of
the found cracks, and what each rule dropped.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def plates_for(truth: list[dict], cloud, gap: float, tilt_deg: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(centre, normal) of one plate per true crack: ``gap`` in front of its middle, turned."""
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud.points)
    out = []
    for c in truth:
        poly = np.asarray(c["polyline"], dtype=np.float64)
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))]
        k = int(np.searchsorted(arc, arc[-1] / 2))
        mid = poly[k]
        tangent = poly[min(k + 1, len(poly) - 1)] - poly[max(k - 1, 0)]
        tangent /= np.linalg.norm(tangent)
        normal = np.asarray(cloud.normals[tree.query(mid)[1]], dtype=np.float64)
        normal /= np.linalg.norm(normal)
        side = np.cross(tangent, normal)  # turn the plate about the crack's direction
        th = math.radians(tilt_deg)
        out.append((mid + gap * normal, math.cos(th) * normal + math.sin(th) * side))
    return out


def main() -> None:
    from damagemap.evaluate import evaluate_cracks
    from damagemap.fusion import load_views, points_from_depth, vote
    from damagemap.measure import MeasureParams, measure_cracks
    from damagemap.scene import load_scene
    from damagemap.synth import make_scene
    from damagemap.synth.floaters import add_plate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=None, help="folder for the scene (made once)")
    ap.add_argument("--plates", default="15:10,30:20,60:30", help="gap:half in mm, comma-separated")
    ap.add_argument("--tilt", type=float, default=45.0, help="plate normal turned from the surface's (deg)")
    a = ap.parse_args()
    folder = (a.cache or Path(tempfile.mkdtemp(prefix="bench_ghosts_"))) / "pier0"
    if not (folder / "gt.json").exists():
        make_scene(folder, kind="pier", seed=0, test_views=0)
    truth = json.loads((folder / "gt.json").read_text())["cracks"]
    clean = load_views(load_scene(folder))
    base = points_from_depth(clean)
    off = MeasureParams(sweep_rel=0.03, min_path_support=0.0, ghost_share=None)
    on = MeasureParams(sweep_rel=0.03)
    print("| plates gap / half mm | tilt | rules | found | false | median abs L err % | unsupported | ghosts | measure s |")
    print("|---|---|---|---|---|---|---|---|---|")
    configs = [(0.0, 0.0)] + [tuple(float(x) / 1000 for x in p.split(":")) for p in a.plates.split(",")]
    for gap, half in configs:
        views = load_views(load_scene(folder))
        if gap > 0:
            for centre, normal in plates_for(truth, base, gap, a.tilt):
                add_plate(views, centre, normal, half)
        cloud = points_from_depth(views)
        votes = vote(cloud.points, cloud.normals, views)
        for name, params in (("off", off), ("on", on)):
            t = time.perf_counter()
            res = measure_cracks(cloud, votes, views, params=params)
            dt = time.perf_counter() - t
            ev = evaluate_cracks([c.to_dict() for c in res.cracks], truth)
            errs = [abs(m.length_error_rel) * 100 for m in ev.matches if m.measured_id is not None]
            label = "none" if gap == 0 else f"{gap * 1e3:g} / {half * 1e3:g}"
            print(f"| {label} | {a.tilt:g} | {name} | {ev.found}/{len(truth)} | {len(ev.false_ids)} | "
                  f"{np.median(errs) if errs else float('nan'):.2f} | {res.unsupported} | {res.ghosts} | {dt:.1f} |",
                  flush=True)


if __name__ == "__main__":
    main()
