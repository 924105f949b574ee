"""Session 13's two measure rules, off and on, on the same trained fields: crack errors per setting.

    .venv/bin/python benchmarks/bench_measure_rules.py --cache DIR [--seeds 0,1,2] [--settings 0:0,4:0,4:3]
        [--params "link_gap_m=0;link_gap_m=0.04"]

``DIR`` is a ``bench_demo_spread.py --cache DIR`` folder: a scene, its STRNet masks and one trained
field per seed (``run<seed>``). Each field's depth is rendered once, as the demo renders it (half
size), the cloud built and voted once, and the cracks measured once per setting ``F:V``:

- ``F`` = ``damagemap.measure.grid.FOOTPRINT_DEPTH_SPACINGS`` (a swept cell is kept when the cloud
  lies along its normal within F spacings; 0: off),
- ``V`` = ``damagemap.measure.sweep.SWEEP_MIN_VIEWS`` (the sweep moves a patch only when a median
  of V views vote at its cells; 0: off).

``0:0`` is the code before session 13. ``--params`` adds ``MeasureParams`` variants (``;`` between
variants, ``,`` between ``KEY=VALUE`` pairs of one; empty: the defaults), each measured with every
setting. One row per (seed, setting, variant): found / false, the medians and every crack's length
error; the same field and votes for every row, so rows differ by the rules alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path


def cloud_and_votes(scene_dir: Path, masks: Path, run: Path | None, quality: str):
    """The views, dense cloud and votes of one scene: depth rendered from the trained field ``run``
    at the demo's scale, or the scene's true depth when ``run`` is None."""
    from damagemap.demo import FIELD_DEPTH_SCALE
    from damagemap.extract import select_frames
    from damagemap.field import render_depth_maps
    from damagemap.fusion import load_views, points_from_depth, vote
    from damagemap.quality import extract_params, preset
    from damagemap.scene import load_scene

    p = extract_params(preset(quality))
    scene = select_frames(load_scene(scene_dir), p.max_views)
    views = load_views(scene, masks_dir=masks, depth_dir=None if run is not None else scene_dir / "depth")
    if run is not None:
        p = dataclasses.replace(p, field_depth_scale=FIELD_DEPTH_SCALE)
        views.depths, _ = render_depth_maps(run, views.cameras, device="cpu", min_accumulation=p.min_accumulation,
                                            scale=p.field_depth_scale)
    cloud = points_from_depth(views, voxel_m=p.voxel_m, stride=p.stride)
    votes = vote(cloud.points, cloud.normals, views, depth_tol_rel=p.depth_tol_rel, depth_tol_px=p.depth_tol_px,
                 min_cos=p.min_cos)
    return views, cloud, votes


def main() -> None:
    import json

    import torch

    from damagemap.evaluate import evaluate_cracks
    from damagemap.measure import MeasureParams, grid, measure_cracks, sweep

    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", required=True, help="a bench_demo_spread.py --cache folder")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--settings", default="0:0,4:0,4:3", help="FOOTPRINT_DEPTH_SPACINGS:SWEEP_MIN_VIEWS pairs")
    ap.add_argument("--params", default="", help="MeasureParams variants: KEY=VALUE[,KEY=VALUE][;...]")
    ap.add_argument("--quality", default="standard")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    cache = Path(a.cache)
    truth = json.loads((cache / "scene" / "gt.json").read_text())["cracks"]
    base = MeasureParams().resolved(from_field=True)
    variants = [(v.strip(), dataclasses.replace(base, **_overrides(v))) for v in a.params.split(";")]
    print("| training seed | footprint (spacings) : sweep min views | params | found / false | median length error | "
          "median width error mm | length error per crack % | measure s |\n|---|---|---|---|---|---|---|---|")
    for seed in (int(s) for s in a.seeds.split(",")):
        views, cloud, votes = cloud_and_votes(cache / "scene", cache / "masks_strnet", cache / f"run{seed}", a.quality)
        for setting in a.settings.split(","):
            f, v = (int(x) for x in setting.split(":"))
            grid.FOOTPRINT_DEPTH_SPACINGS, sweep.SWEEP_MIN_VIEWS = f, v
            for label, params in variants:
                t0 = time.perf_counter()
                res = measure_cracks(cloud, votes, views, params=params)
                dt = time.perf_counter() - t0
                ev = evaluate_cracks([c.to_dict() for c in res.cracks], truth)
                per = " / ".join("miss" if m.measured_id is None else f"{100 * m.length_error_rel:+.1f}"
                                 for m in ev.matches)
                print(f"| {seed} | {f}:{v} | {label or 'defaults'} | {ev.found}/{len(ev.matches)} / "
                      f"{len(ev.false_ids)} | {100 * ev.median_abs_length_error_rel():.2f} % | "
                      f"{1000 * ev.median_abs_mean_width_error_m():.3f} | {per} | {dt:.1f} |", flush=True)


def _overrides(text: str) -> dict:
    """``"a=1,b=0.5"`` -> ``{"a": 1.0, "b": 0.5}`` (ints stay ints); ``""`` -> ``{}``."""
    out = {}
    for pair in filter(None, (p.strip() for p in text.split(","))):
        key, value = pair.split("=", 1)
        out[key.strip()] = int(value) if value.strip().lstrip("-").isdigit() else float(value)
    return out


if __name__ == "__main__":
    main()
