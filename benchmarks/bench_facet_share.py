"""A crack's second facet with and without the facet rules of ``damagemap.measure.surface``, on cached fields.

    .venv/bin/python benchmarks/bench_facet_share.py DIR:SEED [DIR:SEED ...]                  # share (session 15)
    .venv/bin/python benchmarks/bench_facet_share.py --rule extent DIR:SEED [DIR:SEED ...]    # reach (session 16)

Each ``DIR`` is a ``bench_demo_spread.py --cache DIR`` folder (scene, STRNet masks, ``run<SEED>``).
Each field's depth is rendered, and its cloud built and voted, once, as the demo does. The cracks
are then measured with the rule off and on:

- ``share``: ``MIN_CRACK_SHARE`` 0 (only ``min_crack_points`` = 3 on each facet) and 0.01, with the
  reach rule off;
- ``extent``: ``MIN_CRACK_EXTENT_SPACINGS`` 0 and 5 (a facet's crack points must reach 5 cloud
  spacings past the edge line), with the share rule on.

Each row gives found / false, the medians, every crack's length error and each measured crack's
facet count.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def main() -> None:
    import torch
    from bench_measure_rules import cloud_and_votes

    import damagemap.measure.grid as grid
    import damagemap.measure.surface as surface
    from damagemap.evaluate import evaluate_cracks
    from damagemap.measure import MeasureParams, measure_cracks

    ap = argparse.ArgumentParser()
    ap.add_argument("fields", nargs="+", help="DIR:SEED")
    ap.add_argument("--rule", choices=("share", "extent"), default="share")
    a = ap.parse_args()
    torch.set_num_threads(2)
    name, values = ("share", (0.0, 0.01)) if a.rule == "share" else ("extent (spacings)", (0.0, 5.0))
    print(f"| field | {name} | found / false | median length | median width mm | length error per crack % | faces |\n"
          "|---|---|---|---|---|---|---|")
    for spec in a.fields:
        cache, seed = spec.rsplit(":", 1)
        cache = Path(cache)
        views, cloud, votes = cloud_and_votes(cache / "scene", cache / "masks_strnet", cache / f"run{seed}", "standard")
        truth = json.loads((cache / "scene" / "gt.json").read_text())["cracks"]
        for value in values:
            if a.rule == "share":
                surface.MIN_CRACK_SHARE, grid.MIN_CRACK_EXTENT_SPACINGS = value, 0.0
            else:
                surface.MIN_CRACK_SHARE, grid.MIN_CRACK_EXTENT_SPACINGS = 0.01, value
            res = measure_cracks(cloud, votes, views, params=MeasureParams().resolved(from_field=True))
            ev = evaluate_cracks([c.to_dict() for c in res.cracks], truth)
            per = " / ".join("miss" if m.measured_id is None else f"{100 * m.length_error_rel:+.1f}" for m in ev.matches)
            print(f"| {cache.name} {seed} | {value:g} | {ev.found}/{len(ev.matches)} / {len(ev.false_ids)} | "
                  f"{100 * ev.median_abs_length_error_rel():.2f} % | {1000 * ev.median_abs_mean_width_error_m():.3f} | "
                  f"{per} | {[c.faces for c in res.cracks]} |", flush=True)


if __name__ == "__main__":
    main()
