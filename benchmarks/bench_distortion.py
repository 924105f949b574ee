"""Lens distortion end to end: a toy scene re-imaged through a distorting lens, measured with its
true camera and with the camera an importer that drops ``k3`` would give.

The toy scenes are rendered by pinhole cameras. This benchmark warps each view's image, true mask
and true depth into the same camera with OpenCV distortion (``--distortion k1,k2,p1,p2,k3``): the
distorted view's pixel ``(u, v)`` shows what the pinhole view shows at
``pinhole.normalized_to_pixel(distorted.pixel_to_normalized((u, v)))`` (bilinear for images and
masks, nearest for z-depth, which a ray keeps whatever pixel it lands on). Positive radial terms
keep every distorted pixel inside the pinhole image. Then ``extract`` runs on exact inputs three
times: the pinhole scene, the distorted scene with its true camera, and the distorted scene with
``k3 = 0`` (what damagemap's importers did before session 20).

    nice -n 5 .venv/bin/python benchmarks/bench_distortion.py [--kind pier] [--seed 0] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def distort_scene(src: Path, dst: Path, distortion: tuple[float, ...], *, camera_k3: float | None = None) -> Path:
    """Write ``src`` re-imaged through ``distortion`` into ``dst``; the transforms.json says
    ``camera_k3`` instead of the true k3 when given (the images are the same)."""
    import cv2

    from damagemap.scene import (load_scene, read_depth, read_image, read_probability_png, write_image,
                                 write_probability_png, write_transforms)

    scene = load_scene(src)
    cams, paths = [], []
    for frame in scene.frames:
        pin = frame.camera
        dist = replace(pin, model="OPENCV", distortion=distortion)
        uv = dist.pixel_centers().reshape(-1, 2)
        src_uv = pin.normalized_to_pixel(dist.pixel_to_normalized(uv)) - 0.5  # cv2.remap: pixel centres at integers
        mx = src_uv[:, 0].reshape(pin.height, pin.width).astype(np.float32)
        my = src_uv[:, 1].reshape(pin.height, pin.width).astype(np.float32)
        rel = Path(frame.image_path).relative_to(scene.root)
        img = cv2.remap(read_image(frame.image_path), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        write_image(dst / rel, img)
        mask = read_probability_png(scene.mask_path(frame))
        write_probability_png(dst / "masks" / f"{frame.name}.png",
                              cv2.remap(mask, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT), bits=16)
        depth = read_depth(scene.depth_path(frame))
        warped = cv2.remap(np.nan_to_num(depth, nan=0.0).astype(np.float32), mx, my, cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        (dst / "depth").mkdir(parents=True, exist_ok=True)
        np.save(dst / "depth" / f"{frame.name}.npy", np.where(warped > 0, warped, np.nan).astype(np.float32))
        k3 = distortion[4] if camera_k3 is None else camera_k3
        cams.append(replace(dist, distortion=(*distortion[:4], k3)))
        paths.append(rel.as_posix())
    write_transforms(dst / "transforms.json", cams, paths, units=scene.units, scale_source=scene.scale_source)
    shutil.copy(src / "gt.json", dst / "gt.json")
    return dst


def surface_distance(points: np.ndarray, gt: dict) -> np.ndarray:
    """(N,) distance of cloud points to the toy scene's true surface: its box (gt.json ``bounds``,
    sharp-edged: the rounded edges read a little off) or the ground plane z = 0."""
    lo, hi = np.asarray(gt["bounds"][0], float), np.asarray(gt["bounds"][1], float)
    q = np.abs(points - (lo + hi) / 2) - (hi - lo) / 2
    sdf = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    return np.minimum(np.abs(sdf), np.abs(points[:, 2]))


def corner_shift_px(camera, distortion: tuple[float, ...]) -> float:
    """How far the image corner moves between the camera with and without ``k3`` (pixels)."""
    full = replace(camera, model="OPENCV", distortion=distortion)
    less = replace(full, distortion=(*distortion[:4], 0.0))
    xy = full.pixel_to_normalized(np.array([[0.5, 0.5]]))
    return float(np.linalg.norm(full.normalized_to_pixel(xy) - less.normalized_to_pixel(xy)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kind", default="pier")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--distortion", default="0.05,0.0,0.001,-0.001,0.5", help="k1,k2,p1,p2,k3 (OpenCV order)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_distortion"))
    a = ap.parse_args()
    dist = tuple(float(v) for v in a.distortion.split(","))
    if len(dist) != 5:
        raise SystemExit("--distortion takes five numbers: k1,k2,p1,p2,k3")
    from damagemap.evaluate import evaluate_files
    from damagemap.extract import extract
    from damagemap.scene import load_scene
    from damagemap.synth import make_scene

    base = a.work / f"{a.kind}_{a.seed}"
    pin = base / "pinhole"
    if not (pin / "gt.json").exists():
        make_scene(pin, kind=a.kind, seed=a.seed)
    cam0 = load_scene(pin).cameras[0]
    print(f"distortion {dist}; the corner moves {corner_shift_px(cam0, dist):.2f} px when k3 is dropped "
          f"({cam0.width}x{cam0.height}, f = {cam0.fx:g} px)")
    cases = {"pinhole (as rendered)": pin,
             "distorted, true camera": base / "distorted",
             "distorted, k3 dropped": base / "distorted_k3_dropped"}
    if a.distortion != ap.get_default("distortion"):
        cases = {k: v.parent / f"{v.name}_{'_'.join(map(str, dist))}" if k != "pinhole (as rendered)" else v
                 for k, v in cases.items()}
    rows = []
    for name, scene in cases.items():
        t0 = time.perf_counter()
        if not (scene / "transforms.json").exists():
            distort_scene(pin, scene, dist, camera_k3=0.0 if "dropped" in name else None)
        out = scene.parent / f"{scene.name}_out"
        if not (out / "cracks.json").exists():
            extract(scene, out)
        ev = evaluate_files(out / "cracks.json", scene / "gt.json")
        found = [m for m in ev.matches if m.length_m is not None]
        worst_w = max((abs(m.mean_width_error_m) for m in found), default=float("nan"))
        from damagemap.export.ply import read_ply

        off = surface_distance(read_ply(out / "cloud.ply")["points"], json.loads((scene / "gt.json").read_text()))
        rows.append(f"| {name} | {ev.found}/{len(ev.matches)} | {len(ev.false_ids)} | "
                    f"{100 * ev.median_abs_length_error_rel():.2f} | {100 * ev.median_abs_resolved_length_error_rel():.2f} | "
                    f"{1e3 * ev.median_abs_mean_width_error_m():.3f} | {1e3 * worst_w:.3f} | "
                    f"{json.loads((out / 'summary.json').read_text())['n_points'] / 1e6:.2f} | "
                    f"{' / '.join(f'{1e3 * v:.2f}' for v in np.percentile(off, [50, 90, 99]))} | {time.perf_counter() - t0:.0f} |")
        print(rows[-1], flush=True)
    print("\n| scene | found | false | median abs L err % | at 1 px % | median abs w err mm | worst w err mm | "
          "points (M) | cloud off the true surface, 50 / 90 / 99 % (mm) | s |\n|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
