"""Two inspections' cracks matched: which grew, which are new, which were not found again.

Input: two ``cracks.json`` files (``extract``'s output, see :mod:`damagemap.export.tables`), the
earlier (*before*) and the later (*after*), **in one frame and one unit**: poses from the same
markers, the same geo-reference, or one imported camera set; or, with ``register=True``, two
metric extract folders whose ``cloud.ply`` files :func:`damagemap.register.register_clouds` brings
into one frame (the after cracks are moved into the before frame before matching).

Matching: a before crack *is* an after crack when the median distance from its polyline's vertices
to the after polyline is under ``max_distance_m`` (as :func:`damagemap.evaluate.polyline_distance`,
the rule the accuracy figures use). Each before crack goes to its nearest after crack; an after
crack may take several (pieces that have joined). A crack that grew still matches: its earlier
course lies on its later one.

Each after crack gets a row: the before ids it took, lengths and widths before and after and
their changes (metres, or scene units when the files are not metric), and a status:

- ``new``: no before crack matches it;
- else ``longer`` / ``shorter`` when the length changed by more than ``length_tol`` = ``ends_gsd``
  x the coarser of the two measurements' GSD (``gsd_m``, each crack's; the measured course ends
  within about one GSD of its tip at each end, in each inspection), and ``wider`` / ``narrower``
  when the mean width changed by more than two combined standard uncertainties
  (``width_uncertainty_m`` of the two, in quadrature), joined ("longer, wider");
- ``unchanged`` when neither changed.

Before cracks that no after crack took are rows of their own (``not found again``: closed,
repaired, hidden, or missed by the later inspection). Distances are taken about the before
files' first vertex, so geo-referenced coordinates keep their millimetres.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from damagemap.errors import InputError

ENDS_GSD = 4.0  # two ends, each within about one GSD, in each of two inspections
DENSIFY_STEP_M = 5e-4  # the after polylines are sampled this finely for the distances (as evaluate's)
NUMERIC_KEYS = ("max_width_m", "width_uncertainty_m", "gsd_m")  # optional; null or a number


@dataclass
class Change:
    """One row: an after crack and what it was, or a before crack not found again."""

    status: str
    after_id: int | None
    before_ids: list[int]
    length_before: float | None
    length_after: float | None
    mean_width_before: float | None
    mean_width_after: float | None
    max_width_before: float | None
    max_width_after: float | None
    width_change_uncertainty: float | None  # one standard uncertainty of the mean width's change
    length_tol: float | None
    distance: float | None  # the largest median distance of its before cracks' vertices (matching)

    @property
    def length_change(self) -> float | None:
        return None if self.length_before is None or self.length_after is None else self.length_after - self.length_before

    @property
    def mean_width_change(self) -> float | None:
        if self.mean_width_before is None or self.mean_width_after is None:
            return None
        return self.mean_width_after - self.mean_width_before

    @property
    def max_width_change(self) -> float | None:
        if self.max_width_before is None or self.max_width_after is None:
            return None
        return self.max_width_after - self.max_width_before

    def to_dict(self) -> dict:
        return {**asdict(self), "length_change": self.length_change, "mean_width_change": self.mean_width_change,
                "max_width_change": self.max_width_change}


@dataclass
class Comparison:
    units: str
    before: str
    after: str
    max_distance: float
    changes: list[Change]
    registration: dict | None = None  # register_clouds' figures when the after frame was registered
    before_cracks: list[dict] = field(default_factory=list, repr=False)  # the entries compared (for the report)
    after_cracks: list[dict] = field(default_factory=list, repr=False)  # in the before frame when registered

    def count(self, verdict: str) -> int:
        """Rows whose status is or includes ``verdict`` ("longer" counts "longer, wider")."""
        return sum(verdict in c.status.split(", ") for c in self.changes)

    def to_dict(self) -> dict:
        counts = {s: self.count(s) for s in ("longer", "shorter", "wider", "narrower", "unchanged", "new",
                                              "not found again")}
        return {"units": self.units, "before": self.before, "after": self.after, "max_distance": self.max_distance,
                "registration": self.registration, "counts": counts, "changes": [c.to_dict() for c in self.changes]}


def _read(path: Path) -> dict:
    path = path / "cracks.json" if path.is_dir() else path
    if not path.exists():
        raise InputError("cracks.json not found", path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"not valid JSON ({err.__class__.__name__})", path) from None
    if not isinstance(data, dict) or not isinstance(data.get("cracks"), list):
        raise InputError("not a damagemap cracks.json (no 'cracks' list)", path)
    for i, crack in enumerate(data["cracks"]):
        try:
            poly = np.asarray(crack["polyline"], dtype=np.float64)
            float(crack["length_m"]), float(crack["mean_width_m"]), int(crack["id"])
        except (KeyError, TypeError, ValueError):
            raise InputError(f"crack {i} lacks a numeric id, polyline, length_m or mean_width_m", path) from None
        if poly.ndim != 2 or poly.shape[1] != 3 or len(poly) < 1 or not np.isfinite(poly).all():
            raise InputError(f"crack {i}: polyline must be a list of finite [x, y, z]", path)
        for key in NUMERIC_KEYS:
            if crack.get(key) is not None and not isinstance(crack[key], (int, float)):
                raise InputError(f"crack {i}: {key} must be a number or null, got {crack[key]!r}", path)
    data["_path"] = str(path)
    return data


def _f(crack: dict, key: str) -> float:
    value = crack.get(key)
    return float(value) if value is not None and math.isfinite(float(value)) else 0.0


def compare_cracks(before: list[dict], after: list[dict], *, max_distance: float = 0.01, ends_gsd: float = ENDS_GSD,
                   origin: np.ndarray | None = None) -> list[Change]:
    """The rows of the module docstring for two lists of cracks.json entries (one frame, one unit)."""
    from scipy.spatial import cKDTree

    from damagemap.measure.surface import densify_polyline

    if origin is None:
        first = before or after
        origin = np.asarray(first[0]["polyline"], np.float64)[0] if first else np.zeros(3)
    polys_b = [np.asarray(c["polyline"], np.float64) - origin for c in before]
    # each after polyline densified once (as evaluate.polyline_distance does per call)
    trees = [cKDTree(densify_polyline(np.asarray(c["polyline"], np.float64) - origin, DENSIFY_STEP_M)) for c in after]
    taken: dict[int, list[tuple[int, float]]] = {}
    for i, pb in enumerate(polys_b):
        d = [float(np.median(tree.query(pb)[0])) for tree in trees]
        if d and min(d) < max_distance:
            taken.setdefault(int(np.argmin(d)), []).append((i, min(d)))
    rows = [_row(after[j], [before[i] for i, _ in taken.get(j, [])], max(
        (dist for _, dist in taken.get(j, [])), default=None), ends_gsd) for j in range(len(after))]
    matched = {i for pairs in taken.values() for i, _ in pairs}
    rows += [_row(None, [before[i]], None, ends_gsd) for i in range(len(before)) if i not in matched]
    return rows


def _row(after: dict | None, before: list[dict], distance: float | None, ends_gsd: float) -> Change:
    if before:  # pieces that joined: their widths weighed by their lengths (equally when all are 0)
        lb = sum(_f(c, "length_m") for c in before)
        weight = [(_f(c, "length_m") / lb) if lb > 0 else 1.0 / len(before) for c in before]
        wb = sum(w * _f(c, "mean_width_m") for w, c in zip(weight, before))
        ub = math.sqrt(sum((w * _f(c, "width_uncertainty_m")) ** 2 for w, c in zip(weight, before)))
        mb = max(_f(c, "max_width_m") for c in before)
        gb = max(_f(c, "gsd_m") for c in before)
    if after is None:
        return Change("not found again", None, [int(c["id"]) for c in before], lb, None, wb, None, mb, None,
                      None, None, None)
    la, wa, ma = _f(after, "length_m"), _f(after, "mean_width_m"), _f(after, "max_width_m")
    if not before:
        return Change("new", int(after["id"]), [], None, la, None, wa, None, ma, None, None, None)
    u = math.hypot(ub, _f(after, "width_uncertainty_m"))
    tol = ends_gsd * max(gb, _f(after, "gsd_m"))
    verdicts = ([("longer" if la > lb else "shorter")] if abs(la - lb) > tol else []) + \
        ([("wider" if wa > wb else "narrower")] if abs(wa - wb) > 2.0 * u else [])
    status = ", ".join(verdicts) or "unchanged"
    return Change(status, int(after["id"]), [int(c["id"]) for c in before], lb, la, wb, wa, mb, ma, u, tol, distance)


def compare_files(before: str | Path, after: str | Path, *, max_distance_m: float = 0.01,
                  ends_gsd: float = ENDS_GSD, register: bool = False, voxel_m: float | None = None) -> Comparison:
    """:func:`compare_cracks` on two cracks.json files (or extract output folders).

    ``max_distance_m`` is in metres for metric files, else in the files' scene units. Files in
    different units are an error; two non-metric files get a warning (two reconstructions' scene
    units need not agree). ``register``: the after cracks are first moved into the before frame by
    registering the two folders' ``cloud.ply`` (metric files only; ``voxel_m`` its voxel).
    """
    b, a = _read(Path(before)), _read(Path(after))
    if b.get("units") != a.get("units"):
        raise InputError(f"the files' units differ ({b.get('units')!r} against {a.get('units')!r} in {a['_path']})",
                         b["_path"])
    registration = _register(b, a, voxel_m) if register else None
    if b.get("units") != "m":
        warnings.warn(f"{b['_path']}, {a['_path']}: not metric; two reconstructions' scene units agree only "
                      "when they share poses or markers", stacklevel=2)
    no_gsd = sum(not _f(c, "gsd_m") for c in b["cracks"] + a["cracks"])
    if no_gsd:
        warnings.warn(f"{no_gsd} crack(s) carry no gsd_m (an older extract): their length status has no "
                      "resolution tolerance; run extract again for one", stacklevel=2)
    rows = compare_cracks(b["cracks"], a["cracks"], max_distance=max_distance_m, ends_gsd=ends_gsd)
    if b["cracks"] and a["cracks"] and not any(r.before_ids and r.after_id is not None for r in rows):
        warnings.warn(f"no crack of {b['_path']} matches one of {a['_path']}: are both in one frame "
                      "(the same markers, geo-reference or imported poses)?", stacklevel=2)
    return Comparison(str(b.get("units", "?")), b["_path"], a["_path"], max_distance_m, rows, registration,
                      b["cracks"], a["cracks"])


def _register(b: dict, a: dict, voxel_m: float | None) -> dict:
    """Register the two files' sibling cloud.ply; move ``a``'s cracks into ``b``'s frame in place."""
    from damagemap.register import GOOD_SCORE, VOXEL_M, apply, register_clouds

    if b.get("units") != "m":
        raise InputError("--register needs metric files: two scale-free reconstructions differ in scale too, "
                         "which a rigid registration does not solve", b["_path"])
    clouds = [Path(d["_path"]).parent / "cloud.ply" for d in (b, a)]
    for path in clouds:
        if not path.exists():
            raise InputError("cloud.ply not found beside cracks.json (--register matches the two clouds)", path)
    reg = register_clouds(clouds[0], clouds[1], voxel_m=voxel_m or VOXEL_M)
    t = reg.transform
    for crack in a["cracks"]:
        crack["polyline"] = apply(t, crack["polyline"]).tolist()
        if crack.get("centroid") is not None:
            crack["centroid"] = apply(t, crack["centroid"])[0].tolist()
        if crack.get("normal") is not None:
            crack["normal"] = (t[:3, :3] @ np.asarray(crack["normal"], np.float64)).tolist()
    if reg.score < GOOD_SCORE:
        warnings.warn(f"{clouds[1]}: registration doubtful (fitness {reg.fitness:.2f} x grey-level correlation "
                      f"{reg.colour_corr:.2f} = {reg.score:.2f} < {GOOD_SCORE}); check the clouds overlap", stacklevel=3)
    return reg.to_dict()


def format_changes(cmp: Comparison) -> str:
    """A fixed-width table of the rows (mm when metric)."""
    k, unit = (1000.0, "mm") if cmp.units == "m" else (1.0, cmp.units)

    def v(x: float | None, fmt: str = "8.1f") -> str:
        return format(x * k, fmt) if x is not None else " " * (int(fmt.split(".")[0]) - 1) + "-"

    lines = [f"{'after':>5} {'before':>8} {'length ' + unit:>17} {'change':>8} {'width ' + unit:>15} "
             f"{'change':>7} {'+-':>5}  status"]
    for c in cmp.changes:
        ids = ",".join(map(str, c.before_ids)) or "-"
        after = str(c.after_id) if c.after_id is not None else "-"
        lines.append(f"{after:>5} {ids:>8} {v(c.length_before)} {v(c.length_after)} {v(c.length_change, '8.1f')} "
                     f"{v(c.mean_width_before, '7.2f')} {v(c.mean_width_after, '7.2f')} {v(c.mean_width_change, '7.2f')} "
                     f"{v(c.width_change_uncertainty, '5.2f')}  {c.status}")
    return "\n".join(lines)


CSV_COLUMNS = ("status", "after_id", "before_ids", "length_before", "length_after", "length_change",
               "mean_width_before", "mean_width_after", "mean_width_change", "width_change_uncertainty",
               "max_width_before", "max_width_after", "max_width_change", "length_tol", "distance")


def write_comparison(out: str | Path, cmp: Comparison) -> tuple[Path, Path]:
    """``out/compare.json`` and ``out/compare.csv`` (values in the files' units), each written atomically;
    with a registration also ``out/after_to_before.txt``, its 4 x 4 transform."""
    import csv
    import io

    from damagemap.atomic import write_json, write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "compare.json", cmp.to_dict())
    buf = io.StringIO()
    buf.write(f"# units: {cmp.units}\n")
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for row in (c.to_dict() for c in cmp.changes):
        writer.writerow(["" if row[k] is None else " ".join(map(str, row[k])) if k == "before_ids" else row[k]
                         for k in CSV_COLUMNS])
    write_text(out / "compare.csv", buf.getvalue())
    if cmp.registration is not None:  # 4 rows of 4: CloudCompare's -APPLY_TRANS and "Apply transformation" read it
        write_text(out / "after_to_before.txt",
                   "".join(" ".join(f"{v:.12g}" for v in row) + "\n" for row in cmp.registration["transform"]))
    return out / "compare.json", out / "compare.csv"
