"""extract at the extremes, end to end, against exact ground truth: no NaN, no crash, accuracy.

Cases (toy scenes from damagemap.synth, TRUE masks and depth, default ExtractParams unless said):
reference pier (35 views 480x360, 2 mm/px); 0.5 mm/px (wall, 960x720: the wall rig covers the
cracked band at that scale, under a 100 MB image cap so the views stream); 10 mm/px with the
default 3-9 mm cracks (0.3-0.9 px: below the image's resolution) and with 20-40 mm cracks;
1-px-wide cracks (2 mm at 2 mm/px); cracks across a corner (the pier's edge-crossing cracks,
reported from the reference); 8 views; 200 views; the reference moved 1000 m from the origin;
the reference in ECEF (ENU at 47.37 N 8.54 E, 400 m: ~6.37e6 m from the origin, rotated).

Each extract runs in a child process (wall, CPU s, peak RSS). Prints a markdown table.

    nice -n 10 .venv/bin/python benchmarks/bench_extremes.py [--only NAME ...] [--md FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from trade import evaluate_run, run_child  # noqa: E402

REF = {"kind": "pier", "seed": 30, "views": 35, "size": (480, 360)}
CASES = {  # name: (make_scene arguments, move_scene arguments or None, ExtractParams overrides)
    "reference 2 mm/px": (REF, None, {}),
    "0.5 mm/px (wall 960x720, 100 MB cap)": ({"kind": "wall", "seed": 30, "views": 35, "size": (960, 720),
                                              "gsd_m": 0.0005, "supersample": 2}, None, {"max_memory_mb": 100.0}),
    "10 mm/px, cracks 3-9 mm": ({**REF, "gsd_m": 0.01}, None, {}),
    "10 mm/px, cracks 20-40 mm": ({**REF, "gsd_m": 0.01, "crack_width_mm": (20.0, 40.0)}, None, {}),
    "1-px cracks (2 mm at 2 mm/px)": ({**REF, "crack_width_mm": (2.0, 2.0)}, None, {}),
    "8 views": ({**REF, "views": 8}, None, {}),
    "200 views": ({**REF, "views": 200}, None, {}),
    "1000 m from the origin": (REF, {"offset_m": (1000.0, -600.0, 80.0)}, {}),
    "ECEF (~6.37e6 m, rotated)": (REF, "ecef", {}),
}


def scene_for(work: Path, name: str, args: dict, move) -> Path:
    from damagemap.synth import enu_to_ecef, make_scene, move_scene

    import hashlib

    key = json.dumps(args, sort_keys=True)
    base = work / "scenes" / ("s" + hashlib.sha1(key.encode()).hexdigest()[:10])
    if not ((base / "gt.json").exists() and (base / "args.json").exists()
            and (base / "args.json").read_text() == key):
        make_scene(base, test_views=0, **{k: tuple(v) if isinstance(v, list) else v for k, v in args.items()})
        (base / "args.json").write_text(key)
    if move is None:
        return base
    moved = work / "scenes" / (base.name + ("_ecef" if move == "ecef" else "_far"))
    shutil.rmtree(moved, ignore_errors=True)
    shutil.copytree(base, moved)
    if move == "ecef":
        rotation, offset = enu_to_ecef(47.37, 8.54, 400.0)
        move_scene(moved, rotation=rotation, offset_m=offset)
    else:
        move_scene(moved, **move)
    return moved


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="*", help="substrings of case names to run")
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_extremes"))
    ap.add_argument("--tol-mm", type=float, default=None, help="IoU tolerance [default: the scene's mm/px]")
    ap.add_argument("--md", type=Path)
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    lines = ["| case | views | px | mm/px | points M | wall s | CPU s | peak RSS MB | NaN-free | 3D IoU | found | false"
             " | median abs L err % | at 1 px % | median abs w err mm | corner cracks: median abs L err % |", "|" + "---|" * 16]
    for name, (scene_args, move, overrides) in CASES.items():
        if args.only and not any(o in name for o in args.only):
            continue
        t0 = time.perf_counter()
        scene = scene_for(args.work, name, scene_args, move)
        render_s = time.perf_counter() - t0
        gsd = scene_args.get("gsd_m", 0.002)
        out = args.work / "runs" / name.split(" (")[0].replace(" ", "_").replace("/", "_")
        setting = {"stride": 1, "masks": "truth", "_params": overrides}
        try:
            info = run_child("extract", str(scene), str(scene / "masks"), str(out), json.dumps(setting))
        except RuntimeError as err:
            print(f"{name}: FAILED\n{err}")
            lines.append(f"| {name} | FAILED: {str(err).splitlines()[-1][:120]} |")
            continue
        ev = evaluate_run(scene, out, (args.tol_mm or gsd * 1000) / 1000)
        size = scene_args.get("size", (480, 360))
        row = (f"| {name} | {info['n_images']} | {size[0]}x{size[1]} | {gsd * 1000:g} | {info['n_points'] / 1e6:.2f} | "
               f"{info['wall_s']:.1f} | {info['extract_cpu_s']:.1f} | {info['maxrss_mb']:.0f} | "
               f"{'yes' if ev['finite'] else 'NO'} | {ev['iou']:.3f} | {ev['found']}/{ev['n_true']} | {ev['false']} | "
               f"{ev['len_err_pct']:.2f} | {ev['len_err_px_pct']:.2f} | {ev['width_err_mm']:.3f} | {ev['corner_len_err_pct']:.2f} |")
        lines.append(row)
        print(f"{name}: rendered/cached in {render_s:.0f} s, load {os.getloadavg()[0]:.1f}\n{row}", flush=True)
    text = "\n".join(lines)
    print(text)
    if args.md:
        args.md.write_text(text + "\n")
    return None


if __name__ == "__main__":
    np.seterr(all="warn")
    main()
