"""``demo``: a toy scene through every stage, measured against its exact ground truth.

Stages: synth (box pier, 35 views at 480x360, ~2 mm/px) -> segment (shipped STRNet weights) ->
[train: ABM-Nerfacto field, only with ``depth="field"``] -> extract -> mesh -> report, then a table
of measured vs true length and width per crack. Which inputs ``extract`` fuses is explicit:

- ``masks``: "strnet" (default) or "truth" (the scene's exact crack-coverage masks);
- ``depth``: "field" (default: train the ABM-Nerfacto field within ``train_seconds`` of wall
  clock and fuse its rendered depth, the whole pipeline) or "truth" (the scene's exact depth
  maps: no training, a few times faster, and the reference the field is judged against).

``quality`` ("draft" | "standard" | "survey", :mod:`damagemap.quality`) sets extract's point
density and the views used (only those are segmented) and whether STRNet runs with test-time
augmentation; "standard" is what the demo did before presets existed.

The printed table and ``evaluation.json`` name the inputs, so no figure is mistaken for another.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Callable, Literal

Log = Callable[[str], None]
MaskSource = Literal["strnet", "truth"]
DepthSource = Literal["truth", "field"]
FIELD_DEPTH_SCALE = 0.5  # depth="field": render the field's depth at this fraction of the image size
#: steps the demo's field reaches in its 240 s on two quiet cores (1,329-1,581 in sessions 15-17); a
#: field with far fewer measures the crack over the rounded edge short (695 steps: -16 %, session 19)
REFERENCE_STEPS = 1400


def slow_field_note(steps: int, train_seconds: float) -> str | None:
    """A hint when the wall-clock budget gave the field far fewer steps than the demo's figures had."""
    if steps >= 0.75 * REFERENCE_STEPS or steps <= 0:
        return None
    need = 10 * math.ceil(train_seconds * REFERENCE_STEPS / steps / 10)
    return (f"      only {steps} steps in {train_seconds:.0f} s (a slow or busy machine; the demo's figures come "
            f"from ~{REFERENCE_STEPS}): expect weaker depth at edges; --train-seconds {need} gives about {REFERENCE_STEPS}")


def demo(out: str | Path, *, kind: str = "pier", seed: int = 0, views: int = 35, size: tuple[int, int] = (480, 360),
         masks: MaskSource = "strnet", depth: DepthSource = "field", train_seconds: float = 240.0,
         quality: str = "standard", log: Log = print) -> dict:
    """Run the demo into ``out`` and return the evaluation (also written to ``out/evaluation.json``)."""
    from damagemap.atomic import write_json
    from damagemap.evaluate import evaluate_files, format_table
    from damagemap.export.mesh import make_mesh_isolated
    from damagemap.export.report import write_report
    from damagemap.extract import extract
    from damagemap.quality import extract_params, preset, strnet_options
    from damagemap.synth import make_scene

    setting = preset(quality)  # ValueError for an unknown name
    params = extract_params(setting)

    if masks not in ("strnet", "truth"):
        raise ValueError(f"masks must be 'strnet' or 'truth', got {masks!r}")
    if depth not in ("truth", "field"):
        raise ValueError(f"depth must be 'truth' or 'field', got {depth!r}")
    out = Path(out)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    n = 4 + (masks == "strnet") + (depth == "field")
    step = iter(range(1, n + 1))

    def stage(name: str, text: str):
        log(f"[{next(step)}/{n}] {name}: {text}")
        timings[name] = time.perf_counter()

    def done(name: str):
        timings[name] = round(time.perf_counter() - timings[name], 1)
        log(f"      {timings[name]:.1f} s")

    scene = out / "scene"
    stage("synth", f"toy {kind} (seed {seed}, {views} views at {size[0]}x{size[1]}) -> {scene}")
    make_scene(scene, kind=kind, seed=seed, views=views, size=size)
    done("synth")
    run_dir, masks_dir, depth_dir = None, scene / "masks", scene / "depth"
    if masks == "strnet":
        masks_dir = out / "masks_strnet"
        opts = strnet_options(setting["masks"])  # every preset's masks are STRNet's
        n_used = len(_used_frames(scene, params.max_views))
        how = ", ".join([f"--upscale {opts['upscale']}"] + ["8-fold TTA"] * opts["tta"])
        stage("segment", f"STRNet crack probabilities ({how}) for {n_used} of {views} images -> {masks_dir}")
        _segment_used(scene, masks_dir, max_views=params.max_views, **opts)
        done("segment")
    field_note = ""
    if depth == "field":
        import shutil

        from damagemap.field import train

        run_dir = out / "run"
        stage("train", f"ABM-Nerfacto field, preset auto, {train_seconds:.0f} s budget -> {run_dir}")
        if (run_dir / "checkpoint.pt").exists():
            shutil.rmtree(run_dir)
        metrics = train(scene, run_dir, preset="auto", overrides={"max_time_s": float(train_seconds)}, eval_views=1)
        # the field's depth at half size, resized: a quarter of the rays (35 full views are ~6 M rays,
        # ~9 CPU-minutes; docs/benchmarks/field.md)
        params = dataclasses.replace(params, field_depth_scale=FIELD_DEPTH_SCALE)
        psnr = metrics.get("eval", {}).get("psnr")
        field_note = f", field held-out PSNR {psnr:.2f} dB" if psnr is not None else ""
        log(f"      {metrics['step']} steps, {metrics['rays_per_s']:.0f} rays/s{field_note}")
        if (note := slow_field_note(int(metrics["step"]), float(train_seconds))) is not None:
            log(note)
        done("train")
    source = (("STRNet masks" if masks == "strnet" else "TRUE masks") + " + "
              + ("field depth" if depth == "field" else "TRUE depth maps") + field_note)
    ext = out / "extract"
    stage("extract", source)
    result = extract(scene, ext, masks_dir=masks_dir, depth_dir=None if run_dir else depth_dir, run_dir=run_dir,
                     params=params, log=lambda s: log(f"      - {s}"))
    done("extract")
    stage("mesh", f"screened Poisson -> {ext / 'mesh.ply'}")
    make_mesh_isolated(ext / "cloud.ply", ext / "mesh.ply")
    done("mesh")
    stage("report", f"-> {ext / 'report.html'}")
    report_path = write_report(ext)
    done("report")

    ev = evaluate_files(ext / "cracks.json", scene / "gt.json")
    log("")
    log(f"inputs: {source}")
    log(f"{result.n_points:,} points, {result.n_crack_points:,} crack points, {len(result.cracks)} cracks"
        f" (units: {result.units}); measured vs true (mm):")
    log(format_table(ev))
    wall = time.perf_counter() - t0
    report = {"kind": kind, "seed": seed, "quality": quality, "inputs": source, "masks": masks, "depth": depth, "wall_s": round(wall, 1), "stage_s": timings,
              "extract_timings_s": result.timings_s, **ev.to_dict()}
    write_json(out / "evaluation.json", json.loads(json.dumps(report, default=float)))
    log(f"report: {report_path}")
    log(f"outputs in {ext}; {wall:.0f} s in all")
    return report


def _used_frames(scene: Path, max_views: int | None) -> list:
    from damagemap.extract import select_frames
    from damagemap.scene import load_scene

    return select_frames(load_scene(scene), max_views).frames


def _segment_used(scene: Path, out: Path, *, max_views: int | None, tta: bool, upscale: str) -> None:
    """STRNet masks (shipped weights) of the frames extract will use, written together (staged)."""
    from damagemap.atomic import staged_dir
    from damagemap.scene import write_probability_png
    from damagemap.segment import segment_images

    with staged_dir(out) as stage:
        for frame in _used_frames(scene, max_views):
            write_probability_png(stage / f"{frame.name}.png", segment_images([frame.image_path], tta=tta, upscale=upscale)[0])
