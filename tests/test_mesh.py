"""damagemap.export.mesh: Poisson mesh of a box cloud with a crack stripe of known area.

The cloud: points uniform on the surface of a 0.6 x 0.4 x 0.3 m box with outward normals; on the
front face (z = +0.15) a straight stripe of width ``w`` and length ``L`` has crack_prob 1 and
crack_id 0, everything else 0 and -1. Truth: crack area L x w on the surface.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from damagemap.errors import InputError
from damagemap.export.mesh import area_above, cloud_spacing, make_mesh, triangle_areas
from damagemap.export.ply import load_polydata, read_ply, write_ply

BOX = (0.6, 0.4, 0.3)
STRIPE = {"start": (-0.2, -0.05), "end": (0.2, 0.05), "width": 0.03}


def _stripe_distance(xy: np.ndarray, start, end) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(start), np.asarray(end)
    d = b - a
    t = (xy - a) @ d / (d @ d)
    foot = a + np.clip(t, 0, 1)[:, None] * d
    return np.linalg.norm(xy - foot, axis=1), t


def box_cloud(n: int = 20000, *, seed: int = 0, size=BOX, stripes=(STRIPE,)):
    """(points, normals, colors, scalars) for a box surface with crack stripes on its front.

    Stripe i has crack_id i; ``stripes`` are dicts with start, end (x, y on the front) and width.
    """
    rng = np.random.default_rng(seed)
    half = np.asarray(size) / 2
    pts, nrm = [], []
    sides = [(ax, s) for ax in range(3) for s in (1, -1)]
    areas = np.array([4 * np.prod(np.delete(half, ax)) for ax, _ in sides])
    for (ax, s), c in zip(sides, rng.multinomial(n, areas / areas.sum())):
        p = rng.uniform(-half, half, (c, 3))
        p[:, ax] = s * half[ax]
        q = np.zeros((c, 3))
        q[:, ax] = s
        pts.append(p)
        nrm.append(q)
    pts, nrm = np.vstack(pts), np.vstack(nrm)
    front = pts[:, 2] > half[2] - 1e-9
    crack_id = np.full(len(pts), -1, np.int32)
    for i, stripe in enumerate(stripes):
        dist, t = _stripe_distance(pts[:, :2], stripe["start"], stripe["end"])
        crack_id[front & (dist <= stripe["width"] / 2) & (t >= 0) & (t <= 1)] = i
    crack = crack_id >= 0
    colors = np.full((len(pts), 3), 170, np.uint8)
    colors[crack] = (40, 40, 40)
    scalars = {"crack_prob": crack.astype(np.float32), "views": rng.integers(3, 9, len(pts)).astype(np.int32),
               "crack_id": crack_id}
    return pts, nrm, colors, scalars


def stripe_area(stripe=STRIPE) -> float:
    return float(np.linalg.norm(np.subtract(stripe["end"], stripe["start"])) * stripe["width"])


@pytest.fixture(scope="module")
def box_ply(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "cloud.ply"
    pts, nrm, col, sc = box_cloud()
    write_ply(path, pts, normals=nrm, colors=col, scalars=sc, comments=["units m"])
    return path


@pytest.fixture(scope="module")
def box_mesh(box_ply):
    out = box_ply.parent / "mesh.ply"
    return make_mesh(box_ply, out), out


def test_mesh_is_a_clean_closed_box(box_mesh):
    summary, out = box_mesh
    assert summary.two_manifold and summary.boundary_edges == 0
    area_true = 2 * (BOX[0] * BOX[1] + BOX[0] * BOX[2] + BOX[1] * BOX[2])
    assert summary.area == pytest.approx(area_true, rel=0.05)
    data = read_ply(out)
    assert len(data["faces"]) == summary.n_faces > 1000
    # every vertex lies close to the true box surface
    half = np.asarray(BOX) / 2
    off = np.abs(np.abs(data["points"]) - half).min(axis=1)
    assert np.percentile(off, 95) < 1.0 * summary.spacing


def test_mesh_carries_crack_scalars_and_area(box_mesh):
    summary, out = box_mesh
    data = read_ply(out)
    assert {"crack_prob", "crack_id", "views", "support_dist"} <= set(data["scalars"])
    assert data["colors"] is not None and data["normals"] is not None
    assert data["scalars"]["crack_id"].dtype.kind == "i"
    assert set(np.unique(data["scalars"]["crack_id"])) == {-1, 0}
    truth = stripe_area()
    assert summary.crack_area == pytest.approx(truth, rel=0.15)
    assert summary.crack_area_thresholded == pytest.approx(truth, rel=0.15)
    assert summary.crack_area_by_id[0] == pytest.approx(truth, rel=0.25)
    # second reader: pyvista through damagemap's loader keeps the scalars
    poly = load_polydata(out)
    assert poly.n_cells == summary.n_faces and "crack_prob" in poly.point_data


def test_open_wall_is_trimmed_and_decimated(tmp_path):
    """One face of the box only: Poisson grows a skirt past its edges, low-support trimming cuts it."""
    pts, nrm, col, sc = box_cloud(8000, seed=1)
    front = pts[:, 2] > BOX[2] / 2 - 1e-9
    cloud = tmp_path / "wall.ply"
    write_ply(cloud, pts[front], normals=nrm[front], scalars={k: v[front] for k, v in sc.items()})
    untrimmed = make_mesh(cloud, tmp_path / "skirt.ply", support_factor=100.0)
    summary = make_mesh(cloud, tmp_path / "wall_mesh.ply", face_budget=2000, smooth=True)
    wall = BOX[0] * BOX[1]
    assert untrimmed.area > 1.5 * wall
    assert summary.faces_low_support > 500
    assert summary.n_faces <= 2000
    assert summary.area == pytest.approx(wall, rel=0.1)
    assert summary.boundary_edges > 0
    assert summary.crack_area == pytest.approx(stripe_area(), rel=0.3)


def test_crack_narrower_than_the_cells_keeps_its_area(tmp_path):
    """A 4 mm stripe on a depth-6 mesh (~1 cm cells): refinement around crack points and
    nearest-point transfer keep its thresholded area near the cloud's own (~6 % low here)."""
    thin = {"start": (-0.2, -0.05), "end": (0.2, 0.05), "width": 0.004}
    pts, nrm, col, sc = box_cloud(20000, stripes=(thin,))
    cloud = tmp_path / "thin.ply"
    write_ply(cloud, pts, normals=nrm, colors=col, scalars=sc)
    truth = stripe_area(thin)
    plain = make_mesh(cloud, tmp_path / "plain.ply", depth=6, refine_cracks=False, transfer_k=4)
    refined = make_mesh(cloud, tmp_path / "refined.ply", depth=6)
    assert refined.faces_crack_refinement > 300
    assert refined.crack_area_thresholded == pytest.approx(truth, rel=0.2)
    assert plain.crack_area_thresholded < 0.6 * truth  # coarse faces + IDW dilute it below 0.5
    assert refined.two_manifold and refined.boundary_edges == 0


def test_face_budget_keeps_the_refined_thin_crack(tmp_path):
    """With a face budget the crack band is refined on the Poisson mesh and the decimation spares
    it and a 2-spacing ring around it: at a third of the faces the thin stripe keeps the areas of
    the unbudgeted mesh and the mesh stays two-manifold. Refining after the decimation (before
    session 10) lost 30-40 % of the area and left the mesh open; sparing the band without the ring
    inflated it by 50 % (faces from crack vertices far into the clean surface)."""
    thin = {"start": (-0.2, -0.05), "end": (0.2, 0.05), "width": 0.004}
    pts, nrm, col, sc = box_cloud(20000, stripes=(thin,))
    cloud = tmp_path / "thin.ply"
    write_ply(cloud, pts, normals=nrm, colors=col, scalars=sc)
    truth = stripe_area(thin)
    full = make_mesh(cloud, tmp_path / "full.ply", depth=6)
    budget = full.n_faces // 3
    small = make_mesh(cloud, tmp_path / "small.ply", depth=6, face_budget=budget)
    assert small.n_faces <= budget
    assert small.faces_crack_refinement == full.faces_crack_refinement > 300
    assert small.two_manifold and small.boundary_edges == 0
    assert small.crack_area == pytest.approx(full.crack_area, rel=0.05)
    assert small.crack_area_thresholded == pytest.approx(full.crack_area_thresholded, rel=0.05)
    assert full.crack_area_thresholded == pytest.approx(truth, rel=0.2)


def test_missing_normals_are_estimated(tmp_path):
    pts, _, _, sc = box_cloud(6000, seed=2)
    cloud = tmp_path / "nonormals.ply"
    write_ply(cloud, pts, scalars=sc)
    summary = make_mesh(cloud, tmp_path / "m.ply")
    assert summary.normals_estimated
    area_true = 2 * (BOX[0] * BOX[1] + BOX[0] * BOX[2] + BOX[1] * BOX[2])
    assert summary.area == pytest.approx(area_true, rel=0.1)


def test_empty_and_sparse_clouds_are_input_errors(tmp_path):
    empty = tmp_path / "empty.ply"
    write_ply(empty, np.zeros((0, 3)))
    with pytest.raises(InputError, match="no points") as err:
        make_mesh(empty, tmp_path / "out.ply")
    assert "empty.ply" in str(err.value)
    sparse = tmp_path / "sparse.ply"
    rng = np.random.default_rng(0)
    write_ply(sparse, rng.uniform(0, 1, (50, 3)))
    with pytest.raises(InputError, match="too sparse.*spacing"):
        make_mesh(sparse, tmp_path / "out.ply")
    assert not (tmp_path / "out.ply").exists()


def test_spacing_of_a_grid():
    g = np.stack(np.meshgrid(np.arange(20), np.arange(20), [0.0]), -1).reshape(-1, 3) * 0.005
    assert cloud_spacing(g) == pytest.approx(0.005, rel=0.05)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=3, max_size=3), st.floats(0.01, 0.99))
def test_area_above_matches_sampling(values, threshold):
    """The closed-form area of {f >= t} on a linear triangle equals a dense barycentric sample."""
    verts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    faces = np.array([[0, 1, 2]])
    vals = np.asarray(values)
    assume(np.min(np.abs(vals - threshold)) > 1e-3)  # ties at the level set have measure zero
    exact = area_above(vals, faces, triangle_areas(verts, faces), threshold)[0]
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 1, (2, 200_000))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]  # uniform on the triangle
    f = (1 - u - v) * vals[0] + u * vals[1] + v * vals[2]
    assert exact == pytest.approx(0.5 * np.mean(f >= threshold), abs=0.005)


def _bowtie():
    """Two 8-triangle fans meeting only at their shared centre vertex 0: a non-manifold vertex."""
    a = np.linspace(0, 2 * np.pi, 9)[:-1]
    verts = np.vstack([[0.0, 0.0, 0.0], np.c_[np.cos(a), np.sin(a), 0 * a], np.c_[0 * a, np.cos(a), 1 + np.sin(a)]])
    ring = np.arange(8)
    faces = np.vstack([np.c_[0 * ring, 1 + ring, 1 + (ring + 1) % 8], np.c_[0 * ring, 9 + ring, 9 + (ring + 1) % 8]])
    return verts, faces


def test_crack_refinement_repairs_non_manifold_input_first():
    """pymeshlab's midpoint subdivision crashed the process (SIGSEGV) on a decimated pier mesh with
    non-manifold vertices (session 9, `mesh.py` benchmark at a 200k face budget): the refinement now
    repairs its input and only then subdivides, so its output is two-manifold."""
    import pymeshlab

    from damagemap.export.mesh_cleanup import refine_crack_band

    verts, faces = _bowtie()
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=verts, face_matrix=faces))
    assert not ms.get_topological_measures()["is_mesh_two_manifold"]
    added = refine_crack_band(ms, verts, np.ones(len(verts)), spacing=0.05)
    assert added > 1000
    assert ms.get_topological_measures()["is_mesh_two_manifold"]
