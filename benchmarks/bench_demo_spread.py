"""Run-to-run spread of the demo's field: the same scene and masks, fields trained with different seeds.

    .venv/bin/python benchmarks/bench_demo_spread.py [--seeds 0,1,2] [--iters 1400] [--cache DIR]
        [--quality standard] [--threads 2] [--scene pier|wall] [--set KEY=VALUE ...]

``make demo`` trains its field for a wall-clock budget (240 s, ~1,400 steps on a quiet 2-core
host) and measures the cracks on it, so one demo run is one draw. Here the demo's scene (pier seed
0, 35 views at 480x360) and its STRNet masks are made once, then a field is trained for a fixed
``--iters`` with each training seed and measured exactly as the demo does (``extract`` with the
preset's parameters and the field's depth at half size). The table gives each field's held-out
PSNR, the cracks found / false, the median |length error| and |mean width error|, and every
crack's length error. The spread between the rows is what one demo figure can be off by.
``--scene wall`` does the same for the toy wall (seed 0), what ``damagemap demo --scene wall`` runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path


def scene_and_masks(cache: Path, kind: str = "pier") -> tuple[Path, Path]:
    """The demo's scene and its STRNet masks, made as the demo makes them (once, kept in ``cache``)."""
    from damagemap.demo import _segment_used
    from damagemap.synth import make_scene

    scene, masks = cache / "scene", cache / "masks_strnet"
    if not (scene / "gt.json").exists():
        make_scene(scene, kind=kind, seed=0, views=35, size=(480, 360))
    if not masks.is_dir():
        _segment_used(scene, masks, max_views=None, tta=False, upscale="fine")  # as every preset
    return scene, masks


def one_field(scene: Path, masks: Path, run: Path, out: Path, *, seed: int, iters: int, quality: str,
              overrides: dict | None = None) -> dict:
    from damagemap.demo import FIELD_DEPTH_SCALE
    from damagemap.evaluate import evaluate_files
    from damagemap.extract import extract
    from damagemap.field import train
    from damagemap.quality import extract_params, preset

    t0 = time.perf_counter()
    # the demo's schedule decays over its 240 s; here over exactly ``iters`` steps (no time budget)
    metrics = train(scene, run, preset="auto", iters=iters, overrides={**(overrides or {}), "seed": seed, "max_time_s": 0.0},
                    eval_views=1)
    t_train = time.perf_counter() - t0
    params = dataclasses.replace(extract_params(preset(quality)), field_depth_scale=FIELD_DEPTH_SCALE)
    extract(scene, out, masks_dir=masks, run_dir=run, params=params, log=lambda s: None)
    ev = evaluate_files(out / "cracks.json", scene / "gt.json")
    return {"seed": seed, "steps": metrics["step"], "psnr": metrics.get("eval", {}).get("psnr"),
            "train_s": t_train, "total_s": time.perf_counter() - t0, "eval": ev}


def main() -> None:
    import torch

    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--iters", type=int, default=1400, help="training steps per field (the demo's 240 s give ~1,400)")
    ap.add_argument("--quality", default="standard")
    ap.add_argument("--cache", default=None, help="keep the scene, masks and runs here")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--scene", default="pier", choices=("pier", "wall"), help="toy scene kind (seed 0)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="field config override for every field, e.g. --set background=random")
    a = ap.parse_args()
    from damagemap.cli_support import key_values

    overrides = key_values(a.set, "--set")
    torch.set_num_threads(a.threads)
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(a.cache or tmp)
        scene, masks = scene_and_masks(cache, a.scene)
        rows = []
        for seed in (int(s) for s in a.seeds.split(",")):
            r = one_field(scene, masks, cache / f"run{seed}", cache / f"extract{seed}", seed=seed, iters=a.iters,
                          quality=a.quality, overrides=overrides)
            rows.append(r)
            ev = r["eval"]
            per = " / ".join("miss" if m.measured_id is None else f"{100 * m.length_error_rel:+.1f}" for m in ev.matches)
            psnr = f"{r['psnr']:.2f}" if r["psnr"] is not None else "-"
            if len(rows) == 1:
                print("| training seed | steps | held-out PSNR dB | found / false | median length error | "
                      "median width error mm | length error per crack % | train s | total s |\n"
                      "|---|---|---|---|---|---|---|---|---|")
            print(f"| {seed} | {r['steps']} | {psnr} | {ev.found}/{len(ev.matches)} / {len(ev.false_ids)} | "
                  f"{100 * ev.median_abs_length_error_rel():.2f} % | {1000 * ev.median_abs_mean_width_error_m():.3f} | "
                  f"{per} | {r['train_s']:.0f} | {r['total_s']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
