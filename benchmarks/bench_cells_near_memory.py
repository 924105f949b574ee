"""Peak memory (tracemalloc) of ``measure.surface.cells_near`` on a long crack's grid, queried in
one piece (``CELLS_PER_QUERY`` unbounded: what it did before session 4) and in row chunks (the default).

    .venv/bin/python benchmarks/bench_cells_near_memory.py
"""

import tracemalloc

import numpy as np

from damagemap.measure import surface


def main() -> None:
    t = np.linspace(0, 1, 4000)
    pts = np.stack([1.2 * t, 0.6 * t + 0.02 * np.sin(40 * t)], axis=-1)  # a 1.3 m diagonal crack, 0.5 mm cells
    kw = dict(cell=0.0005, reach=0.01, max_cells=4_000_000)
    default = surface.CELLS_PER_QUERY
    for name, chunk in [("one query", 10 ** 12), (f"row chunks of {default:,} cells", default)]:
        surface.CELLS_PER_QUERY = chunk
        tracemalloc.start()
        r = surface.cells_near(pts, **kw)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"{name}: grid {r[2][0]}x{r[2][1]} = {r[2][0] * r[2][1] / 1e6:.2f} M cells, "
              f"kept {len(r[3]):,}, peak {peak / 1e6:.0f} MB")
    surface.CELLS_PER_QUERY = default


if __name__ == "__main__":
    main()
