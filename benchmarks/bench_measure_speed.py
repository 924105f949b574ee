"""Time the demo's extract after rendering: dense points + voting, then the measure stage.

Works on the output folder of ``make demo`` (``demo_out``: its scene, STRNet masks and trained
field). The field's depth is rendered once at the demo's half size and cached (``--cache``), so
repeated runs time only the CPU work that code changes touch. ``--json`` writes the measured
cracks, to check that a speed-up changed no number (``cmp`` two runs' files)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_measure_speed.py demo_out --cache /tmp/depths.pkl \
        --json /tmp/cracks_new.json [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import json
import pickle
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from damagemap.demo import FIELD_DEPTH_SCALE
    from damagemap.fusion import load_views, points_from_depth, vote
    from damagemap.measure import MeasureParams, measure_cracks
    from damagemap.quality import extract_params, preset
    from damagemap.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demo_out", type=Path, help="output folder of `damagemap demo` (scene/, masks_strnet/, run/)")
    ap.add_argument("--cache", type=Path, default=None, help="pickle of the rendered depth maps (made if missing)")
    ap.add_argument("--json", type=Path, default=None, help="write the measured cracks here")
    ap.add_argument("--profile", action="store_true", help="print the measure stage's cProfile (tottime)")
    a = ap.parse_args()
    params = dataclasses.replace(extract_params(preset("standard")), field_depth_scale=FIELD_DEPTH_SCALE)
    views = load_views(load_scene(a.demo_out / "scene"), masks_dir=a.demo_out / "masks_strnet", depth_dir=None)
    if a.cache is not None and a.cache.is_file():
        views.depths = pickle.loads(a.cache.read_bytes())
    else:
        from damagemap.field import render_depth_maps

        t = time.perf_counter()
        views.depths, _ = render_depth_maps(a.demo_out / "run", views.cameras, min_accumulation=params.min_accumulation,
                                            scale=FIELD_DEPTH_SCALE)
        print(f"render depth {time.perf_counter() - t:.1f} s", flush=True)
        if a.cache is not None:
            a.cache.write_bytes(pickle.dumps(views.depths))
    t = time.perf_counter()
    cloud = points_from_depth(views, voxel_m=params.voxel_m, stride=params.stride)
    votes = vote(cloud.points, cloud.normals, views, depth_tol_rel=params.depth_tol_rel,
                 depth_tol_px=params.depth_tol_px, min_cos=params.min_cos)
    t_vote = time.perf_counter() - t
    profile = cProfile.Profile() if a.profile else None
    t, cpu = time.perf_counter(), time.process_time()
    if profile:
        profile.enable()
    result = measure_cracks(cloud, votes, views, params=MeasureParams().resolved(from_field=True))
    if profile:
        profile.disable()
    print(json.dumps({"points": len(cloud.points), "dense_points_and_voting_s": round(t_vote, 1),
                      "measure_s": round(time.perf_counter() - t, 1), "measure_cpu_s": round(time.process_time() - cpu, 1),
                      "cracks": len(result.cracks)}))
    if a.json is not None:
        a.json.write_text(json.dumps([c.to_dict() for c in result.cracks], default=float, sort_keys=True))
    if profile:
        pstats.Stats(profile).sort_stats("tottime").print_stats(20)


if __name__ == "__main__":
    main()
