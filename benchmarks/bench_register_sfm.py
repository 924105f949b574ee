"""``compare --register`` across two real SfM runs, each in its own frame, against the same comparison in the true frame.

    nice -n 5 .venv/bin/python benchmarks/bench_register_sfm.py [--kinds pier wall] [--seeds 0] [--work DIR]

Before: the toy scene at ``--stage`` from ``--views`` views; after: stage 1 from ``--after-views``
other views; both with ArUco markers. Each capture goes through ``damagemap sfm`` on its images
alone (its own gauge: origin, orientation and the marker scale, with its own pose errors), then
``extract`` on the recovered poses with the scene's TRUE masks and z-depth (as
``bench_recovered.py``). ``compare --register`` then brings the after folder into the before
folder's frame. Printed per scene:

- the residual of the registration against the true relation between the two SfM frames
  (``sim_before^-1 o sim_after``, each ``sim`` the similarity that aligns that run's camera
  centres onto the true ones): its angle, and the largest distance between where the found
  transform and where that relation put the after cracks' vertices;
- how well each SfM run recovered its poses: the median distance of its camera centres from the
  true ones under that similarity (a run that recovered a wrong structure shows here, and then
  the rows say nothing of the registration);
- the two runs' scale mismatch (``scale_after / scale_before - 1``), which a rigid registration
  cannot take out and which reads as length change;
- the rows against the same comparison on the TRUE poses (``extract`` of both captures in the
  true frame, no registration): rows whose status differs, and the largest difference in length
  and mean-width change.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def capture(work: Path, kind: str, seed: int, stage: float, views: int) -> tuple[Path, Path, tuple, float]:
    """(extract output on the recovered poses, extract output on the true poses, the similarity
    (scale, rotation, translation) mapping the recovered frame onto the true one, the median
    distance (m) of the recovered camera centres from the true ones under it)."""
    from bench_recovered import run_sfm_cli, true_inputs_for

    from damagemap.extract import extract
    from damagemap.scene import load_scene
    from damagemap.sfm.accuracy import similarity_align
    from damagemap.synth import make_scene

    truth, rec = work / f"{kind}{seed}_s{stage:g}_v{views}", work / f"{kind}{seed}_s{stage:g}_v{views}_rec"
    if not (truth / "gt.json").exists():
        make_scene(truth, kind=kind, seed=seed, views=views, stage=stage, markers=True, test_views=0)
    gt = json.loads((truth / "gt.json").read_text())
    if not (rec / "transforms.json").exists():
        print(f"    sfm {truth.name}: {run_sfm_cli(truth / 'images', rec, marker_size_m=gt['markers'][0]['size_m'], seed=seed, threads=2)['summary']}",
              flush=True)
    out_rec, out_true = work / f"{rec.name}_out", work / f"{truth.name}_out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if not (out_rec / "cracks.json").exists():
            masks, depth = true_inputs_for(rec, truth, work / f"{rec.name}_inputs")
            extract(rec, out_rec, masks_dir=masks, depth_dir=depth)
        if not (out_true / "cracks.json").exists():
            extract(truth, out_true)
        est, true = load_scene(rec), load_scene(truth)
    true_by = {f.name: f.camera.center for f in true.frames}
    common = [f for f in est.frames if f.name in true_by]
    est_c, true_c = np.array([f.camera.center for f in common]), np.array([true_by[f.name] for f in common])
    scale, rot, trans = similarity_align(est_c, true_c)
    resid = float(np.median(np.linalg.norm(scale * est_c @ rot.T + trans - true_c, axis=1)))
    return out_rec, out_true, (float(scale), rot, trans), resid


def main() -> None:
    from damagemap.compare import compare_files
    from damagemap.register import apply, rotation_angle_deg

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", choices=("pier", "wall"), default=["pier"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--stage", type=float, default=0.9)
    ap.add_argument("--views", type=int, default=35)
    ap.add_argument("--after-views", type=int, default=28)
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_register_sfm"))
    args = ap.parse_args()
    print("| scene | SfM camera centres off the truth, median mm (before / after) | scale mismatch of the two runs | residual: deg, max mm on the after cracks | fitness, rms mm, "
          "grey corr | rows (true poses) | rows whose status differs | max difference: length / mean width "
          "change mm | register s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for kind, seed in ((k, s) for k in args.kinds for s in args.seeds):
        rec_b, true_b, (s_b, r_b, t_b), e_b = capture(args.work, kind, seed, args.stage, args.views)
        rec_a, true_a, (s_a, r_a, t_a), e_a = capture(args.work, kind, seed, 1.0, args.after_views)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = compare_files(true_b, true_a)
            t0 = time.perf_counter()
            cmp = compare_files(rec_b, rec_a, register=True)
            secs = time.perf_counter() - t0
        r = cmp.registration
        found = np.asarray(r["transform"])
        verts = np.vstack([c["polyline"] for c in json.loads((rec_a / "cracks.json").read_text())["cracks"]])
        true_in_b = ((s_a * verts @ r_a.T + t_a) - t_b) @ r_b / s_b  # after frame -> true -> before frame
        off = np.linalg.norm(apply(found, verts) - true_in_b, axis=1).max() * 1000
        resid_deg = rotation_angle_deg(found[:3, :3].T @ (r_b.T @ r_a))
        # rows matched by their before ids (the crack ids of two extracts of one capture agree)
        key = {tuple(c.before_ids): c for c in ref.changes}
        differ, dl, dw = 0, 0.0, 0.0
        for c in cmp.changes:
            other = key.get(tuple(c.before_ids))
            if other is None or other.status != c.status:
                differ += 1
            if other is not None and c.length_change is not None and other.length_change is not None:
                dl = max(dl, abs(c.length_change - other.length_change))
                dw = max(dw, abs(c.mean_width_change - other.mean_width_change))
        print(f"| {kind} {seed}, {args.stage:g} -> 1 ({args.views} / {args.after_views} views) | "
              f"{e_b * 1000:.1f} / {e_a * 1000:.1f} | {100 * (s_a / s_b - 1):+.3f} % | {resid_deg:.3f}, {off:.2f} | "
              f"{r['fitness']:.2f}, {r['rmse_m'] * 1000:.2f}, {r['colour_corr']:.2f} | "
              f"{len(ref.changes)} ({', '.join(sorted({c.status for c in ref.changes}))}) | {differ} | "
              f"{dl * 1000:.1f} / {dw * 1000:.3f} | {secs:.0f} |", flush=True)


if __name__ == "__main__":
    main()
