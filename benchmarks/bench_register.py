"""How well ``damagemap compare --register`` brings two captures into one frame, against an exact transform.

Before: the toy scene at ``--stage`` seen from ``--views`` views; after: stage 1 seen from
``--after-views`` other views (two captures, two samplings of the surface), both extracted on true
depth and true masks (``bench_compare.scene_out``). The after folder's cloud.ply and cracks.json are
then moved by a known rigid transform (each of ``--moves``: a turn of D degrees about a seeded axis
and a shift of M mm in a seeded direction), ``compare --register`` runs on the moved copy, and the
residual (found transform times the applied one, identity when exact) is printed: its angle, and
the largest displacement it leaves on the after cracks' vertices (what the matching sees). Then
the compare rows against the unmoved after folder's: rows whose status differs.

    nice -n 10 .venv/bin/python benchmarks/bench_register.py [--kinds pier wall] [--seeds 0]
        [--moves 0:0 1:20 5:100 30:300 90:500 180:1000] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def moved_copy(src: Path, dst: Path, transform: np.ndarray) -> Path:
    """``src`` (an extract output) with its cloud and cracks moved by ``transform``, written to ``dst``."""
    from damagemap.export.ply import read_ply, write_ply
    from damagemap.register import apply

    dst.mkdir(parents=True, exist_ok=True)
    data = read_ply(src / "cloud.ply")
    write_ply(dst / "cloud.ply", apply(transform, data["points"]),
              normals=data["normals"] @ transform[:3, :3].T.astype(np.float32) if data["normals"] is not None else None,
              colors=data["colors"], scalars=data["scalars"])
    cracks = json.loads((src / "cracks.json").read_text())
    for c in cracks["cracks"]:
        c["polyline"] = apply(transform, c["polyline"]).tolist()
    (dst / "cracks.json").write_text(json.dumps(cracks))
    return dst


def a_move(deg: float, mm: float, seed: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    axis, shift = rng.normal(size=3), rng.normal(size=3)
    t = np.eye(4)
    t[:3, :3] = Rotation.from_rotvec(np.radians(deg) * axis / np.linalg.norm(axis)).as_matrix()
    t[:3, 3] = shift / np.linalg.norm(shift) * mm / 1000.0
    return t


def starts(candidates: list[dict]) -> str:
    """The winning start, how many distinct starts were refined, and the two fine scores."""
    fine = [c for c in candidates if "score" in c]
    best = max(fine, key=lambda c: c["score"])
    return f"{best['start']} of {len(candidates)} ({' / '.join(format(c['score'], '.2f') for c in fine)})"


def main() -> None:
    from bench_compare import scene_out

    from damagemap.compare import compare_files
    from damagemap.register import apply, rotation_angle_deg

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", choices=("pier", "wall"), default=["pier", "wall"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--stage", type=float, default=0.9)
    ap.add_argument("--views", type=int, default=35)
    ap.add_argument("--after-views", type=int, default=28)
    ap.add_argument("--moves", nargs="+", default=["0:0", "1:20", "5:100", "30:300", "90:500", "180:1000"],
                    help="DEG:MM pairs")
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_compare"))
    args = ap.parse_args()
    print("| scene | move: deg, mm | found after | residual: deg, max mm on the cracks | fitness, rms mm, "
          "grey corr | winning start, of N distinct (the two fine scores) | rows whose status differs | seconds |")
    print("|---|---|---|---|---|---|---|---|")
    for kind, seed in ((k, s) for k in args.kinds for s in args.seeds):
        before = scene_out(args.work, kind, seed, args.stage, args.views, "truth", 0) / "out_truth"
        after = scene_out(args.work, kind, seed, 1.0, args.after_views, "truth", 0) / "out_truth"
        plain = {c.after_id: c.status for c in compare_files(before, after).changes}
        verts = np.vstack([c["polyline"] for c in json.loads((after / "cracks.json").read_text())["cracks"]])
        for k, move in enumerate(args.moves):
            deg, mm = (float(v) for v in move.split(":"))
            t = a_move(deg, mm, 100 * seed + k)
            moved = moved_copy(after, args.work / f"moved_{kind}{seed}_{k}", t)
            t0 = time.perf_counter()
            cmp = compare_files(before, moved, register=True)
            secs = time.perf_counter() - t0
            r = cmp.registration
            resid = np.asarray(r["transform"]) @ t
            off = np.linalg.norm(apply(resid, verts) - verts, axis=1).max() * 1000
            differ = sum(plain.get(c.after_id) != c.status for c in cmp.changes if c.after_id is not None)
            print(f"| {kind} {seed}, {args.stage:g} -> 1 ({args.views} / {args.after_views} views) | {deg:g}, {mm:g} | "
                  f"{len(cmp.changes)} rows | {rotation_angle_deg(resid[:3, :3]):.3f}, {off:.2f} | "
                  f"{r['fitness']:.2f}, {r['rmse_m'] * 1000:.2f}, {r['colour_corr']:.2f} | "
                  f"{starts(r['candidates'])} | {differ} | {secs:.0f} |", flush=True)
            shutil.rmtree(moved)


if __name__ == "__main__":
    main()
