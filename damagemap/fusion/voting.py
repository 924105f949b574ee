"""Multi-view crack-probability voting onto arbitrary points.

Symbols (N points, V views):

- ``points`` (N, 3) float64 world coordinates in scene units (any magnitude: they are recentred on
  the cameras' mean centre before any arithmetic, so geo-referenced ~6e6 m frames keep precision);
- ``normals`` (N, 3) surface normals facing the cameras (need not be unit; a zero row is never
  seen), or ``None``: orientation unknown, every view gets ``cos = 1`` (no angle weighting, no
  grazing cut).

For a point X and view v with z-depth ``z`` and pixel ``uv`` (pixel-corner origin), the view counts
when ``z > 0``, ``0 <= u < W``, ``0 <= v < H``, ``cos >= min_cos`` where ``cos`` is the cosine
between the normal and the unit direction from X to the camera centre, and

    |z - D(uv)| <= max(depth_tol_rel * z, depth_tol_px * GSD(z) / cos)

with ``D`` the view's depth map read at the nearest pixel (never interpolated across a depth edge)
and ``GSD(z) = z / sqrt(fx fy)`` the size of a pixel on a fronto-parallel surface. The per-view
probability is the mask sampled **bilinearly** at ``uv`` (1-px cracks keep their integral), then
clamped to ``prob_clamp``. Its weight is ``cos / GSD(z) ** gsd_power``: pixels that are smaller on
the surface and seen more frontally count more (for a power other than 1 computed as
``cos * (gsd_ref / GSD) ** gsd_power``, ``gsd_ref`` the finest view's GSD at the points' centroid:
the same votes, and no float32 overflow in tiny or huge scenes). ``gsd_power`` is 1 for the
cloud; the measure stage re-votes each crack's grid with ``MeasureParams.gsd_power`` (4), so that
the finer views decide a crack's width.

Aggregation is the weighted mean (see the package docstring for why not log-odds). With
``n_eff = (sum w)^2 / sum w^2`` (effective number of views) and ``spread`` the weighted standard
deviation of the per-view probabilities (at most 0.5 for values in [0, 1]):

    confidence = (1 - exp(-n_eff)) * (1 - 2 * spread)        in [0, 1]

A point seen by no view gets prob 0, views 0, weight 0, spread 0, confidence 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from damagemap.cameras import Camera
from damagemap.fusion.spatial import box_may_be_visible, morton_order
from damagemap.fusion.views import ViewSet

DEFAULT_CHUNK = 1 << 16  # points per chunk: small enough for culling, large enough for numpy


@dataclass
class PerViewSamples:
    """Sparse (COO) record of every accepted (point, view) pair, M entries.

    ``point`` (M,) int64 index into the voted points; ``view`` (M,) int32 index into the ViewSet;
    ``prob`` (M,) float32 clamped, bilinearly sampled probability; ``weight`` (M,) float32 > 0.
    """

    point: np.ndarray
    view: np.ndarray
    prob: np.ndarray
    weight: np.ndarray


@dataclass
class VoteResult:
    """Per point (N,): ``prob`` float32 weighted-mean probability in [0, 1]; ``views`` int32 number
    of views that saw it; ``weight`` float32 sum of weights (1 / scene unit at ``gsd_power`` 1, else
    relative: see ``gsd_ref`` in the module docstring); ``confidence`` float32 in [0, 1];
    ``spread`` float32 weighted std of the per-view probabilities; ``per_view`` the sparse
    record when asked for (``keep_per_view=True``), else None."""

    prob: np.ndarray
    views: np.ndarray
    weight: np.ndarray
    confidence: np.ndarray
    spread: np.ndarray
    per_view: PerViewSamples | None = None


# ---- sampling ------------------------------------------------------------------------------
def sample_bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear sample of an (H, W) image at continuous pixel coordinates (pixel-corner origin:
    pixel (i, j) has its centre at (j + 0.5, i + 0.5)); outside the centres the edge value is
    repeated. Returns float32 of the shape of ``u``."""
    h, w = image.shape
    x = np.asarray(u, dtype=np.float64) - 0.5
    y = np.asarray(v, dtype=np.float64) - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    ax, ay = (x - x0).astype(np.float32), (y - y0).astype(np.float32)
    x0i = np.clip(x0, 0, w - 1).astype(np.intp)
    x1i = np.clip(x0 + 1, 0, w - 1).astype(np.intp)
    y0i = np.clip(y0, 0, h - 1).astype(np.intp)
    y1i = np.clip(y0 + 1, 0, h - 1).astype(np.intp)
    top = image[y0i, x0i] * (1 - ax) + image[y0i, x1i] * ax
    bottom = image[y1i, x0i] * (1 - ax) + image[y1i, x1i] * ax
    return (top * (1 - ay) + bottom * ay).astype(np.float32)


def _unit_normals(normals: np.ndarray) -> np.ndarray:
    """(n, 3) float32 unit normals; rows of zero length or not finite become zero."""
    normals = np.asarray(normals, dtype=np.float32)
    length = np.sqrt(np.einsum("ij,ij->i", normals, normals))[:, None]
    ok = np.isfinite(length) & (length > 0)
    return np.where(ok, normals / np.where(ok, length, np.float32(1.0)), np.float32(0.0))


def _view_samples(points: np.ndarray, normals: np.ndarray | None, cam: Camera, prob: np.ndarray,
                  depth: np.ndarray, *, depth_tol_rel: float, depth_tol_px: float, min_cos: float,
                  prob_clamp: tuple[float, float], gsd_power: float = 1.0,
                  gsd_ref: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The one voting kernel: which of ``points`` (n, 3; same frame as ``cam``) one view sees.

    Returns ``idx`` (k,) indices into ``points``, ``p`` (k,) float32 clamped probabilities and
    ``w`` (k,) float32 weights (> 0) of the accepted points.
    """
    u, v, z = cam.project_uvz(points)
    h, w = prob.shape
    idx = np.flatnonzero((z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h))
    u, v, z = u[idx], v[idx], z[idx]
    gsd = cam.ground_sampling_distance(z)
    rows = np.minimum(v.astype(np.intp), h - 1)
    cols = np.minimum(u.astype(np.intp), w - 1)
    err = np.abs(z - depth[rows, cols])  # NaN depth fails every test below
    floor = max(min_cos, 1e-6)
    rel = depth_tol_rel * z
    # The depth test with the loosest tolerance any normal allows (cos is clamped to >= floor), so
    # the normals' arithmetic below runs only on points that can pass: same values, 1.4x faster.
    near = np.flatnonzero(err <= np.maximum(rel, depth_tol_px * gsd / floor))
    idx, u, v, gsd, err, rel = idx[near], u[near], v[near], gsd[near], err[near], rel[near]
    if normals is None:
        cos = np.ones(idx.size)
    else:
        to_cam = cam.center - points[idx]
        # np.linalg.norm's own formula, without its copy (bitwise the same)
        cos = np.einsum("ij,ij->i", normals[idx], to_cam) / np.sqrt(np.add.reduce(to_cam * to_cam, axis=1))
    tol = np.maximum(rel, depth_tol_px * gsd / np.maximum(cos, floor))
    keep = (cos >= min_cos) & (cos > 0) & (err <= tol)
    idx, u, v = idx[keep], u[keep], v[keep]
    p = np.clip(sample_bilinear(prob, u, v), prob_clamp[0], prob_clamp[1])
    # power != 1: (gsd_ref / gsd) ** p stays near 1 whatever the scene's scale (no float32 overflow)
    weight = (cos[keep] / gsd[keep] if gsd_power == 1 else cos[keep] * (gsd_ref / gsd[keep]) ** gsd_power)
    weight = weight.astype(np.float32)
    return idx, p.astype(np.float32), weight


# ---- aggregation ---------------------------------------------------------------------------
class _Accumulator:
    """Streaming weighted mean / std / effective count over (point, prob, weight) samples."""

    def __init__(self, n: int):
        self.sw = np.zeros(n)
        self.sw2 = np.zeros(n)
        self.swp = np.zeros(n)
        self.swp2 = np.zeros(n)
        self.count = np.zeros(n, dtype=np.int32)

    def add(self, idx: np.ndarray, p: np.ndarray, w: np.ndarray) -> None:
        """Add samples; ``idx`` must not repeat within one call (one view at a time)."""
        w = w.astype(np.float64)
        pw = p * w
        self.sw[idx] += w
        self.sw2[idx] += w * w
        self.swp[idx] += pw
        self.swp2[idx] += pw * p
        self.count[idx] += (w > 0).astype(np.int32)

    def result(self, per_view: PerViewSamples | None = None, order: np.ndarray | None = None) -> VoteResult:
        """The vote (consumes the accumulator: its arrays are reused in place to bound memory);
        with ``order``, accumulator slot k belongs to point ``order[k]``."""
        seen = self.sw > 0
        unseen = ~seen
        denom = np.where(seen, self.sw, 1.0)
        mean = self.swp
        mean /= denom
        mean[unseen] = 0.0
        np.clip(mean, 0.0, 1.0, out=mean)
        var = self.swp2
        var /= denom
        del denom
        var -= mean * mean
        var[unseen] = 0.0
        spread = np.sqrt(np.clip(var, 0.0, 0.25, out=var), out=var)
        n_eff = self.sw2
        with np.errstate(all="ignore"):  # w^2 may under/overflow for extreme weights
            np.divide(self.sw * self.sw, n_eff, out=n_eff)
        n_eff[~np.isfinite(n_eff)] = 1.0
        np.clip(n_eff, 1.0, np.maximum(self.count, 1), out=n_eff)
        n_eff[unseen] = 0.0
        confidence = np.clip((1.0 - np.exp(-n_eff)) * (1.0 - 2.0 * spread), 0.0, 1.0).astype(np.float32)
        out = {"prob": mean.astype(np.float32), "views": self.count, "weight": self.sw.astype(np.float32),
               "confidence": confidence, "spread": spread.astype(np.float32)}
        del mean, var, spread, n_eff
        self.sw = self.sw2 = self.swp = self.swp2 = None
        if order is not None:
            for key, value in out.items():
                unsorted = np.empty_like(value)
                unsorted[order] = value
                out[key] = unsorted
        return VoteResult(**out, per_view=per_view)


def aggregate(probs: np.ndarray, weights: np.ndarray) -> VoteResult:
    """Aggregate dense per-view samples: ``probs`` (V, N) in [0, 1] (NaN = not seen) and
    ``weights`` (V, N) >= 0 (a zero weight is the same as not seen), as :func:`vote` does."""
    probs = np.asarray(probs, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if probs.shape != weights.shape or probs.ndim != 2:
        raise ValueError(f"probs and weights must both be (V, N), got {probs.shape} and {weights.shape}")
    acc = _Accumulator(probs.shape[1])
    for p, w in zip(probs, weights):
        idx = np.flatnonzero(np.isfinite(p) & np.isfinite(w) & (w > 0))
        acc.add(idx, p[idx], w[idx])
    return acc.result()


# ---- public entry points -------------------------------------------------------------------
def _check_points(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    return points


def _iter_samples(points: np.ndarray, normals: np.ndarray | None, views: ViewSet, order: np.ndarray | None, *,
                  chunk: int, cull: bool, progress: Callable[[float], None] | None = None,
                  view_ids: range | None = None, **options):
    """Yield (view index, positions, probs, weights) over point chunks x views (only the views
    ``view_ids`` when given); positions index ``points[order]`` (or ``points`` when ``order`` is None)."""
    offset, cams = views.local_frame()
    if view_ids is not None:
        cams = {vi: cams[vi] for vi in view_ids}
    else:
        cams = dict(enumerate(cams))
    n = len(points)
    for start in range(0, n, chunk):
        sel = slice(start, min(start + chunk, n)) if order is None else order[start:start + chunk]
        local = points[sel] - offset
        finite = np.all(np.isfinite(local), axis=1)
        if not finite.any():
            if progress is not None:
                progress(min(1.0, (start + chunk) / n))
            continue
        nrm = None if normals is None else _unit_normals(normals[sel])
        if finite.all():
            lo, hi = local.min(axis=0), local.max(axis=0)
        else:
            lo, hi = local[finite].min(axis=0), local[finite].max(axis=0)
            local = np.where(finite[:, None], local, 0.0)
            nrm = None if nrm is None else np.where(finite[:, None], nrm, 0.0)
        for vi, cam in cams.items():
            if cull and not box_may_be_visible(cam, lo, hi):
                continue
            idx, p, w = _view_samples(local, nrm, cam, views.probs[vi], views.depths[vi], **options)
            if not finite.all():
                keep = finite[idx]
                idx, p, w = idx[keep], p[keep], w[keep]
            yield vi, idx + start, p, w
        if progress is not None:
            progress(min(1.0, (start + chunk) / n))


def single_blas_thread():
    """Context limiting BLAS to one thread: the (n, 3) @ (3, 3) products of projection gain
    little from threads, and on a loaded 2-core machine OpenBLAS's threads stalled them (mean
    3.6x slower, worst call 435 ms; docs/benchmarks/fusion.md)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _prepare(points, normals, chunk: int, cull: bool) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Checked points, unit normals, and a Morton order when culling more than one chunk."""
    points = _check_points(points)
    if normals is not None:
        normals = np.asarray(normals)
        if normals.shape != points.shape:
            raise ValueError(f"normals must be ({len(points)}, 3) like points, got {normals.shape}")
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    return points, normals, (morton_order(points) if cull and len(points) > chunk else None)


def _options(depth_tol_rel, depth_tol_px, min_cos, prob_clamp, gsd_power=1.0) -> dict:
    lo, hi = (float(x) for x in prob_clamp)
    if not (0.0 <= lo <= hi <= 1.0):
        raise ValueError(f"prob_clamp must satisfy 0 <= lo <= hi <= 1, got {prob_clamp}")
    if depth_tol_rel < 0 or depth_tol_px < 0 or not math.isfinite(min_cos):
        raise ValueError("depth tolerances must be >= 0 and min_cos finite")
    if not (math.isfinite(gsd_power) and gsd_power >= 0):
        raise ValueError(f"gsd_power must be finite and >= 0, got {gsd_power}")
    return {"depth_tol_rel": float(depth_tol_rel), "depth_tol_px": float(depth_tol_px),
            "min_cos": float(min_cos), "prob_clamp": (lo, hi), "gsd_power": float(gsd_power)}


def _gsd_reference(points: np.ndarray, views: ViewSet, gsd_power: float) -> float:
    """A GSD that scales the weights ``cos * (gsd_ref / GSD) ** gsd_power`` near 1: the finest
    view's pixel size at the points' centroid (1.0 for power 1, whose weight is ``cos / GSD``, or
    when it cannot be had). Weights are relative, so the votes do not depend on it; without it a
    power of 8 overflows float32 below a GSD of 1.5e-5 scene units."""
    if gsd_power == 1 or len(views) == 0:  # the cloud's own vote: no pass over its points
        return 1.0
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        return 1.0
    centroid = pts.mean(axis=0)
    ref = min(float(np.linalg.norm(centroid - c.center)) / math.sqrt(c.fx * c.fy) for c in views.cameras)
    return ref if math.isfinite(ref) and ref > 0 else 1.0


def vote(points: np.ndarray, normals: np.ndarray | None, views: ViewSet, *, depth_tol_rel: float = 0.01,
         depth_tol_px: float = 3.0, min_cos: float = 0.2, prob_clamp: tuple[float, float] = (0.0, 1.0),
         chunk: int = DEFAULT_CHUNK, keep_per_view: bool = False, cull: bool = True,
         progress: Callable[[float], None] | None = None, view_chunk: int | None = None,
         gsd_power: float = 1.0) -> VoteResult:
    """Crack probability of each of ``points`` (N, 3) by weighted multi-view voting.

    Works on any points (a fused cloud, or a fine grid on one crack's surface). Points are
    streamed in Morton order, ``chunk`` at a time x one view, so memory is bounded by the chunk
    plus O(N) accumulators; ``keep_per_view`` adds the sparse per-(point, view) record (O(N x
    views seen)). ``cull`` skips chunk x view pairs whose bounding box projects outside the view
    (exact: the result is the same with ``cull=False``, which exists for tests and benchmarks).
    ``progress(fraction_done)`` is called after each chunk (for a progress bar).
    ``view_chunk`` (default: ``views.view_chunk`` when the views are streamed from disk, see
    :mod:`damagemap.fusion.stream`, else all views at once) visits the views in groups of that
    many, each group over all point chunks: every view is read once, and the result is bitwise
    the same (each point still adds its views in increasing order).
    See the module docstring for the rules.
    """
    opts = _options(depth_tol_rel, depth_tol_px, min_cos, prob_clamp, gsd_power)
    opts["gsd_ref"] = _gsd_reference(points, views, opts["gsd_power"])
    points, normals, order = _prepare(points, normals, chunk, cull)
    acc = _Accumulator(len(points))  # indexed like points[order]
    record: list[tuple[np.ndarray, int, np.ndarray, np.ndarray]] = []
    view_chunk = view_chunk or getattr(views, "view_chunk", None) or max(len(views), 1)
    if len(points) <= chunk:  # one point chunk visits each view once anyway (and keeps the record's order)
        view_chunk = max(len(views), 1)
    groups = [range(g, min(g + view_chunk, len(views))) for g in range(0, len(views), view_chunk)]
    with single_blas_thread():
        for gi, group in enumerate(groups):
            part = None if progress is None else (lambda f, gi=gi: progress((gi + f) / len(groups)))
            for vi, pos, p, w in _iter_samples(points, normals, views, order, chunk=chunk, cull=cull,
                                               progress=part, view_ids=group, **opts):
                acc.add(pos, p, w)
                if keep_per_view:
                    record.append((pos if order is None else order[pos], vi, p, w))
    per_view = None
    if keep_per_view:
        record.append((np.zeros(0, np.int64), 0, np.zeros(0, np.float32), np.zeros(0, np.float32)))  # never empty
        per_view = PerViewSamples(point=np.concatenate([r[0] for r in record]).astype(np.int64),
                                  view=np.concatenate([np.full(r[0].size, r[1], np.int32) for r in record]),
                                  prob=np.concatenate([r[2] for r in record]),
                                  weight=np.concatenate([r[3] for r in record]))
    return acc.result(per_view, order=order)


def iter_per_view(points: np.ndarray, normals: np.ndarray | None, views: ViewSet, *, depth_tol_rel: float = 0.01,
                  depth_tol_px: float = 3.0, min_cos: float = 0.2, prob_clamp: tuple[float, float] = (0.0, 1.0),
                  chunk: int = DEFAULT_CHUNK, gsd_power: float = 1.0):
    """Yield ``(view, point, prob, weight)`` per view that sees any of ``points``, views ascending:
    the entries of :func:`vote`'s ``keep_per_view`` record for that view (``point`` int64 indices
    into ``points``, ascending chunk by chunk in Morton order), the same values bitwise (same
    chunks, same kernel), in memory O(N) for one view instead of O(N x views) for the record."""
    opts = _options(depth_tol_rel, depth_tol_px, min_cos, prob_clamp, gsd_power)
    opts["gsd_ref"] = _gsd_reference(points, views, opts["gsd_power"])
    points, normals, order = _prepare(points, normals, chunk, True)
    with single_blas_thread():
        for v in range(len(views)):
            parts = [(pos if order is None else order[pos], p, w) for _, pos, p, w in
                     _iter_samples(points, normals, views, order, chunk=chunk, cull=True, view_ids=range(v, v + 1),
                                   **opts)]
            if parts and sum(len(x[0]) for x in parts):
                yield (v, np.concatenate([x[0] for x in parts]).astype(np.int64),
                       np.concatenate([x[1] for x in parts]), np.concatenate([x[2] for x in parts]))


def vote_per_view(points: np.ndarray, normals: np.ndarray | None, views: ViewSet, *, depth_tol_rel: float = 0.01,
                  depth_tol_px: float = 3.0, min_cos: float = 0.2, prob_clamp: tuple[float, float] = (0.0, 1.0),
                  chunk: int = DEFAULT_CHUNK) -> tuple[np.ndarray, np.ndarray]:
    """Dense per-view record for a small point set (memory V x N): ``probs`` (V, N) float32, NaN
    where the view does not see the point, and ``weights`` (V, N) float32, 0 there. Same kernel
    and rules as :func:`vote`; ``aggregate(probs, weights)`` reproduces ``vote``'s result."""
    opts = _options(depth_tol_rel, depth_tol_px, min_cos, prob_clamp)
    points, normals, order = _prepare(points, normals, chunk, True)
    probs = np.full((len(views), len(points)), np.nan, dtype=np.float32)
    weights = np.zeros((len(views), len(points)), dtype=np.float32)
    with single_blas_thread():
        for vi, pos, p, w in _iter_samples(points, normals, views, order, chunk=chunk, cull=True, **opts):
            point = pos if order is None else order[pos]
            probs[vi, point] = p
            weights[vi, point] = w
    return probs, weights
