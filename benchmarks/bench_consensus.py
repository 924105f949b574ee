"""Consensus-surface benchmarks (damagemap.fusion.consensus): depth error and crack metrics, before/after.

Subcommands (each prints a table; results go to docs/benchmarks/consensus.md):

  maps     fuse a folder of z-depth maps (e.g. a field's, saved with ``render_depth_maps``) into the
           consensus surface, save the ray-cast maps, and compare input and output with the scene's
           true depth (overall, >5 % in front / behind, at crack pixels) and between views.
  extract  ``extract`` with the true masks on given depth maps (``--depth``) or a field run
           (``--run``), without and with ``consensus``, scored against gt.json.
  noise    the scene's TRUE depth with synthetic per-view errors (a per-view scale error plus a
           smooth per-view field, both relative), fused or not, then extract: the mechanism alone.

Wall and CPU seconds and the load average go with every table: the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np


def _load() -> str:
    return "load average %.1f %.1f %.1f" % os.getloadavg()


def _truth(scene):
    from damagemap.scene import read_depth, read_probability_png

    zt = [read_depth(scene.depth_path(f)) for f in scene.frames]
    crack = [read_probability_png(scene.root / "masks" / f"{f.name}.png") > 0.5 for f in scene.frames]
    return zt, crack


def _between_views(cams, depths, step: int = 6, max_pairs: int = 12) -> float:
    """Median |z_j(p) - z| (m) of view i's points p projected into view j's map, same surface only."""
    errs = []
    for i in range(len(cams)):
        pts, _ = cams[i].depth_to_points(np.nan_to_num(depths[i], nan=0.0), stride=step)
        for j in range(i + 1, min(len(cams), i + 1 + max_pairs)):
            uv, z = cams[j].project(pts)
            c, r = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
            ok = (z > 0) & (c >= 0) & (r >= 0) & (c < cams[j].width) & (r < cams[j].height)
            dz = np.abs(depths[j][r[ok], c[ok]] - z[ok])
            errs.append(dz[np.isfinite(dz) & (dz < 0.05 * z[ok])])
    e = np.concatenate(errs) if errs else np.array([np.nan])
    return float(np.median(e)) if e.size else float("nan")


def depth_table(label: str, depths, zt, crack, cams) -> str:
    rel, dz, dzc, valid = [], [], [], []
    for a, t, m in zip(depths, zt, crack):
        tt = np.isfinite(t) & (t > 0)
        ok = tt & np.isfinite(a)
        valid.append(ok.sum() / max(tt.sum(), 1))
        rel.append((a[ok] - t[ok]) / t[ok])
        dz.append(a[ok] - t[ok])
        dzc.append(np.abs(a - t)[ok & m])
    r, d, c = np.concatenate(rel), np.concatenate(dz), np.concatenate(dzc)
    return (f"| {label} | {100 * np.mean(valid):.1f} | {100 * np.median(np.abs(r)):.2f} | {100 * np.percentile(np.abs(r), 90):.1f} "
            f"| {100 * (r < -0.05).mean():.1f} | {100 * (r > 0.05).mean():.1f} | {1e3 * np.median(d):+.2f} "
            f"| {1e3 * np.median(c):.2f} | {1e3 * _between_views(cams, depths):.2f} |")


DEPTH_HEADER = ("| maps | valid % of true surface | median abs rel err % | p90 % | > 5 % in front, % | > 5 % behind, % "
                "| median signed err mm | crack px median abs err mm | between views median abs dz mm |\n"
                "|---|---|---|---|---|---|---|---|---|")


def maps_cmd(args) -> None:
    from damagemap.fusion.consensus import consensus_depths
    from damagemap.scene import load_scene

    scene = load_scene(args.scene)
    cams = [f.camera for f in scene.frames]
    zin = [np.load(Path(args.depth) / f"{f.name}.npy") for f in scene.frames]
    from damagemap.fusion.consensus import filter_consistent

    w0, c0 = time.perf_counter(), time.process_time()
    if args.method == "filter":
        depths = filter_consistent(zin, cams, tol_rel=args.tol_rel, min_agree=args.min_agree)
        what = f"filter tol_rel {args.tol_rel}, min_agree {args.min_agree}"
    else:
        res = consensus_depths(zin, cams, voxel_m=args.voxel_m, trunc_rel=args.trunc_rel, min_views=args.min_views,
                               fill=args.fill, max_front_m=args.max_front_m)
        depths = res.depths
        what = (f"tsdf voxel {res.voxel_m * 1e3:.2f} mm, trunc {res.trunc_m * 1e3:.1f} mm, min_views {args.min_views}, "
                f"fill {args.fill}, max_front_m {args.max_front_m}; {len(res.mesh_vertices):,} mesh vertices")
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for f, z in zip(scene.frames, depths):
        np.save(out / f"{f.name}.npy", z)
    print(f"scene {args.scene}; maps {args.depth} -> {out}; {what}; "
          f"wall {wall:.0f} s, CPU {cpu:.0f} s, peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB; {_load()}")
    zt, crack = _truth(scene)
    print(DEPTH_HEADER)
    print(depth_table(f"input {args.depth}", zin, zt, crack, cams))
    print(depth_table(f"{args.method} {out}", depths, zt, crack, cams))
    print(depth_table("true depth", zt, zt, crack, cams))


def _score(scene_dir, out, label, wall, cpu, res) -> str:
    from damagemap.evaluate import evaluate_files

    ev = evaluate_files(Path(out) / "cracks.json", Path(scene_dir) / "gt.json")
    lengths = ", ".join("-" if m.length_error_rel is None else f"{100 * m.length_error_rel:+.0f}" for m in ev.matches)
    return (f"| {label} | {ev.found}/{len(ev.matches)} | {len(ev.false_ids)} | {100 * ev.median_abs_length_error_rel():.1f} % "
            f"| {1e3 * ev.median_abs_mean_width_error_m():.2f} mm | {lengths} | {res.n_points:,} | {wall:.0f} | {cpu:.0f} "
            f"| {res.timings_s.get('consensus', 0):.0f} |")


SCORE_HEADER = ("| depth | found | false | median abs length err | median abs mean-width err | length err per true crack % "
                "| points | wall s | CPU s | consensus s |\n|---|---|---|---|---|---|---|---|---|---|")


def _extract(scene_dir, out, *, depth=None, run=None, consensus="none", args=None):
    from damagemap.extract import ExtractParams, extract

    params = ExtractParams(field_depth_scale=args.depth_scale, depth_tol_rel=args.depth_tol_rel, consensus=consensus,
                           consensus_trunc_rel=args.trunc_rel, consensus_voxel_m=args.voxel_m,
                           consensus_tol_rel=args.tol_rel)
    w0, c0 = time.perf_counter(), time.process_time()
    res = extract(scene_dir, out, masks_dir=Path(scene_dir) / "masks", depth_dir=depth, run_dir=run, params=params)
    return res, time.perf_counter() - w0, time.process_time() - c0


def extract_cmd(args) -> None:
    src = f"run {args.run}" if args.run else f"maps {args.depth}"
    print(f"scene {args.scene}; {src}; true masks; depth_tol_rel {args.depth_tol_rel}, trunc_rel {args.trunc_rel}; {_load()}")
    print(SCORE_HEADER)
    for method in args.consensus:
        out = Path(args.out) / method.replace("+", "_")
        res, wall, cpu = _extract(args.scene, out, depth=args.depth, run=args.run, consensus=method, args=args)
        print(_score(args.scene, out, f"{src}, consensus {method}", wall, cpu, res), flush=True)
    print(_load())


def _noisy(zt, rel_bias: float, rel_smooth: float, seed: int):
    import cv2

    rng = np.random.default_rng(seed)
    out = []
    for z in zt:
        h, w = z.shape
        coarse = rng.normal(0.0, rel_smooth, (h // 40 + 2, w // 40 + 2)).astype(np.float32)
        field = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
        out.append((z * (1.0 + rng.normal(0.0, rel_bias) + field)).astype(np.float32))
    return out


def noise_cmd(args) -> None:
    from damagemap.fusion.consensus import consensus_depths, filter_consistent
    from damagemap.scene import load_scene

    scene = load_scene(args.scene)
    cams = [f.camera for f in scene.frames]
    zt, crack = _truth(scene)
    zn = _noisy(zt, args.bias, args.smooth, args.seed)
    folder = Path(args.out) / "noisy_maps"
    folder.mkdir(parents=True, exist_ok=True)
    for f, z in zip(scene.frames, zn):
        np.save(folder / f"{f.name}.npy", z)
    w0, c0 = time.perf_counter(), time.process_time()
    res = consensus_depths(zn, cams, voxel_m=args.voxel_m, trunc_rel=args.trunc_rel)
    filtered = filter_consistent(zn, cams, tol_rel=args.tol_rel)
    print(f"scene {args.scene}; TRUE depth x (1 + N(0, {args.bias}) per view + smooth N(0, {args.smooth}) field), seed {args.seed}; "
          f"consensus wall {time.perf_counter() - w0:.0f} s, CPU {time.process_time() - c0:.0f} s; {_load()}")
    print(DEPTH_HEADER)
    print(depth_table("true depth", zt, zt, crack, cams))
    print(depth_table("true + per-view noise", zn, zt, crack, cams))
    print(depth_table("tsdf of the noisy maps", res.depths, zt, crack, cams))
    print(depth_table("filter of the noisy maps", filtered, zt, crack, cams))
    print(SCORE_HEADER)
    runs = [("true depth", Path(args.scene) / "depth", "none")] + [(f"true + noise, consensus {m}", folder, m)
                                                                   for m in args.consensus]
    for label, depth, method in runs:
        out = Path(args.out) / label.replace(" ", "_").replace("+", "p").replace(",", "")
        r, wall, cpu = _extract(args.scene, out, depth=depth, consensus=method, args=args)
        print(_score(args.scene, out, label, wall, cpu, r), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("maps", "extract", "noise"):
        p = sub.add_parser(name)
        p.add_argument("--scene", required=True)
        p.add_argument("--out", required=True)
        p.add_argument("--voxel-m", type=float, default=None)
        p.add_argument("--trunc-rel", type=float, default=0.04)
        p.add_argument("--tol-rel", type=float, default=0.01, help="filter: agreement tolerance (fraction of depth)")
        p.add_argument("--depth-scale", type=float, default=0.5)
        p.add_argument("--depth-tol-rel", type=float, default=0.01)
    m = sub.choices["maps"]
    m.add_argument("--depth", required=True, help="folder of <frame stem>.npy z-depth maps")
    m.add_argument("--method", choices=["tsdf", "filter"], default="tsdf")
    m.add_argument("--min-agree", type=int, default=2, help="filter: views that must agree")
    m.add_argument("--min-views", type=int, default=2)
    m.add_argument("--fill", action="store_true")
    m.add_argument("--max-front-m", type=float, default=None)
    e = sub.choices["extract"]
    e.add_argument("--depth", default=None)
    e.add_argument("--run", default=None)
    for q in (e, sub.choices["noise"]):
        q.add_argument("--consensus", nargs="+", default=["none", "filter", "tsdf", "filter+tsdf"],
                       choices=["none", "filter", "tsdf", "filter+tsdf"])
    n = sub.choices["noise"]
    n.add_argument("--bias", type=float, default=0.015)
    n.add_argument("--smooth", type=float, default=0.005)
    n.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    {"maps": maps_cmd, "extract": extract_cmd, "noise": noise_cmd}[args.cmd](args)


if __name__ == "__main__":
    main()
