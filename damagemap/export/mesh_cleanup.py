"""pymeshlab clean-up of the screened Poisson surface: the middle stage of
:func:`damagemap.export.mesh.make_mesh`.

Contract: each function takes a ``pymeshlab.MeshSet`` ``ms`` and works on (adds a new layer to, or
edits) its current mesh in place; ``cloud_points`` (N, 3) and lengths (``spacing``, ``support``)
are in scene units. :func:`clean_up` drops faces nobody saw and small components and repairs the
mesh, :func:`refine_crack_band` subdivides the faces around crack points to about one spacing,
:func:`decimate_sparing_cracks` decimates with the crack band weighted to go last, :func:`repair_manifold`
makes the mesh two-manifold. pymeshlab and scipy are imported inside the functions.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

MAX_HOLE_EDGES = 30  # holes with fewer boundary edges are closed after the support trimming
CRACK_POINT_FLOOR = 0.02  # cloud points with crack_prob above this mark the crack band


def clean_up(ms, cloud_points: np.ndarray, *, support: np.ndarray, min_component_fraction: float) -> dict:
    """Remove low-support faces and small components, repair non-manifold parts (in place).

    ``support`` (N,): how far from cloud point i a vertex may lie and still count as seen.
    """
    import pymeshlab
    from scipy.spatial import cKDTree

    m = ms.current_mesh()
    verts, faces = m.vertex_matrix(), m.face_matrix()
    dist, nearest = cKDTree(cloud_points).query(verts, k=1)
    seen = dist <= support[nearest]
    keep = seen[faces].all(axis=1)
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=verts, face_matrix=faces[keep]), "supported")
    ms.meshing_remove_unreferenced_vertices()
    n_before = ms.current_mesh().face_number()
    ms.meshing_remove_connected_component_by_face_number(
        mincomponentsize=max(10, int(min_component_fraction * n_before)), removeunref=True)
    n_small = n_before - ms.current_mesh().face_number()
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_repair_non_manifold_vertices()
    ms.meshing_remove_unreferenced_vertices()
    # pin-holes where the sampling thinned locally (a few faces, < max_hole_edges boundary edges);
    # real borders of the surface are far longer loops and stay open
    try:
        ms.meshing_close_holes(maxholesize=MAX_HOLE_EDGES, newfaceselected=False, selfintersection=False)
    except pymeshlab.PyMeshLabException:  # refuses non-manifold input; leave the holes then
        pass
    return {"faces_low_support": int((~keep).sum()), "faces_small_components": int(n_small)}


def refine_crack_band(ms, cloud_points: np.ndarray, crack_prob: np.ndarray, *, spacing: float,
                      prob_floor: float = CRACK_POINT_FLOOR, max_iterations: int = 6) -> int:
    """Subdivide the faces around crack points until their edges are ~ one cloud spacing.

    A mesh coarser than the crack width cannot hold the crack's outline: the interpolated
    probability is spread over whole coarse faces. Faces touching a vertex that is the nearest
    vertex of some cloud point with ``crack_prob > prob_floor`` are refined (midpoint subdivision of
    edges longer than ``spacing``; pymeshlab keeps the mesh conforming). Meant for the clean
    Poisson mesh, whose faces are about one Poisson cell: each iteration can make a band face four,
    so a coarse (decimated) mesh would grow by up to 4^``max_iterations``. Returns faces added.
    """
    import pymeshlab
    from scipy.spatial import cKDTree

    # pymeshlab's midpoint subdivision segfaults on non-manifold vertices (seen on a decimated pier
    # mesh, session 9): repair first, and leave the band unrefined if that does not make it manifold
    repair_manifold(ms)
    measures = ms.get_topological_measures()
    if not measures["is_mesh_two_manifold"]:
        warnings.warn(f"crack band not refined: {measures['non_two_manifold_vertices']} non-manifold vertices "
                      "remain after repair (the crack area on this mesh is coarser)", stacklevel=3)
        return 0
    m = ms.current_mesh()
    verts, faces = m.vertex_matrix(), m.face_matrix()
    hot = cloud_points[crack_prob > prob_floor]
    if len(hot) == 0 or len(faces) == 0:
        return 0
    mark = np.zeros(len(verts))
    mark[np.unique(cKDTree(verts).query(hot, k=1)[1])] = 1.0
    edges = np.linalg.norm(verts[faces[:, [1, 2, 0]]] - verts[faces], axis=2)
    longest = float(np.median(edges.max(axis=1)[mark[faces].max(axis=1) > 0]))
    iterations = int(np.clip(math.ceil(math.log2(max(longest / spacing, 1.0))) + 1, 1, max_iterations))
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=verts, face_matrix=faces, v_scalar_array=mark), "crack band")
    ms.compute_selection_by_condition_per_vertex(condselect="q > 0.5")
    ms.compute_selection_transfer_vertex_to_face(inclusive=False)  # any selected corner
    ms.meshing_surface_subdivision_midpoint(iterations=iterations, threshold=pymeshlab.PureValue(spacing),
                                            selected=True)
    ms.set_selection_none()
    return ms.current_mesh().face_number() - len(faces)


def decimate_sparing_cracks(ms, crack_points: np.ndarray, face_budget: int, *, halo: float = 0.0) -> None:
    """Quadric decimation to ``face_budget`` with the vertices nearest crack points, and every vertex
    within ``halo`` of one, weighted x100 (pymeshlab's quality weighting), so the crack band and a
    ring of crack-free surface around it collapse last. Without the ring, one face can span from a
    crack vertex far out into the crack-free surface, and the probability interpolated over it
    inflates the crack area (+44 % on a 4 mm stripe at a third of the faces, session 10)."""
    import pymeshlab
    from scipy.spatial import cKDTree

    m = ms.current_mesh()
    verts, faces = m.vertex_matrix(), m.face_matrix()
    weight = np.ones(len(verts))
    if len(crack_points):
        weight[np.unique(cKDTree(verts).query(crack_points, k=1)[1])] = 100.0
        if halo > 0:
            near, _ = cKDTree(crack_points).query(verts, k=1, distance_upper_bound=halo)
            weight[np.isfinite(near)] = 100.0
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=verts, face_matrix=faces, v_scalar_array=weight), "weighted")
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=face_budget, preservenormal=True, preserveboundary=True,
                                                planarquadric=True, qualityweight=True, autoclean=True)
    repair_manifold(ms)


def repair_manifold(ms, *, rounds: int = 3) -> None:
    """Repair non-manifold edges and vertices until the mesh is two-manifold (one fix can expose
    another), at most ``rounds`` times."""
    for _ in range(rounds):
        ms.meshing_repair_non_manifold_edges()
        ms.meshing_repair_non_manifold_vertices()
        ms.meshing_remove_unreferenced_vertices()
        if ms.get_topological_measures()["is_mesh_two_manifold"]:
            return
