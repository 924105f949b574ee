"""The trade's loop and its files (see :mod:`damagemap.bench`, which re-exports both functions).

:func:`run_trade` runs every (setting, seed) not yet in ``work/rows.jsonl`` and returns the rows and
their per-setting summary; :func:`write_outputs` writes ``trade.md``, ``trade.csv``, ``trade.json``
and ``trade.png`` into a folder (each file atomically).
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from pathlib import Path
from typing import Callable


def run_trade(*, seeds: list[int], settings: list[dict], work: Path, kind: str = "pier", views: int = 35,
              size: tuple[int, int] = (480, 360), budget_s: float | None = None, tol_mm: float = 2.0,
              no_run: bool = False, log: Callable[[str], None] | None = None,
              progress: Callable[[int, int], None] | None = None) -> dict:
    """Run the trade (see :mod:`damagemap.bench`); returns ``{"rows", "summary", "skipped", "failed",
    "seeds", "scene": {...}}`` (``failed``: runs whose child failed, with the reason; not cached, so a
    rerun tries them again). ``progress(done, total)`` after each (setting, seed)."""
    from damagemap.bench import evaluate_run, field_for, masks_for, run_child, scene_for, summarise
    from damagemap.quality import check_setting, label

    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    scene_args = {"views": int(views), "size": tuple(int(x) for x in size)}
    t_start, rows, skipped, failed = time.perf_counter(), [], [], []
    done_path = work / "rows.jsonl"  # every finished run, so an interrupted trade resumes
    done = [json.loads(line) for line in done_path.read_text().splitlines()] if done_path.exists() else []
    total = sum(len(seeds[:s.get("_seeds")]) for s in settings)
    count = 0
    for setting in settings:
        setting = {"name": setting.get("name") or label({k: v for k, v in setting.items() if k[0] != "_"}), **setting}
        n_seeds = setting.pop("_seeds", None)
        params = setting.pop("_params", None)
        if budget_s is not None and time.perf_counter() - t_start > budget_s:
            skipped.append(setting["name"])
            count += len(seeds[:n_seeds])
            continue
        full = check_setting({k: v for k, v in setting.items() if k != "name"})
        for seed in seeds[:n_seeds]:
            count += 1
            key = {"setting": full, "seed": seed, "kind": kind, "views": int(views), "size": list(scene_args["size"]),
                   **({"params": params} if params else {})}
            old = [r for r in done if all(r.get(k) == v for k, v in key.items())]
            if old:
                rows.append({**old[-1], "name": setting["name"]})
            elif no_run:
                skipped.append(f"{setting['name']} seed {seed}")
            else:
                try:
                    rows.append(_run_one(work, kind, seed, scene_args, setting["name"], full, params, key, tol_mm,
                                         scene_for, masks_for, field_for, run_child, evaluate_run))
                except RuntimeError as err:  # a child failed (e.g. a field too short-trained to give depth)
                    reason = str(err).strip().splitlines()[-1][:160]
                    skipped.append(f"{setting['name']} seed {seed} (failed: {reason})")
                    failed.append({"name": setting["name"], "setting": full, "seed": seed, "reason": reason})
                    if log:
                        log(f"{setting['name']:<28} seed {seed}: FAILED: {reason}")
                    if progress:
                        progress(count, total)
                    continue
                with open(done_path, "a") as fh:
                    fh.write(json.dumps(rows[-1], default=float) + "\n")
                r = rows[-1]
                if log:
                    log(f"{setting['name']:<28} seed {seed}: CPU {r['cpu_total_s']:.1f} s (extract wall {r['wall_s']:.1f}),"
                        f" RSS {r['maxrss_mb']:.0f} MB, IoU {r['iou']:.3f}, found {r['found']}/{r['n_true']}, false "
                        f"{r['false']}, L {r['len_err_pct']:.2f} %, w {r['width_err_mm']:.3f} mm, load {r['load']:.1f}")
            if progress:
                progress(count, total)
    return {"rows": rows, "summary": summarise(rows) if rows else [], "skipped": skipped, "failed": failed,
            "seeds": list(seeds),
            "scene": {"kind": kind, **scene_args, "tol_mm": tol_mm}}


def _run_one(work, kind, seed, scene_args, name, full, params, key, tol_mm, scene_for, masks_for, field_for, run_child,
             evaluate_run) -> dict:
    from damagemap.bench_field import render_for

    field = full["depth"] == "field"
    scene = scene_for(work, kind, seed, scene_args, test_views=5 if field else 0)
    masks, seg = masks_for(work, scene, full["masks"], full["max_views"])
    setting = {**full, **({"_params": params} if params else {})}
    run, rendered = "", ""
    train, render = {"wall_s": 0.0, "cpu_s": 0.0, "psnr": None}, {"wall_s": 0.0, "cpu_s": 0.0}
    if field:  # trained once per scene, preset and iterations; its depth rendered once per views and scale
        run_path, train = field_for(work, scene, full["field_preset"], full["field_iters"])
        render_path, render = render_for(work, scene, run_path, setting)
        run, rendered = str(run_path), str(render_path)
    out = work / "runs" / f"{scene.name}_{name.replace(' ', '_')}"
    info = run_child("extract", str(scene), str(masks), str(out), json.dumps(setting), run, rendered)
    seg_s = seg["per_image_wall_s"] * info["n_images"]
    extra = {"train_cpu_s": train["cpu_s"], "render_s": render["wall_s"], "render_cpu_s": render["cpu_s"],
             "field_steps": train.get("steps"), "field_ssim": train.get("ssim"),
             "field_depth_rel_err": train.get("depth_rel_err"), "eval_cpu_s": train.get("eval_cpu_s"),
             "depth_valid_frac": render.get("valid_frac")} if field else {}
    return {"name": name, "setting": full, "seed": seed, **info, **evaluate_run(scene, out, tol_mm / 1000),
            "segment_s": seg_s, "train_s": train["wall_s"], "field_psnr": train.get("psnr"), **extra,
            "total_s": info["wall_s"] + seg_s + train["wall_s"] + render["wall_s"],
            "cpu_total_s": info["extract_cpu_s"] + seg["per_image_cpu_s"] * info["n_images"] + train["cpu_s"]
            + render["cpu_s"], "load": os.getloadavg()[0], **{k: v for k, v in key.items() if k not in ("setting", "seed")}}


def write_outputs(out: Path, result: dict, *, command: str) -> dict[str, Path]:
    """trade.md (command, machine, table), trade.csv, trade.json, trade.png into ``out``."""
    from damagemap.atomic import atomic_path, write_json, write_text
    from damagemap.bench import COLUMNS, _cells, plot, table
    from damagemap.bench_field import field_tables

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary, rows, sc = result["summary"], result["rows"], result["scene"]
    loads = [r["load"] for r in rows] or [os.getloadavg()[0]]
    md = [f"Command: `{command}`", "",
          f"Machine: {os.cpu_count()}-core CPU, shared (1-min load average {min(loads):.1f}-{max(loads):.1f} during the"
          f" runs); every extract, segmentation, field training and field render in its own child process, 1 thread."
          f" CPU s = extract + segmentation of the views used + field training and render, per scene.",
          f"Scenes: {sc['kind']} x seeds {result['seeds']}, {sc['views']} views at {sc['size'][0]}x{sc['size'][1]},"
          f" IoU tolerance {sc['tol_mm']:g} mm. Medians over the scenes (found and false: sums).", "",
          table(summary, failed=result.get("failed", [])), ""]
    if any(r.get("setting", {}).get("depth") == "field" for r in rows):
        md += ["Field rows: CPU s = training (the loop only; the held-out evaluation is not"
               " counted) + rendering the depth of the views used (at the setting's field_depth_scale) + extract +"
               " segmentation. A field is"
               " trained once per scene and step count and its depth rendered once: the rows with true and with"
               " STRNet masks share them, and both count their CPU s.", "", field_tables(rows)]
    not_run = [s for s in result["skipped"] if "(failed:" not in s]
    if not_run:
        md.append(f"Not run (budget or --no-run): {', '.join(not_run)}.\n")
    files = {"md": out / "trade.md", "csv": out / "trade.csv", "json": out / "trade.json", "png": out / "trade.png"}
    write_text(files["md"], "\n".join(md))
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow([h for h, _, _ in COLUMNS] + ["setting_json"])
    for s in summary:
        writer.writerow(_cells(s) + [json.dumps(s["setting"], sort_keys=True)])
    write_text(files["csv"], buf.getvalue())
    write_json(files["json"], _finite({"command": command, **result}))
    if summary:
        with atomic_path(files["png"]) as tmp:
            plot(summary, tmp)
    else:
        files.pop("png")
    return files


def _finite(obj):
    """``obj`` made JSON-safe: NaN / inf become None, numpy scalars and tuples plain Python."""
    import math

    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
