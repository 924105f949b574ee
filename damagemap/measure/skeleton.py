"""The skeleton of a crack component as a graph: edges, spur pruning, the longest path.

Cells of a 2-D grid, ``(row, col)`` integer coordinates (the scipy/skimage convention); used by
:mod:`damagemap.measure.trace2d` (step 2 of its method).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra


def _skeleton_edges(skel: np.ndarray):
    """Edges of a skeleton image: list of ``(src, dst, length, coords (n, 2) int)``."""
    import skan

    if skel.sum() < 2:
        return []
    sk = skan.Skeleton(skel)
    df = skan.summarize(sk, separator="_")
    return [(int(r.node_id_src), int(r.node_id_dst), float(r.branch_distance), sk.path_coordinates(i))
            for i, r in enumerate(df.itertuples())]


def node_degrees(edges) -> dict[int, int]:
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
        deg = node_degrees(edges)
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


def main_path(edges) -> tuple[list[int], list[bool]]:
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
