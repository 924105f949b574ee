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
Taubin smoothing -> subdivision of the faces around crack points to ~ one spacing -> optional
quadric decimation to ``face_budget``, with the crack band weighted to collapse last -> transfer
scalars from the cloud (pymeshlab moves only quality/colour/normal). The decimated mesh is never
subdivided again (its non-manifold vertices crash pymeshlab's subdivision).
Every length parameter defaults to a multiple of the cloud spacing (points per area, see
:func:`cloud_spacing`); the Poisson octree depth defaults to the one whose finest cell is about
one spacing.

Parts, in pipeline order (each re-exported here, so ``damagemap.export.mesh`` stays the one import):
:mod:`~damagemap.export.mesh_cloud` (spacing, Poisson depth, normals),
:mod:`~damagemap.export.mesh_cleanup` (pymeshlab clean-up, crack-band refinement, decimation),
:mod:`~damagemap.export.mesh_scalars` (scalar transfer, crack areas). This module reads the cloud,
runs Poisson and the parts in order, and writes the mesh.
"""

from __future__ import annotations

import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from damagemap.errors import InputError
from damagemap.export.mesh_cleanup import (CRACK_POINT_FLOOR, MAX_HOLE_EDGES, clean_up, decimate_sparing_cracks,
                                           refine_crack_band, repair_manifold)
from damagemap.export.mesh_cloud import (MAX_DEFAULT_DEPTH, MIN_DEPTH, cloud_spacing, estimate_normals,
                                         local_spacing, poisson_depth)
from damagemap.export.mesh_scalars import CRACK_THRESHOLD, area_above, crack_areas, transfer_scalars, triangle_areas
from damagemap.export.ply import read_ply, write_ply

__all__ = ["CRACK_THRESHOLD", "MAX_DEFAULT_DEPTH", "MAX_HOLE_EDGES", "MIN_DEPTH", "MeshSummary", "area_above",
           "cloud_spacing", "crack_areas", "estimate_normals", "local_spacing", "make_mesh", "make_mesh_isolated",
           "poisson_depth", "transfer_scalars", "triangle_areas"]

MIN_POINTS = 200  # screened Poisson needs a few points per octree cell over the whole extent
MIN_EXTENT_IN_SPACINGS = 12.0  # below this the octree is too coarse to hold any surface detail
HALO = 2.0  # spacings around crack points that the decimation spares (see decimate_sparing_cracks)
SPARSE_FACTOR = 2.0  # local spacing above this x the median: a sparsely seen region, not a hole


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


def make_mesh_isolated(cloud_ply: str | Path, out_ply: str | Path, *, progress=None, **options) -> MeshSummary:
    """:func:`make_mesh` in a child process (:mod:`damagemap.isolate`): a crash inside pymeshlab
    raises :class:`~damagemap.isolate.NativeCrash` naming the cloud, and ``out_ply`` is not written
    (its writer is atomic). The CLI and the demo mesh through this; ~1 s of process start-up."""
    from damagemap.isolate import call_isolated

    return call_isolated(make_mesh, cloud_ply, out_ply, what=f"meshing {cloud_ply}", progress=progress, **options)


def make_mesh(cloud_ply: str | Path, out_ply: str | Path, *, depth: int | None = None,
              face_budget: int | None = None, smooth: bool = False, smooth_steps: int = 10,
              support_factor: float = 2.0, min_component_fraction: float = 0.01,
              spacing: float | None = None, refine_cracks: bool = True, transfer_k: int = 1,
              threads: int = 1, progress=None) -> MeshSummary:
    """Reconstruct a clean mesh from ``cloud_ply`` and write it to ``out_ply``.

    Args:
        depth: screened Poisson octree depth (default: finest cell ~ one cloud spacing, 5..9).
        face_budget: decimate (quadric edge collapse) to at most this many faces, last; when the
            cloud has ``scalar_crack_prob``, the vertices nearest crack points are weighted x100 so
            the (refined) crack band collapses last.
        smooth: apply Taubin smoothing (``smooth_steps`` iterations, lambda 0.5, mu -0.53).
        support_factor: faces with a vertex farther than this many spacings from the nearest cloud
            point go (the median spacing; the local one where it is > 2x coarser).
        min_component_fraction: components with fewer faces than this fraction of the mesh go.
        spacing: cloud spacing in scene units (default: :func:`cloud_spacing`).
        refine_cracks: subdivide faces around crack points to ~ one spacing, so that a crack
            narrower than the Poisson cell keeps its outline and its thresholded area (before any
            decimation to ``face_budget``).
        transfer_k: cloud points per vertex for float scalars and colours: 1 = the nearest (keeps a
            crack narrower than the cloud spacing sharp), k > 1 = inverse-distance weights (smoother,
            but it dilutes thin cracks below 0.5: see docs/benchmarks/mesh.md).
        threads: screened Poisson's threads. 1 (the default) gives the same mesh on every run; 2
            made the pier's Poisson 1.5x faster (36 -> 24 s) but its face count varied between runs
            (581,064 / 580,990; docs/benchmarks/mesh.md).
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
    removed = clean_up(ms, pts, support=support_factor * local, min_component_fraction=min_component_fraction)
    if ms.current_mesh().face_number() == 0:
        raise InputError(f"no surface left after clean-up: every Poisson face lies farther than "
                         f"{support_factor:g} x spacing ({support_factor * h:.4g} {units}) from the cloud", cloud_ply)
    if smooth:
        ms.apply_coord_taubin_smoothing(lambda_=0.5, mu=-0.53, stepsmoothnum=int(smooth_steps))
    prob = data["scalars"].get("crack_prob")
    prob = None if prob is None else np.asarray(prob, np.float64)
    refined = 0
    if refine_cracks and prob is not None:
        # on the clean Poisson mesh, never on a decimated one: decimation leaves non-manifold vertices
        # that pymeshlab's subdivision crashes on, and its large faces need many subdivision rounds
        refined = refine_crack_band(ms, pts, prob, spacing=h)
    if face_budget and ms.current_mesh().face_number() > face_budget:
        if prob is not None:
            decimate_sparing_cracks(ms, pts[prob > CRACK_POINT_FLOOR], int(face_budget), halo=HALO * h)
        else:
            ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(face_budget), preservenormal=True,
                                                        preserveboundary=True, planarquadric=True, autoclean=True)
            repair_manifold(ms)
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
