"""Cracks measured on RECOVERED poses of an unseen toy scene against truth; prints tables.

    nice -n 10 .venv/bin/python benchmarks/bench_recovered.py --kind pier --seed 21 --views 35

Per scene: ``make_scene(markers=True)`` -> ``damagemap sfm IMAGES --out REC --marker-size M``
(the CLI, images alone: no intrinsics) -> the recovered poses against the true ones (as
``bench_sfm.py``) -> ``extract`` on the recovered scene with the scene's TRUE masks (or, with ``--masks strnet``,
STRNet's masks of the recovered scene's own images) and TRUE
z-depth maps (re-indexed by image name, and undistorted with the estimated camera when sfm
undistorted the images, so they stay aligned with the images of the recovered scene) -> the
measured crack polylines mapped into the true frame by the similarity that aligns the recovered
camera centres onto the true ones -> ``damagemap.evaluate`` against gt.json. Lengths and widths
are compared as measured (the recovered frame's metres, i.e. with the marker scale error left
in). As a baseline, ``extract`` on the TRUE poses with the same inputs runs in the same process:
the difference between the two isolates the effect of the poses.

Z-depth in metres does not depend on the frame, so the true depth maps are valid in the
recovered frame up to the marker scale error (< 0.5 %).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _child_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_sfm_cli(images: Path, out: Path, *, marker_size_m: float, seed: int, threads: int) -> dict:
    cmd = [sys.executable, "-m", "damagemap", "sfm", str(images), "--out", str(out), "--marker-size",
           str(marker_size_m), "--seed", str(seed), "--threads", str(threads)]
    c0, t0 = _child_cpu_s(), time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    wall, cpu = time.perf_counter() - t0, _child_cpu_s() - c0
    if run.returncode != 0:
        raise RuntimeError(f"damagemap sfm failed ({run.returncode}): {run.stderr[-2000:]}")
    summary = next((ln for ln in run.stdout.splitlines() if ln.startswith("registered")), "")
    return {"wall_s": wall, "cpu_s": cpu, "summary": summary}


def true_inputs_for(rec_dir: Path, truth: Path, dst: Path) -> tuple[Path, Path]:
    """Masks and depth maps of ``truth`` for the frames of the recovered scene, by image name.

    When sfm undistorted the images (``transforms.json["sfm"]["undistorted"]``), the true maps
    (which belong to the original photos) are undistorted with the same estimated camera.
    """
    from damagemap.cameras import Camera
    from damagemap.scene import load_scene, read_depth, read_probability_png, write_probability_png
    from damagemap.sfm.undistort import undistort_image

    rec = load_scene(rec_dir)
    info = json.loads((rec_dir / "transforms.json").read_text()).get("sfm", {})
    est = info.get("estimated_camera")
    masks, depth = dst / "masks", dst / "depth"
    masks.mkdir(parents=True, exist_ok=True)
    depth.mkdir(parents=True, exist_ok=True)
    for frame in rec.frames:
        cam = frame.camera
        m = read_probability_png(truth / "masks" / f"{frame.name}.png")
        d = read_depth(truth / "depth" / f"{frame.name}.npy")
        if info.get("undistorted") and est is not None:
            dist_cam = Camera(cam.width, cam.height, est["fx"], est["fy"], est["cx"], est["cy"],
                              cam.world_from_camera, model="OPENCV", distortion=tuple(est["distortion"]))
            m = undistort_image(m.astype(np.float32), dist_cam)
            d = undistort_image(np.nan_to_num(d, nan=0.0).astype(np.float32), dist_cam, nearest=True)
        write_probability_png(masks / f"{frame.name}.png", np.clip(m, 0, 1), bits=16)
        np.save(depth / f"{frame.name}.npy", d.astype(np.float32))
    return masks, depth


def aligned_cracks(cracks_json: Path, scale: float, rot: np.ndarray, trans: np.ndarray) -> list[dict]:
    """cracks.json entries with polylines mapped by x -> scale * rot @ x + trans (sizes as measured)."""
    cracks = json.loads(cracks_json.read_text())["cracks"]
    for c in cracks:
        c["polyline"] = (scale * np.asarray(c["polyline"], float) @ rot.T + trans).tolist()
    return cracks


def strnet_masks(scene_dir: Path, dst: Path) -> Path:
    """STRNet (shipped weights) probability PNGs for the images of ``scene_dir``, in ``dst``."""
    from damagemap.segment import segment_folder

    segment_folder(scene_dir, dst, bits=16, workers=2)
    return dst


def run_one(kind: str, seed: int, views: int, size: tuple[int, int], threads: int, base: Path,
            masks_from: str = "truth") -> dict:
    from bench_sfm import evaluate as pose_eval

    from damagemap.evaluate import evaluate_cracks, evaluate_files
    from damagemap.extract import extract
    from damagemap.scene import load_scene
    from damagemap.sfm.accuracy import similarity_align
    from damagemap.synth import make_scene

    truth, rec = base / f"{kind}{views}_s{seed}", base / f"{kind}{views}_s{seed}_rec"
    if not (truth / "gt.json").exists():
        make_scene(truth, kind=kind, seed=seed, views=views, size=size, markers=True, test_views=0)
    gt = json.loads((truth / "gt.json").read_text())
    sfm_stats = run_sfm_cli(truth / "images", rec, marker_size_m=gt["markers"][0]["size_m"], seed=seed,
                            threads=threads)
    poses = pose_eval(rec, truth)
    masks, depth = true_inputs_for(rec, truth, base / f"{rec.name}_inputs")
    true_masks = None  # the scene's own masks/ for the true-pose baseline
    if masks_from == "strnet":  # the recovered scene's (undistorted) images, segmented like a user's photos
        masks = strnet_masks(rec, base / f"{rec.name}_strnet")
        true_masks = strnet_masks(truth, base / f"{truth.name}_strnet")
    c0, t0 = time.process_time(), time.perf_counter()
    extract(rec, base / f"{rec.name}_out", masks_dir=masks, depth_dir=depth)
    ext_wall, ext_cpu = time.perf_counter() - t0, time.process_time() - c0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est_s, true_s = load_scene(rec), load_scene(truth)
    true_by = {f.name: f.camera.center for f in true_s.frames}
    common = [f for f in est_s.frames if f.name in true_by]
    scale, rot, trans = similarity_align(np.array([f.camera.center for f in common]),
                                         np.array([true_by[f.name] for f in common]))
    ev_rec = evaluate_cracks(aligned_cracks(base / f"{rec.name}_out" / "cracks.json", scale, rot, trans),
                             gt["cracks"])
    extract(truth, base / f"{truth.name}_out", masks_dir=true_masks)  # baseline: true poses, same kind of masks
    ev_true = evaluate_files(base / f"{truth.name}_out" / "cracks.json", truth / "gt.json")
    return {"kind": kind, "seed": seed, "sfm": sfm_stats, "poses": poses, "ev_rec": ev_rec, "ev_true": ev_true,
            "extract_wall_s": ext_wall, "extract_cpu_s": ext_cpu, "align_scale": scale}


def _tables(rows: list[dict]) -> str:
    out = ["| scene | seed | registered | rot med ° | pos med % | focal err % | scale err % | sfm wall s | sfm cpu s "
           "| found (rec / true poses) | false (rec / true) | med abs L err % rec / true | med abs w err mm rec / true |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p, a, b = r["poses"], r["ev_rec"], r["ev_true"]
        out.append(f"| {r['kind']} | {r['seed']} | {p['registered']}/{p['total']} | {p['rot_med_deg']:.4f} | "
                   f"{p['pos_med_pct']:.4f} | {p['focal_err_pct']:.3f} | {p['scale_err_pct']:.3f} | "
                   f"{r['sfm']['wall_s']:.1f} | {r['sfm']['cpu_s']:.1f} | {a.found}/{len(a.matches)} / "
                   f"{b.found}/{len(b.matches)} | {len(a.false_ids)} / {len(b.false_ids)} | "
                   f"{a.median_abs_length_error_rel() * 100:.2f} / {b.median_abs_length_error_rel() * 100:.2f} | "
                   f"{a.median_abs_mean_width_error_m() * 1e3:.3f} / {b.median_abs_mean_width_error_m() * 1e3:.3f} |")
    out += ["", "| scene | seed | crack | true L mm | L mm (rec) | L err % (rec) | L mm (true poses) | L err % (true) "
            "| true w mm | w mm (rec) | w mm (true poses) | match dist mm (rec) |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for m, t in zip(r["ev_rec"].matches, r["ev_true"].matches):
            def fmt(x, k=1e3, f="{:.1f}"):
                return "missed" if x is None else f.format(x * k)
            out.append(f"| {r['kind']} | {r['seed']} | {m.true_id} | {m.true_length_m * 1e3:.1f} | {fmt(m.length_m)} | "
                       f"{fmt(m.length_error_rel, 100, '{:+.2f}')} | {fmt(t.length_m)} | "
                       f"{fmt(t.length_error_rel, 100, '{:+.2f}')} | {m.true_mean_width_m * 1e3:.2f} | "
                       f"{fmt(m.mean_width_m, 1e3, '{:.2f}')} | {fmt(t.mean_width_m, 1e3, '{:.2f}')} | "
                       f"{fmt(m.distance_m if m.measured_id is not None else None, 1e3, '{:.2f}')} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="pier", choices=["pier", "wall"])
    ap.add_argument("--seed", type=int, nargs="+", default=[21])
    ap.add_argument("--views", type=int, default=35)
    ap.add_argument("--size", default="480x360")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="keep scenes under this folder")
    ap.add_argument("--masks", default="truth", choices=["truth", "strnet"],
                    help="true masks, or STRNet's on each scene's own images (photos -> sfm -> segment -> extract)")
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.split("x"))
    import PIL.Image  # noqa: F401  (before pycolmap, DESIGN.md)

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        for seed in args.seed:
            r = run_one(args.kind, seed, args.views, size, args.threads, base, masks_from=args.masks)
            print(f"# {args.kind} seed {seed}: {r['sfm']['summary']}; extract on the recovered poses "
                  f"{r['extract_wall_s']:.1f} s wall, {r['extract_cpu_s']:.1f} s CPU", flush=True)
            rows.append(r)
    print(f"# {args.kind}, {args.views} views {args.size}, sfm from images alone (--marker-size only), "
          f"{args.threads} threads; {args.masks} masks + true z-depth; load average {os.getloadavg()[0]:.1f}")
    print(_tables(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
