"""How well ``damagemap compare`` measures crack growth between two inspections, against exact truth.

The toy scene at ``--stage S`` (``damagemap.synth``) draws every crack as it was at that share of its
growth: the middle S of its course, its widths times S, with the same cameras, texture and layout
as the scene at stage 1. For each stage this runs ``extract`` on both scenes (TRUE depth; TRUE
masks, or STRNet's with ``--masks strnet``, ``--upscale fine`` as the demo; with ``--field-steps N``
the depth of an ``auto`` field trained N steps on each scene, as ``extract --run``), then ``compare``
(before: stage S, after: stage 1), and scores each row against the two gt.json files: the
measured change of length and of mean width against the true change, and the status.

The null case ("second capture") compares stage 1 seen from ``--views`` (35) views with stage 1 seen from
``--null-views`` other views: nothing grew, so every row should read ``unchanged``; its changes
are the noise between two captures, which the status tolerances must exceed.

    nice -n 10 .venv/bin/python benchmarks/bench_compare.py [--kinds pier wall] [--seeds 0 1]
        [--stages 0.8 0.9 0.95] [--masks truth|strnet] [--field-steps N] [--per-crack] [--work DIR]

Scenes and outputs are cached under ``--work`` (default /tmp/damagemap_compare).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def scene_out(work: Path, kind: str, seed: int, stage: float, views: int, masks: str, field_steps: int) -> Path:
    """extract's output for the toy ``kind`` at ``stage`` seen from ``views`` views (made when missing);
    on true depth, or with ``field_steps`` on the depth of an ``auto`` field trained that many steps."""
    import dataclasses

    from damagemap.extract import ExtractParams, extract
    from damagemap.synth import make_scene

    folder = work / f"{kind}{seed}_s{stage:g}_v{views}"
    scene, out = folder / "scene", folder / f"out_{tag(masks, field_steps)}"
    if not (scene / "gt.json").exists():
        make_scene(scene, kind=kind, seed=seed, views=views, stage=stage)
    if not (out / "cracks.json").exists():
        masks_dir = scene / "masks"
        if masks == "strnet":
            from damagemap.segment.api import segment_folder

            masks_dir = folder / "masks_strnet"
            if not masks_dir.is_dir():
                segment_folder(scene, masks_dir, upscale="fine")
        run_dir, params = None, ExtractParams()
        if field_steps:
            from damagemap.demo import FIELD_DEPTH_SCALE
            from damagemap.field import train

            run_dir = folder / f"run{field_steps}"
            if not (run_dir / "checkpoint.pt").exists():
                m = train(scene, run_dir, preset="auto", iters=field_steps, overrides={"max_time_s": 0.0}, eval_views=1)
                print(f"    field {folder.name}: {m['step']} steps, {m.get('eval', {}).get('psnr', float('nan')):.2f} dB",
                      flush=True)
            params = dataclasses.replace(params, field_depth_scale=FIELD_DEPTH_SCALE)  # as the demo
        extract(scene, out, masks_dir=masks_dir, run_dir=run_dir, params=params)
    return folder


def tag(masks: str, field_steps: int) -> str:
    return masks if not field_steps else f"{masks}_field{field_steps}"


def _truth_of(poly: np.ndarray, gt: dict) -> dict | None:
    from damagemap.evaluate import polyline_distance

    d = [polyline_distance(poly, np.asarray(c["polyline"])) for c in gt["cracks"]]
    return gt["cracks"][int(np.argmin(d))] if d and min(d) < 0.01 else None


def score(before: Path, after: Path, out: str) -> list[dict]:
    """One dict per compare row, with the true changes of the crack it is."""
    from damagemap.compare import compare_files

    cmp = compare_files(before / out, after / out)
    gt_b = {c["id"]: c for c in json.loads((before / "scene" / "gt.json").read_text())["cracks"]}
    gt_a = json.loads((after / "scene" / "gt.json").read_text())
    measured = {c["id"]: c for c in json.loads((after / out / "cracks.json").read_text())["cracks"]}
    rows = []
    for ch in cmp.changes:
        row = {"status": ch.status, "after_id": ch.after_id, "before_ids": ch.before_ids}
        if ch.after_id is not None and ch.length_change is not None:
            true_a = _truth_of(np.asarray(measured[ch.after_id]["polyline"]), gt_a)  # ids are the stages' own
            true_b = gt_b.get(true_a["id"]) if true_a else None
            if true_b is not None:
                dl = true_a["length_m"] - true_b["length_m"]
                dw = true_a["mean_width_m"] - true_b["mean_width_m"]
                row.update(true_id=true_a["id"], true_dl_mm=1e3 * dl, dl_mm=1e3 * ch.length_change,
                           dl_err_mm=1e3 * (ch.length_change - dl), true_dw_mm=1e3 * dw, dw_mm=1e3 * ch.mean_width_change,
                           dw_err_mm=1e3 * (ch.mean_width_change - dw), tol_mm=1e3 * ch.length_tol,
                           u_mm=1e3 * ch.width_change_uncertainty)
        rows.append(row)
    return rows


def summarise(name: str, rows: list[dict], want: str) -> str:
    m = [r for r in rows if "dl_err_mm" in r]
    right = ", ".join(f"{w} {sum(w in r['status'].split(', ') for r in rows)}" for w in want.split(", "))
    if not m:
        return f"| {name} | {len(rows)} | 0 matched | | | | | {right} of {len(rows)} |"
    dl = np.array([r["dl_err_mm"] for r in m])
    dw = np.array([r["dw_err_mm"] for r in m])
    rel = np.array([abs(r["dl_err_mm"]) / abs(r["true_dl_mm"]) for r in m if abs(r["true_dl_mm"]) > 0])
    rel_s = f"{100 * np.median(rel):.1f} %" if len(rel) else "-"
    true_dl = [r["true_dl_mm"] for r in m]
    return (f"| {name} | {len(rows)} | {min(true_dl):.1f} to {max(true_dl):.1f} | {np.median(np.abs(dl)):.1f} "
            f"({np.abs(dl).max():.1f}) | {rel_s} | {np.median(np.abs(dw)):.3f} ({np.abs(dw).max():.3f}) | "
            f"{np.median([r['tol_mm'] for r in m]):.1f} / {2 * np.median([r['u_mm'] for r in m]):.2f} | "
            f"{right} of {len(rows)} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", choices=("pier", "wall"), default=["pier"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--stages", type=float, nargs="+", default=[0.8, 0.9, 0.95])
    ap.add_argument("--views", type=int, default=35)
    ap.add_argument("--null-views", type=int, default=28, help="views of the null case's second capture")
    ap.add_argument("--masks", choices=("truth", "strnet"), default="truth")
    ap.add_argument("--field-steps", type=int, default=0,
                    help="measure on the depth of an auto field trained this many steps per scene (0: true depth)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_compare"))
    ap.add_argument("--per-crack", action="store_true")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    print("| case | rows | true length change mm | length change error mm, median (max) | of the change | "
          "mean width change error mm, median (max) | tolerance: length mm / width mm | rows that say so |")
    print("|---|---|---|---|---|---|---|---|")
    for kind, seed in ((k, s) for k in args.kinds for s in args.seeds):
        t0 = time.perf_counter()
        fs = args.field_steps
        after = scene_out(args.work, kind, seed, 1.0, args.views, args.masks, fs)
        cases = [(f"{kind} {seed}, stage {s:g} -> 1", scene_out(args.work, kind, seed, s, args.views, args.masks, fs),
                  "longer, wider") for s in args.stages]
        cases.append((f"{kind} {seed}, null: {args.null_views} -> {args.views} views",
                      scene_out(args.work, kind, seed, 1.0, args.null_views, args.masks, fs), "unchanged"))
        for name, before, want in cases:
            rows = score(before, after, f"out_{tag(args.masks, fs)}")
            print(summarise(name, rows, want), flush=True)
            if args.per_crack:
                for r in rows:
                    print("   ", {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()})
        print(f"({kind} {seed}: {time.perf_counter() - t0:.0f} s, masks {args.masks}, "
              f"{'depth of ' + str(fs) + '-step fields' if fs else 'true depth'})", flush=True)


if __name__ == "__main__":
    main()
