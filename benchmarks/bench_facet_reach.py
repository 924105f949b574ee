"""How far each crack's second facet reaches past the edge line, in cloud spacings (the facet reach
rule, ``damagemap.measure.surface.MIN_CRACK_EXTENT_SPACINGS``).

    .venv/bin/python benchmarks/bench_facet_reach.py SCENE MASKS [RUN]

Builds the cloud and votes as ``extract`` does (the scene's true depth, or the trained field
``RUN``'s rendered depth), then measures the cracks with ``fit_patch`` wrapped: for every crack
whose surface splits into two facets, prints each facet's crack points (count, share) and their
reach (90th percentile of the distance past the edge line, mm and cloud spacings), the reach the
rule asks for, and whether the second facet is kept. Reach is what tells a stub of mask bleed over
a rounded edge (1.5-2.1 spacings in session 16) from a crack that crosses the edge.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_measure_rules import cloud_and_votes  # noqa: E402


def main() -> None:
    from damagemap.measure import MeasureParams, grid, measure_cracks, surface

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("masks", type=Path)
    ap.add_argument("run", type=Path, nargs="?", default=None)
    ap.add_argument("--quality", default="standard")
    a = ap.parse_args()
    fit = surface.fit_patch

    def reporting_fit(points, normals, *, crack_points=None, min_crack_extent=0.0, **kw):
        patch = fit(points, normals, crack_points=crack_points, min_crack_extent=0.0, **kw)
        kept = fit(points, normals, crack_points=crack_points, min_crack_extent=min_crack_extent, **kw)
        if crack_points is not None and patch.n_facets == 2:
            uv = patch.to_2d(np.asarray(crack_points, dtype=np.float64))
            facet = patch.facet_of(uv)
            counts = np.bincount(facet, minlength=2)
            reach = [float(np.percentile(np.abs(uv[facet == k, 1]), 90)) if counts[k] else 0.0 for k in range(2)]
            spacing = min_crack_extent / surface.MIN_CRACK_EXTENT_SPACINGS
            print(f"| {np.asarray(crack_points).mean(axis=0).round(3).tolist()} | {counts.tolist()} | "
                  f"{counts.min() / counts.sum():.3f} | {reach[0] * 1e3:.1f} / {reach[1] * 1e3:.1f} | "
                  f"{reach[0] / spacing:.1f} / {reach[1] / spacing:.1f} | {min_crack_extent * 1e3:.1f} | "
                  f"{'yes' if kept.n_facets == 2 else 'no'} |", flush=True)
        return kept

    grid.fit_patch = reporting_fit
    views, cloud, votes = cloud_and_votes(a.scene, a.masks, a.run, a.quality)
    print("| crack centroid | crack points per facet | share | reach mm | reach spacings | needed mm | "
          "second facet kept |\n|---|---|---|---|---|---|---|")
    measure_cracks(cloud, votes, views, params=MeasureParams().resolved(from_field=a.run is not None))


if __name__ == "__main__":
    main()
