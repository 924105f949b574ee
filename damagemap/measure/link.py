"""Pieces of one crack, parted by a gap in its masks, linked into one crack.

A segmentation or depth gap can cut one crack into pieces that lie end to end; each piece is then
measured on its own grid and reported as a crack of its own (the toy wall's crack 3: four pieces of
56 + 127 + 79 + 35 mm, gaps 10-37 mm, docs/benchmarks/measure.md). Two measured cracks are linked
when an end of each lies within ``gap_m`` of the other's (3-D distance, scene units) and the
chord between those two ends leaves each piece within ``angle_deg`` of its outward end tangent
(the direction of its last ``TANGENT_ARC`` of polyline). Ends closer than ``CLOSE_CELLS`` grid
cells have no chord direction; their tangents must then be opposite within ``angle_deg``.
Candidate links are taken shortest gap first; an end links at most once and no chain closes on
itself.

A linked crack: ``polyline`` the pieces end to end (a piece reversed where needed), one straight
segment across each gap; ``width_profile_m`` theirs in the same order (one value per vertex);
``length_m`` the pieces' lengths plus the gaps (``bridged_m``: the part of the length that no
mask marked; ``gap_starts``: the polyline vertices after which a gap segment starts);
``mean_width_m`` / ``mean_width_dt_m`` / ``path_support`` length-weighted over the pieces (the gaps
have no width), max widths and ``n_views`` / ``faces`` the pieces' largest, ``n_points`` their
sum, ``width_uncertainty_m`` the length-weighted RMS of theirs, ``gsd_m`` their median,
``normal`` the longest piece's, ``orientation_deg`` of the whole polyline in that piece's plane.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from damagemap.measure.params import width_class
from damagemap.measure.surface import orientation_deg

#: arc (scene units) over which a piece's end tangent is taken; a third of a shorter piece
TANGENT_ARC = 0.01
#: ends closer than this many grid cells are compared by tangent only (no chord direction)
CLOSE_CELLS = 4.0


def end_tangent(polyline: np.ndarray, end: int, arc: float = TANGENT_ARC) -> tuple[np.ndarray, np.ndarray]:
    """(point, outward unit tangent) at ``end`` (0 = first vertex, 1 = last) of a (K, 3) polyline."""
    q = np.asarray(polyline, dtype=np.float64)
    back = q if end == 0 else q[::-1]  # from the end inwards
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(back, axis=0), axis=1))])
    arc = min(arc, s[-1] / 3.0)
    j = int(np.clip(np.searchsorted(s, arc), 1, len(back) - 1)) if len(back) > 1 else 0
    t = back[0] - back[j]
    n = float(np.linalg.norm(t))
    return back[0], (t / n if n > 0 else np.zeros(3))


def find_links(polylines: list[np.ndarray], *, gap_m: float, angle_deg: float, cell: float) -> list[tuple]:
    """Accepted links ``(i, end_i, j, end_j, gap)`` between polylines (see the module docstring)."""
    if gap_m <= 0 or len(polylines) < 2:
        return []
    cos_min = float(np.cos(np.radians(angle_deg)))
    ends = [[end_tangent(p, e) for e in (0, 1)] for p in polylines]
    candidates = []
    for i in range(len(polylines)):
        for j in range(i + 1, len(polylines)):
            for ei in (0, 1):
                for ej in (0, 1):
                    (a, ta), (b, tb) = ends[i][ei], ends[j][ej]
                    d = float(np.linalg.norm(b - a))
                    if d > gap_m:
                        continue
                    if d < CLOSE_CELLS * cell:
                        ok = -float(ta @ tb) >= cos_min
                    else:
                        u = (b - a) / d
                        ok = float(ta @ u) >= cos_min and -float(tb @ u) >= cos_min
                    if ok:
                        candidates.append((d, i, ei, j, ej))
    used: set[tuple[int, int]] = set()
    root = list(range(len(polylines)))

    def find(k: int) -> int:
        while root[k] != k:
            root[k] = root[root[k]]
            k = root[k]
        return k

    links = []
    for d, i, ei, j, ej in sorted(candidates):
        if (i, ei) in used or (j, ej) in used or find(i) == find(j):
            continue
        used |= {(i, ei), (j, ej)}
        root[find(i)] = find(j)
        links.append((i, ei, j, ej, d))
    return links


def chains(n: int, links: list[tuple]) -> list[list[tuple[int, bool]]]:
    """Each chain of pieces as ``[(index, reversed), ...]`` in order along the crack; a piece
    without links is a chain of one."""
    partner: dict[tuple[int, int], tuple[int, int]] = {}
    for i, ei, j, ej, _ in links:
        partner[(i, ei)] = (j, ej)
        partner[(j, ej)] = (i, ei)
    seen, out = set(), []
    for start in range(n):
        if start in seen or ((start, 0) in partner and (start, 1) in partner):
            continue  # a chain starts at a piece with a free end
        free_end = 0 if (start, 0) not in partner else 1
        chain, k, entry = [], start, free_end
        while True:
            seen.add(k)
            chain.append((k, entry == 1))  # entered at its last vertex: walk it reversed
            nxt = partner.get((k, 1 - entry))
            if nxt is None:
                break
            k, entry = nxt
        out.append(chain)
    return out


def merge(pieces: list, order: list[tuple[int, bool]], thresholds_mm: tuple[float, ...]):
    """One :class:`~damagemap.measure.cracks.Crack` from ``pieces`` (Cracks) walked in ``order``."""
    parts = [pieces[k] for k, _ in order]
    if len(parts) == 1:
        return parts[0]
    polys, profiles, gap_starts, gaps = [], [], [], []
    for (k, rev), c in zip(order, parts):
        p, w = np.asarray(c.polyline), np.asarray(c.width_profile_m)
        inner = [len(p) - 2 - g for g in c.gap_starts] if rev else list(c.gap_starts)
        p, w = (p[::-1], w[::-1]) if rev else (p, w)
        offset = sum(len(x) for x in polys)
        if polys:
            gap_starts.append(offset - 1)
            gaps.append(float(np.linalg.norm(p[0] - polys[-1][-1])))
        gap_starts += [offset + g for g in inner]
        polys.append(p)
        profiles.append(w)
    lengths = np.array([c.length_m for c in parts])
    wl = lengths / lengths.sum()
    longest = parts[int(np.argmax(lengths))]
    poly = np.concatenate(polys)
    direction = np.linalg.svd(poly - poly.mean(axis=0), full_matrices=False)[2][0]
    n_points = np.array([c.n_points for c in parts], dtype=np.float64)
    max_w = max(c.max_width_m for c in parts)
    gsds = [c.gsd_m for c in parts if np.isfinite(c.gsd_m)]
    return replace(
        longest, length_m=float(lengths.sum() + sum(gaps)),
        mean_width_m=float(wl @ [c.mean_width_m for c in parts]), max_width_m=max_w,
        width_uncertainty_m=float(np.sqrt(wl @ np.square([c.width_uncertainty_m for c in parts]))),
        orientation_deg=orientation_deg(direction, longest.normal),
        centroid=(n_points / n_points.sum()) @ np.array([c.centroid for c in parts]),
        polyline=poly, n_points=int(n_points.sum()), n_views=max(c.n_views for c in parts),
        width_class=width_class(max_w, thresholds_mm),
        mean_width_dt_m=float(wl @ [c.mean_width_dt_m for c in parts]),
        max_width_dt_m=max(c.max_width_dt_m for c in parts),
        width_profile_m=np.concatenate(profiles), faces=max(c.faces for c in parts),
        path_support=float(wl @ [c.path_support for c in parts]),
        gsd_m=float(np.median(gsds)) if gsds else float("nan"),
        pieces=sum(c.pieces for c in parts), bridged_m=float(sum(gaps) + sum(c.bridged_m for c in parts)),
        gap_starts=tuple(sorted(int(g) for g in gap_starts)))


def link_pieces(cracks: list, members: list[list[np.ndarray]], *, gap_m: float, angle_deg: float, cell: float,
                thresholds_mm: tuple[float, ...]) -> tuple[list, list[list[np.ndarray]], int]:
    """(cracks, their point indices, number of links made): ``cracks`` with the pieces of one
    crack merged (:func:`merge`); ids are left to the caller."""
    links = find_links([c.polyline for c in cracks], gap_m=gap_m, angle_deg=angle_deg, cell=cell)
    if not links:
        return cracks, members, 0
    out, out_members = [], []
    for order in chains(len(cracks), links):
        out.append(merge(cracks, order, thresholds_mm))
        out_members.append([inst for k, _ in order for inst in members[k]])
    return out, out_members, len(links)
