"""Accuracy of ``extract`` against exact ground truth on full-size toy scenes.

For each scene kind and seed: synth (35 views at 480x360, ~2 mm per pixel) -> extract with the
scene's TRUE depth maps and TRUE masks -> per-crack length and width errors, found/false counts,
wall-clock per stage and peak resident memory (extract runs in a child process so its peak is its
own). Prints a markdown table; ``--md FILE`` also writes it.

    .venv/bin/python benchmarks/bench_extract.py --kinds pier wall --seeds 10 11 12 --md docs/benchmarks/extract.md
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import platform
import resource
import tempfile
import time
from pathlib import Path


def _extract_child(scene: str, out: str, queue, gsd_power: float | None) -> None:
    from damagemap.extract import extract
    from damagemap.measure import MeasureParams

    t = time.perf_counter()
    res = extract(scene, out, measure_params=None if gsd_power is None else MeasureParams(gsd_power=gsd_power))
    queue.put({"wall_s": time.perf_counter() - t, "timings_s": res.timings_s, "n_points": res.n_points,
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})


def run_one(kind: str, seed: int, work: Path, views: int, size: tuple[int, int],
            gsd_power: float | None = None) -> dict:
    from damagemap.evaluate import evaluate_files
    from damagemap.synth import make_scene

    scene = work / f"{kind}_{seed}"
    t = time.perf_counter()
    make_scene(scene, kind=kind, seed=seed, views=views, size=size)
    synth_s = time.perf_counter() - t
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_extract_child, args=(str(scene), str(scene / "out"), queue, gsd_power))
    proc.start()
    stats = queue.get()
    proc.join()
    ev = evaluate_files(scene / "out" / "cracks.json", scene / "gt.json")
    return {"kind": kind, "seed": seed, "synth_s": synth_s, **stats, "eval": ev}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", nargs="+", default=["pier", "wall"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[10, 11, 12])
    ap.add_argument("--views", type=int, default=35)
    ap.add_argument("--size", default="480x360")
    ap.add_argument("--gsd-power", type=float, default=None,
                    help="MeasureParams.gsd_power for the crack grids' re-vote (default: the package's)")
    ap.add_argument("--md", type=Path, default=None)
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    rows, crack_rows, all_len, all_w, all_px = [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in args.kinds:
            for seed in args.seeds:
                r = run_one(kind, seed, Path(tmp), args.views, size, args.gsd_power)
                ev = r["eval"]
                for m in ev.matches:
                    if m.measured_id is None:
                        crack_rows.append(f"| {kind} | {seed} | {m.true_id} | {m.true_length_m*1e3:.1f} | missed | | | "
                                          f"{m.true_mean_width_m*1e3:.2f} | | |")
                        continue
                    all_len.append(abs(m.length_error_rel))
                    all_w.append(abs(m.mean_width_error_m))
                    all_px.append(abs(m.resolved_length_error_rel))
                    crack_rows.append(
                        f"| {kind} | {seed} | {m.true_id} | {m.true_length_m*1e3:.1f} | {m.length_m*1e3:.1f} | "
                        f"{m.length_error_rel*100:+.2f} | {m.resolved_length_error_rel*100:+.2f} | "
                        f"{m.true_mean_width_m*1e3:.2f} | {m.mean_width_m*1e3:.2f} | "
                        f"{m.mean_width_error_m*1e3:+.3f} |")
                t = r["timings_s"]
                rows.append(f"| {kind} | {seed} | {ev.found}/{len(ev.matches)} | {len(ev.false_ids)} | "
                            f"{ev.median_abs_length_error_rel()*100:.2f} | {ev.median_abs_mean_width_error_m()*1e3:.3f} | "
                            f"{r['n_points']/1e6:.2f} | {t.get('dense points', 0):.1f} | {t.get('voting', 0):.1f} | "
                            f"{t.get('measure', 0):.1f} | {r['wall_s']:.1f} | {r['peak_rss_mb']:.0f} |")
                print(rows[-1], flush=True)
    import numpy as np

    lines = [
        f"Machine: {platform.processor() or platform.machine()}, {mp.cpu_count()} cores; scenes "
        f"{args.views} views at {args.size}, TRUE depth and masks.",
        "",
        "| scene | seed | found | false | median abs length err % | median abs mean-width err mm | points (M) | "
        "dense s | voting s | measure s | extract wall s | peak RSS MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Over all {len(all_len)} matched cracks: median |length error| {np.median(all_len)*100:.2f} %, "
        f"max {np.max(all_len)*100:.2f} %; median |mean-width error| {np.median(all_w)*1e3:.3f} mm, "
        f"max {np.max(all_w)*1e3:.3f} mm. Against the true course smoothed by one pixel (the scene's GSD; "
        f"`damagemap.evaluate.length_at_scale`): median |length error| {np.median(all_px)*100:.2f} %, "
        f"max {np.max(all_px)*100:.2f} %.",
        "",
        "| scene | seed | crack | true L mm | meas L mm | L err % | L err at 1 px % | true w mm | meas w mm | w err mm |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *crack_rows,
    ]
    text = "\n".join(lines)
    print(text)
    if args.md:
        args.md.parent.mkdir(parents=True, exist_ok=True)
        args.md.write_text("# extract accuracy against ground truth\n\nCommand: `.venv/bin/python "
                           "benchmarks/bench_extract.py " + " ".join(
                               ["--kinds", *args.kinds, "--seeds", *map(str, args.seeds)]) +
                           f" --md {args.md}`\n\n" + text + "\n")


if __name__ == "__main__":
    main()
