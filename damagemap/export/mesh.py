"""Cloud -> clean triangle mesh with the crack scalars on its vertices (pymeshlab).

Contract:
    input   ``cloud.ply`` as in DESIGN.md (``x y z``, optional ``nx ny nz``, ``red green blue``,
            ``scalar_*``), scene frame, scene units (metres when the scene is metric).
    output  ``mesh.ply`` written by :func:`damagemap.export.ply.write_ply`: vertices (float32
            positions), per-vertex ``nx ny nz``, ``red green blue`` (when the cloud has colours),
            every scalar of the cloud transferred to the vertices (from the nearest cloud point by
            default, inverse-distance weighted over ``transfer_k`` points if asked; integer scalars
            such as ``scalar_crack_id`` always from the nearest point),
            plus ``scalar_support_dist`` (distance to the nearest cloud point, scene units), and
            triangles. CloudCompare, MeshLab, Open3D and :func:`load_polydata` read it.

Pipeline: estimate normals if missing (open3d) -> screened Poisson (new layer) -> drop faces
farther than ``support_factor x local spacing`` from the nearest cloud point (Poisson closes
holes with surface nobody saw) -> drop components below ``min_component_fraction`` of the faces
-> repair non-manifold edges and vertices -> close pin-holes (< 30 boundary edges) -> optional
Taubin smoothing -> optional quadric decimation to ``face_budget`` -> subdivision of the faces
around crack points to ~ one spacing (then, with a budget, a crack-sparing decimation back to
it) -> transfer scalars from the cloud (pymeshlab moves only quality/colour/normal).
Every length parameter defaults to a multiple of the cloud spacing (points per area, see
:func:`cloud_spacing`); the Poisson octree depth defaults to the one whose finest cell is about
one spacing.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from damagemap.errors import InputError
from damagemap.export.ply import read_ply, write_ply

MIN_POINTS = 200  # screened Poisson needs a few points per octree cell over the whole extent
MIN_EXTENT_IN_SPACINGS = 12.0  # below this the octree is too coarse to hold any surface detail
CRACK_THRESHOLD = 0.5
MIN_DEPTH = 5
MAX_HOLE_EDGES = 30  # holes with fewer boundary edges are closed after the support trimming
SPARSE_FACTOR = 2.0  # local spacing above this x the median: a sparsely seen region, not a hole
MAX_DEFAULT_DEPTH = 9  # a pier on 8 m of ground: ~100 s of Poisson on 2 busy cores (docs/benchmarks/mesh.md)


@dataclass
class MeshSummary:
    """What :func:`make_mesh` did. Lengths in scene units (``units``), areas in units squared."""

    path: Path
    units: str
    n_points: int  # points of the input cloud
    spacing: float  # sampling spacing of the cloud (see cloud_spacing)
    depth: int  # screened Poisson octree depth used
    normals_estimated: bool
    n_vertices: int
    n_faces: int
    faces_poisson: int  # faces straight out of Poisson, before clean-up
    faces_low_support: int  # faces removed for being far from every cloud point
    faces_small_components: int  # faces removed with components below the size limit
    faces_crack_refinement: int  # faces added by subdividing around crack points
    two_manifold: bool
    boundary_edges: int
    area: float  # total surface area
    crack_area: float  # integral of crack_prob over the surface (probability-weighted area)
    crack_area_thresholded: float  # area where the interpolated crack_prob >= 0.5
    crack_area_by_id: dict[int, float] = field(default_factory=dict)  # thresholded area per crack id
    timings_s: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["path"] = str(self.path)
        d["crack_area_by_id"] = {str(k): v for k, v in self.crack_area_by_id.items()}
        return d


def local_spacing(points: np.ndarray, *, k: int = 6) -> np.ndarray:
    """(N,) sampling spacing around each point: ``r_k sqrt(pi / k)``, ``r_k`` its k-th neighbour distance.

    The local density is ``k / (pi r_k^2)`` points per unit area and the spacing is
    ``1 / sqrt(density)``. On a square grid of pitch h this is ~h (the nearest-neighbour distance
    is also h there), while on randomly placed points the nearest-neighbour distance is only about
    half the pitch and would under-state it.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    if len(points) <= k:
        return np.full(len(points), np.inf)
    dist, _ = cKDTree(points).query(points, k=k + 1)
    return dist[:, k] * math.sqrt(math.pi / k)


def cloud_spacing(points: np.ndarray, *, k: int = 6) -> float:
    """Sampling spacing of a surface cloud (scene units): the median of :func:`local_spacing`."""
    s = local_spacing(points, k=k)
    s = s[np.isfinite(s) & (s > 0)]
    return float(np.median(s)) if len(s) else float("inf")


def poisson_depth(points: np.ndarray, spacing: float, *, cell_in_spacings: float = 1.0) -> int:
    """Octree depth whose finest cell (Poisson's box is 1.1 x the largest extent) ~ the spacing.

    Clamped to [MIN_DEPTH, MAX_DEFAULT_DEPTH]: a pier on 8 m of ground at 2 mm spacing would ask
    for depth 12, and Poisson's time grows 2-4x per level (measured: depth 9 -> 10, 2.2x). Cracks
    keep their outline anyway: faces around crack points are refined to the cloud spacing.
    """
    extent = float(np.ptp(points, axis=0).max()) * 1.1
    depth = math.ceil(math.log2(extent / (cell_in_spacings * spacing)))
    return int(np.clip(depth, MIN_DEPTH, MAX_DEFAULT_DEPTH))


def estimate_normals(points: np.ndarray, *, spacing: float, k: int = 20) -> np.ndarray:
    """Unit normals from local planes (open3d), oriented consistently and outwards-ish.

    Orientation: consistent tangent-plane propagation, then the whole set is flipped if most normals
    point towards the centroid (right for a closed structure seen from outside).
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4.0 * spacing, max_nn=k))
    pcd.orient_normals_consistent_tangent_plane(k)
    normals = np.asarray(pcd.normals)
    outward = np.einsum("ij,ij->i", normals, points - points.mean(axis=0))
    if np.mean(outward > 0) < 0.5:
        normals = -normals
    return normals.astype(np.float32)


def transfer_scalars(cloud_points: np.ndarray, vertices: np.ndarray, scalars: dict[str, np.ndarray],
                     colors: np.ndarray | None, *, k: int = 4, radius: float) -> dict:
    """Carry the cloud's per-point values onto mesh vertices.

    Float scalars: inverse-distance weights (power 2) over the ``k`` nearest points within
    ``radius`` (the nearest one alone when none is that close). Integer scalars (ids, counts):
    nearest point. Colours: same weights as floats. Returns ``{"scalars", "colors", "support_dist"}``.
    """
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud_points)
    k = max(1, min(k, len(cloud_points)))
    dist, idx = tree.query(vertices, k=k)
    dist, idx = dist.reshape(len(vertices), k), idx.reshape(len(vertices), k)
    w = 1.0 / np.maximum(dist, 1e-3 * radius) ** 2
    w[dist > radius] = 0.0
    w[:, 0] = np.where(w.sum(axis=1) == 0, 1.0, w[:, 0])
    w /= w.sum(axis=1, keepdims=True)
    out_scalars = {}
    for name, values in scalars.items():
        values = np.asarray(values)
        if np.issubdtype(values.dtype, np.integer):
            out_scalars[name] = values[idx[:, 0]]
        else:
            out_scalars[name] = np.einsum("ij,ij->i", w, values.astype(np.float64)[idx]).astype(np.float32)
    out_colors = None
    if colors is not None:
        out_colors = np.clip(np.round(np.einsum("ij,ijc->ic", w, colors.astype(np.float64)[idx])), 0, 255)
        out_colors = out_colors.astype(np.uint8)
    return {"scalars": out_scalars, "colors": out_colors, "support_dist": dist[:, 0].astype(np.float32)}


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) areas of triangles ``faces`` (F, 3) over ``vertices`` (V, 3)."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def area_above(values: np.ndarray, faces: np.ndarray, areas: np.ndarray, threshold: float) -> np.ndarray:
    """(F,) area of each triangle where the linearly interpolated vertex value is >= threshold.

    For a linear function on a triangle with sorted vertex values f0 <= f1 <= f2 the region
    {f >= t} is a corner triangle (t > f1: fraction ((f2-t)^2 / ((f2-f0)(f2-f1)))) or the complement
    of one (t <= f1: 1 - (t-f0)^2 / ((f1-f0)(f2-f0))).
    """
    f = np.sort(values[faces].astype(np.float64), axis=1)
    f0, f1, f2 = f[:, 0], f[:, 1], f[:, 2]
    frac = np.zeros(len(f))
    frac[f0 >= threshold] = 1.0
    mid = (f0 < threshold) & (f2 >= threshold)
    hi = mid & (threshold > f1)
    lo = mid & ~hi
    with np.errstate(divide="ignore", invalid="ignore"):
        frac[hi] = (f2[hi] - threshold) ** 2 / ((f2[hi] - f0[hi]) * (f2[hi] - f1[hi]))
        frac[lo] = 1.0 - (threshold - f0[lo]) ** 2 / ((f1[lo] - f0[lo]) * (f2[lo] - f0[lo]))
    return np.clip(np.nan_to_num(frac, nan=1.0), 0.0, 1.0) * areas


def crack_areas(vertices: np.ndarray, faces: np.ndarray, crack_prob: np.ndarray,
                crack_id: np.ndarray | None = None, *, threshold: float = CRACK_THRESHOLD):
    """(integral of crack_prob dA, area with crack_prob >= threshold, {id: thresholded area})."""
    areas = triangle_areas(vertices, faces)
    weighted = float(np.sum(areas * crack_prob[faces].mean(axis=1)))
    above = area_above(crack_prob, faces, areas, threshold)
    by_id: dict[int, float] = {}
    if crack_id is not None:
        face_id = crack_id[faces].max(axis=1)  # a face touching a crack vertex belongs to it
        for cid in np.unique(face_id[face_id >= 0]):
            by_id[int(cid)] = float(above[face_id == cid].sum())
    return weighted, float(above.sum()), by_id


def _load_cloud(cloud_ply: Path) -> dict:
    data = read_ply(cloud_ply)
    pts = data["points"]
    if len(pts) == 0:
        raise InputError("PLY has no points", cloud_ply)
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        for key in ("points", "normals", "colors"):
            if data[key] is not None:
                data[key] = data[key][finite]
        data["scalars"] = {k: v[finite] for k, v in data["scalars"].items()}
    return data


def _units(comments: list[str]) -> str:
    """Units from a PLY header comment ("units m" or "...; units: m; ..."); metres if none says."""
    for c in comments:
        found = re.search(r"\bunits:?\s+([^;]+)", c)
        if found:
            return found.group(1).strip()
    return "m"


def _clean_up(ms, cloud_points: np.ndarray, *, support: np.ndarray, min_component_fraction: float) -> dict:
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


def _refine_cracks(ms, cloud_points: np.ndarray, crack_prob: np.ndarray, *, spacing: float,
                   prob_floor: float = 0.02, max_iterations: int = 6, max_faces: int | None = None) -> int:
    """Subdivide the faces around crack points until their edges are ~ one cloud spacing.

    A mesh coarser than the crack width cannot hold the crack's outline: the interpolated
    probability is spread over whole coarse faces. Faces touching a vertex that is the nearest
    vertex of some cloud point with ``crack_prob > prob_floor`` are refined (midpoint subdivision of
    edges longer than ``spacing``; pymeshlab keeps the mesh conforming). Each iteration can make
    a band face four, so with ``max_faces`` the iterations stop before the band could pass it
    (a mesh decimated to a small budget has large faces). Returns faces added.
    """
    import pymeshlab
    from scipy.spatial import cKDTree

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
    if max_faces is not None:
        n_band = max(int((mark[faces].max(axis=1) > 0).sum()), 1)
        iterations = min(iterations, int(math.log(max(max_faces / n_band, 1.0), 4)))
        if iterations < 1:
            return 0
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=verts, face_matrix=faces, v_scalar_array=mark), "crack band")
    ms.compute_selection_by_condition_per_vertex(condselect="q > 0.5")
    ms.compute_selection_transfer_vertex_to_face(inclusive=False)  # any selected corner
    ms.meshing_surface_subdivision_midpoint(iterations=iterations, threshold=pymeshlab.PureValue(spacing),
                                            selected=True)
    ms.set_selection_none()
    return ms.current_mesh().face_number() - len(faces)


def _decimate_sparing_cracks(ms, crack_points: np.ndarray, face_budget: int) -> None:
    """Quadric decimation to ``face_budget`` with the vertices nearest crack points weighted x100
    (pymeshlab's quality weighting), so the refined crack band is collapsed last."""
    import pymeshlab
    from scipy.spatial import cKDTree

    m = ms.current_mesh()
    verts, faces = m.vertex_matrix(), m.face_matrix()
    weight = np.ones(len(verts))
    if len(crack_points):
        weight[np.unique(cKDTree(verts).query(crack_points, k=1)[1])] = 100.0
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=verts, face_matrix=faces, v_scalar_array=weight), "weighted")
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=face_budget, preservenormal=True, preserveboundary=True,
                                                planarquadric=True, qualityweight=True, autoclean=True)
    _repair(ms)


def _repair(ms, *, rounds: int = 3) -> None:
    """Repair non-manifold edges and vertices until the mesh is two-manifold (one fix can expose
    another), at most ``rounds`` times."""
    for _ in range(rounds):
        ms.meshing_repair_non_manifold_edges()
        ms.meshing_repair_non_manifold_vertices()
        ms.meshing_remove_unreferenced_vertices()
        if ms.get_topological_measures()["is_mesh_two_manifold"]:
            return


def make_mesh(cloud_ply: str | Path, out_ply: str | Path, *, depth: int | None = None,
              face_budget: int | None = None, smooth: bool = False, smooth_steps: int = 10,
              support_factor: float = 2.0, min_component_fraction: float = 0.01,
              spacing: float | None = None, refine_cracks: bool = True, transfer_k: int = 1,
              threads: int = 1, progress=None) -> MeshSummary:
    """Reconstruct a clean mesh from ``cloud_ply`` and write it to ``out_ply``.

    Args:
        depth: screened Poisson octree depth (default: finest cell ~ one cloud spacing, 5..9).
        face_budget: decimate (quadric edge collapse) to at most this many faces.
        smooth: apply Taubin smoothing (``smooth_steps`` iterations, lambda 0.5, mu -0.53).
        support_factor: faces with a vertex farther than this many spacings from the nearest cloud
            point go (the median spacing; the local one where it is > 2x coarser).
        min_component_fraction: components with fewer faces than this fraction of the mesh go.
        spacing: cloud spacing in scene units (default: :func:`cloud_spacing`).
        refine_cracks: subdivide faces around crack points to ~ one spacing, so that a crack
            narrower than the Poisson cell keeps its outline and its thresholded area (with a
            ``face_budget``, a second decimation weighted to spare the crack band keeps the budget).
        transfer_k: cloud points per vertex for float scalars and colours: 1 = the nearest (keeps a
            crack narrower than the cloud spacing sharp), k > 1 = inverse-distance weights (smoother,
            but it dilutes thin cracks below 0.5: see docs/benchmarks/mesh.md).
        progress: optional callable ``progress(stage_name)`` called as each stage starts.
    Raises:
        InputError: no points, or a cloud too sparse for Poisson (the message gives the spacing).
    """
    import pymeshlab

    cloud_ply, out_ply = Path(cloud_ply), Path(out_ply)
    step = progress or (lambda name: None)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t0
        now = time.perf_counter()
        timings[name] = round(now - t0, 3)
        t0 = now

    step("read")
    data = _load_cloud(cloud_ply)
    pts = data["points"]
    units = _units(data["comments"])
    local = local_spacing(pts)
    finite = local[np.isfinite(local) & (local > 0)]
    h = float(spacing) if spacing else float(np.median(finite)) if len(finite) else float("inf")
    extent = float(np.ptp(pts, axis=0).max()) if len(pts) > 1 else 0.0
    if len(pts) < MIN_POINTS or not np.isfinite(h) or extent < MIN_EXTENT_IN_SPACINGS * h:
        raise InputError(f"cloud too sparse for Poisson: {len(pts)} points, spacing {h:.4g} {units} "
                         f"over a {extent:.4g} {units} extent (need >= {MIN_POINTS} points and an extent "
                         f">= {MIN_EXTENT_IN_SPACINGS:g} spacings)", cloud_ply)
    lap("read")
    normals = data["normals"]
    estimated = normals is None or not np.isfinite(normals).all() or np.allclose(normals, 0)
    if estimated:
        step("normals")
        normals = estimate_normals(pts, spacing=h)
        lap("normals")

    step("poisson")
    depth = int(depth) if depth else poisson_depth(pts, h)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=pts, v_normals_matrix=normals.astype(np.float64)), "cloud")
    ms.generate_surface_reconstruction_screened_poisson(depth=depth, preclean=True, threads=max(1, threads))
    faces_poisson = ms.current_mesh().face_number()
    lap("poisson")

    step("clean")
    # Regions sampled > 2x coarser than the median (far ground) keep a radius of their own spacing;
    # elsewhere the median is used, since the points along a cloud's border read ~sqrt(2) coarser.
    local = np.nan_to_num(local, posinf=h)
    local = np.where(local > SPARSE_FACTOR * h, local, h)
    removed = _clean_up(ms, pts, support=support_factor * local, min_component_fraction=min_component_fraction)
    if ms.current_mesh().face_number() == 0:
        raise InputError(f"no surface left after clean-up: every Poisson face lies farther than "
                         f"{support_factor:g} x spacing ({support_factor * h:.4g} {units}) from the cloud", cloud_ply)
    if smooth:
        ms.apply_coord_taubin_smoothing(lambda_=0.5, mu=-0.53, stepsmoothnum=int(smooth_steps))
    if face_budget and ms.current_mesh().face_number() > face_budget:
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(face_budget), preservenormal=True,
                                                    preserveboundary=True, planarquadric=True, autoclean=True)
        ms.meshing_repair_non_manifold_edges()
        ms.meshing_repair_non_manifold_vertices()
        ms.meshing_remove_unreferenced_vertices()
    refined = 0
    if refine_cracks and "crack_prob" in data["scalars"]:
        prob = np.asarray(data["scalars"]["crack_prob"], np.float64)
        refined = _refine_cracks(ms, pts, prob, spacing=h, max_faces=None if not face_budget else int(face_budget))
        if face_budget and ms.current_mesh().face_number() > face_budget:
            _decimate_sparing_cracks(ms, pts[prob > 0.02], int(face_budget))
    ms.compute_normal_per_vertex()
    topo = ms.get_topological_measures()
    lap("clean")

    step("transfer")
    m = ms.current_mesh()
    verts, faces = m.vertex_matrix(), m.face_matrix()
    vnormals = m.vertex_normal_matrix()
    moved = transfer_scalars(pts, verts, data["scalars"], data["colors"], k=transfer_k, radius=2.0 * h)
    scalars = dict(moved["scalars"])
    scalars["support_dist"] = moved["support_dist"]
    prob = scalars.get("crack_prob")
    cid = scalars.get("crack_id")
    if prob is not None:
        weighted, thresholded, by_id = crack_areas(verts, faces, np.asarray(prob, np.float64),
                                                   None if cid is None else np.asarray(cid))
    else:
        weighted, thresholded, by_id = 0.0, 0.0, {}
    comments = [f"units {units}", f"damagemap mesh from {cloud_ply.name}",
                f"screened Poisson depth {depth}, spacing {h:.6g}"]
    write_ply(out_ply, verts, normals=vnormals, colors=moved["colors"], scalars=scalars, faces=faces,
              comments=comments)
    lap("transfer_write")
    return MeshSummary(
        path=out_ply, units=units, n_points=len(pts), spacing=h, depth=depth, normals_estimated=bool(estimated),
        n_vertices=len(verts), n_faces=len(faces), faces_poisson=int(faces_poisson), two_manifold=bool(
            topo["is_mesh_two_manifold"]), boundary_edges=int(topo["boundary_edges"]),
        area=float(triangle_areas(verts, faces).sum()), crack_area=weighted, crack_area_thresholded=thresholded,
        crack_area_by_id=by_id, timings_s=timings, faces_crack_refinement=int(refined), **removed)
