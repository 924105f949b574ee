"""Validity masks (transforms.json ``mask_path``, the alpha channel): what an occluder costs with
and without one (damagemap/valid.py).

1. **Field.** The analytic plane of ``tests/test_field_train.py`` (10 training views at 40x30, 2
   clean held-out views); a magenta block (a passer-by) covers 16 % of every training image at a
   place drawn from the seed. Trained four ways with the same config: clean, occluded, occluded
   with a ``mask_path`` file over the block, occluded with the block transparent (alpha 0).
   Held-out PSNR / SSIM of each.
2. **Extract, exact inputs.** A toy scene (true depth, true crack masks) with a crack that is not
   there drawn into the probability masks of the views that see it (``tests/test_valid.py``
   ``false_crack``: a line on the surface, far from the true cracks, as a segmenter marks a cable
   or a passer-by's edge), extracted without and with validity masks over it. Cracks found,
   missed and false against gt.json, and the median length / mean-width errors.
3. **SfM.** The tiny sfm pier of ``tests/conftest.py`` (12 views at 320x240, 0.10 m markers) with
   one 40x50 px poster pasted at a new place in every photo (``tests/test_valid_sfm.py``
   ``carry_poster``: its features match between views but move against the scene): ``sfm`` on
   the clean photos, on the poster photos, and on them with ``--valid-masks``. Registered images,
   scale source, median rotation error and median position error / scene size against the truth.
4. **Passers-by, the whole made-masks path.** A toy scene with a striped box in front of the
   structure in ``--share`` of its training views (:mod:`damagemap.synth.occluders`), segmented
   by STRNet and extracted on its depth maps (which see the box, as a depth sensor would), without
   and with the validity masks; each box in one view (a passer-by) or in 4 consecutive ones
   (``--persist``: someone who stood still); against the scene without boxes. Cracks found / missed / false,
   median length and width errors, and the cloud's points off the true surface (> 5 mm).

    nice -n 5 .venv/bin/python benchmarks/bench_valid.py [--seeds 0 1 2] [--iters 300] \\
        [--kinds pier wall] [--picks 0.25 0.5 0.75] [--poster-seeds 0 1 2] [--share 0.3] [--persist 1 4] [--work DIR]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))


def field_rows(seeds: list[int], iters: int, work: Path) -> list[str]:
    import torch

    from test_field_train import TINY, make_plane_scene
    from test_valid import occlude

    from damagemap.field import train

    torch.set_num_threads(1)
    rows = []
    for seed in seeds:
        for tag in ("clean", "occluded", "masked", "alpha"):
            base = work / f"plane_{seed}_{tag}"
            shutil.rmtree(base, ignore_errors=True)
            root = make_plane_scene(base / "scene")
            if tag != "clean":
                occlude(root, with_valid=tag == "masked", alpha=tag == "alpha", seed=seed)
            t0 = time.perf_counter()
            m = train(root, base / "run", preset="fast", iters=iters, overrides={**TINY, "seed": seed})
            rows.append(f"| {seed} | {tag} | {m['eval']['psnr']:.2f} | {m['eval']['ssim']:.3f} | "
                        f"{time.perf_counter() - t0:.1f} |")
            print(rows[-1], flush=True)
    return rows


def extract_rows(kinds: list[str], picks: list[float], work: Path) -> list[str]:
    from test_valid import false_crack

    from damagemap.evaluate import evaluate_files
    from damagemap.extract import extract
    from damagemap.synth import make_scene

    rows = []
    for kind in kinds:
        clean = work / f"{kind}_0"
        if not (clean / "gt.json").exists():
            make_scene(clean, kind=kind, seed=0)
        for pick in picks:
            for with_valid in (False, True):
                scene = work / f"{kind}_{pick}_{with_valid}"
                shutil.rmtree(scene, ignore_errors=True)
                shutil.rmtree(work / "out", ignore_errors=True)
                false_crack(clean, scene, with_valid=with_valid, pick=pick)
                t0 = time.perf_counter()
                extract(scene, work / "out")
                ev = evaluate_files(work / "out" / "cracks.json", clean / "gt.json")
                rows.append(f"| {kind} 0 | {pick} | {'yes' if with_valid else 'no'} | {ev.found} | {ev.missed} | "
                            f"{len(ev.false_ids)} | {100 * ev.median_abs_length_error_rel():.2f} | "
                            f"{1000 * ev.median_abs_mean_width_error_m():.3f} | {time.perf_counter() - t0:.1f} |")
                print(rows[-1], flush=True)
    return rows


def sfm_rows(seeds: list[int], work: Path) -> list[str]:
    import warnings

    import numpy as np
    from conftest import build_sfm_pier
    from test_valid_sfm import carry_poster

    from damagemap.errors import InputError
    from damagemap.scene import load_scene
    from damagemap.sfm.accuracy import pose_errors
    from damagemap.sfm.pipeline import SfmOptions, sfm

    root = work / "sfm_pier"
    if not (root / "gt.json").exists():
        build_sfm_pier(root)
    true = {f.name: f for f in load_scene(root).frames}
    rows = []
    for seed in seeds:
        base = work / f"poster_{seed}"
        photos = carry_poster(root / "images", base / "photos", base / "valid", seed)
        runs = [("clean", root / "images", None), ("poster", photos, None),
                ("poster, masked", photos, str(work / f"poster_{seed}" / "valid"))]
        for tag, images, masks in runs[(1 if seed != seeds[0] else 0):]:
            out = work / f"poster_{seed}" / tag.replace(", ", "_")
            shutil.rmtree(out, ignore_errors=True)
            t0 = time.perf_counter()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = sfm(images, out, options=SfmOptions(marker_size_m=0.10, valid_masks=masks))
            except InputError as err:
                rows.append(f"| {seed} | {tag} | failed: {err} | | | | {time.perf_counter() - t0:.1f} |")
                print(rows[-1], flush=True)
                continue
            est = load_scene(out)
            e = pose_errors(np.array([f.camera.world_from_camera for f in est.frames]),
                            np.array([true[f.name].camera.world_from_camera for f in est.frames]))
            rows.append(f"| {seed} | {tag} | {res.registered}/12 | {res.poses.scale_source} | "
                        f"{np.median(e['rotation_deg']):.2f} | {np.median(e['position']) / e['scene_size']:.4f} | "
                        f"{time.perf_counter() - t0:.1f} |")
            print(rows[-1], flush=True)
    return rows


def occluder_rows(kinds: list[str], share: float, persist: int, work: Path) -> list[str]:
    import json

    import numpy as np

    from bench_distortion import surface_distance
    from damagemap.evaluate import evaluate_files
    from damagemap.export.ply import read_ply
    from damagemap.extract import extract
    from damagemap.segment.api import segment_folder
    from damagemap.synth import make_scene
    from damagemap.synth.occluders import add_occluders

    rows = []
    for kind in kinds:
        clean = work / f"{kind}_0"
        if not (clean / "gt.json").exists():
            make_scene(clean, kind=kind, seed=0)
        gt = json.loads((clean / "gt.json").read_text())
        for tag in ("no passers-by", "passers-by", "passers-by, masked"):
            scene = work / f"{kind}_occ_{tag.replace(', ', '_').replace(' ', '_')}"
            shutil.rmtree(scene, ignore_errors=True)
            shutil.copytree(clean, scene)
            views = (add_occluders(scene, share=share, seed=0, with_masks=tag.endswith("masked"), persist=persist)
                     if tag != "no passers-by" else [])
            t0 = time.perf_counter()
            segment_folder(scene, scene / "strnet")
            extract(scene, work / "out", masks_dir=scene / "strnet")
            ev = evaluate_files(work / "out" / "cracks.json", clean / "gt.json")
            pts = read_ply(work / "out" / "cloud.ply")["points"]
            off = float(np.mean(surface_distance(pts, gt) > 0.005))
            rows.append(f"| {kind} 0 | {persist} | {tag} | {len(views)} | {ev.found} | {ev.missed} | "
                        f"{len(ev.false_ids)} | {100 * ev.median_abs_length_error_rel():.2f} | "
                        f"{1000 * ev.median_abs_mean_width_error_m():.3f} | {len(pts)} | {100 * off:.2f} | "
                        f"{time.perf_counter() - t0:.1f} |")
            print(rows[-1], flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="occluder places (field part)")
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--kinds", nargs="+", default=["pier", "wall"])
    ap.add_argument("--picks", nargs="+", type=float, default=[0.25, 0.5, 0.75], help="false-line places")
    ap.add_argument("--poster-seeds", nargs="+", type=int, default=[0, 1, 2], help="poster places (sfm part)")
    ap.add_argument("--share", type=float, default=0.3, help="share of the views with a passer-by (part 4)")
    ap.add_argument("--persist", nargs="+", type=int, default=[1, 4], help="views each passer-by stands for (part 4)")
    ap.add_argument("--skip-field", action="store_true")
    ap.add_argument("--skip-occluders", action="store_true")
    ap.add_argument("--skip-sfm", action="store_true")
    ap.add_argument("--skip-extract", action="store_true")
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_valid"))
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    if not a.skip_field:
        print("| seed | training images | held-out PSNR dB | SSIM | s |\n|---|---|---|---|---|", flush=True)
        field_rows(a.seeds, a.iters, a.work)
    if not a.skip_extract:
        print("\n| scene | line at | validity masks | found | missed | false | median length err % | "
              "median width err mm | s |\n|---|---|---|---|---|---|---|---|---|", flush=True)
        extract_rows(a.kinds, a.picks, a.work)
    if not a.skip_sfm:
        print("\n| poster seed | photos | registered | scale | median rotation err deg | median position err / size "
              "| s |\n|---|---|---|---|---|---|---|", flush=True)
        sfm_rows(a.poster_seeds, a.work)
    if not a.skip_occluders:
        print("\n| scene | views a box stands | passers-by | views with a box | found | missed | false "
              "| median length err % | median width err mm | cloud points | off the surface % | s |\n"
              "|---|---|---|---|---|---|---|---|---|---|---|---|", flush=True)
        for persist in a.persist:
            occluder_rows(a.kinds, a.share, persist, a.work)


if __name__ == "__main__":
    main()
