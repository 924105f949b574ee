"""Field benchmarks: training throughput per preset, PSNR against wall-clock, attention, depth consistency.

Subcommands (each prints a table; results go to docs/benchmarks/field.md):

  throughput   rays/s of one training step per preset (same ray batch for all), wall and CPU time,
               peak memory; each preset in its own subprocess so memory is its own.
  train        train presets / overrides on a scene for the same budget, print held-out PSNR and
               the PSNR-vs-time history (the speed/accuracy trade; attention vs none).
  consistency  for trained runs: how far the depths of the same surface disagree between views
               (back-project view i's rendered depth, project into view j, compare with j's).
  extract      ``extract --run`` (or --truth) on a toy scene with its true masks, scored against gt.json.

Timing claims are ratios within one run: the machine is shared, so absolute rays/s move with load
(the load average is printed with every table).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _load() -> str:
    return "load average %.1f %.1f %.1f" % os.getloadavg()


def _one_throughput(preset: str, rays: int, steps: int, threads: int, scene: str | None) -> dict:
    import torch

    from damagemap.field.config import preset_config
    from damagemap.field.model import FieldModel
    from damagemap.field.trainer import _step_loss

    torch.set_num_threads(threads)
    preset, _, spec = preset.partition(":")  # "auto:proposal_samples_1=32/proposal_samples_2=16"
    extra = dict(kv.split("=", 1) for kv in spec.split("/") if kv)
    if preset.startswith("auto"):
        from damagemap.field.trainer import _load_images, resolve_config
        from damagemap.scene import load_scene

        sc = load_scene(scene)
        cfg, _ = resolve_config(sc, _load_images(sc)[0], preset="auto", iters=None, overrides={})
        if preset == "auto+attention":
            cfg = cfg.with_overrides({"attention": True, "layers": 2, "layers_color": 2, "hidden": 64, "hidden_color": 64})
    else:
        cfg = preset_config(preset)
    cfg = cfg.with_overrides(extra)
    if extra:
        preset = f"{preset}:{spec}"
    model = FieldModel(cfg, 32)
    optim = torch.optim.Adam(model.parameters(), lr=1e-2, eps=1e-15)
    g = torch.Generator().manual_seed(0)
    o = torch.randn(rays, 3, generator=g) * 0.3
    d = torch.nn.functional.normalize(torch.randn(rays, 3, generator=g), dim=-1)
    rgb, idx = torch.rand(rays, 3, generator=g), torch.randint(0, 32, (rays,), generator=g)

    def step(i):
        loss, _ = _step_loss(model, (o, d, rgb, idx), cfg, i)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()

    step(0)  # warm-up (allocations, Adam state)
    w0, c0 = time.perf_counter(), time.process_time()
    for i in range(steps):
        step(i + 1)
    wall, cpu = (time.perf_counter() - w0) / steps, (time.process_time() - c0) / steps
    n_params = sum(p.numel() for p in model.parameters())
    return {"preset": preset, "rays": rays, "wall_s": wall, "cpu_s": cpu, "rays_per_s": rays / wall,
            "rays_per_cpu_s": rays / cpu, "params": n_params, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "samples": f"{cfg.proposal_samples_1}->{cfg.proposal_samples_2}->{cfg.nerf_samples}",
            "grid": f"{cfg.levels}x2^{cfg.log2_table}"}


def throughput(args) -> None:
    rows = []
    for preset in args.presets.split(","):
        cmd = [sys.executable, __file__, "_one", preset, str(args.rays), str(args.steps), str(args.threads), args.scene or ""]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
        rows.append(json.loads(out))
        print(f"  done {preset}", file=sys.stderr, flush=True)
    base = next((r for r in rows if r["preset"] == "nerfacto"), rows[0])
    print(f"training step of {args.rays} rays, {args.threads} threads, {args.steps} timed steps; {_load()}")
    print(f"{'preset':<16}{'samples':>14}{'grid':>10}{'params':>11}{'wall s':>8}{'rays/s':>9}{'rays/CPU-s':>11}"
          f"{'x nerfacto (CPU)':>17}{'peak RSS MB':>12}")
    for r in rows:
        print(f"{r['preset']:<16}{r['samples']:>14}{r['grid']:>10}{r['params']:>11,}{r['wall_s']:>8.2f}{r['rays_per_s']:>9.0f}"
              f"{r['rays_per_cpu_s']:>11.0f}{r['rays_per_cpu_s'] / base['rays_per_cpu_s']:>17.1f}{r['peak_rss_mb']:>12.0f}")


def train_cmd(args) -> None:
    import torch

    from damagemap.field import train

    torch.set_num_threads(args.threads)
    rows = []
    for spec in args.runs:
        name, _, ov = spec.partition(":")
        preset = name.split("+")[0]
        overrides = dict(kv.split("=") for kv in ov.split(",") if kv) if ov else {}
        overrides.setdefault("max_time_s", str(args.budget_s))
        out = Path(args.out) / name.replace("+", "_")
        t0 = time.perf_counter()
        m = train(args.scene, out, preset=preset, iters=args.iters, overrides=overrides)
        rows.append((name, m, time.perf_counter() - t0))
    print(f"scene {args.scene}; budget {args.budget_s:.0f} s or {args.iters} steps; {args.threads} threads; {_load()}")
    print(f"{'run':<26}{'steps':>7}{'train s':>9}{'rays/s':>9}{'PSNR':>8}{'SSIM':>7}{'MSE':>9}")
    for name, m, _ in rows:
        e = m.get("eval", {})
        print(f"{name:<26}{m['step']:>7}{m['train_time_s']:>9.0f}{m['rays_per_s']:>9.0f}{e.get('psnr', float('nan')):>8.2f}"
              f"{e.get('ssim', float('nan')):>7.3f}{e.get('mse', float('nan')):>9.5f}")
    print("train-batch PSNR (EMA) against wall-clock:")
    for name, m, _ in rows:
        pts = [(h["elapsed_s"], h["train_psnr"]) for h in m["history"]][:: max(1, len(m["history"]) // 8)]
        print(f"  {name:<24}" + "  ".join(f"{t:.0f}s:{p:.1f}" for t, p in pts))


def consistency(args) -> None:
    from damagemap.field import render_depth_maps
    from damagemap.scene import load_scene, read_depth

    scene = load_scene(args.scene)
    idx = np.linspace(0, len(scene.frames) - 1, args.views).round().astype(int)
    frames = [scene.frames[i] for i in idx]
    cams = [f.camera.scaled(args.scale) for f in frames]
    print(f"scene {args.scene}: {len(cams)} views at scale {args.scale}; {_load()}")
    print(f"{'depth source':<34}{'valid %':>8}{'pairs pts':>10}{'median |dz| mm':>15}{'p90 |dz| mm':>12}{'median rel':>11}")
    sources = [("true depth maps", None)] + [(r, r) for r in args.runs]
    for label, run in sources:
        if run is None:
            depths = []
            for f, c in zip(frames, cams):
                full = read_depth(scene.depth_path(f))
                step = round(1 / args.scale)
                depths.append(full[step // 2::step, step // 2::step][: c.height, : c.width])
        else:
            depths, _ = render_depth_maps(Path(run), cams)
        errs, rel, valid = [], [], []
        for i, (ci, di) in enumerate(zip(cams, depths)):
            valid.append(np.isfinite(di).mean())
            pts, _ = ci.depth_to_points(np.nan_to_num(di, nan=0.0))
            for j, (cj, dj) in enumerate(zip(cams, depths)):
                if i == j or len(pts) == 0:
                    continue
                uv, z = cj.project(pts)
                col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
                ok = (z > 0) & (col >= 0) & (row >= 0) & (col < cj.width) & (row < cj.height)
                zj = np.full(len(z), np.nan)
                zj[ok] = dj[row[ok], col[ok]]
                dz = np.abs(z - zj)
                vis = np.isfinite(dz) & (dz < 0.05 * z)  # same surface (not an occluder)
                errs.append(dz[vis])
                rel.append(dz[vis] / z[vis])
        e = np.concatenate(errs) if errs else np.array([np.nan])
        r = np.concatenate(rel) if rel else np.array([np.nan])
        print(f"{label[-34:]:<34}{100 * np.mean(valid):>8.1f}{len(e):>10}{1000 * np.median(e):>15.2f}"
              f"{1000 * np.percentile(e, 90):>12.2f}{np.median(r):>11.4f}")


def extract_cmd(args) -> None:
    """``extract --run`` on a toy scene with its true masks, scored against gt.json."""
    from damagemap.evaluate import evaluate_files, format_table
    from damagemap.extract import ExtractParams, extract

    params = ExtractParams(max_views=args.max_views, field_depth_scale=args.depth_scale,
                           min_accumulation=args.min_accumulation, stride=args.stride, depth_tol_rel=args.depth_tol_rel)
    w0, c0 = time.perf_counter(), time.process_time()
    use_run = not args.truth and args.depth is None
    res = extract(args.scene, args.out, masks_dir=Path(args.scene) / "masks", run_dir=args.run if use_run else None,
                  depth_dir=args.depth, params=params)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    ev = evaluate_files(Path(args.out) / "cracks.json", Path(args.scene) / "gt.json")
    source = "TRUE maps" if args.truth else (f"maps in {args.depth}" if args.depth else f"field {args.run}")
    print(f"scene {args.scene}; depth {source}; true masks; max_views {args.max_views}, depth scale {args.depth_scale}, "
          f"min accumulation {args.min_accumulation}, depth_tol_rel {args.depth_tol_rel}; {_load()}")
    print(format_table(ev))
    print(f"found {ev.found}/{len(ev.matches)}, false {len(ev.false_ids)}, median |length err| "
          f"{ev.median_abs_length_error_rel() * 100:.2f} %, median |mean-width err| {ev.median_abs_mean_width_error_m() * 1e3:.3f} mm; "
          f"{res.n_points:,} points; wall {wall:.0f} s, CPU {cpu:.0f} s; stages " +
          ", ".join(f"{k} {v:.0f} s" for k, v in res.timings_s.items()))


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "_one":
        preset, rays, steps, threads, scene = sys.argv[2:7]
        print(json.dumps(_one_throughput(preset, int(rays), int(steps), int(threads), scene or None)))
        return
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("throughput")
    t.add_argument("--presets", default="nerfacto,auto,fast,modified-1,abm")
    t.add_argument("--rays", type=int, default=1024)
    t.add_argument("--steps", type=int, default=3)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--scene", default=None, help="scene that resolves the auto preset")
    r = sub.add_parser("train")
    r.add_argument("--scene", required=True)
    r.add_argument("--out", required=True)
    r.add_argument("--runs", nargs="+", default=["auto"], help="PRESET[:k=v,k=v] ...")
    r.add_argument("--budget-s", type=float, default=120.0)
    r.add_argument("--iters", type=int, default=100000)
    r.add_argument("--threads", type=int, default=2)
    c = sub.add_parser("consistency")
    c.add_argument("--scene", required=True)
    c.add_argument("--runs", nargs="*", default=[])
    c.add_argument("--views", type=int, default=4)
    c.add_argument("--scale", type=float, default=0.5)
    e = sub.add_parser("extract")
    e.add_argument("--scene", required=True)
    e.add_argument("--run", default=None)
    e.add_argument("--truth", action="store_true", help="use the scene's true depth maps instead of --run")
    e.add_argument("--out", required=True)
    e.add_argument("--max-views", type=int, default=None)
    e.add_argument("--depth-scale", type=float, default=1.0)
    e.add_argument("--min-accumulation", type=float, default=0.5)
    e.add_argument("--stride", type=int, default=1)
    e.add_argument("--depth", default=None, help="a folder of z-depth maps (e.g. the field's, saved by `render --depth`)")
    e.add_argument("--depth-tol-rel", type=float, default=0.01, help="voting visibility tolerance (fraction of depth)")
    args = ap.parse_args()
    {"throughput": throughput, "train": train_cmd, "consistency": consistency, "extract": extract_cmd}[args.cmd](args)


if __name__ == "__main__":
    main()
