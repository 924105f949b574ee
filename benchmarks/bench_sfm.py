"""SfM accuracy on toy scenes against their true poses; prints a table.

    nice -n 10 .venv/bin/python benchmarks/bench_sfm.py --kind pier --views 40 --size 480x360 --seed 1

For each scene: registration rate, median / max rotation error (deg) and camera-position error
(% of the scene size = bounding-box diagonal of the true camera centres) after a similarity
alignment of the camera centres, focal error (%), marker scale error (% = |alignment scale - 1|,
the recovered frame is metric so it should need none), wall and CPU time of ``sfm``; and the
model's self-checks (damagemap/sfm/checks.py): ``pieces`` (rigid pieces of the mapped model,
before any rebuild), ``crossing`` (verified pairs contradicted between them) and ``left_out``
(images the rebuild could not register). ``--no-rebuild`` keeps the mapped model as it is.

    .venv/bin/python benchmarks/bench_sfm.py --kind pier --views 28 --seed 0 1 2 3 [--no-rebuild]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np


def evaluate(scene_dir: Path, true_dir: Path) -> dict:
    from damagemap.scene import load_scene
    from damagemap.sfm.accuracy import pose_errors

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est, true = load_scene(scene_dir), load_scene(true_dir)
    true_by = {f.name: f.camera for f in true.frames}
    common = [f for f in est.frames if f.name in true_by]
    e = pose_errors(np.array([f.camera.world_from_camera for f in common]),
                    np.array([true_by[f.name].world_from_camera for f in common]))
    cam0, t0 = common[0].camera, true_by[common[0].name]
    return {"registered": len(common), "total": len(true.frames),
            "rot_med_deg": float(np.median(e["rotation_deg"])), "rot_max_deg": float(np.max(e["rotation_deg"])),
            "pos_med_pct": float(np.median(e["position"]) / e["scene_size"] * 100),
            "pos_max_pct": float(np.max(e["position"]) / e["scene_size"] * 100),
            "focal_err_pct": float(abs(np.sqrt(cam0.fx * cam0.fy) / np.sqrt(t0.fx * t0.fy) - 1) * 100),
            "scale_err_pct": float(abs(e["scale"] - 1) * 100) if est.is_metric else float("nan"),
            "units": est.units, "scene_size_m": e["scene_size"]}


def _checks(checks: dict) -> dict:
    first = checks.get("rebuilt", {}).get("before", checks)
    pieces = "+".join(map(str, first.get("rigid_pieces", []))) + (f"+{len(first['loose_images'])} loose"
                                                                 if first.get("loose_images") else "")
    return {"pieces": pieces, "crossing": len(first.get("contradicted_crossing", [])),
            "left_out": len(checks.get("rebuilt", {}).get("dropped", []))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="pier", choices=["pier", "wall"])
    ap.add_argument("--views", type=int, default=40)
    ap.add_argument("--size", default="480x360")
    ap.add_argument("--seed", type=int, nargs="+", default=[1])
    ap.add_argument("--mapper", default="auto", choices=["auto", "incremental", "global"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="keep scenes under this folder")
    ap.add_argument("--no-rebuild", action="store_true", help="keep the mapped model whatever its checks say")
    args = ap.parse_args(argv)
    w, h = (int(v) for v in args.size.split("x"))

    import PIL.Image  # noqa: F401  (before pycolmap)

    from damagemap.sfm.pipeline import SfmOptions, sfm
    from damagemap.synth import make_scene

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        for seed in args.seed:
            truth = base / f"{args.kind}{args.views}_s{seed}"
            if not (truth / "transforms.json").exists():
                make_scene(truth, kind=args.kind, seed=seed, views=args.views, size=(w, h), markers=True, test_views=0)
            size_m = json.loads((truth / "gt.json").read_text())["markers"][0]["size_m"]
            t0, c0 = time.perf_counter(), time.process_time()
            res = sfm(truth / "images", base / f"{truth.name}_sfm", options=SfmOptions(
                marker_size_m=size_m, mapper=args.mapper, num_threads=args.threads, seed=seed,
                rebuild=not args.no_rebuild))
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            row = evaluate(base / f"{truth.name}_sfm", truth)
            row.update(seed=seed, wall_s=wall, cpu_s=cpu, mapper=res.mapper, reproj_px=res.mean_reprojection_px,
                       markers=res.markers.get("num_markers", 0), **_checks(res.checks))
            rows.append(row)
    cols = [("seed", "{:d}"), ("registered", "{:d}"), ("total", "{:d}"), ("mapper", "{}"), ("reproj_px", "{:.3f}"),
            ("rot_med_deg", "{:.4f}"), ("rot_max_deg", "{:.4f}"), ("pos_med_pct", "{:.4f}"), ("pos_max_pct", "{:.4f}"),
            ("focal_err_pct", "{:.3f}"), ("markers", "{:d}"), ("scale_err_pct", "{:.3f}"), ("wall_s", "{:.1f}"),
            ("cpu_s", "{:.1f}"), ("pieces", "{}"), ("crossing", "{:d}"), ("left_out", "{:d}")]
    print(f"# {args.kind}, {args.views} views {w}x{h}, mapper {args.mapper}, {args.threads} threads"
          f"{', no rebuild' if args.no_rebuild else ''}")
    print("| " + " | ".join(c for c, _ in cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(f.format(r[c]) for c, f in cols) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
