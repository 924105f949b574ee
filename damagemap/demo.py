"""``demo``: a toy scene through every stage that exists, measured against its exact ground truth.

Stages now: synth (box pier or wall) -> extract (with the toy scene's TRUE depth maps and masks)
-> a table of measured vs true length and width per crack. The output says which inputs were
ground truth, so no figure is mistaken for the full pipeline's accuracy.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

Log = Callable[[str], None]


def demo(out: str | Path, *, kind: str = "pier", seed: int = 0, views: int = 35, size: tuple[int, int] = (480, 360),
         log: Log = print) -> dict:
    """Run the demo into ``out`` and return the evaluation (also written to ``out/evaluation.json``)."""
    from damagemap.atomic import write_json
    from damagemap.evaluate import evaluate_files, format_table
    from damagemap.extract import extract
    from damagemap.synth import make_scene

    out = Path(out)
    t0 = time.perf_counter()
    scene = out / "scene"
    log(f"[1/2] synth: toy {kind} (seed {seed}, {views} views at {size[0]}x{size[1]}) -> {scene}")
    make_scene(scene, kind=kind, seed=seed, views=views, size=size)
    log("[2/2] extract: using the toy scene's TRUE depth maps and TRUE crack masks "
        "(the field and STRNet stages are not wired into the demo yet)")
    result = extract(scene, out / "extract", masks_dir=scene / "masks", depth_dir=scene / "depth",
                     log=lambda stage: log(f"      - {stage}"))
    ev = evaluate_files(out / "extract" / "cracks.json", scene / "gt.json")
    log("")
    log(f"{result.n_points:,} points, {result.n_crack_points:,} crack points, {len(result.cracks)} cracks"
        f" (units: {result.units})")
    log(format_table(ev))
    report = {"kind": kind, "seed": seed, "inputs": "true depth and true masks", "wall_s": time.perf_counter() - t0,
              "timings_s": result.timings_s, **ev.to_dict()}
    write_json(out / "evaluation.json", json.loads(json.dumps(report, default=float)))
    log(f"outputs in {out / 'extract'} (cloud.ply, cracks.ply, cracks.json, cracks.csv); "
        f"{report['wall_s']:.0f} s in all")
    return report
