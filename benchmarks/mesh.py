"""Benchmark of ``damagemap mesh``: time per stage, mesh size and crack area against truth.

Part 1, box clouds (tests/test_mesh.py's box with one 20 mm crack stripe, truth L x w): cloud
size x options (default, face budget, smoothing).
Part 2, a synth toy scene (pier or wall, exact ground truth): cloud from the TRUE depth maps and
masks (fusion.points_from_depth + vote), then make_mesh; truth = sum over cracks of the integral
of the true width along the true polyline. The probability-weighted area on the mesh is
compared with it (the thresholded area, crack_prob >= 0.5, too).

    nice -n 10 .venv/bin/python benchmarks/mesh.py [--scene pier] [--sizes 20000,100000,300000]
        [--scene-dir EXISTING_SYNTH_SCENE] [--cache DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))


def box_rows(sizes: list[int], tmp: Path) -> list[dict]:
    from test_mesh import box_cloud, stripe_area

    from damagemap.export.mesh import make_mesh
    from damagemap.export.ply import write_ply

    rows = []
    for n in sizes:
        pts, nrm, col, sc = box_cloud(n, seed=0)
        cloud = tmp / f"box{n}.ply"
        write_ply(cloud, pts, normals=nrm, colors=col, scalars=sc)
        variants = [("default", {}), ("budget 20k", {"face_budget": 20000}), ("smooth", {"smooth": True}),
                    ("no refinement, 4-point IDW", {"refine_cracks": False, "transfer_k": 4})]
        for name, opts in variants:
            t = time.perf_counter()
            s = make_mesh(cloud, tmp / "m.ply", **opts)
            rows.append({"cloud": f"box {n:,}", "variant": name, "depth": s.depth, "faces": s.n_faces,
                         "poisson_s": s.timings_s["poisson"], "total_s": time.perf_counter() - t,
                         "area_rel_err": s.crack_area / stripe_area() - 1,
                         "thr_rel_err": s.crack_area_thresholded / stripe_area() - 1,
                         "manifold": s.two_manifold})
            print(rows[-1], flush=True)
    return rows


def _true_area(gt: dict) -> float:
    total = 0.0
    for c in gt["cracks"]:
        p, w = np.asarray(c["polyline"]), np.asarray(c["widths_m"])
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        total += float(np.sum(seg * 0.5 * (w[1:] + w[:-1])))
    return total


def fused_cloud(scene: Path, ply: Path) -> tuple[float, float, float]:
    """Write the cloud of ``scene`` fused from its TRUE depth and masks; (spacing, area p, area p>=0.5)."""
    from damagemap.export.ply import write_ply
    from damagemap.fusion import load_views, points_from_depth, vote
    from damagemap.scene import load_scene

    views = load_views(load_scene(scene), masks_dir=scene / "masks", depth_dir=scene / "depth")
    cloud = points_from_depth(views)
    res = vote(cloud.points, cloud.normals, views)
    write_ply(ply, cloud.points, normals=cloud.normals, colors=cloud.colors,
              scalars={"crack_prob": res.prob, "views": res.views}, comments=["units m"])
    h2 = cloud.spacing_m ** 2  # one voxel per point
    return cloud.spacing_m, float(np.sum(res.prob)) * h2, float(np.sum(res.prob >= 0.5)) * h2


VARIANTS = [("default (depth <= 9, refine, nearest)", {}),
            ("no refinement, 4-point IDW", {"refine_cracks": False, "transfer_k": 4}),
            ("face budget 200k", {"face_budget": 200000}), ("face budget 100k", {"face_budget": 100000})]


def scene_rows(kind: str, tmp: Path, scene: Path | None, cache: Path | None) -> list[dict]:
    from damagemap.export.mesh import make_mesh
    from damagemap.synth import make_scene

    if scene is None:
        scene = tmp / kind
        make_scene(scene, kind=kind, seed=0)
    gt = json.loads((scene / "gt.json").read_text())
    truth = _true_area(gt)
    ply = (cache or tmp) / f"{kind}_cloud.ply"
    meta = ply.with_suffix(".json")
    t = time.perf_counter()
    if cache is not None and meta.is_file() and ply.is_file():  # the fused cloud of an earlier run
        spacing, area_p, area_thr = json.loads(meta.read_text())
    else:
        spacing, area_p, area_thr = fused_cloud(scene, ply)
        meta.write_text(json.dumps([spacing, area_p, area_thr]))
    fuse_s = time.perf_counter() - t
    rows = [{"cloud": f"{kind}: fused cloud itself ({fuse_s:.0f} s)", "variant": "-", "depth": "-", "faces": 0,
             "poisson_s": 0.0, "total_s": 0.0, "area_rel_err": area_p / truth - 1,
             "thr_rel_err": area_thr / truth - 1, "manifold": "-"}]
    for name, opts in VARIANTS:
        t = time.perf_counter()
        s = make_mesh(ply, tmp / f"{kind}_mesh.ply", **opts)
        rows.append({"cloud": f"{kind} ({s.n_points:,} pts)", "variant": name, "depth": s.depth, "faces": s.n_faces,
                     "poisson_s": s.timings_s["poisson"], "total_s": time.perf_counter() - t,
                     "area_rel_err": s.crack_area / truth - 1, "thr_rel_err": s.crack_area_thresholded / truth - 1,
                     "manifold": f"{s.two_manifold}, {s.boundary_edges} boundary edges"}, )
        print(rows[-1], flush=True)
    print(f"{kind}: true crack area {truth * 1e6:.0f} mm², cloud spacing {spacing * 1e3:.2f} mm")
    return rows


def print_table(rows: list[dict]) -> None:
    print("| cloud | variant | depth | faces | Poisson s | total s | crack area (p-weighted) err | "
          "crack area (p>=0.5) err | 2-manifold |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['cloud']} | {r['variant']} | {r['depth']} | {r['faces']:,} | {r['poisson_s']:.1f} | "
              f"{r['total_s']:.1f} | {r['area_rel_err']:+.1%} | {r['thr_rel_err']:+.1%} | {r['manifold']} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="20000,100000,300000")
    ap.add_argument("--scene", default="pier", help="synth kind (pier or wall), or 'none'")
    ap.add_argument("--scene-dir", type=Path, default=None, help="an existing synth scene folder")
    ap.add_argument("--cache", type=Path, default=None, help="folder to keep the fused cloud in")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows = box_rows([int(s) for s in args.sizes.split(",") if s], tmp)
        if args.scene != "none":
            rows += scene_rows(args.scene, tmp, args.scene_dir, args.cache)
    print_table(rows)


if __name__ == "__main__":
    main()
