"""Ground-truth cracks: 3D polylines lying exactly on the structure, with a width per vertex.

A crack is drawn on the developed strip ``(s, z)`` of the box's vertical faces (see
:mod:`damagemap.synth.geometry`) as a wavy random walk with a fixed step ``spacing_m`` (1 mm), so
its length is exactly ``steps * spacing_m``; vertices are inserted where it crosses a vertical
edge, so every segment lies inside one face and the 3D length equals the strip length.

Width profile: a smooth random body width inside ``width_range_m``, tapering linearly to 1/3 of
the body width over the last 10 % of the length at both ends, never below ``MIN_WIDTH_M``.

Growth (:func:`earlier`): the same crack at an earlier stage of its growth is the middle part of
its course, narrower, tapered again to its new tips; a scene made with ``stage < 1`` is the
"before" inspection of the scene made with ``stage = 1`` (same cameras, texture and layout).

Inside test (:class:`CrackField`): a surface point is in a crack when its distance to a segment is
below half the width interpolated along that segment, for any segment.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from damagemap.synth.geometry import FACES, Box

MIN_WIDTH_M = 0.0012
ORIENTATIONS: tuple[str, ...] = ("diagonal", "vertical", "horizontal", "wavy", "diagonal", "vertical")


@dataclass(frozen=True)
class Crack:
    """``points`` (N, 3) metres on the surface, ``widths_m`` (N,) full width at each vertex."""

    id: int
    points: np.ndarray
    widths_m: np.ndarray
    faces: tuple[str, ...]
    orientation: str = "custom"

    @property
    def segment_lengths(self) -> np.ndarray:
        return np.linalg.norm(np.diff(self.points, axis=0), axis=1)

    @property
    def length_m(self) -> float:
        return float(self.segment_lengths.sum())

    @property
    def mean_width_m(self) -> float:
        """Arc-length weighted mean width (trapezoid rule over segments)."""
        seg = self.segment_lengths
        return float(np.sum(seg * 0.5 * (self.widths_m[1:] + self.widths_m[:-1])) / seg.sum())

    @property
    def max_width_m(self) -> float:
        return float(self.widths_m.max())

    @property
    def crosses_edge(self) -> bool:
        return len(self.faces) > 1

    def to_json(self) -> dict:
        return {"id": self.id, "polyline": self.points.tolist(), "widths_m": self.widths_m.tolist(),
                "length_m": self.length_m,
                "mean_width_m": self.mean_width_m, "max_width_m": self.max_width_m,
                "faces": list(self.faces), "crosses_edge": self.crosses_edge, "orientation": self.orientation}


def width_profile(arc: np.ndarray, length: float, rng: np.random.Generator,
                  width_range_m: tuple[float, float]) -> np.ndarray:
    """Full width (m) at arc positions ``arc`` (N,) of a crack of ``length`` metres."""
    wmin, wmax = width_range_m
    body = rng.uniform(wmin + 0.15 * (wmax - wmin), wmax - 0.15 * (wmax - wmin))
    wiggle = np.zeros_like(arc)
    for lam in (length / 2.0, length / 5.0, 0.03):
        wiggle += rng.uniform(0.3, 1.0) * np.sin(2 * math.pi * arc / lam + rng.uniform(0, 2 * math.pi))
    wiggle /= max(np.abs(wiggle).max(), 1e-9)
    w = np.clip(body + wiggle * 0.25 * (wmax - wmin), wmin, wmax)
    return np.maximum(w * _taper(arc, length), MIN_WIDTH_M)


def _taper(arc: np.ndarray, length: float) -> np.ndarray:
    """The width profile's end taper: 1/3 at the tips, 1 from 10 % of ``length`` in."""
    end = np.minimum(arc, length - arc) / (0.1 * length)
    return 1.0 / 3.0 + (2.0 / 3.0) * np.clip(end, 0.0, 1.0)


def earlier(crack: Crack, stage: float, box: Box) -> Crack:
    """``crack`` at ``stage`` (0, 1] of its growth: the middle ``stage`` of its arc, its body width
    times ``stage``, tapered to the new tips as :func:`width_profile` tapers (never under
    ``MIN_WIDTH_M``). ``stage = 1`` returns ``crack``. Its length is exactly ``stage`` x the length."""
    if not 0.0 < stage <= 1.0:
        raise ValueError(f"stage must be in (0, 1], got {stage}")
    if stage == 1.0:
        return crack
    arc = np.concatenate([[0.0], np.cumsum(crack.segment_lengths)])
    length = float(arc[-1])
    a0, a1 = 0.5 * (1.0 - stage) * length, 0.5 * (1.0 + stage) * length
    inner = (arc > a0) & (arc < a1)
    new_arc = np.concatenate([[a0], arc[inner], [a1]])
    points = np.stack([np.interp(new_arc, arc, crack.points[:, k]) for k in range(3)], axis=-1)
    body = crack.widths_m / _taper(arc, length)
    widths = stage * np.interp(new_arc, arc, body) * _taper(new_arc - a0, a1 - a0)
    return Crack(crack.id, points, np.maximum(widths, MIN_WIDTH_M), _faces_on(box, points), crack.orientation)


def _faces_on(box: Box, points: np.ndarray) -> tuple[str, ...]:
    """The vertical faces (in order of first appearance) that the segments of ``points`` lie on."""
    mid = 0.5 * (points[1:] + points[:-1])
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    off = np.stack([np.abs(mid[:, 0] - hi[0]), np.abs(mid[:, 0] - lo[0]),
                    np.abs(mid[:, 1] - hi[1]), np.abs(mid[:, 1] - lo[1])], axis=-1)  # +x, -x, +y, -y
    seen: list[str] = []
    for i in np.argmin(off, axis=1):
        if FACES[i] not in seen:
            seen.append(FACES[i])
    return tuple(seen)


def random_walk(rng: np.random.Generator, *, length: float, heading: float, kind: str,
                spacing_m: float) -> np.ndarray:
    """(n + 1, 2) strip path starting at (0, 0) with steps of exactly ``spacing_m``."""
    n = max(2, int(round(length / spacing_m)))
    arc = np.arange(n) * spacing_m
    amps = (0.25, 0.12, 0.10) if kind != "wavy" else (0.7, 0.25, 0.12)
    lams = (length / 1.5, 0.08, 0.025)
    theta = np.full(n, heading)
    for a, lam in zip(amps, lams):
        theta += a * rng.uniform(0.5, 1.0) * np.sin(2 * math.pi * arc / lam + rng.uniform(0, 2 * math.pi))
    # jagged kinks: piecewise-constant heading noise every few mm, lightly smoothed
    kinks = np.repeat(rng.normal(0.0, 0.25, n // 4 + 1), 4)[:n]
    theta += np.convolve(kinks, np.ones(3) / 3, mode="same")
    steps = spacing_m * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    return np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])


def insert_edge_vertices(path: np.ndarray, edges: np.ndarray, period: float | None) -> np.ndarray:
    """Insert a vertex wherever the strip path crosses an edge coordinate ``s = e (+ k period)``.

    Assumes steps much shorter than the distance between edges (at most one crossing per step).
    """
    s = path[:, 0]
    seg_idx, cross_s = [], []
    for e in edges:
        if period is None:
            k = (s > e).astype(np.int64)
            crossed = k[:-1] != k[1:]
            c = np.full(len(s) - 1, float(e))
        else:
            k = np.floor((s - e) / period).astype(np.int64)
            crossed = k[:-1] != k[1:]
            c = e + np.maximum(k[:-1], k[1:]) * period
        crossed &= (c != s[:-1]) & (c != s[1:])
        seg_idx.append(np.flatnonzero(crossed))
        cross_s.append(c[crossed])
    seg = np.concatenate(seg_idx)
    if not len(seg):
        return path
    cs = np.concatenate(cross_s)
    a, b = path[seg], path[seg + 1]
    f = (cs - a[:, 0]) / (b[:, 0] - a[:, 0])
    new = np.stack([cs, a[:, 1] + f * (b[:, 1] - a[:, 1])], axis=-1)
    order = np.argsort(seg, kind="stable")
    return np.insert(path, seg[order] + 1, new[order], axis=0)


def segment_faces(box: Box, path: np.ndarray) -> tuple[str, ...]:
    """Faces (in order of first appearance) that the strip path's segments lie on."""
    mids = 0.5 * (path[1:, 0] + path[:-1, 0])
    idx = box.strip_face(mids)
    seen: list[str] = []
    for i in idx:
        if FACES[i] not in seen:
            seen.append(FACES[i])
    return tuple(seen)


@dataclass(frozen=True)
class StripRegion:
    """Where cracks may be drawn: ``s`` in [s0, s1] (``periodic``: the whole perimeter), z in [z0, z1]."""

    s0: float
    s1: float
    z0: float
    z1: float
    periodic: bool


def make_cracks(box: Box, region: StripRegion, rng: np.random.Generator, *, n: int,
                width_range_m: tuple[float, float], spacing_m: float = 0.001,
                min_gap_m: float = 0.05, keep_out: list[np.ndarray] | None = None,
                require_edge_crossing: bool = False) -> list[Crack]:
    """``n`` non-touching cracks in ``region``; with ``require_edge_crossing`` the first one runs
    across a vertical edge. ``keep_out``: (M, 3) point sets cracks keep ``min_gap_m`` away from."""
    from scipy.spatial import cKDTree

    cracks: list[Crack] = []
    taken = [np.asarray(k, dtype=np.float64) for k in (keep_out or [])]
    span_z = region.z1 - region.z0
    span_s = region.s1 - region.s0
    for i in range(n):
        kind = ORIENTATIONS[i % len(ORIENTATIONS)]
        must_cross = require_edge_crossing and i == 0
        for _attempt in range(400):
            length = rng.uniform(0.35, 0.65) * min(1.0, span_z / 0.9, (span_s if not region.periodic else 9.0) / 0.9)
            heading = {"vertical": math.pi / 2, "horizontal": 0.0, "wavy": rng.choice([0.3, 1.25]),
                       "diagonal": rng.choice([math.pi / 4, 3 * math.pi / 4])}[kind]
            heading += rng.uniform(-0.2, 0.2) + (math.pi if rng.random() < 0.5 else 0.0)
            rel = random_walk(rng, length=length, heading=heading, kind=kind, spacing_m=spacing_m)
            zmin, zmax = rel[:, 1].min(), rel[:, 1].max()
            if zmax - zmin > span_z:
                continue
            z_off = rng.uniform(region.z0 - zmin, region.z1 - zmax)
            if must_cross:
                j = int(rng.integers(int(0.3 * len(rel)), int(0.7 * len(rel))))
                s_off = float(rng.choice(box.edge_s)) - rel[j, 0] + 1e-4
            elif region.periodic:
                s_off = rng.uniform(0.0, box.perimeter)
            else:
                smin, smax = rel[:, 0].min(), rel[:, 0].max()
                if smax - smin > span_s:
                    continue
                s_off = rng.uniform(region.s0 - smin, region.s1 - smax)
            path = rel + [s_off, z_off]
            path = insert_edge_vertices(path, box.edge_s, box.perimeter if region.periodic else None)
            faces = segment_faces(box, path)
            if must_cross and len(faces) < 2:
                continue
            if not region.periodic and len(faces) > 1:
                continue
            points = box.strip_to_world(path[:, 0], path[:, 1])
            if any(cKDTree(t).query(points, distance_upper_bound=min_gap_m)[0].min() < min_gap_m for t in taken):
                continue
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
            widths = width_profile(arc, float(arc[-1]), rng, width_range_m)
            cracks.append(Crack(id=i, points=points, widths_m=widths, faces=faces, orientation=kind))
            taken.append(points)
            break
        else:
            raise RuntimeError(f"could not place crack {i} without touching the others; use fewer cracks")
    return cracks


class CrackField:
    """Inside test and distance to a set of cracks, vectorised over query points.

    ``excess(points)`` (N,) = min over segments of ``distance - width / 2`` (metres, negative
    inside a crack); see :meth:`excess` for where it is exact.
    """

    def __init__(self, cracks: list[Crack]):
        from scipy.spatial import cKDTree

        self.cracks = cracks
        if not cracks:
            self.tree = None
            return
        pts = [c.points for c in cracks]
        self.points = np.vstack(pts)
        self.widths = np.concatenate([c.widths_m for c in cracks])
        # next[i]: index of the vertex after i in the same crack, or -1 at the last vertex
        nxt = []
        offset = 0
        for p in pts:
            m = len(p)
            idx = np.arange(offset, offset + m)
            nxt.append(np.where(idx < offset + m - 1, idx + 1, -1))
            offset += m
        self.next = np.concatenate(nxt)
        self.tree = cKDTree(self.points)
        self.max_half_width = float(self.widths.max()) / 2.0
        self.max_spacing = max(float(np.linalg.norm(np.diff(p, axis=0), axis=1).max()) for p in pts)

    def _seg_excess(self, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        valid = b >= 0
        b = np.where(valid, b, a)
        pa, pb = self.points[a], self.points[b]
        ab = pb - pa
        den = np.einsum("ij,ij->i", ab, ab)
        t = np.clip(np.einsum("ij,ij->i", q - pa, ab) / np.where(den > 0, den, 1.0), 0.0, 1.0)
        closest = pa + t[:, None] * ab
        dist = np.linalg.norm(q - closest, axis=1)
        w = self.widths[a] + t * (self.widths[b] - self.widths[a])
        return dist - 0.5 * w

    def lower_bound(self, points: np.ndarray, *, bound_m: float) -> np.ndarray:
        """(N,) a cheap lower bound of :meth:`excess` (nearest vertex distance - max half width -
        half the max spacing), ``+inf`` where it would exceed ``bound_m``."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(points), np.inf)
        ok = np.flatnonzero(np.all(np.isfinite(points), axis=1))
        if self.tree is None or not len(ok):
            return out
        slack = self.max_half_width + 0.5 * self.max_spacing
        d, _ = self.tree.query(points[ok], k=1, distance_upper_bound=bound_m + slack)
        out[ok] = d - slack
        return out

    def excess(self, points: np.ndarray, *, reach_m: float) -> np.ndarray:
        """(N, 3) points -> (N,) ``distance - width/2`` in metres.

        Exact wherever the true value is below ``reach_m``; elsewhere some value above
        ``reach_m`` (``+inf`` when no crack vertex is near). The best segment's closest point is
        within ``reach_m + max_width/2`` of the query, so both its end points are within that plus
        ``max_spacing``: every segment starting at a vertex within that radius is tested.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(points), np.inf)
        finite = np.flatnonzero(np.all(np.isfinite(points), axis=1))
        if self.tree is None or not len(finite):
            return out
        bound = reach_m + self.max_half_width + self.max_spacing + 1e-9
        # cheap pre-filter: only points whose nearest vertex is within the bound
        d0, _ = self.tree.query(points[finite], k=1, distance_upper_bound=bound)
        finite = finite[np.isfinite(d0)]
        if not len(finite):
            return out
        q = points[finite]
        lists = self.tree.query_ball_point(q, bound, return_sorted=False)
        counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
        a = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(counts.sum()))
        row = np.repeat(np.arange(len(q)), counts)
        e = self._seg_excess(q[row], a, self.next[a])
        e[self.next[a] < 0] = np.inf  # a last vertex starts no segment (its segment starts one before)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        out[finite] = np.minimum.reduceat(e, starts)  # every row has >= 1 vertex (pre-filter)
        return out

    def excess_reference(self, points: np.ndarray) -> np.ndarray:
        """Slow, obvious reference of :meth:`excess`: every segment of every crack, no tree."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.full(len(points), np.inf)
        for c in self.cracks:
            a, b = c.points[:-1], c.points[1:]
            wa, wb = c.widths_m[:-1], c.widths_m[1:]
            for i, q in enumerate(points):
                ab = b - a
                t = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
                d = np.linalg.norm(q - (a + t[:, None] * ab), axis=1) - 0.5 * (wa + t * (wb - wa))
                out[i] = min(out[i], d.min())
        return out
