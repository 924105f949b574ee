"""Peak RSS of the measure stage by phase, on the crack candidates' neighbourhood of a cached cloud.

Loads the cloud and votes cached by ``bench_measure_memory.py`` (the 0.5 mm/px wall: 6.76 M
points), keeps the neighbourhood that spatial bins hand to the measure stage (the points within
``neighbourhood_radius`` of a candidate), streams the views ``--view-chunk`` at a time, and runs
``measure_cracks`` with its phases wrapped: before each phase the process's peak RSS is reset to
its current RSS (``/proc/self/clear_refs``, Linux), so each phase's peak is its own. Prints JSON:
the stage's peak above the RSS it started with, above the fixed cost (imports + a first crack trace, run
first), and per phase (peak added, RSS kept, calls). Run it under different glibc settings to
compare them, e.g.::

    nice -n 10 .venv/bin/python benchmarks/bench_measure_phases.py
    MALLOC_MMAP_THRESHOLD_=131072 MALLOC_TRIM_THRESHOLD_=131072 nice -n 10 .venv/bin/python benchmarks/bench_measure_phases.py
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: (module of damagemap.measure whose global is wrapped, function): each is looked up where it is called
PHASES = (("cracks", "find_instances"), ("cracks", "near_candidates"), ("grid", "near_indices"), ("grid", "fit_patch"),
          ("grid", "cells_near"), ("cracks", "surface_grid"), ("cracks", "trace_cracks"), ("cracks", "width_spread"))


def _status() -> tuple[float, float]:
    text = Path("/proc/self/status").read_text()
    return int(text.split("VmHWM:")[1].split()[0]) / 1024.0, int(text.split("VmRSS:")[1].split()[0]) / 1024.0


class Phases:
    """Wraps functions so each call's own peak RSS is recorded (nested calls included in the outer)."""

    def __init__(self):
        self.peaks, self.stack, self.log = [], [], {}

    def reset(self) -> float:
        hwm, rss = _status()
        self.peaks.append(hwm)
        for frame in self.stack:
            frame["max"] = max(frame["max"], hwm)
        Path("/proc/self/clear_refs").write_text("5")
        return rss

    def wrap(self, module, name: str) -> None:
        fn = getattr(module, name)

        def wrapped(*args, **kwargs):
            start = self.reset()
            frame = {"max": 0.0}
            self.stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                hwm, rss = _status()
                self.stack.pop()
                frame["max"] = max(frame["max"], hwm)
                for outer in self.stack:
                    outer["max"] = max(outer["max"], frame["max"])
                self.peaks.append(hwm)
                entry = self.log.setdefault(name, [0.0, 0.0, 0])
                entry[0], entry[1], entry[2] = max(entry[0], frame["max"] - start), max(entry[1], rss - start), entry[2] + 1

        setattr(module, name, wrapped)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, default=Path("/tmp/damagemap_extremes/scenes/s8bb44a1c83"))
    ap.add_argument("--npz", type=Path, default=Path("/tmp/damagemap_measure_memory/s8bb44a1c83.npz"))
    ap.add_argument("--view-chunk", type=int, default=1)
    args = ap.parse_args(argv)

    import damagemap.fusion as fusion
    import damagemap.measure.cracks as cracks
    import damagemap.measure.grid as grid
    from damagemap.fusion import DenseCloud, VoteResult
    from damagemap.fusion.stream import stream_views
    from damagemap.measure import MeasureParams, trace_cracks
    from damagemap.measure.near import near_candidates, neighbourhood_radius
    from damagemap.scene import load_scene

    img = np.zeros((40, 60))
    img[18:22, 5:55] = 1.0
    trace_cracks(img)  # first use of the measure code: part of the fixed cost
    fixed = _status()[1]
    d = np.load(args.npz)
    params = MeasureParams().resolved(from_field=False)
    spacing, prob = float(d["spacing"]), d["prob"]
    near = near_candidates(d["points"], d["points"][prob >= params.low_threshold], neighbourhood_radius(params, spacing))
    cloud = DenseCloud(points=d["points"][near], normals=d["normals"][near], colors=d["colors"][near],
                       spacing_m=spacing, support=d["support"][near])
    votes = VoteResult(prob=prob[near], views=d["views"][near], weight=d["weight"][near],
                       confidence=d["confidence"][near], spread=d["spread"][near])
    del d, prob
    views = stream_views(load_scene(args.scene), view_chunk=args.view_chunk)
    phases = Phases()
    for module, name in PHASES:
        phases.wrap({"cracks": cracks, "grid": grid}[module], name)
    phases.wrap(fusion, "vote")
    before = phases.reset()
    phases.peaks.clear()  # the HWM so far is this script's loading of the neighbourhood, not measure's
    t0, c0 = time.perf_counter(), time.process_time()
    res = cracks.measure_cracks(cloud, votes, views, params=params)
    phases.peaks.append(_status()[0])
    peak = max(phases.peaks)
    print(json.dumps({"neighbourhood_points": int(len(near)), "fixed_mb": fixed, "rss_before_mb": before,
                      "peak_mb": peak, "added_mb": peak - before, "above_fixed_mb": peak - fixed,
                      "cracks": len(res.cracks), "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                      "lengths_m": [c.length_m for c in res.cracks],
                      "phases (peak added MB, RSS kept MB, calls)": phases.log}, indent=1))


if __name__ == "__main__":
    main()
