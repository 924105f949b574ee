"""``damagemap bench trade``: the speed/accuracy trade of the pipeline, measured on toy scenes.

For N toy scenes (:mod:`damagemap.synth`, seeds ``seed0 ...``) and each *setting* (a small dict,
:mod:`damagemap.quality`: ``stride`` / ``voxel_mm`` point density, ``max_views`` views used,
``masks`` truth / strnet[_tta][_fine] / classical, ``depth`` truth or field with ``field_preset``
and ``field_iters``) every costly step runs in a fresh child process (``python -m
damagemap.bench --child ...``, one thread): segmentation of the views used (cached per scene and
method), field training (cached per scene, preset and iterations) and extract. Recorded per run:
wall-clock, CPU seconds and peak RSS (the child's VmHWM) of extract; segmentation and training
CPU s; 3D crack IoU (:func:`damagemap.evaluate.crack_iou`, tolerance ``tol_mm``), cracks found /
false, median |length error| and |mean-width error| (:func:`damagemap.evaluate.evaluate_files`).

Time axis: **CPU s** per scene = extract + segmentation per image x images used + training.
Outputs (:func:`write_outputs`, into ``out``): ``trade.md`` (command, machine, table),
``trade.csv`` and ``trade.json`` (one row per setting: medians over the scenes; the JSON also
holds every run), ``trade.png`` (error against CPU s, Pareto fronts). Finished runs are kept in
``work/rows.jsonl``: an interrupted trade resumes; ``budget_s`` stops starting new settings.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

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
#: the field hook of session 3 (``--settings field-hook``): on the tiny test scene its short field
#: gives no depth, and the trade reports the row as failed (trade.md, "Failed runs")
FIELD_ROW = {"stride": 2, "masks": "truth", "depth": "field", "field_preset": "auto", "field_iters": 300}
#: field rows (``--settings field``) for the 480x360 pier: ``auto`` at a few step counts (the wall-clock
#: cap of ``auto`` is off, so the steps are exact), true and STRNet masks, depth rendered at half size
#: (as ``demo --depth field``); the true-depth references of the same scenes close the list
FIELD_ITERS = (500, 1000, 2000)
FIELD_ROWS = [{"stride": 1, "masks": m, "depth": "field", "field_preset": "auto", "field_iters": n,
               "_params": {"field_depth_scale": 0.5}} for n in FIELD_ITERS for m in ("truth", "strnet")] + [
    {"stride": 1, "masks": "truth"}, {"stride": 1, "masks": "strnet"}]


# ---- child processes ---------------------------------------------------------------------------
def usage() -> dict:
    """CPU s and peak RSS of this process (VmHWM: Linux carries ``ru_maxrss`` across exec)."""
    try:
        peak_mb = int(Path("/proc/self/status").read_text().split("VmHWM:")[1].split()[0]) / 1024.0
    except (OSError, IndexError, ValueError):
        peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"cpu_s": time.process_time(), "maxrss_mb": peak_mb}


def child_segment(scene: str, method: str, out: str, max_views: str = "all") -> dict:
    """Segment the images extract will use into ``out``; per-image wall and CPU s."""
    import hashlib

    from damagemap.atomic import staged_dir
    from damagemap.extract import select_frames
    from damagemap.quality import strnet_options
    from damagemap.scene import load_scene, write_probability_png
    from damagemap.segment import DEFAULT_WEIGHTS, segment_images

    frames = select_frames(load_scene(scene), None if max_views == "all" else int(max_views)).frames
    kind = "classical" if method == "classical" else "strnet"
    weights = hashlib.sha1(Path(DEFAULT_WEIGHTS).read_bytes()).hexdigest()[:12] if kind == "strnet" else None
    opts = strnet_options(method) if kind == "strnet" else {}
    t0, c0 = time.perf_counter(), time.process_time()
    with staged_dir(out) as stage:
        for f in frames:
            prob = segment_images([f.image_path], method=kind, threads=1, **opts)[0]
            write_probability_png(stage / f"{f.name}.png", prob)
    n = max(len(frames), 1)
    return {"per_image_wall_s": (time.perf_counter() - t0) / n, "per_image_cpu_s": (time.process_time() - c0) / n,
            "images": len(frames), "weights_sha1": weights}


def child_train(scene: str, out: str, preset: str, iters: str) -> dict:
    """Train a field (one thread) for exactly ``iters`` steps (no wall-clock cap); wall and CPU s of
    the training loop, then of the held-out evaluation (PSNR, SSIM, depth error when the scene has
    a ``test/`` folder)."""
    import torch

    from damagemap.field import train

    torch.set_num_threads(1)
    t0, c0 = time.perf_counter(), time.process_time()
    at_end = {}

    def progress(step, total, info):  # the last call comes right after the last step
        if step >= total:
            at_end.update(wall=time.perf_counter() - t0, cpu=time.process_time() - c0)

    metrics = train(scene, out, preset=preset, iters=int(iters), overrides={"max_time_s": 0}, progress=progress)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ev = metrics.get("eval") or {}
    return {"wall_s": at_end.get("wall", wall), "cpu_s": at_end.get("cpu", cpu), "steps": metrics["step"],
            "eval_wall_s": wall - at_end.get("wall", wall), "eval_cpu_s": cpu - at_end.get("cpu", cpu),
            "psnr": ev.get("psnr"), "ssim": ev.get("ssim"), "depth_rel_err": ev.get("median_depth_rel_err"),
            "eval_views": ev.get("views", 0)}


def child_extract(scene: str, masks: str, out: str, setting: str, run: str = "", rendered: str = "") -> dict:
    """Run extract once with ``setting`` (JSON; ``_params`` = extra ExtractParams fields); with
    ``rendered`` (a :func:`damagemap.bench_field.child_render` folder of ``run``'s depth) extract reads
    that folder as the field's depth (``--depth``), else with ``run`` it renders the field (``--run``)."""
    from damagemap.extract import extract
    from damagemap.quality import extract_params

    setting = json.loads(setting)
    overrides = setting.pop("_params", {})
    params = extract_params({k: v for k, v in setting.items() if k != "name"}, **overrides)
    peaks, stages = {}, []

    def log(stage: str) -> None:  # peak RSS at the start of each stage = peak of the stages before
        if stages:
            peaks[stages[-1]] = usage()["maxrss_mb"]
        stages.append(stage)

    t0, c0 = time.perf_counter(), time.process_time()
    depth = rendered or (None if run else Path(scene) / "depth")
    res = extract(scene, out, masks_dir=masks, depth_dir=depth, run_dir=None if rendered else (run or None),
                  params=params, log=log)
    peaks[stages[-1]] = usage()["maxrss_mb"]
    summary = json.loads((Path(out) / "summary.json").read_text())
    return {"wall_s": time.perf_counter() - t0, "extract_cpu_s": time.process_time() - c0, **usage(),
            "timings_s": res.timings_s, "n_points": res.n_points, "n_images": summary["n_images"],
            "rss_after_stage_mb": peaks}


def run_child(*args: str) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "damagemap.bench", "--child", *args], capture_output=True, text=True,
                          env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"child {args[:2]} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---- inputs of a run (cached under work) ---------------------------------------------------------
def scene_for(work: Path, kind: str, seed: int, scene_args: dict, test_views: int = 0) -> Path:
    """The toy scene of ``seed`` (cached); ``test_views`` > 0 adds held-out views (``test/``, for the
    field's PSNR; the training views are the same with or without them)."""
    from damagemap.synth import make_scene

    tag = "" if scene_args == {"views": 35, "size": (480, 360)} else "_" + "_".join(
        f"{k}{'x'.join(map(str, v)) if isinstance(v, (tuple, list)) else v}" for k, v in sorted(scene_args.items()))
    path = work / "scenes" / f"{kind}{seed}{tag}"
    if not (path / "gt.json").exists() or (test_views and not (path / "test" / "transforms.json").exists()):
        make_scene(path, kind=kind, seed=seed, test_views=test_views, **scene_args)
    return path


def masks_for(work: Path, scene: Path, method: str, max_views: int | None) -> tuple[Path, dict]:
    """Masks of the views used (all of them, shared by every setting, except for STRNet+TTA)."""
    if method == "truth":
        return scene / "masks", {"per_image_wall_s": 0.0, "per_image_cpu_s": 0.0}
    subset = "all" if "_tta" not in method or max_views is None else str(max_views)
    out = work / "masks" / scene.name / (method if subset == "all" else f"{method}_v{subset}")
    meta = out.parent / f"{out.name}.json"
    if not meta.exists():
        meta.write_text(json.dumps(run_child("segment", str(scene), method, str(out), subset)))
    return out, json.loads(meta.read_text())


def field_for(work: Path, scene: Path, preset: str, iters: int) -> tuple[Path, dict]:
    """A field trained on ``scene`` (cached per preset and iterations)."""
    out = work / "fields" / scene.name / f"{preset}_{iters}"
    meta = out.parent / f"{out.name}.json"
    if not meta.exists():
        meta.write_text(json.dumps(run_child("train", str(scene), str(out), preset, str(iters))))
    return out, json.loads(meta.read_text())


def evaluate_run(scene: Path, out: Path, tol_m: float) -> dict:
    from damagemap.evaluate import crack_iou, evaluate_files
    from damagemap.export.ply import read_ply

    gt = json.loads((scene / "gt.json").read_text())
    ev = evaluate_files(out / "cracks.json", scene / "gt.json")
    cloud = read_ply(out / "cloud.ply")
    iou = crack_iou(cloud["points"], cloud["scalars"]["crack_id"] >= 0, gt["cracks"], tol_m=tol_m)
    corner = [m for m, t in zip(ev.matches, gt["cracks"]) if len(t["faces"]) > 1 and m.measured_id is not None]
    finite = bool(np.isfinite(cloud["points"]).all() and all(np.isfinite(v).all() for v in cloud["scalars"].values()))
    return {"iou": iou["iou"], "found": ev.found, "n_true": len(ev.matches), "false": len(ev.false_ids),
            "len_err_pct": 100 * ev.median_abs_length_error_rel(),
            "len_err_px_pct": 100 * ev.median_abs_resolved_length_error_rel(),
            "width_err_mm": 1000 * ev.median_abs_mean_width_error_m(),
            "corner_len_err_pct": 100 * float(np.median([abs(m.length_error_rel) for m in corner])) if corner
            else float("nan"), "finite": finite}


# ---- tables ------------------------------------------------------------------------------------
def pareto(times: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Boolean mask of the points no other point beats in both time and error (lower is better)."""
    keep = np.ones(len(times), bool)
    for i in range(len(times)):
        dominated = (times <= times[i]) & (errors <= errors[i]) & ((times < times[i]) | (errors < errors[i]))
        keep[i] = not dominated.any()
    return keep


def summarise(rows: list[dict]) -> list[dict]:
    """One row per setting: medians over its scenes (found / false: sums; worst: max)."""
    from damagemap.quality import label

    out = []
    for name in dict.fromkeys(r["name"] for r in rows):
        rs = [r for r in rows if r["name"] == name]

        def med(key):
            return float(np.median([r.get(key, 0.0) for r in rs]))

        short = label(rs[0]["setting"])
        out.append({"name": name, "setting": rs[0]["setting"], "label": short if name == short else f"{name} ({short})",
                    "scenes": len(rs), "total_s": med("total_s"), "extract_s": med("wall_s"),
                    "segment_s": med("segment_s"), "train_s": med("train_s"), "cpu_s": med("cpu_total_s"),
                    "rss_mb": med("maxrss_mb"), "points_m": med("n_points") / 1e6, "iou": med("iou"),
                    "found": sum(r["found"] for r in rs), "n_true": sum(r["n_true"] for r in rs),
                    "false": sum(r["false"] for r in rs), "len_err_pct": med("len_err_pct"),
                    "len_err_px_pct": med("len_err_px_pct"),
                    "width_err_mm": med("width_err_mm"), "worst_len_err_pct": max(r["len_err_pct"] for r in rs),
                    "worst_width_err_mm": max(r["width_err_mm"] for r in rs), "load": med("load"),
                    **({"train_cpu_s": med("train_cpu_s"), "render_cpu_s": med("render_cpu_s"),
                        "psnr": float(np.median([r.get("field_psnr") or np.nan for r in rs]))}
                       if rs[0]["setting"].get("depth") == "field" else {})})
    return out


COLUMNS = [("setting", "label", "{}"), ("scenes", "scenes", "{}"), ("total s", "total_s", "{:.1f}"),
           ("extract s", "extract_s", "{:.1f}"), ("segment s", "segment_s", "{:.1f}"), ("train s", "train_s", "{:.1f}"),
           ("CPU s", "cpu_s", "{:.1f}"), ("peak RSS MB", "rss_mb", "{:.0f}"), ("points M", "points_m", "{:.2f}"),
           ("3D IoU", "iou", "{:.3f}"), ("found", None, None), ("false", "false", "{}"),
           ("median abs L err % (worst)", None, None), ("median abs w err mm (worst)", None, None)]


def _cells(s: dict) -> list[str]:
    cells = []
    for head, key, fmt in COLUMNS:
        if head == "found":
            cells.append(f"{s['found']}/{s['n_true']}")
        elif head.startswith("median abs L"):
            cells.append(f"{s['len_err_pct']:.2f} ({s['worst_len_err_pct']:.2f})")
        elif head.startswith("median abs w"):
            cells.append(f"{s['width_err_mm']:.3f} ({s['worst_width_err_mm']:.3f})")
        else:
            cells.append(fmt.format(s[key]))
    return cells


def table(summary: list[dict], failed: list[dict] = ()) -> str:
    """Markdown table of the summary rows; each failed run (``run_trade``'s ``failed``) is a row too."""
    from damagemap.bench_field import failed_rows

    lines = ["| " + " | ".join(h for h, _, _ in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    return "\n".join(lines + ["| " + " | ".join(_cells(s)) + " |" for s in summary]
                     + failed_rows(list(failed), len(COLUMNS)))


def plot(summary: list[dict], path: Path) -> None:
    """Error against CPU s per scene (log), four panels; one Pareto front for true masks, one for made.
    Field-depth rows are triangles; with any of them a fifth panel gives their held-out PSNR."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([s["cpu_s"] for s in summary])
    panels = [("1 - 3D crack IoU", np.array([1 - s["iou"] for s in summary])),
              ("median |length error| %", np.array([s["len_err_pct"] for s in summary])),
              ("median |mean-width error| mm", np.array([s["width_err_mm"] for s in summary])),
              ("false cracks per scene", np.array([s["false"] / s["scenes"] for s in summary]))]
    field = np.array([s["setting"].get("depth") == "field" for s in summary])
    fig, axes = plt.subplots(1, 4 + field.any(), figsize=(21 + 5 * field.any(), 5))
    colors = {"truth": "tab:green", "strnet": "tab:blue", "strnet_fine": "tab:cyan", "strnet_tta": "tab:purple",
              "strnet_tta_fine": "tab:pink", "classical": "tab:orange"}
    oracle = np.array([s["setting"].get("masks") == "truth" for s in summary])
    for ax, (title, err) in zip(axes[:4], panels):
        for s, x, y in zip(summary, t, err):
            marker = "^" if s["setting"].get("depth") == "field" else "o"
            ax.scatter(x, y, c=colors.get(s["setting"].get("masks", "strnet"), "k"), s=30, marker=marker)
            text = f"field {s['setting']['field_iters']} it" if marker == "^" else s["label"]
            ax.annotate(text, (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points")
        for group, style in ((oracle, "g--"), (~oracle, "b--")):
            front = np.zeros(len(t), bool)
            front[group] = pareto(t[group], np.nan_to_num(err[group], nan=np.inf))
            idx = np.flatnonzero(front)
            idx = idx[np.argsort(t[idx])]
            ax.plot(t[idx], err[idx], style, lw=1)
        if np.isfinite(err).any():  # a table of failed or crack-less runs has nothing to put on a log scale
            ax.set_xscale("log")
            ax.set_yscale("symlog", linthresh=0.1 if "IoU" in title else 1.0)
        else:
            ax.text(0.5, 0.5, "no finite values", transform=ax.transAxes, ha="center")
        ax.set_xlabel("CPU s per scene (extract + segmentation + field training and render)", fontsize=8)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    if field.any():
        ax = axes[4]
        for s, x in zip(summary, t):
            if s["setting"].get("depth") == "field":
                ax.scatter(x, s.get("psnr", np.nan), c=colors.get(s["setting"]["masks"], "k"), s=30, marker="^")
                ax.annotate(f"{s['setting']['field_iters']} it", (x, s.get("psnr", np.nan)), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")
        ax.axhline(26.0, color="grey", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_xlabel("CPU s per scene (field rows)")
        ax.set_title("field: held-out PSNR dB (median; 26 dB dotted)")
        ax.grid(alpha=0.3)
    axes[0].legend(handles=[plt.Line2D([], [], marker="o", ls="", color=c, label=f"masks {m}") for m, c in colors.items()]
                   + [plt.Line2D([], [], marker="^", ls="", color="k", label="field depth")] * bool(field.any())
                   + [plt.Line2D([], [], ls="--", color="g", label="front, true masks"),
                      plt.Line2D([], [], ls="--", color="b", label="front, made masks")], fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def settings_from(arg: str | list) -> list[dict]:
    """``grid`` | ``strnet`` (the grid's STRNet rows) | ``presets`` | ``field`` (:data:`FIELD_ROWS`) |
    ``field-hook`` (:data:`FIELD_ROW`, for tiny scenes) |
    a JSON file holding a list of settings | a list of settings."""
    from damagemap.quality import PRESETS

    if isinstance(arg, list):
        return [dict(s) for s in arg]
    named = {"grid": GRID, "strnet": [s for s in GRID if s.get("masks", "").startswith("strnet")],
             "presets": [{"name": k, **v} for k, v in PRESETS.items()], "field": FIELD_ROWS, "field-hook": [FIELD_ROW]}
    if arg in named:
        return [dict(s) for s in named[arg]]
    from damagemap.errors import InputError

    path = Path(arg)
    try:
        return [dict(s) for s in json.loads(path.read_text())]
    except (OSError, ValueError, TypeError) as err:
        raise InputError(f"settings: expected grid, strnet, presets, field, field-hook or a JSON list ({err})", path) from None


from damagemap.bench_run import run_trade, write_outputs  # noqa: E402  (the loop lives next door)

__all__ = ["GRID", "FIELD_ROW", "evaluate_run", "pareto", "plot", "run_trade", "settings_from", "summarise", "table",
           "write_outputs"]


def main(argv=None) -> None:
    """``python -m damagemap.bench --child VERB ARGS...`` (the trade's child processes)."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] != "--child":
        raise SystemExit("usage: python -m damagemap.bench --child segment|train|render|extract ARGS (see damagemap bench trade)")
    verb, *rest = argv[1:]
    from damagemap.bench_field import child_render

    fn: dict[str, Callable[..., Any]] = {"segment": child_segment, "train": child_train, "render": child_render,
                                         "extract": child_extract}
    print(json.dumps(fn[verb](*rest), default=float))


if __name__ == "__main__":
    main()
