"""The checks of extract's inputs from other tools: how well the views' depth maps agree
(damagemap.fusion.agreement) and what a depth that disagrees does to extract; crack masks saved
as 0/1 or inverted (damagemap.crack_masks).

Part 1: the agreement of exact toy depth (piers and walls of 4 to 35 views), of trained fields'
depth (``--field-run RUN`` on ``--field-scene``, repeatable, rendered once), and of the pier's and
the wall's exact depth made wrong the ways depth from another tool is: scaled by 0.5-2, in
millimetres, inverse, or with the poses in OpenCV axes. Part 2 (``--skip-extract`` skips it): extract on the 35-view pier with the
true masks and some of those depths: cracks found, false cracks, points, and the warning. Part 3
(``--skip-masks``): extract on the 12-view pier (exact depth) with its true masks, the same as 0/1
and inverted; and STRNet's maps of its crack-free views, which must not look like 0/1 masks.

    nice -n 5 .venv/bin/python benchmarks/bench_input_checks.py [--work DIR] [--field-run RUN --field-scene SCENE]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import time
import warnings
from pathlib import Path

import numpy as np

from damagemap.fusion.agreement import depth_agreement
from damagemap.scene import load_scene, read_depth

SCENES = {  # name: (kind, views, size, gsd_m)
    "pier 35 views": ("pier", 35, (480, 360), None),
    "wall 35 views": ("wall", 35, (480, 360), None),
    "pier 12 views, 240x180": ("pier", 12, (240, 180), None),
    "pier 10 views, 240x180": ("pier", 10, (240, 180), None),
    "pier 8 views, 4 mm/px": ("pier", 8, (240, 180), 0.004),
}
SUBSETS = {"pier 35 views": (12, 6), "pier 10 views, 240x180": (4,), "pier 8 views, 4 mm/px": (4,)}
WRONG = {"x 1.01": lambda z: z * 1.01, "x 1.02": lambda z: z * 1.02, "x 1.05": lambda z: z * 1.05,
         "x 1.1": lambda z: z * 1.1, "x 0.98": lambda z: z * 0.98, "x 0.95": lambda z: z * 0.95,
         "x 2": lambda z: z * 2.0, "x 0.5": lambda z: z * 0.5, "millimetres": lambda z: z * 1000.0,
         "inverse depth": lambda z: 1.0 / z}
WALL_WRONG = ("x 1.02", "x 0.98", "x 1.1", "millimetres")
SPARSE_WRONG = ("x 0.5", "x 2", "millimetres")  # on the 12-view pier at 240x180
OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])


def make(work: Path, name: str) -> Path:
    from damagemap.synth import make_scene

    kind, views, size, gsd = SCENES[name]
    out = work / name.replace(" ", "_").replace(",", "").replace("/", "")
    if not (out / "gt.json").exists():
        extra = {"gsd_m": gsd} if gsd else {}
        make_scene(out, kind=kind, seed=0, views=views, size=size, test_views=0, **extra)
    return out


def views_of(scene_dir: Path, depth_dir: Path | None = None):
    scene = load_scene(scene_dir)
    cams = [f.camera for f in scene.frames]
    return cams, [read_depth(scene.depth_path(f, depth_dir), (f.camera.height, f.camera.width)) for f in scene.frames]


def row(label: str, cams, depths, *, field: bool = False) -> dict:
    t0 = time.perf_counter()
    a = depth_agreement(depths, cams)
    out = {"case": label, **a.as_dict(), "s": time.perf_counter() - t0,
           "warns": a.warning("d", field=field) is not None}
    bad = "-" if a.contradicted is None else f"{a.contradicted * 100:.2f}"
    good = "-" if a.agree is None else f"{a.agree * 100:.1f}"
    close = "-" if a.agree_close is None else f"{a.agree_close * 100:.1f}"
    print(f"| {label} | {bad} | {good} | {close} | {a.comparisons:,} | {a.sampled:,} | {out['s']:.2f} | "
          f"{'yes' if out['warns'] else 'no'} |", flush=True)
    return out


def write_depth(scene_dir: Path, out: Path, fn) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    for p in sorted((scene_dir / "depth").glob("*.npy")):
        np.save(out / p.name, fn(np.load(p)).astype(np.float32))
    return out


def part_agreement(work: Path, field_run: Path | None, field_scene: Path | None) -> list[dict]:
    from damagemap.fusion.stream import evenly_spaced

    print("| depth | contradicted % | agree % | agree %, axes within 50° | comparisons | sampled points | s | warns |")
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for name in SCENES:
        cams, depths = views_of(make(work, name))
        rows.append(row(f"exact, {name}", cams, depths))
        for k in SUBSETS.get(name, ()):
            keep = evenly_spaced(len(cams), k)
            rows.append(row(f"exact, {name}: {k} of them", [cams[i] for i in keep], [depths[i] for i in keep]))
    for run in field_run or []:
        from damagemap.field import render_depth_maps

        cams, _ = views_of(field_scene)
        depths, _ = render_depth_maps(run, cams)
        rows.append(row(f"trained field ({run.name}), {field_scene.name}", cams, depths, field=True))
    pier = make(work, "pier 35 views")
    cams, depths = views_of(pier)
    for label, fn in WRONG.items():
        rows.append(row(f"pier 35, exact {label}", cams, [fn(d) for d in depths]))
    rows.append(row("pier 35, poses in OpenCV axes", [c.with_pose(c.world_from_camera @ OPENCV) for c in cams], depths))
    cams, depths = views_of(make(work, "pier 12 views, 240x180"))
    for label in SPARSE_WRONG:
        rows.append(row(f"pier 12 at 240x180, exact {label}", cams, [WRONG[label](d) for d in depths]))
    cams, depths = views_of(make(work, "wall 35 views"))
    for label in WALL_WRONG:
        rows.append(row(f"wall 35, exact {label}", cams, [WRONG[label](d) for d in depths]))
    return rows


def part_extract(work: Path) -> list[dict]:
    from damagemap.evaluate import evaluate_files
    from damagemap.extract import extract

    pier = make(work, "pier 35 views")
    print("\n| depth given to extract (pier 35 views, true masks) | found | false | points | contradicted % "
          "| warning |")
    print("|---|---|---|---|---|---|")
    rows = []
    for label in ("exact", "x 1.01", "x 1.02", "x 1.05", "x 1.1", "millimetres"):
        depth = pier / "depth" if label == "exact" else write_depth(pier, work / f"depth_{label.replace(' ', '')}",
                                                                      WRONG[label])
        out = work / f"out_{label.replace(' ', '')}"
        res, said = _said(lambda: extract(pier, out, masks_dir=pier / "masks", depth_dir=depth))
        ev = evaluate_files(out / "cracks.json", pier / "gt.json")
        bad = json.loads((out / "summary.json").read_text())["input_checks"]["depth_agreement"]["contradicted"]
        warned = any("depth maps contradict" in m for m in said)
        rows.append({"depth": label, "found": ev.found, "true": len(ev.matches), "false": len(ev.false_ids),
                     "points": res.n_points, "contradicted": bad, "warns": warned})
        print(f"| {label} | {ev.found}/{len(ev.matches)} | {len(ev.false_ids)} | {res.n_points:,} | {bad * 100:.2f} | "
              f"{'yes' if warned else 'no'} |", flush=True)
    return rows


def _said(fn):
    """``fn()``'s result and the messages of the warnings it raised."""
    with warnings.catch_warnings(record=True) as said, contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("always")
        out = fn()
    return out, [str(w.message) for w in said]


def part_masks(work: Path) -> list[dict]:
    from PIL import Image

    from damagemap.crack_masks import mask_set_warnings, mask_stats
    from damagemap.extract import extract
    from damagemap.scene import read_image
    from damagemap.segment.api import segment_images

    pier = make(work, "pier 12 views, 240x180")
    forms = {"true (0-255 coverage)": lambda m: m, "0/1": lambda m: (m >= 128).astype(np.uint8),
             "inverted": lambda m: 255 - m}
    print("\n| masks (pier 12 views, 240x180, exact depth) | cracks | crack points | mean widths mm | warning |")
    print("|---|---|---|---|---|")
    rows = []
    for label, fn in forms.items():
        masks = work / f"masks_{label.split()[0].replace('/', '')}"
        masks.mkdir(exist_ok=True)
        for p in sorted((pier / "masks").glob("*.png")):
            Image.fromarray(fn(np.asarray(Image.open(p)))).save(masks / p.name)
        res, said = _said(lambda: extract(pier, work / f"out_{masks.name}", masks_dir=masks))
        widths = [c["mean_width_m"] * 1000 for c in res.cracks]
        span = f"{min(widths):.1f}-{max(widths):.1f}" if widths else "-"
        note = "; ".join(m.split(": ", 1)[1][:70] for m in said if "mask" in m) or "none"
        rows.append({"masks": label, "cracks": len(res.cracks), "crack_points": res.n_crack_points, "warnings": said})
        print(f"| {label} | {len(res.cracks)} | {res.n_crack_points:,} | {span} | {note} |", flush=True)
    scene = load_scene(pier)
    free = [f for f in scene.frames if not (np.asarray(Image.open(scene.mask_path(f))) >= 128).any()]
    maps = segment_images([read_image(f.image_path) for f in free])
    tops = [int(round(float(m.max()) * 255)) for m in maps]
    said = mask_set_warnings([mask_stats(np.round(m * 255) / 255) for m in maps], "strnet")
    print(f"\nSTRNet on the {len(free)} crack-free views: maxima {tops} of 255; warnings: {said or 'none'}")
    rows.append({"strnet_crack_free_maxima": tops, "warnings": said})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_agreement"))
    ap.add_argument("--field-run", type=Path, action="append", help="a trained run folder whose depth is checked too")
    ap.add_argument("--field-scene", type=Path, help="the scene of --field-run")
    ap.add_argument("--skip-extract", action="store_true")
    ap.add_argument("--skip-masks", action="store_true")
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    result = {"agreement": part_agreement(a.work, a.field_run, a.field_scene)}
    if not a.skip_extract:
        result["extract"] = part_extract(a.work)
    if not a.skip_masks:
        result["masks"] = part_masks(a.work)
    (a.work / "bench_input_checks.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
