"""Crack tracing on a 2-D probability grid: hysteresis, skeleton graph, length, width.

Everything here is in **cells** of the grid (the caller multiplies by its cell size in metres).
Coordinates are continuous ``(row, col)`` with the centre of cell ``[i, j]`` at ``(i, j)``
(the scipy/skimage convention), so ``prob`` is sampled bilinearly by
``scipy.ndimage.map_coordinates(order=1)``.

Method (DESIGN.md "Measurement"):

1. hysteresis: cells ``>= low`` connected (8-neighbours) to a cell ``>= seed``; each connected
   component is one crack candidate;
2. skeleton (``skimage.morphology.skeletonize``) and its graph (``skan``); end branches shorter
   than ``spur_length_factor`` x the local width are pruned, repeatedly; the main path is the
   longest path through the graph, the other surviving branches are kept and add their length;
3. each path is resampled along its arc and smoothed (Gaussian, ``smooth_sigma`` cells, with odd
   reflection at the ends so straight ends stay straight): an 8-connected pixel count over-measures
   smooth curves, the smoothed polyline does not;
4. free ends are extended along their tangent: skeletonisation stops about half a width short of
   the crack's end. The end is found on the measured width profile ``W(s)`` beyond the skeleton
   end: where ``W`` falls to half of its level a few blur widths behind (see
   :func:`end_extension`): exact for a blunt end of any width, at most ``3 blur_sigma`` short for
   a taper that runs out to zero width;
5. width at each vertex, sub-cell: the probability integrated across the crack along the local
   normal (``sum p * step`` over the contiguous band around the centre); with area-coverage
   probabilities this is the true width. Also ``2 * DT - 1`` of the ``>= 0.5`` mask at the nearest
   skeleton cell (quantised to +-1 cell), reported as the ``_dt`` widths.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

#: sampling step across the crack and along extensions, cells
_STEP = 0.25
#: probability below which a cross-section sample no longer belongs to the crack band
_BAND_EPS = 0.01


@dataclass
class Trace2D:
    """One crack traced on a grid (all values in cells).

    Attributes:
        paths: polylines ``(K_i, 2)`` of ``(row, col)``, vertices one cell apart; ``paths[0]`` is
            the main path, ordered from one end to the other; others are branches.
        widths: ``(K_i,)`` integrated width at each vertex of each path.
        widths_dt: ``(K_i,)`` ``2 * DT - 1`` width at each vertex (0 where off the >= 0.5 mask).
        mask: ``(H, W)`` bool, the hysteresis component this trace came from.
    """

    paths: list[np.ndarray]
    widths: list[np.ndarray]
    widths_dt: list[np.ndarray]
    mask: np.ndarray = field(repr=False)

    @property
    def length(self) -> float:
        return float(sum(_arc(p)[-1] for p in self.paths))

    def _weighted(self, values: list[np.ndarray]) -> float:
        num = den = 0.0
        for p, w in zip(self.paths, values):
            seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
            num += float(np.sum(seg * 0.5 * (w[1:] + w[:-1])))
            den += float(np.sum(seg))
        if den <= 0:
            return float(np.mean(np.concatenate(values))) if values else 0.0
        return num / den

    @property
    def mean_width(self) -> float:
        """Arc-length weighted mean of the integrated width profile, cells."""
        return self._weighted(self.widths)

    @property
    def mean_width_dt(self) -> float:
        return self._weighted(self.widths_dt)

    def max_width(self, window: float = 3.0) -> float:
        """Max of the integrated profile after a running mean over ``window`` cells of arc."""
        return max(float(np.max(_running_mean(w, window))) for w in self.widths)

    def max_width_dt(self) -> float:
        return max(float(np.max(w)) for w in self.widths_dt)


def _arc(path: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1) if len(path) > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _running_mean(values: np.ndarray, window: float) -> np.ndarray:
    n = max(1, int(round(window)))
    if n <= 1 or len(values) <= n:
        return values
    return ndimage.uniform_filter1d(values.astype(np.float64), n, mode="nearest")


def resample(path: np.ndarray, step: float) -> np.ndarray:
    """Resample a polyline ``(K, 2)`` at (nearly) uniform arc ``step``, keeping both ends."""
    s = _arc(path)
    if s[-1] <= 0:
        return path[:1].astype(np.float64)
    n = max(2, int(np.ceil(s[-1] / step)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, path[:, k]) for k in range(path.shape[1])], axis=-1)


def smooth_path(path: np.ndarray, sigma: float, *, step: float = 0.5) -> np.ndarray:
    """Resample at ``step`` cells and Gaussian-smooth with ``sigma`` cells of arc.

    Ends are padded by odd reflection (``2 p0 - p_k``), so the end points stay put and a straight
    path stays exactly straight.
    """
    p = resample(np.asarray(path, dtype=np.float64), step)
    if len(p) < 3 or sigma <= 0:
        return p
    sig = sigma / step
    pad = int(np.ceil(4 * sig))
    padded = np.pad(p, ((pad, pad), (0, 0)), mode="reflect", reflect_type="odd")
    sm = ndimage.gaussian_filter1d(padded, sig, axis=0, mode="nearest")
    out = sm[pad:pad + len(p)]
    out[0], out[-1] = p[0], p[-1]
    return out


def sample(prob: np.ndarray, rc: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``prob`` at ``(..., 2)`` continuous ``(row, col)``; 0 outside."""
    flat = rc.reshape(-1, 2).T
    vals = ndimage.map_coordinates(prob, flat, order=1, mode="constant", cval=0.0)
    return vals.reshape(rc.shape[:-1])


def cross_widths(prob: np.ndarray, centres: np.ndarray, tangents: np.ndarray,
                 half_window: np.ndarray | float) -> np.ndarray:
    """Integrated width ``sum p * step`` across the crack at each centre ``(K, 2)``.

    Samples along the normal of each unit tangent ``(K, 2)`` over ``[-h, h]`` and keeps only the
    contiguous run of samples above ``_BAND_EPS`` around the centre (a neighbouring crack inside
    the window is not counted).
    """
    centres = np.atleast_2d(centres)
    h = np.broadcast_to(np.asarray(half_window, dtype=np.float64), (len(centres),))
    hmax = float(np.max(h)) if len(h) else 0.0
    offs = np.arange(-np.ceil(hmax / _STEP), np.ceil(hmax / _STEP) + 1) * _STEP
    normals = np.stack([-tangents[:, 1], tangents[:, 0]], axis=-1)
    pts = centres[:, None, :] + offs[None, :, None] * normals[:, None, :]
    vals = sample(prob, pts)
    vals = np.where(np.abs(offs)[None, :] <= h[:, None] + 1e-9, vals, 0.0)
    inside = vals > _BAND_EPS
    mid = len(offs) // 2
    right = np.cumprod(inside[:, mid:], axis=1).astype(bool)
    left = np.cumprod(inside[:, :mid + 1][:, ::-1], axis=1).astype(bool)[:, ::-1]
    keep = np.concatenate([left[:, :-1], right], axis=1)
    return np.sum(vals * keep, axis=1) * _STEP


def tangents_of(path: np.ndarray) -> np.ndarray:
    """Unit tangents ``(K, 2)`` of a polyline by central differences."""
    if len(path) < 2:
        return np.tile([0.0, 1.0], (len(path), 1))
    t = np.gradient(path, axis=0)
    n = np.linalg.norm(t, axis=1, keepdims=True)
    return t / np.where(n > 0, n, 1.0)


# ---- skeleton graph ---------------------------------------------------------------------------

def _skeleton_edges(skel: np.ndarray):
    """Edges of a skeleton image: list of ``(src, dst, length, coords (n, 2) int)``."""
    import skan

    if skel.sum() < 2:
        return []
    sk = skan.Skeleton(skel)
    df = skan.summarize(sk, separator="_")
    return [(int(r.node_id_src), int(r.node_id_dst), float(r.branch_distance), sk.path_coordinates(i))
            for i, r in enumerate(df.itertuples())]


def _degrees(edges) -> dict[int, int]:
    deg: dict[int, int] = {}
    for a, b, _, _ in edges:
        deg[a] = deg.get(a, 0) + 1
        deg[b] = deg.get(b, 0) + 1
    return deg


def prune_skeleton(skel: np.ndarray, width_cells: np.ndarray, factor: float, *, max_rounds: int = 8):
    """Remove end branches shorter than ``factor`` x the width at their junction, repeatedly.

    ``width_cells`` is an (H, W) map of the local crack width (2 x distance transform).
    Returns the pruned skeleton's edges (see :func:`_skeleton_edges`).
    """
    from skimage.morphology import skeletonize

    skel = skel.copy()
    for _ in range(max_rounds):
        edges = _skeleton_edges(skel)
        deg = _degrees(edges)
        removed = False
        for a, b, length, coords in edges:
            da, db = deg[a], deg[b]
            if min(da, db) != 1 or max(da, db) < 3:
                continue  # not a junction-to-end branch
            junction = coords[0] if da >= 3 else coords[-1]
            limit = max(2.0, factor * float(width_cells[junction[0], junction[1]]))
            if length < limit:
                tip = coords[1:] if da >= 3 else coords[:-1]
                skel[tip[:, 0], tip[:, 1]] = False
                removed = True
        if not removed:
            return edges
        skel = skeletonize(skel)
    return _skeleton_edges(skel)


def _main_path(edges) -> tuple[list[int], list[bool]]:
    """Indices of the edges on the longest path between two graph nodes, and for each whether it
    is traversed reversed. Ties and cycles are handled by Dijkstra on the node graph."""
    nodes = sorted({n for e in edges for n in e[:2]})
    index = {n: i for i, n in enumerate(nodes)}
    best: dict[tuple[int, int], int] = {}
    for k, (a, b, length, _) in enumerate(edges):
        key = (min(index[a], index[b]), max(index[a], index[b]))
        if key[0] == key[1]:
            continue
        if key not in best or length > edges[best[key]][2]:
            best[key] = k
    if not best:  # a single closed loop
        return [int(np.argmax([e[2] for e in edges]))], [False]
    rows = [k[0] for k in best] + [k[1] for k in best]
    cols = [k[1] for k in best] + [k[0] for k in best]
    vals = [edges[k][2] for k in best.values()] * 2
    graph = coo_matrix((vals, (rows, cols)), shape=(len(nodes), len(nodes))).tocsr()
    dist, pred = dijkstra(graph, directed=False, return_predecessors=True)
    dist = np.where(np.isfinite(dist), dist, -1.0)
    i, j = np.unravel_index(int(np.argmax(dist)), dist.shape)
    chain = [j]
    while chain[-1] != i:
        chain.append(int(pred[i, chain[-1]]))
    chain = chain[::-1]
    order, flips = [], []
    for u, v in zip(chain[:-1], chain[1:]):
        k = best[(min(u, v), max(u, v))]
        order.append(k)
        flips.append(index[edges[k][0]] != u)
    return order, flips


# ---- ends ---------------------------------------------------------------------------------------

def end_extension(prob: np.ndarray, end: np.ndarray, tangent: np.ndarray, *, half_window: float,
                  blur_sigma: float, max_cells: float) -> float:
    """Distance (cells, >= 0) from a skeleton end to the crack's end along ``tangent``.

    The width profile ``W(s)`` (cross-section integral) is measured at ``s = 0, step, ...``; the
    end is the first ``s`` where ``W(s)`` falls to half of the trailing level ``W(s - delta)``,
    ``delta = max(2, 3 blur_sigma)``, interpolated between samples. A blunt end (of any width,
    blurred by ``blur_sigma``) is found exactly; a taper running out to zero width is cut at most
    ``delta`` short of its tip.
    """
    s = np.arange(-max(2.0, 3.0 * blur_sigma) - _STEP, max_cells + _STEP, _STEP)
    pts = end[None, :] + s[:, None] * tangent[None, :]
    w = cross_widths(prob, pts, np.broadcast_to(tangent, pts.shape), half_window)
    lag = int(round(max(2.0, 3.0 * blur_sigma) / _STEP))
    ref = np.maximum.accumulate(w)[:-lag]  # trailing level: the max so far, delta behind
    ref = np.minimum(ref, w[:-lag])
    cur = w[lag:]
    ss = s[lag:]
    below = np.nonzero((cur <= 0.5 * ref) & (ss >= 0))[0]
    if len(below) == 0:
        return float(max_cells)
    i = int(below[0])
    if i == 0 or ss[i] <= 0:
        return 0.0
    # linear interpolation of the crossing of cur - ref / 2 between samples i-1 and i
    f0 = cur[i - 1] - 0.5 * ref[i - 1]
    f1 = cur[i] - 0.5 * ref[i]
    frac = f0 / (f0 - f1) if f0 != f1 else 1.0
    return float(max(0.0, ss[i - 1] + frac * _STEP))


def _extend(prob, path, *, at_start: bool, trim: float, half_window: float, blur_sigma: float,
            max_cells: float):
    """Vertices replacing one end of ``path``: the last ``trim`` cells of the skeleton (where a
    medial axis forks into the corners of a blunt end) are dropped and the end is re-found along the
    tangent of the ``trim + 4`` cells before them. Returns ``(kept path, outward extension)``."""
    if len(path) < 2:
        return path, np.zeros((0, 2))
    p = path[::-1] if at_start else path
    s = _arc(p)
    trim = min(trim, 0.4 * s[-1])
    cut = int(np.searchsorted(s, s[-1] - trim, side="right"))
    kept = p[:max(cut, 2)]
    ks = _arc(kept)
    ref = kept[int(np.searchsorted(ks, max(0.0, ks[-1] - 4.0 - trim)))]
    end = kept[-1]
    t = end - ref
    if np.linalg.norm(t) < 1e-9:
        return path, np.zeros((0, 2))
    t = t / np.linalg.norm(t)
    e = end_extension(prob, end, t, half_window=half_window, blur_sigma=blur_sigma, max_cells=max_cells)
    n = int(np.ceil(e))
    steps = np.minimum(np.arange(1, n + 1, dtype=np.float64), e)
    ext = end[None, :] + steps[:, None] * t[None, :]
    return (kept[::-1] if at_start else kept), ext


# ---- top level ---------------------------------------------------------------------------------

def trace_cracks(prob: np.ndarray, *, seed_threshold: float = 0.5, low_threshold: float = 0.2,
                 spur_length_factor: float = 2.0, smooth_sigma: float = 1.5, blur_sigma: float = 0.5,
                 min_length: float = 0.0) -> list[Trace2D]:
    """Trace every crack on an ``(H, W)`` probability grid; see the module docstring.

    ``smooth_sigma`` (cells) smooths skeleton paths; ``blur_sigma`` (cells) is the point-spread of
    ``prob`` along the crack (0.5 for an area-coverage raster sampled bilinearly); ``min_length``
    (cells) drops shorter traces. Returns traces sorted by decreasing length.
    """
    from skimage.filters import apply_hysteresis_threshold
    from skimage.morphology import remove_small_holes

    prob = np.nan_to_num(np.asarray(prob, dtype=np.float64), nan=0.0)
    if prob.ndim != 2 or prob.size == 0 or float(prob.max(initial=0.0)) < seed_threshold:
        return []
    band = apply_hysteresis_threshold(prob, low_threshold, seed_threshold)
    labels, n = ndimage.label(band, structure=np.ones((3, 3), bool))
    traces = []
    for k in range(1, n + 1):
        comp = remove_small_holes(labels == k, max_size=16)
        visible = np.where((labels == 0) | comp, prob, 0.0)  # other cracks hidden
        tr = _trace_component(visible, comp, spur_length_factor=spur_length_factor,
                              smooth_sigma=smooth_sigma, blur_sigma=blur_sigma)
        if tr is not None and tr.length >= min_length:
            traces.append(tr)
    return sorted(traces, key=lambda t: -t.length)


def _trace_component(prob, comp, *, spur_length_factor, smooth_sigma, blur_sigma):
    from skimage.morphology import skeletonize

    sub = prob
    core = comp & (prob >= 0.5 * float(prob[comp].max()))
    dt_core = ndimage.distance_transform_edt(core)
    width_map = 2.0 * ndimage.distance_transform_edt(comp)
    edges = prune_skeleton(skeletonize(comp), width_map, spur_length_factor)
    if not edges:
        return None
    order, flips = _main_path(edges)
    main = [edges[k][3][::-1] if f else edges[k][3] for k, f in zip(order, flips)]
    main_coords = np.concatenate([main[0]] + [m[1:] for m in main[1:]], axis=0)
    deg = _degrees(edges)
    raw = [(main_coords, deg.get(edges[order[0]][1 if flips[0] else 0], 1) == 1,
            deg.get(edges[order[-1]][0 if flips[-1] else 1], 1) == 1)]
    used = set(order)
    for k, (a, b, _, coords) in enumerate(edges):
        if k not in used and a != b:
            raw.append((coords, deg[a] == 1, deg[b] == 1))
    max_ext = 4.0 * float(width_map.max()) + 20.0 * max(blur_sigma, 1.0)
    paths, widths, widths_dt = [], [], []
    for coords, free_start, free_end in raw:
        sm = smooth_path(coords.astype(np.float64), smooth_sigma)
        hw = float(np.percentile(width_map[coords[:, 0], coords[:, 1]], 90)) + 3.0
        trim = 0.5 * (hw - 3.0) + 1.0
        head = tail = np.zeros((0, 2))
        if free_start:
            sm, head = _extend(sub, sm, at_start=True, trim=trim, half_window=hw,
                               blur_sigma=blur_sigma, max_cells=max_ext)
        if free_end:
            sm, tail = _extend(sub, sm, at_start=False, trim=trim, half_window=hw,
                               blur_sigma=blur_sigma, max_cells=max_ext)
        parts = [head[::-1], sm, tail]
        full = resample(np.concatenate(parts, axis=0), 1.0)
        if len(full) < 2:
            full = np.concatenate([full, full], axis=0)
        tan = tangents_of(full)
        widths.append(cross_widths(sub, full, tan, hw))
        nearest = _nearest_cells(coords, full)
        widths_dt.append(np.maximum(0.0, 2.0 * dt_core[nearest[:, 0], nearest[:, 1]] - 1.0))
        paths.append(full)
    return Trace2D(paths, widths, widths_dt, comp)


def _nearest_cells(cells: np.ndarray, pts: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    _, idx = cKDTree(cells).query(pts)
    return cells[idx]
