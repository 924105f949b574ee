"""bench_edge.py SCENE DEPTH OUT [--sweep-rel R]: per-crack, per-facet diagnosis of the measure stage.

For a synthetic box scene (a toy pier: gt.json with ``bounds``), with its true masks and the given
z-depth maps (e.g. a field's, saved at half size), fuse and vote the cloud as ``extract`` does
(cached in OUT/cloud_votes.npz, so reruns only measure), measure the cracks, and print for every
true crack and every face of the box it runs over (the gt polyline is split by the nearest box
face):

- ``L`` true length on that face (mm);
- ``cloud`` % of the true polyline whose nearest cloud point (within 5 mm) has prob >= 0.5;
- ``inst`` % of it within 5 mm of a point of the matched crack's instance;
- ``pf`` the patch facet that face falls on, its normal's angle to the face's (deg) and the median
  signed distance of the true polyline from that facet's plane (mm, + = in front);
- ``grid`` % of the true polyline over a valid cell of the crack's measurement grid;
- ``vote`` % over a grid cell voted >= 0.5 (3 x 3 max; voted as ``measure_cracks`` votes the grid);
- ``meas`` % within 5 mm of the measured polyline; ``mm`` the measured length on that face.

Also each instance's traces (length, kept or not). The box faces are known only to this script
(from gt.json), never to the measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def _densify(poly: np.ndarray, step: float = 0.002) -> np.ndarray:
    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    s = np.arange(0.0, arc[-1], step)
    return np.stack([np.interp(s, arc, poly[:, k]) for k in range(3)], axis=-1)


def _faces(points: np.ndarray, bounds) -> tuple[np.ndarray, np.ndarray]:
    """Index (0..5: -x, +x, -y, +y, -z, +z) and outward normal of each point's nearest box face."""
    lo, hi = np.asarray(bounds[0]), np.asarray(bounds[1])
    d = np.concatenate([np.abs(points - lo), np.abs(points - hi)], axis=1)[:, [0, 3, 1, 4, 2, 5]]
    face = np.argmin(d, axis=1)
    normal = np.zeros((len(points), 3))
    normal[np.arange(len(points)), face // 2] = np.where(face % 2 == 1, 1.0, -1.0)
    return face, normal


def _cloud_votes(scene_dir: Path, depth: Path, cache: Path):
    from damagemap.extract import ExtractParams
    from damagemap.fusion import DenseCloud, load_views, points_from_depth, vote
    from damagemap.fusion.voting import VoteResult
    from damagemap.scene import load_scene

    scene = load_scene(scene_dir)
    views = load_views(scene, masks_dir=scene_dir / "masks", depth_dir=depth)
    if cache.exists():
        z = np.load(cache)
        cloud = DenseCloud(z["points"], z["normals"], z["colors"], float(z["spacing"]), z["support"])
        return views, cloud, z["prob"]
    p = ExtractParams()
    cloud = points_from_depth(views, voxel_m=p.voxel_m, stride=p.stride)
    votes: VoteResult = vote(cloud.points, cloud.normals, views, depth_tol_rel=p.depth_tol_rel,
                             depth_tol_px=p.depth_tol_px, min_cos=p.min_cos)
    np.savez(cache, points=cloud.points, normals=cloud.normals, colors=cloud.colors, spacing=cloud.spacing_m,
             support=cloud.support, prob=votes.prob)
    return views, cloud, votes.prob


def _frac(mask: np.ndarray) -> str:
    return f"{100.0 * mask.mean():5.0f}" if len(mask) else "    -"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("depth")
    ap.add_argument("out")
    ap.add_argument("--sweep-rel", type=float, default=0.03)
    args = ap.parse_args()
    from scipy.spatial import cKDTree

    import damagemap.measure.cracks as mc
    from damagemap.evaluate import evaluate_cracks
    from damagemap.fusion.voting import VoteResult
    from damagemap.measure import MeasureParams, measure_cracks

    scene, out = Path(args.scene), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    gt = json.loads((scene / "gt.json").read_text())
    w0, c0 = time.perf_counter(), time.process_time()
    views, cloud, prob = _cloud_votes(scene, Path(args.depth), out / "cloud_votes.npz")
    t_cloud = time.perf_counter() - w0
    record = []
    orig = mc._measure_instance

    orig_trace, traced = mc.trace_cracks, []

    def spy(inst, sub, *a, **k):
        traced.clear()
        res = orig(inst, sub, *a, **k)
        record.append((sub.points[inst], res, [tr.length for tr in traced[0]] if traced else []))
        return res

    def spy_trace(*a, **k):
        traced.append(orig_trace(*a, **k))
        return traced[-1]

    mc._measure_instance, mc.trace_cracks = spy, spy_trace
    zeros = np.zeros(len(prob), np.float32)
    votes = VoteResult(prob=prob, views=zeros.astype(np.int32), weight=zeros, confidence=zeros, spread=zeros)
    res = measure_cracks(cloud, votes, views, params=MeasureParams(sweep_rel=args.sweep_rel))
    mc._measure_instance, mc.trace_cracks = orig, orig_trace
    t_all = time.perf_counter() - w0
    cracks = [c.to_dict() for c in res.cracks]
    ev = evaluate_cracks(cracks, gt["cracks"])
    ctree = cKDTree(cloud.points)
    print(f"scene {scene}; depth {args.depth}; sweep_rel {args.sweep_rel}; {len(cloud.points):,} points, "
          f"{len(record)} instances, {len(cracks)} cracks; found {ev.found}/{len(ev.matches)}, false {len(ev.false_ids)}, "
          f"median |length err| {100 * ev.median_abs_length_error_rel():.2f} %, median |width err| "
          f"{1e3 * ev.median_abs_mean_width_error_m():.3f} mm")
    print("| crack | err % | face | L mm | cloud | inst | pf | angle deg | offset mm | grid | vote | meas | mm |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for m, t in zip(ev.matches, gt["cracks"]):
        true = _densify(np.asarray(t["polyline"]))
        face, fnormal = _faces(true, gt["bounds"])
        d, nn = ctree.query(true, distance_upper_bound=0.005)
        voted = np.isfinite(d) & (prob[np.minimum(nn, len(prob) - 1)] >= 0.5)
        crack = cracks[m.measured_id] if m.measured_id is not None else None
        inst_pts, grid = None, None
        if crack is not None:  # the instance and grid whose trace gave this crack
            poly = np.asarray(crack["polyline"])
            for pts, r, _ in record:
                if isinstance(r, tuple) and len(pts) == crack["n_points"]:
                    g, tr = r[0], r[1]
                    if abs(tr.length * g.cell - crack["length_m"]) < 1e-9:
                        inst_pts, grid = pts, g
        err = "miss" if crack is None else f"{100 * m.length_error_rel:+.1f}"
        for f in np.unique(face):
            sel = face == f
            row = [str(t["id"]), err, "-x +x -y +y -z +z".split()[f], f"{0.002 * sel.sum() * 1e3:.0f}", _frac(voted[sel])]
            if crack is None or grid is None:
                print("| " + " | ".join(row + ["-"] * 8) + " |")
                continue
            di, _ = cKDTree(inst_pts).query(true[sel])
            patch = grid.patch
            uv = patch.to_2d(true[sel])
            pf = np.bincount(patch.facet_of(uv), minlength=patch.n_facets).argmax()
            n = patch.normals[pf]
            ang = np.degrees(np.arccos(np.clip(abs(n @ fnormal[sel][0]), -1, 1)))
            o3d, _ = patch.to_3d(uv)
            off = np.median(((true[sel] - o3d) @ n)) * 1e3
            rc = np.round(grid.uv_to_cells(uv)).astype(int)
            inside = (rc >= 0).all(axis=1) & (rc < np.array(grid.shape)).all(axis=1)
            valid = np.zeros(grid.shape, bool).ravel()
            valid[grid.flat] = True
            valid = valid.reshape(grid.shape)
            from damagemap.fusion import vote
            from scipy.ndimage import maximum_filter

            from damagemap.measure.sweep import SWEEP_DEPTH_TOL_REL

            gp = vote(grid.points, grid.normals, views).prob
            if getattr(grid, "off_cloud", None) is not None and grid.off_cloud.any():  # as measure_cracks votes them
                oc = grid.off_cloud
                gp[oc] = vote(grid.points[oc], grid.normals[oc], views, depth_tol_rel=SWEEP_DEPTH_TOL_REL).prob
            img = maximum_filter(grid.image(gp), size=3)
            rcc = np.clip(rc, 0, np.array(grid.shape) - 1)
            on_grid = inside & valid[rcc[:, 0], rcc[:, 1]]
            on_vote = inside & (img[rcc[:, 0], rcc[:, 1]] >= 0.5)
            dm, _ = cKDTree(poly).query(true[sel])
            pface, _ = _faces(poly, gt["bounds"])
            seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
            mm = seg[(pface[1:] == f) & (pface[:-1] == f)].sum() * 1e3
            row += [_frac(di <= 0.005), f"{pf}/{patch.n_facets}", f"{ang:.1f}", f"{off:+.1f}", _frac(on_grid),
                    _frac(on_vote), _frac(dm <= 0.005), f"{mm:.0f}"]
            print("| " + " | ".join(row) + " |")
    from damagemap.evaluate import polyline_distance

    for fid in ev.false_ids:
        fc = cracks[fid]
        near = [(polyline_distance(np.asarray(fc["polyline"]), np.asarray(t["polyline"])), t["id"]) for t in gt["cracks"]]
        d, tid = min((float(a), b) for a, b in near)
        ends = np.asarray(fc["polyline"])[[0, -1]]
        dk = [float(np.median(cKDTree(np.asarray(k["polyline"])).query(np.asarray(fc["polyline"]))[0])) for k in cracks if k["id"] != fid]
        print(f"  median distance to the nearest other measured crack {1e3 * min(dk, default=np.inf):.1f} mm")
        print(f"false crack {fid}: {fc['length_m'] * 1e3:.0f} mm, {fc['faces']} face(s), ends "
              f"{np.round(ends, 3).tolist()}, median distance {d * 1e3:.1f} mm to true crack {tid}")
    print("\ninstances (points, facets, traces mm, kept):")
    for pts, r, lengths in record:
        centre = " ".join(f"{x:+.3f}" for x in pts.mean(axis=0))
        if isinstance(r, tuple):
            g, tr = r[0], r[1]
            print(f"  {len(pts):6d} pts at ({centre}), {g.patch.n_facets} facet(s), traces "
                  f"{', '.join(f'{x * g.cell * 1e3:.0f}' for x in sorted(lengths, reverse=True))} mm, kept "
                  f"{tr.length * g.cell * 1e3:.0f} mm, grid {g.shape}, cell {g.cell * 1e3:.2f} mm")
        else:
            print(f"  {len(pts):6d} pts at ({centre}), {'dropped' if r is None else 'uncovered'}")
    print(f"wall {t_all:.0f} s (cloud+votes {t_cloud:.0f} s), CPU {time.process_time() - c0:.0f} s, "
          f"load {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
