"""Measured cracks against ground truth (the synthetic scenes' gt.json).

The one place where accuracy is computed, used by ``demo``, the tests and the benchmarks.

A measured crack *matches* a true crack when the median distance from its polyline vertices to
the true polyline is below ``max_distance_m``; each true crack takes at most one measured crack
(greedy, closest first). Unmatched measured cracks are false positives, unmatched true cracks are
misses. Errors: length error relative to the true length; width errors absolute, in metres.

A photo resolves a crack's course only down to about one ground-sampling distance (GSD): the toy
cracks' centrelines wiggle on a finer scale (1 mm steps, kinks every 4 mm), so even exact masks
and depth measure them 0.6 / 1.3 / 2.0 % short at 1 / 2 / 4 mm per pixel (pier seed 0), while the
truth smoothed along its arc by one GSD is matched to within ~0.1 % (``benchmarks/bench_length_scale.py``).
With ``resolution_m`` (:func:`evaluate_files` passes gt.json's ``gsd_m``) each match also carries
that smoothed true length (:func:`length_at_scale`) and the error against it: the part of the
error that a better measurement could remove. The judged figure stays the raw one.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


def polyline_distance(measured: np.ndarray, true: np.ndarray, *, step: float = 5e-4) -> float:
    """Median distance (scene units) from ``measured`` (K, 3) vertices to the ``true`` (M, 3) polyline."""
    from scipy.spatial import cKDTree

    measured, true = np.asarray(measured, float), np.asarray(true, float)
    if len(measured) == 0 or len(true) == 0:
        return float("inf")
    from damagemap.measure.surface import densify_polyline

    d, _ = cKDTree(densify_polyline(true, step)).query(measured)
    return float(np.median(d))


def length_at_scale(polyline: np.ndarray, sigma: float) -> float:
    """Length of a ``(K, D)`` polyline Gaussian-smoothed along its arc by ``sigma`` (its units).

    The course a measurement sees when it resolves a crack only down to about ``sigma``: wiggles
    much finer than ``sigma`` are gone, so the length is shorter; a straight line keeps its length
    (ends fixed, odd reflection: :func:`damagemap.measure.trace2d.smooth_path`). ``sigma <= 0``
    gives the polyline's own length.
    """
    from damagemap.measure.trace2d import smooth_path

    p = np.asarray(polyline, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    raw = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    if not sigma > 0 or raw <= 0:
        return raw
    step = max(sigma / 4.0, raw * 1e-5)  # at most ~1e5 resampled vertices
    if sigma < 0.1 * step:  # a kernel this narrow is the identity
        return raw
    p = smooth_path(p, sigma, step=step)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def resolved_scale(polyline: np.ndarray, length: float, *, sigma_max: float) -> float | None:
    """The smoothing ``sigma`` at which :func:`length_at_scale` equals a measured ``length``: the
    finest scale of the course that a measurement of that length has followed. None when ``length``
    is not shorter than the polyline (nothing to explain) or shorter than its smoothing at
    ``sigma_max`` (the shortfall is not a resolution limit)."""
    lo, hi = 0.0, float(sigma_max)
    if length >= length_at_scale(polyline, 0.0) or length < length_at_scale(polyline, hi):
        return None
    for _ in range(30):  # the smoothed length falls with sigma on the scales that matter here
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if length_at_scale(polyline, mid) > length else (lo, mid)
    return 0.5 * (lo + hi)


@dataclass
class CrackMatch:
    true_id: int
    measured_id: int | None
    distance_m: float
    true_length_m: float
    length_m: float | None
    true_mean_width_m: float
    mean_width_m: float | None
    true_max_width_m: float
    max_width_m: float | None
    resolved_true_length_m: float | None = None  # the true polyline smoothed by one GSD (``resolution_m``)

    @property
    def length_error_rel(self) -> float | None:
        return None if self.length_m is None else (self.length_m - self.true_length_m) / self.true_length_m

    @property
    def resolved_length_error_rel(self) -> float | None:
        """Length error against the true course at the photos' resolution (None without it)."""
        if self.length_m is None or not self.resolved_true_length_m:
            return None
        return (self.length_m - self.resolved_true_length_m) / self.resolved_true_length_m

    @property
    def mean_width_error_m(self) -> float | None:
        return None if self.mean_width_m is None else self.mean_width_m - self.true_mean_width_m


@dataclass
class Evaluation:
    matches: list[CrackMatch]
    false_ids: list[int]
    resolution_m: float | None = None

    @property
    def found(self) -> int:
        return sum(m.measured_id is not None for m in self.matches)

    @property
    def missed(self) -> int:
        return len(self.matches) - self.found

    def median_abs_length_error_rel(self) -> float:
        e = [abs(m.length_error_rel) for m in self.matches if m.measured_id is not None]
        return float(np.median(e)) if e else float("nan")

    def median_abs_resolved_length_error_rel(self) -> float:
        e = [abs(m.resolved_length_error_rel) for m in self.matches if m.resolved_length_error_rel is not None]
        return float(np.median(e)) if e else float("nan")

    def median_abs_mean_width_error_m(self) -> float:
        e = [abs(m.mean_width_error_m) for m in self.matches if m.measured_id is not None]
        return float(np.median(e)) if e else float("nan")

    def to_dict(self) -> dict:
        """JSON-ready: a figure that does not exist (a median over no found crack, a missed crack's
        error or distance) is None (null), not NaN or inf."""
        def finite(x):
            return x if not isinstance(x, float) or np.isfinite(x) else None

        matches = [{k: finite(v) for k, v in (asdict(m) | {"length_error_rel": m.length_error_rel,
                                                             "resolved_length_error_rel": m.resolved_length_error_rel,
                                                             "mean_width_error_m": m.mean_width_error_m}).items()}
                   for m in self.matches]
        return {"found": self.found, "missed": self.missed, "false": len(self.false_ids),
                "false_ids": self.false_ids,
                "median_abs_length_error_rel": finite(self.median_abs_length_error_rel()),
                "median_abs_mean_width_error_m": finite(self.median_abs_mean_width_error_m()),
                "resolution_m": self.resolution_m,
                "median_abs_resolved_length_error_rel": finite(self.median_abs_resolved_length_error_rel()),
                "matches": matches}


def evaluate_cracks(measured: list[dict], truth: list[dict], *, max_distance_m: float = 0.01,
                    resolution_m: float | None = None) -> Evaluation:
    """Match measured cracks (cracks.json entries) to true ones (gt.json entries); with
    ``resolution_m`` (the GSD, scene units) also score lengths against the truth at that scale."""
    pairs = []
    for i, t in enumerate(truth):
        for j, m in enumerate(measured):
            d = polyline_distance(np.asarray(m["polyline"]), np.asarray(t["polyline"]))
            if d <= max_distance_m:
                pairs.append((d, i, j))
    pairs.sort()
    taken_t, taken_m, best = set(), set(), {}
    for d, i, j in pairs:
        if i not in taken_t and j not in taken_m:
            taken_t.add(i), taken_m.add(j)
            best[i] = (j, d)
    matches = []
    for i, t in enumerate(truth):
        j, d = best.get(i, (None, float("inf")))
        m = measured[j] if j is not None else {}
        matches.append(CrackMatch(
            true_id=int(t["id"]), measured_id=None if j is None else int(m["id"]), distance_m=d,
            true_length_m=float(t["length_m"]), length_m=m.get("length_m"),
            true_mean_width_m=float(t["mean_width_m"]), mean_width_m=m.get("mean_width_m"),
            true_max_width_m=float(t["max_width_m"]), max_width_m=m.get("max_width_m"),
            resolved_true_length_m=None if not resolution_m else length_at_scale(np.asarray(t["polyline"]), resolution_m)))
    false_ids = [int(m["id"]) for j, m in enumerate(measured) if j not in taken_m]
    return Evaluation(matches, false_ids, resolution_m=resolution_m or None)


def evaluate_files(cracks_json: str | Path, gt_json: str | Path, **kwargs) -> Evaluation:
    """:func:`evaluate_cracks` on the files; ``resolution_m`` defaults to gt.json's ``gsd_m``."""
    measured = json.loads(Path(cracks_json).read_text())["cracks"]
    gt = json.loads(Path(gt_json).read_text())
    kwargs.setdefault("resolution_m", gt.get("gsd_m"))
    return evaluate_cracks(measured, gt["cracks"], **kwargs)


def format_table(ev: Evaluation, *, units_mm: bool = True) -> str:
    """A plain-text table of true vs measured length and width per crack (mm). With a resolution
    (:func:`evaluate_files`), ``err@px %`` is the length error against the true course smoothed by
    one GSD, and a last line gives its median."""
    k = 1000.0 if units_mm else 1.0
    px = ev.resolution_m is not None
    rows = [f"{'crack':>5} {'true L':>8} {'meas L':>8} {'err %':>6}" + (f" {'err@px %':>8}" if px else "")
            + f" {'true w':>7} {'meas w':>7} {'err':>6} {'true wmax':>9} {'meas wmax':>9}"]
    for m in ev.matches:
        if m.measured_id is None:
            rows.append(f"{m.true_id:>5} {m.true_length_m * k:8.1f} {'MISSED':>8}")
            continue
        rows.append(f"{m.true_id:>5} {m.true_length_m * k:8.1f} {m.length_m * k:8.1f} {m.length_error_rel * 100:6.2f}"
                    + (f" {m.resolved_length_error_rel * 100:8.2f}" if px else "")
                    + f" {m.true_mean_width_m * k:7.2f} {m.mean_width_m * k:7.2f} {m.mean_width_error_m * k:+6.2f}"
                    f" {m.true_max_width_m * k:9.2f} {m.max_width_m * k:9.2f}")
    rows.append(f"found {ev.found}/{len(ev.matches)}, false {len(ev.false_ids)}; median |length error| "
                f"{ev.median_abs_length_error_rel() * 100:.2f} %, median |mean-width error| "
                f"{ev.median_abs_mean_width_error_m() * k:.3f} {'mm' if units_mm else 'm'}")
    if px:
        rows.append(f"against the true course at one pixel ({ev.resolution_m * k:g} {'mm' if units_mm else 'm'}; "
                    f"a photo shows no finer wiggle): median |length error| "
                    f"{ev.median_abs_resolved_length_error_rel() * 100:.2f} %")
    return "\n".join(rows)


def crack_iou(points: np.ndarray, predicted: np.ndarray, truth: list[dict], *, tol_m: float) -> dict:
    """3D crack IoU of a labelled cloud against the true crack surfaces, with a tolerance.

    ``points`` (N, 3) scene frame; ``predicted`` (N,) bool, the points labelled crack (e.g.
    ``scalar_crack_id >= 0``); ``truth`` the gt.json cracks (``polyline`` (M, 3), ``widths_m``
    (M,)). With ``d`` a point's distance to the nearest true centreline and ``h`` the true
    half-width there: the true set T = {d <= h} (the crack band, exactly), the tolerant band
    T+ = {d <= h + tol_m}. ``hits`` = predicted points in T+, ``false`` = predicted points outside
    T+, ``missed`` = points of T with no predicted point within ``tol_m``;
    ``iou = hits / (hits + false + missed)`` (1 when nothing is true and nothing predicted).
    ``tol_m`` is meant to be the cloud's point spacing: a label one voxel off is not an error.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    predicted = np.asarray(predicted, dtype=bool)
    if predicted.shape != (len(points),):
        raise ValueError(f"predicted must be ({len(points)},), got {predicted.shape}")
    dense, half = [], []
    step = max(min(tol_m / 2, 5e-4), 1e-5)
    for c in truth:
        poly, widths = np.asarray(c["polyline"], float), np.asarray(c["widths_m"], float)
        seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))]
        s = np.linspace(0.0, seg[-1], max(2, int(np.ceil(seg[-1] / step)) + 1))
        dense.append(np.stack([np.interp(s, seg, poly[:, k]) for k in range(3)], axis=1))
        half.append(np.interp(s, seg, widths) / 2)
    if dense:
        dense_pts, half_w = np.vstack(dense), np.concatenate(half)
        d, j = cKDTree(dense_pts).query(points, distance_upper_bound=float(half_w.max()) + tol_m + step)
        h = np.where(np.isfinite(d), half_w[np.minimum(j, len(half_w) - 1)], 0.0)
        in_true, in_plus = d <= h, d <= h + tol_m
    else:
        in_true = in_plus = np.zeros(len(points), bool)
    hits = int((predicted & in_plus).sum())
    false = int((predicted & ~in_plus).sum())
    if predicted.any() and in_true.any():
        near, _ = cKDTree(points[predicted]).query(points[in_true], distance_upper_bound=tol_m * (1 + 1e-9))
        missed = int((~np.isfinite(near)).sum())
    else:
        missed = int(in_true.sum())
    total = hits + false + missed
    return {"iou": 1.0 if total == 0 else hits / total, "hits": hits, "false": false, "missed": missed,
            "n_true": int(in_true.sum()), "n_predicted": int(predicted.sum()), "tol_m": float(tol_m)}
