"""How ``MeasureParams.gsd_power`` (the crack grids' re-vote weighs each view by cos / GSD^p) moves
the measured cracks, on toy scenes with exact ground truth.

    .venv/bin/python benchmarks/bench_gsd_power.py --kind pier --seeds 60 61 62 --powers 1 4 8
    .venv/bin/python benchmarks/bench_gsd_power.py --kind pier --seeds 0 --cache /tmp/gsdp

Per scene (35 views at 480x360, cached under ``--cache``): STRNet masks as every preset makes them
(``segment --upscale fine``, the ``strnet_fine`` source), the scene's TRUE depth, the cloud and its
votes built once with the ``--quality`` preset's extract settings; then the cracks measured once per
power, so rows differ by the power alone. Prints one row per (seed, power): found / false, median
|length error|, median |mean-width error|, and every crack's signed width error; then, pooled over
the seeds, the signed mean and the rms of the width errors per power, and how the errors compare
with the cracks' own ``width_uncertainty_m`` (median ratio; share within two). For a trained field's depth,
use ``bench_measure_rules.py --params "gsd_power=1;gsd_power=4"`` on a ``bench_demo_spread.py`` cache.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_measure_rules import cloud_and_votes  # noqa: E402


def main() -> None:
    import numpy as np

    from damagemap.bench import child_segment
    from damagemap.evaluate import evaluate_cracks
    from damagemap.measure import MeasureParams, measure_cracks
    from damagemap.synth import make_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", default="pier")
    ap.add_argument("--seeds", type=int, nargs="+", default=[60, 61, 62])
    ap.add_argument("--powers", type=float, nargs="+", default=[1.0, 4.0, 8.0])
    ap.add_argument("--quality", default="standard")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/damagemap_gsd_power"))
    a = ap.parse_args()
    base = MeasureParams().resolved(from_field=False)
    pooled: dict[float, list[float]] = {p: [] for p in a.powers}
    z: dict[float, list[float]] = {p: [] for p in a.powers}  # |width error| / width_uncertainty_m
    print("| seed | gsd_power | found / false | median length error % | median width error mm | "
          "signed width error per crack mm | measure s |\n|---|---|---|---|---|---|---|")
    for seed in a.seeds:
        scene = a.cache / f"{a.kind}{seed}"
        if not (scene / "gt.json").exists():
            make_scene(scene, kind=a.kind, seed=seed, views=35, size=(480, 360))
        masks = a.cache / f"{a.kind}{seed}_masks_fine"
        if not masks.exists():
            child_segment(str(scene), "strnet_fine", str(masks))
        truth = json.loads((scene / "gt.json").read_text())["cracks"]
        views, cloud, votes = cloud_and_votes(scene, masks, None, a.quality)
        for power in a.powers:
            t0 = time.perf_counter()
            res = measure_cracks(cloud, votes, views, params=dataclasses.replace(base, gsd_power=power))
            dt = time.perf_counter() - t0
            ev = evaluate_cracks([c.to_dict() for c in res.cracks], truth)
            errs = [None if m.measured_id is None else m.mean_width_error_m for m in ev.matches]
            pooled[power] += [e for e in errs if e is not None]
            unc = {c.id: c.width_uncertainty_m for c in res.cracks}
            z[power] += [abs(m.mean_width_error_m) / unc[m.measured_id] for m in ev.matches
                         if m.measured_id is not None and unc[m.measured_id] > 0]
            per = " / ".join("miss" if e is None else f"{1000 * e:+.2f}" for e in errs)
            print(f"| {seed} | {power:g} | {ev.found}/{len(ev.matches)} / {len(ev.false_ids)} | "
                  f"{100 * ev.median_abs_length_error_rel():.2f} | {1000 * ev.median_abs_mean_width_error_m():.3f} | "
                  f"{per} | {dt:.1f} |", flush=True)
    print("\n| gsd_power | cracks | signed width error mean mm | rms mm | worst mm | "
          "median abs error / uncertainty | errors within 2 uncertainties |\n|---|---|---|---|---|---|---|")
    for power, errs in pooled.items():
        e, r = 1000 * np.asarray(errs), np.asarray(z[power])
        print(f"| {power:g} | {len(e)} | {e.mean():+.3f} | {np.sqrt((e ** 2).mean()):.3f} | "
              f"{e[np.argmax(np.abs(e))]:+.2f} | {np.median(r):.2f} | {np.mean(r <= 2):.0%} |")


if __name__ == "__main__":
    main()
