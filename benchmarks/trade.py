"""The speed/accuracy trade of extract, measured end to end on toy scenes with exact ground truth.

For N toy scenes (``damagemap.synth``, different seeds) and each *setting* (a small dict, see
:mod:`damagemap.quality`: point density ``stride`` / ``voxel_mm``, views used ``max_views``,
crack masks truth / STRNet / STRNet+TTA / classical, depth truth [field rows once its depth is
usable]) it runs ``extract`` in a fresh child process and records wall-clock, CPU seconds and
peak RSS of that process, plus the segmentation's measured time per image x images used; then
3D crack IoU (:func:`damagemap.evaluate.crack_iou`, points with ``scalar_crack_id >= 0`` against
the true crack bands, tolerance ``--tol-mm``), cracks found / false, median |length error| and
median |mean-width error| (:func:`damagemap.evaluate.evaluate_files`).

Prints a table per setting (medians over the scenes), writes ``--md`` (markdown, with the
command) and ``--png`` (error against CPU time, Pareto front marked), and the raw rows to
``--json``. Scenes and masks are cached under ``--work``.

    nice -n 10 .venv/bin/python benchmarks/trade.py --scenes 3 --md docs/benchmarks/trade.md \\
        --png docs/benchmarks/trade.png
    .venv/bin/python benchmarks/trade.py --settings presets --seeds 40 41 42   # unseen seeds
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

GRID = [  # what each axis of the trade costs and buys; the rest at the default
    {"stride": 1, "masks": "truth"},
    {"stride": 2, "masks": "truth"},
    {"stride": 3, "masks": "truth"},
    {"stride": 1, "max_views": 18, "masks": "truth"},
    {"stride": 1, "max_views": 12, "masks": "truth"},
    {"stride": 1, "max_views": 8, "masks": "truth"},
    {"stride": 1, "masks": "strnet"},
    {"stride": 1, "masks": "strnet_tta", "_seeds": 1},  # 8 network passes an image: first scene only (CPU time)
    {"stride": 2, "max_views": 12, "masks": "strnet"},
    {"stride": 2, "masks": "strnet"},
    {"stride": 1, "max_views": 18, "masks": "strnet"},
    {"stride": 1, "max_views": 12, "masks": "strnet"},
    {"stride": 1, "masks": "classical"},
]


# ---- child processes ---------------------------------------------------------------------------
def _usage() -> dict:
    """CPU s and peak RSS of this process. The peak is /proc/self/status VmHWM: Linux carries
    ``ru_maxrss`` across exec, so a child's ru_maxrss is at least its parent's RSS at the fork."""
    try:
        text = Path("/proc/self/status").read_text()
        peak_mb = int(text.split("VmHWM:")[1].split()[0]) / 1024.0
    except (OSError, IndexError, ValueError):
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"cpu_s": time.process_time(), "maxrss_mb": peak_mb, "rss_source": "VmHWM"}


def child_segment(scene: str, method: str, out: str, max_views: str = "all") -> dict:
    """Segment the images of ``scene`` extract will use (``max_views`` of them, evenly spaced, or
    all) into ``out`` with ``method``; per-image wall and CPU s."""
    from damagemap.atomic import staged_dir
    from damagemap.scene import load_scene, write_probability_png
    from damagemap.segment import segment_images

    from damagemap.extract import select_frames

    import hashlib

    from damagemap.segment import DEFAULT_WEIGHTS

    frames = select_frames(load_scene(scene), None if max_views == "all" else int(max_views)).frames
    tta = method == "strnet_tta"
    kind = "classical" if method == "classical" else "strnet"
    # hash the weights before the model is loaded (the first call loads them; the file may change later)
    weights = hashlib.sha1(Path(DEFAULT_WEIGHTS).read_bytes()).hexdigest()[:12] if kind == "strnet" else None
    t0, c0 = time.perf_counter(), time.process_time()
    with staged_dir(out) as stage:
        for f in frames:
            prob = segment_images([f.image_path], method=kind, tta=tta, threads=1)[0]
            write_probability_png(stage / f"{f.name}.png", prob)
    n = max(len(frames), 1)
    return {"per_image_wall_s": (time.perf_counter() - t0) / n, "per_image_cpu_s": (time.process_time() - c0) / n,
            "images": len(frames), "weights_sha1": weights}


def child_extract(scene: str, masks: str, out: str, setting: dict) -> dict:
    """Run extract once with ``setting``; wall, CPU, peak RSS of this process."""
    from damagemap.extract import extract  # no torch here: with depth maps extract never imports it
    from damagemap.quality import extract_params

    overrides = setting.pop("_params", {})  # ExtractParams fields beyond the setting (e.g. max_memory_mb)
    setting = {k: v for k, v in setting.items() if k != "name"}
    params = extract_params(setting, **overrides)
    peaks, stages = {}, []

    def log(stage: str) -> None:  # peak RSS so far, at the start of each stage = peak of the stages before
        if stages:
            peaks[stages[-1]] = _usage()["maxrss_mb"]
        stages.append(stage)

    t0, c0 = time.perf_counter(), time.process_time()
    res = extract(scene, out, masks_dir=masks, depth_dir=Path(scene) / "depth", params=params, log=log)
    peaks[stages[-1]] = _usage()["maxrss_mb"]
    summary = json.loads((Path(out) / "summary.json").read_text())
    return {"wall_s": time.perf_counter() - t0, "extract_cpu_s": time.process_time() - c0, **_usage(),
            "timings_s": res.timings_s, "n_points": res.n_points, "n_images": summary["n_images"],
            "rss_after_stage_mb": peaks}


def run_child(*args: str) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"child {args[:2]} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---- parent ------------------------------------------------------------------------------------
def scene_for(work: Path, kind: str, seed: int, scene_args: dict) -> Path:
    from damagemap.synth import make_scene

    path = work / "scenes" / f"{kind}{seed}"
    if not (path / "gt.json").exists():
        make_scene(path, kind=kind, seed=seed, test_views=0, **scene_args)
    return path


def masks_for(work: Path, scene: Path, method: str, max_views: int | None) -> tuple[Path, dict]:
    """Masks of the views used: all of them for STRNet and classical (cheap, shared by every
    setting), only the ``max_views`` used for STRNet+TTA (8 network passes an image)."""
    if method == "truth":
        return scene / "masks", {"per_image_wall_s": 0.0, "per_image_cpu_s": 0.0}
    subset = "all" if method != "strnet_tta" or max_views is None else str(max_views)
    out = work / "masks" / scene.name / (method if subset == "all" else f"{method}_v{subset}")
    meta = out.parent / f"{out.name}.json"
    if not meta.exists():
        info = run_child("segment", str(scene), method, str(out), subset)
        meta.write_text(json.dumps(info))
    return out, json.loads(meta.read_text())


def evaluate_run(scene: Path, out: Path, tol_m: float) -> dict:
    from damagemap.evaluate import crack_iou, evaluate_files
    from damagemap.export.ply import read_ply

    gt = json.loads((scene / "gt.json").read_text())
    ev = evaluate_files(out / "cracks.json", scene / "gt.json")
    cloud = read_ply(out / "cloud.ply")
    iou = crack_iou(cloud["points"], cloud["scalars"]["crack_id"] >= 0, gt["cracks"], tol_m=tol_m)
    corner = [m for m, t in zip(ev.matches, gt["cracks"]) if len(t["faces"]) > 1 and m.measured_id is not None]
    finite = all(np.isfinite(cloud["points"]).all() for _ in [0]) and all(
        np.isfinite(v).all() for v in cloud["scalars"].values())
    return {"iou": iou["iou"], "found": ev.found, "n_true": len(ev.matches), "false": len(ev.false_ids),
            "len_err_pct": 100 * ev.median_abs_length_error_rel(),
            "width_err_mm": 1000 * ev.median_abs_mean_width_error_m(),
            "corner_len_err_pct": 100 * float(np.median([abs(m.length_error_rel) for m in corner])) if corner
            else float("nan"), "finite": bool(finite)}


def pareto(times: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Boolean mask of the points no other point beats in both time and error (lower is better)."""
    keep = np.ones(len(times), bool)
    for i in range(len(times)):
        dominated = (times <= times[i]) & (errors <= errors[i]) & ((times < times[i]) | (errors < errors[i]))
        keep[i] = not dominated.any()
    return keep


def summarise(rows: list[dict]) -> list[dict]:
    from damagemap.quality import label

    out = []
    for name in dict.fromkeys(r["name"] for r in rows):
        rs = [r for r in rows if r["name"] == name]

        def med(key):
            return float(np.median([r[key] for r in rs]))

        short = label(rs[0]["setting"])
        out.append({"name": name, "setting": rs[0]["setting"], "label": short if name == short else f"{name} ({short})",
                    "scenes": len(rs),
                    "total_s": med("total_s"), "extract_s": med("wall_s"), "segment_s": med("segment_s"),
                    "cpu_s": med("cpu_total_s"), "rss_mb": med("maxrss_mb"), "points_m": med("n_points") / 1e6,
                    "iou": med("iou"), "found": sum(r["found"] for r in rs), "n_true": sum(r["n_true"] for r in rs),
                    "false": sum(r["false"] for r in rs), "len_err_pct": med("len_err_pct"),
                    "width_err_mm": med("width_err_mm"),
                    "worst_len_err_pct": max(r["len_err_pct"] for r in rs),
                    "worst_width_err_mm": max(r["width_err_mm"] for r in rs),
                    "load": med("load")})
    return out


def table(summary: list[dict]) -> str:
    head = ("| setting | scenes | total s | extract s | segment s | CPU s | peak RSS MB | points M | 3D IoU | "
            "found | false | median abs L err % (worst) | median abs w err mm (worst) |")
    lines = [head, "|" + "---|" * 13]
    for s in summary:
        lines.append(f"| {s['label']} | {s['scenes']} | {s['total_s']:.1f} | {s['extract_s']:.1f} | {s['segment_s']:.1f}"
                     f" | {s['cpu_s']:.1f} | {s['rss_mb']:.0f} | {s['points_m']:.2f} | {s['iou']:.3f} | "
                     f"{s['found']}/{s['n_true']} | {s['false']} | {s['len_err_pct']:.2f} ({s['worst_len_err_pct']:.2f})"
                     f" | {s['width_err_mm']:.3f} ({s['worst_width_err_mm']:.3f}) |")
    return "\n".join(lines)


def plot(summary: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([s["cpu_s"] for s in summary])
    panels = [("1 - 3D crack IoU", np.array([1 - s["iou"] for s in summary])),
              ("median |length error| %", np.array([s["len_err_pct"] for s in summary])),
              ("median |mean-width error| mm", np.array([s["width_err_mm"] for s in summary])),
              ("false cracks per scene", np.array([s["false"] / s["scenes"] for s in summary]))]
    fig, axes = plt.subplots(1, 4, figsize=(21, 5))
    colors = {"truth": "tab:green", "strnet": "tab:blue", "strnet_tta": "tab:purple", "classical": "tab:orange"}
    for ax, (title, err) in zip(axes, panels):
        for s, x, y in zip(summary, t, err):
            ax.scatter(x, y, c=colors.get(s["setting"].get("masks", "strnet"), "k"), s=30)
            ax.annotate(s["label"], (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points")
        # one front for the oracle (true masks: extract's own trade), one for masks a user can make
        oracle = np.array([s["setting"].get("masks") == "truth" for s in summary])
        for group, style in ((oracle, "g--"), (~oracle, "b--")):
            front = np.zeros(len(t), bool)
            front[group] = pareto(t[group], np.nan_to_num(err[group], nan=np.inf))
            idx = np.flatnonzero(front)
            idx = idx[np.argsort(t[idx])]
            ax.plot(t[idx], err[idx], style, lw=1)
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=0.1 if "IoU" in title else 1.0)
        ax.set_xlabel("CPU s per scene (extract + segmentation of the views used)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(handles=[plt.Line2D([], [], marker="o", ls="", color=c, label=f"masks {m}")
                            for m, c in colors.items()] + [plt.Line2D([], [], ls="--", color="g", label="front, true masks"),
                                                   plt.Line2D([], [], ls="--", color="b", label="front, made masks")],
                   fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def settings_from(arg: str) -> list[dict]:
    from damagemap.quality import PRESETS

    if arg == "grid":
        return [dict(s) for s in GRID]
    if arg == "strnet":  # the STRNet rows of the grid (to re-measure them when the weights change)
        return [dict(s) for s in GRID if s.get("masks", "").startswith("strnet")]
    if arg == "presets":
        return [{"name": k, **v} for k, v in PRESETS.items()]
    return json.loads(Path(arg).read_text())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--child", nargs=argparse.REMAINDER)
    ap.add_argument("--scenes", type=int, default=3, help="number of toy scenes (seeds seed0, seed0+1, ...)")
    ap.add_argument("--seed0", type=int, default=20)
    ap.add_argument("--seeds", type=int, nargs="*", help="explicit seeds (overrides --scenes)")
    ap.add_argument("--kind", default="pier")
    ap.add_argument("--views", type=int, default=35)
    ap.add_argument("--size", type=int, nargs=2, default=(480, 360))
    ap.add_argument("--settings", default="grid", help="grid | strnet (its STRNet rows) | presets | a JSON file with a list of settings")
    ap.add_argument("--budget", type=float, default=None, help="stop starting new settings after this many seconds")
    ap.add_argument("--no-run", action="store_true", help="only tabulate the finished runs (WORK/rows.jsonl)")
    ap.add_argument("--tol-mm", type=float, default=2.0, help="IoU tolerance (default: one pixel of the scene)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/damagemap_trade"))
    ap.add_argument("--json", type=Path, help="raw rows [default: WORK/trade_<settings>.json]")
    ap.add_argument("--md", type=Path)
    ap.add_argument("--png", type=Path)
    args = ap.parse_args(argv)
    if args.child:
        verb, *rest = args.child
        info = child_segment(*rest) if verb == "segment" else child_extract(*rest[:3], json.loads(rest[3]))
        print(json.dumps(info))
        return
    seeds = args.seeds or list(range(args.seed0, args.seed0 + args.scenes))
    args.work.mkdir(parents=True, exist_ok=True)
    scene_args = {"views": args.views, "size": tuple(args.size)}
    settings = settings_from(args.settings)
    from damagemap.quality import check_setting, label

    t_start, rows, skipped = time.perf_counter(), [], []
    done_path = args.work / "rows.jsonl"  # every finished run, so an interrupted benchmark resumes
    done = [json.loads(line) for line in done_path.read_text().splitlines()] if done_path.exists() else []
    for setting in settings:
        setting = {"name": setting.get("name") or label({k: v for k, v in setting.items() if k[0] != "_"}),
                   **setting}
        n_seeds = setting.pop("_seeds", None)
        if args.budget is not None and time.perf_counter() - t_start > args.budget:
            skipped.append(setting["name"])
            continue
        full = check_setting({k: v for k, v in setting.items() if k != "name"})
        for seed in seeds[:n_seeds]:
            key = {"setting": full, "seed": seed, "kind": args.kind, "views": args.views, "size": list(args.size)}
            old = [r for r in done if all(r.get(k) == v for k, v in key.items())]
            if old:
                rows.append({**old[-1], "name": setting["name"]})
                continue
            if args.no_run:
                skipped.append(f"{setting['name']} seed {seed}")
                continue
            scene = scene_for(args.work, args.kind, seed, scene_args)
            masks, seg = masks_for(args.work, scene, full["masks"], full["max_views"])
            out = args.work / "runs" / f"{scene.name}_{setting['name'].replace(' ', '_')}"
            info = run_child("extract", str(scene), str(masks), str(out), json.dumps(full))
            seg_s = seg["per_image_wall_s"] * info["n_images"]
            row = {"name": setting["name"], "setting": full, "seed": seed, **info, **evaluate_run(scene, out, args.tol_mm / 1000),
                   "segment_s": seg_s, "total_s": info["wall_s"] + seg_s,
                   "cpu_total_s": info["extract_cpu_s"] + seg["per_image_cpu_s"] * info["n_images"],
                   "load": os.getloadavg()[0], **{k: v for k, v in key.items() if k not in ("setting", "seed")}}
            rows.append(row)
            with open(done_path, "a") as fh:
                fh.write(json.dumps(row, default=float) + "\n")
            print(f"{setting['name']:<28} seed {seed}: total {row['total_s']:6.1f} s (extract {info['wall_s']:.1f}, CPU "
                  f"{row['cpu_total_s']:.1f}), RSS {info['maxrss_mb']:.0f} MB, IoU {row['iou']:.3f}, found "
                  f"{row['found']}/{row['n_true']}, false {row['false']}, L {row['len_err_pct']:.2f} %, "
                  f"w {row['width_err_mm']:.3f} mm, load {row['load']:.1f}", flush=True)
    rows_path = args.json or args.work / f"trade_{Path(args.settings).stem}.json"
    rows_path.write_text(json.dumps(rows, indent=1, default=float))
    summary = summarise(rows)
    text = table(summary)
    print(text)
    if skipped:
        print(f"not run (budget or --no-run): {', '.join(skipped)}")
    cmd = "nice -n 10 .venv/bin/python benchmarks/trade.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.png:
        plot(summary, args.png)
    if args.md:
        loads = [r["load"] for r in rows]
        md = [f"Command: `{cmd}`", "",
              f"Machine: {os.cpu_count()}-core x86-64 CPU, shared (1-min load average {min(loads):.1f}-{max(loads):.1f}"
              f" during the runs); every extract and segmentation in its own child process, 1 thread.",
              f"Scenes: {args.kind} x seeds {seeds}, {args.views} views at {args.size[0]}x{args.size[1]}, ~2 mm/px,"
              f" TRUE depth. Medians over the scenes (found and false: sums).", "", text, ""]
        if skipped:
            md.append(f"Not run (budget or --no-run): {', '.join(skipped)}.\n")
        args.md.write_text("\n".join(md))


if __name__ == "__main__":
    main()
