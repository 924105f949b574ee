"""Crack tables: ``cracks.json`` and ``cracks.csv`` (DESIGN.md "Outputs of extract").

``cracks.json``: ``{"units", "scene", "params", "cracks": [...]}`` where each crack is a dict with
at least ``id, length_m, mean_width_m, max_width_m, width_uncertainty_m, orientation_deg, centroid,
normal, polyline, n_points, n_views, width_class``. Keys keep the ``_m`` suffix; when the scene is
not metric, ``units`` says "scene units" and the values are in scene units (the CSV header says so
too). ``cracks.csv`` is the same table, one row per crack, without the polyline and profiles.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from damagemap.atomic import write_json, write_text

CSV_COLUMNS = ("id", "length_m", "mean_width_m", "max_width_m", "width_uncertainty_m", "mean_width_dt_m",
               "max_width_dt_m", "orientation_deg", "width_class", "n_points", "n_views", "gsd_m", "pieces", "bridged_m",
               "centroid_x", "centroid_y", "centroid_z", "normal_x", "normal_y", "normal_z")


def _plain(value: Any) -> Any:
    """JSON-ready: numpy to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def write_cracks_json(path: str | Path, cracks: list[dict], *, units: str, scene: str, params: dict) -> None:
    write_json(path, _plain({"units": units, "scene": scene, "params": params, "cracks": cracks}))


def write_cracks_csv(path: str | Path, cracks: list[dict], *, units: str) -> None:
    buf = io.StringIO()
    buf.write(f"# units: {units}\n")
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for c in cracks:
        row = {k: c.get(k) for k in CSV_COLUMNS if k in c}
        for axis, i in zip("xyz", range(3)):
            row[f"centroid_{axis}"] = c["centroid"][i]
            row[f"normal_{axis}"] = c["normal"][i]
        writer.writerow({k: ("" if v is None else v) for k, v in _plain(row).items()})
    write_text(path, buf.getvalue())


def read_cracks_csv(path: str | Path) -> list[dict]:
    lines = [ln for ln in Path(path).read_text().splitlines() if not ln.startswith("#")]
    return list(csv.DictReader(lines))
