"""The field rows of ``damagemap bench trade``: their own tables (see :mod:`damagemap.bench`).

A field row is a trade run with ``setting["depth"] == "field"``: a field trained on the scene for
``field_iters`` steps (one thread, :func:`damagemap.bench.child_train`), its depth rendered for the
views used (:func:`child_render`) and extract run on it. Each run row carries
``field_psnr`` (held-out PSNR, dB, mean over the scene's ``test/`` views), ``field_depth_rel_err``
(median relative z-depth error of those renders), ``field_steps``, ``train_cpu_s`` (the training
loop only, not the held-out evaluation), ``render_cpu_s`` and ``extract_cpu_s``; CPU s of a row =
training + render + extract + segmentation of the views used.

:func:`field_summary` groups the runs by (iterations, masks) and gives mean, sample standard
deviation and range over the seeds -- the multi-seed evidence of issue 3; :func:`field_tables`
renders it and the per-seed runs as Markdown; :func:`failed_rows` lists the runs whose child
failed (e.g. a field too short-trained to give depth) so that a table can show them.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np


# ---- the field's depth, rendered once per field and views -----------------------------------------
def child_render(scene: str, run: str, out: str, setting: str) -> dict:
    """Render the field's depth for the views extract will use (``setting``'s views, depth scale and
    accumulation threshold) into the folder ``out`` (``damagemap render --depth --no-rgb``: .npy
    maps and field_depth.json), so that the settings sharing a field render it once and extract
    reads it with ``--depth`` as the field's depth."""
    from damagemap.extract import select_frames
    from damagemap.field import render
    from damagemap.quality import extract_params
    from damagemap.scene import load_scene

    setting = json.loads(setting)
    params = extract_params({k: v for k, v in setting.items() if k not in ("name", "_params")}, **setting.get("_params", {}))
    names = [f.name for f in select_frames(load_scene(scene), params.max_views).frames]
    t0, c0 = time.perf_counter(), time.process_time()
    render(run, Path(scene) / "transforms.json", out, depth=True, rgb=False, depth_scale=params.field_depth_scale,
           min_accumulation=params.min_accumulation, frames=names)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    valid = [float(np.isfinite(np.load(Path(out) / f"{n}.npy")).mean()) for n in names]
    return {"wall_s": wall, "cpu_s": cpu, "views": len(names), "valid_frac": float(np.mean(valid))}


def render_for(work: Path, scene: Path, run: Path, setting: dict) -> tuple[Path, dict]:
    """The field's depth for the views of ``setting`` (cached per field, views and depth scale)."""
    from damagemap.bench import run_child
    from damagemap.quality import extract_params

    p = extract_params({k: v for k, v in setting.items() if k not in ("name", "_params")}, **setting.get("_params", {}))
    out = work / "renders" / scene.name / f"{run.name}_v{p.max_views or 'all'}_x{p.field_depth_scale:g}_a{p.min_accumulation:g}"
    meta = out.parent / f"{out.name}.json"
    if not meta.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        meta.write_text(json.dumps(run_child("render", str(scene), str(run), str(out), json.dumps(setting))))
    return out, json.loads(meta.read_text())


# ---- tables ------------------------------------------------------------------------------------
def is_field(row: dict) -> bool:
    return (row.get("setting") or {}).get("depth") == "field"


def _stats(values) -> dict:
    """mean, sample sd (0 for one value), min, max of the finite values; NaN when there are none."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if not len(v):
        return {"mean": float("nan"), "sd": float("nan"), "min": float("nan"), "max": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "min": float(v.min()),
            "max": float(v.max()), "n": int(len(v))}


FIELD_KEYS = ("field_psnr", "field_depth_rel_err", "train_cpu_s", "train_s", "render_cpu_s", "extract_cpu_s",
              "cpu_total_s", "iou", "len_err_pct", "width_err_mm")


def field_summary(rows: list[dict]) -> list[dict]:
    """One entry per (preset, iterations, masks) of the field runs, in first-seen order."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if is_field(r):
            s = r["setting"]
            groups.setdefault((s["field_preset"], s["field_iters"], s["masks"], r["name"]), []).append(r)
    out = []
    for (preset, iters, masks, name), rs in groups.items():
        steps = [r.get("field_steps") or iters for r in rs]
        entry = {"name": name, "preset": preset, "iters": iters, "masks": masks, "seeds": [r["seed"] for r in rs],
                 "found": sum(r["found"] for r in rs), "n_true": sum(r["n_true"] for r in rs),
                 "false": sum(r["false"] for r in rs), "steps": int(np.median(steps))}
        entry.update({k: _stats([r.get(k) for r in rs]) for k in FIELD_KEYS})
        entry["cpu_per_step"] = _stats([r["train_cpu_s"] / st for r, st in zip(rs, steps) if r.get("train_cpu_s")])
        out.append(entry)
    return out


def _ms(st: dict, fmt: str, scale: float = 1.0) -> str:
    """``mean ± sd (min-max)`` of a _stats dict; one value alone, or a dash."""
    if not st["n"]:
        return "–"
    if st["n"] == 1:
        return fmt.format(st["mean"] * scale)
    return (f"{fmt.format(st['mean'] * scale)} ± {fmt.format(st['sd'] * scale)} "
            f"({fmt.format(st['min'] * scale)}–{fmt.format(st['max'] * scale)})")


def field_tables(rows: list[dict]) -> str:
    """Markdown: the field rows over seeds (mean ± sd (range)), then every field run per seed."""
    summary = field_summary(rows)
    if not summary:
        return ""
    head = ("| field | masks | seeds | steps | train CPU s | CPU s / step (1 thread) | held-out PSNR dB | "
            "median depth err % | render CPU s | extract CPU s | CPU s total | 3D IoU | found | false | "
            "abs L err % | abs w err mm |")
    lines = ["Field rows, mean ± sample sd (min–max) over the seeds:", "", head, "|" + "---|" * 16]
    for e in summary:
        lines.append(f"| {e['preset']} {e['iters']} it | {e['masks']} | {len(e['seeds'])} | {e['steps']} | "
                     f"{_ms(e['train_cpu_s'], '{:.0f}')} | {_ms(e['cpu_per_step'], '{:.3f}')} | "
                     f"{_ms(e['field_psnr'], '{:.2f}')} | {_ms(e['field_depth_rel_err'], '{:.2f}', 100)} | "
                     f"{_ms(e['render_cpu_s'], '{:.0f}')} | {_ms(e['extract_cpu_s'], '{:.0f}')} | "
                     f"{_ms(e['cpu_total_s'], '{:.0f}')} | {_ms(e['iou'], '{:.3f}')} | {e['found']}/{e['n_true']} | "
                     f"{e['false']} | {_ms(e['len_err_pct'], '{:.2f}')} | {_ms(e['width_err_mm'], '{:.3f}')} |")
    lines += ["", "Field runs per seed (median |length error| and |mean-width error| over the scene's matched cracks):", "",
              "| seed | field | masks | steps | held-out PSNR dB | SSIM | median depth err % | train wall s | "
              "train CPU s | render CPU s | extract CPU s | CPU s total | 3D IoU | found | false | abs L err % | "
              "abs w err mm | load |", "|" + "---|" * 18]
    for r in sorted((r for r in rows if is_field(r)), key=lambda r: (r["seed"], r["setting"]["field_iters"],
                                                                    r["setting"]["masks"])):
        s = r["setting"]
        num = lambda v, f: "–" if v is None or not math.isfinite(v) else f.format(v)  # noqa: E731
        lines.append(f"| {r['seed']} | {s['field_preset']} {s['field_iters']} it | {s['masks']} | "
                     f"{r.get('field_steps') or '–'} | {num(r.get('field_psnr'), '{:.2f}')} | "
                     f"{num(r.get('field_ssim'), '{:.3f}')} | {num((r.get('field_depth_rel_err') or float('nan')) * 100, '{:.2f}')} | "
                     f"{num(r.get('train_s'), '{:.0f}')} | {num(r.get('train_cpu_s'), '{:.0f}')} | "
                     f"{num(r.get('render_cpu_s'), '{:.0f}')} | {num(r.get('extract_cpu_s'), '{:.0f}')} | "
                     f"{num(r.get('cpu_total_s'), '{:.0f}')} | {r['iou']:.3f} | {r['found']}/{r['n_true']} | "
                     f"{r['false']} | {num(r['len_err_pct'], '{:.2f}')} | {num(r['width_err_mm'], '{:.3f}')} | "
                     f"{num(r.get('load'), '{:.1f}')} |")
    return "\n".join(lines) + "\n"


def failed_rows(failed: list[dict], n_columns: int) -> list[str]:
    """Table rows (of a table with ``n_columns``) for runs whose child failed: the reason in the row."""
    out = []
    for f in failed:
        cells = [f"{f['name']}, seed {f['seed']}: **failed** ({f['reason']})", "0"] + ["–"] * (n_columns - 2)
        out.append("| " + " | ".join(cells) + " |")
    return out
