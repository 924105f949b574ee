"""A crack over an edge on a field-like depth: the edge rounded, a facet tilted.

The box corner of test_measure_3d (face A: x = 0, face B: y = 0, edge: the z axis), but the depth
maps see the edge **rounded** (a quarter cylinder of radius ``R`` between the faces), as a radiance
field renders it, while the masks show the crack painted on the sharp corner. The sharp two-facet
patch then lies up to ``R (sqrt 2 - 1)`` outside the rounded cloud along the edge: before
``fill_gaps`` the grid lost its cells there and the L crack was cut in two at the edge, only the
longer leg measured (0.15 of 0.29 m).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from damagemap.cameras import Camera
from damagemap.measure import MeasureParams, fit_patch, measure_cracks
from damagemap.measure.surface import fill_gaps
from damagemap.measure.sweep import hinged, sweep_patch
from test_measure_3d import _crack_distance, _unfolded, corner_views

R = 0.02  #: radius of the rounded edge in the depth maps (m)
L_CRACK = np.array([[0.2, 0.15], [0.2, 0.0], [0.1, -0.1]])  # (u, v): 0.15 m on A, 0.141 m on B
TRUE_LENGTH = 0.15 + math.hypot(0.1, 0.1)


def _hit_rounded(cam: Camera, uv_pix, r: float):
    """z-depth of the corner with its edge rounded to radius ``r`` (faces shortened by ``r``)."""
    o, d = cam.rays(uv_pix)
    best = np.full(len(d), np.inf)
    for axis in (0, 1):  # the flat parts: x = 0 for y <= -r, y = 0 for x <= -r
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[:, axis] / d[:, axis]
        p = o + t[:, None] * d
        other = p[:, 1 - axis]
        ok = (t > 0) & (other <= -r) & (other >= -0.4) & (p[:, 2] >= 0) & (p[:, 2] <= 0.5)
        best = np.where(ok & (t < best), t, best)
    c = np.array([-r, -r])  # the fillet: axis (x, y) = (-r, -r), the quarter facing +x, +y
    oc, dxy = o[:, :2] - c, d[:, :2]
    a, b, cc = np.sum(dxy * dxy, axis=1), 2 * np.sum(oc * dxy, axis=1), np.sum(oc * oc, axis=1) - r * r
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore"):
        for sign in (-1.0, 1.0):
            t = (-b + sign * np.sqrt(disc)) / (2 * a)
            p = o + t[:, None] * d
            ok = (disc >= 0) & (t > 0) & (p[:, 0] >= -r) & (p[:, 1] >= -r) & (p[:, 2] >= 0) & (p[:, 2] <= 0.5)
            best = np.where(ok & (t < best), t, best)
    return best


@pytest.fixture(scope="module")
def exact_views():
    """corner_views of the L crack (exact masks and depth)."""
    return corner_views(L_CRACK, np.full(3, 0.006))


@pytest.fixture(scope="module")
def rounded_views(exact_views):
    """The same views, their depth maps replaced by those of the rounded corner."""
    import dataclasses

    depths = []
    for cam in exact_views.cameras:
        z = _hit_rounded(cam, cam.pixel_centers().reshape(-1, 2), R)
        depths.append(np.where(np.isfinite(z), z, 0.0).reshape(cam.height, cam.width).astype(np.float32))
    return dataclasses.replace(exact_views, depths=depths)


def _measure(views, **params):
    from damagemap.fusion import points_from_depth, vote

    cloud = points_from_depth(views)
    return cloud, measure_cracks(cloud, vote(cloud.points, cloud.normals, views), views, params=MeasureParams(**params))


def test_fill_gaps_closes_a_band_not_the_outside():
    """A 3-cell band of missing cells between two kept halves is filled; the grid's outer cells
    beyond the kept ones, and a wide gap, are not."""
    shape = (20, 30)
    keep = np.ones(shape, bool)
    keep[:, 14:17] = False  # narrow band (3 cells)
    keep[:, 26:] = False  # outside: nothing kept beyond
    flat = np.arange(shape[0] * shape[1])
    out = fill_gaps(flat, keep.ravel(), shape, radius_cells=3).reshape(shape)
    assert out[:, 14:17].all() and not out[:, 26:].any()
    wide = np.ones(shape, bool)
    wide[:, 8:22] = False  # 14 cells: wider than 2 x 3
    assert not fill_gaps(flat, wide.ravel(), shape, radius_cells=3).reshape(shape)[:, 12:18].any()
    assert (fill_gaps(flat, keep.ravel(), shape, radius_cells=0) == keep.ravel()).all()


@settings(max_examples=40, deadline=None)
@given(h=st.integers(1, 60), w=st.integers(1, 60), r=st.floats(0.0, 20.0), density=st.floats(0.0, 1.0),
       drop=st.floats(0.0, 1.0), seed=st.integers(0, 2 ** 31 - 1))
def test_fill_gaps_is_ndimage_closing(h, w, r, density, drop, seed):
    """The OpenCV closing in ``fill_gaps`` keeps exactly the cells of scipy.ndimage's binary
    closing (the definition; ndimage held 260 MB for one wall crack) of the edge-padded grid, on
    any grid, radius and subset of valid cells."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    shape = (h, w)
    flat = np.flatnonzero(rng.random(h * w) >= drop * 0.5)  # the grid's valid cells
    keep = rng.random(len(flat)) < density
    out = fill_gaps(flat, keep, shape, radius_cells=r)
    k = int(np.ceil(r))
    if k < 1 or len(flat) == 0:
        assert (out == keep).all()
        return
    img = np.zeros(h * w, bool)
    img[flat[keep]] = True
    yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
    ref = ndimage.binary_closing(np.pad(img.reshape(shape), k, mode="edge"), structure=xx ** 2 + yy ** 2 <= k * k)
    assert (out == (keep | ref[k:-k, k:-k].ravel()[flat])).all()


def test_l_crack_over_a_rounded_edge_is_measured_whole(rounded_views):
    """The rounded cloud leaves a band of cells along the edge with no cloud within 2 spacings;
    with the gap filled the L crack is one crack of both legs, its true length to 3 %."""
    cloud, res = _measure(rounded_views)
    c = max(res.cracks, key=lambda k: k.length_m)
    assert c.faces == 2
    assert c.length_m == pytest.approx(TRUE_LENGTH, rel=0.03)
    assert c.mean_width_m == pytest.approx(0.006, abs=0.0006)
    uv = _unfolded(c.polyline)
    assert np.median(np.abs(_crack_distance(uv, L_CRACK, np.zeros(3)))) < 0.002
    # the old rule (no gap filling) cuts the crack at the edge: one leg, ~half the length
    _, old = _measure(rounded_views, fill_gap_m=0)
    longest = max(k.length_m for k in old.cracks)
    assert longest < 0.8 * TRUE_LENGTH


def test_sweep_turns_a_tilted_facet_back_about_the_edge(exact_views):
    """Facet B of the L crack's patch turned 8 deg about the edge (a facet fitted to a field's
    tilted floaters): the sweep's hinge passes turn it more than half-way back (measured: 8 ->
    4.0 deg; the offset and the tilt are swept in turn, two rounds, and the offset pass first
    absorbs part of the tilt); facet A stays within 1 deg."""
    views = exact_views
    rng = np.random.default_rng(3)
    a = np.stack([np.zeros(3000), -rng.uniform(0, 0.2, 3000), rng.uniform(0.05, 0.3, 3000)], axis=1)
    b = np.stack([-rng.uniform(0, 0.2, 3000), np.zeros(3000), rng.uniform(0.05, 0.3, 3000)], axis=1)
    nrm = np.concatenate([np.tile([1.0, 0, 0], (3000, 1)), np.tile([0, 1.0, 0], (3000, 1))])
    s = np.linspace(0, 0.15, 150)
    t = np.linspace(0, 0.1, 100)
    crack = np.concatenate([np.stack([np.zeros_like(s), -s, np.full_like(s, 0.2)], axis=1),
                            np.stack([-t, np.zeros_like(t), 0.2 - t], axis=1)])
    patch = fit_patch(np.concatenate([a, b]), nrm, crack_points=crack)
    assert patch.n_facets == 2 and patch.normals[1] @ [0, 1.0, 0] > 0.999
    tilted = hinged(patch, 1, math.radians(8.0))
    assert math.degrees(math.acos(tilted.normals[1] @ [0, 1.0, 0])) == pytest.approx(8.0, abs=1e-6)
    found, _ = sweep_patch(tilted, crack, views, spacing=0.002, rel_range=0.05)
    assert math.degrees(math.acos(min(1.0, found.normals[1] @ [0, 1.0, 0]))) < 4.5
    assert math.degrees(math.acos(min(1.0, found.normals[0] @ [1.0, 0, 0]))) < 1.0
    # the unfolded frame stays isometric: a point 0.1 m into facet B maps 0.1 m from the edge
    p, _ = found.to_3d(np.array([[0.2, -0.1]]))
    assert np.hypot(p[0, 0], p[0, 1]) == pytest.approx(0.1, abs=0.002)


def _floater_views(exact_views, r: float, lift: float):
    """Depth of the corner rounded to radius ``r``, face B's flat part seen ``lift`` (m) in front
    of itself (y = lift for x <= -r: floaters, as the demo field showed on the pier's +y face)."""
    import dataclasses

    depths = []
    for cam in exact_views.cameras:
        pix = cam.pixel_centers().reshape(-1, 2)
        z = _hit_rounded(cam, pix, r)
        o, d = cam.rays(pix)  # d's optical-axis component is 1: t is the z-depth
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (lift - o[:, 1]) / d[:, 1]
        p = o + t[:, None] * d
        on_b = (t > 0) & (p[:, 0] <= -r) & (p[:, 0] >= -0.4) & (p[:, 2] >= 0) & (p[:, 2] <= 0.5)
        z = np.where(on_b, np.minimum(np.where(np.isfinite(z), z, np.inf), t), z)
        depths.append(np.where(np.isfinite(z), z, 0.0).reshape(cam.height, cam.width).astype(np.float32))
    return dataclasses.replace(exact_views, depths=depths)


def test_cloud_along_normal_finds_a_cloud_in_front_or_behind():
    """A cell counts as over the cloud when the cloud lies within 2 spacings of its normal line,
    up to FOOTPRINT_DEPTH_SPACINGS spacings in front or behind; not farther, not beside it."""
    from scipy.spatial import cKDTree

    from damagemap.measure.grid import FOOTPRINT_DEPTH_SPACINGS, cloud_along_normal

    sp = 0.002
    g = np.arange(-0.02, 0.0201, sp)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    cloud = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    tree = cKDTree(cloud)
    depth = FOOTPRINT_DEPTH_SPACINGS * sp
    cells = np.array([[0.0, 0.0, 0.5 * depth], [0.0, 0.0, -depth], [0.0, 0.0, depth + 2.5 * sp],
                      [0.03, 0.0, 2 * sp], [0.0, 0.0, 0.0]])
    nrm = np.tile([0.0, 0.0, 1.0], (len(cells), 1))
    todo = np.array([True, True, True, True, False])
    assert cloud_along_normal(tree, cells, nrm, todo, spacing=sp).tolist() == [True, True, False, False, False]


def test_crack_over_a_rounded_edge_behind_floaters_is_measured_whole(exact_views, monkeypatch):
    """The edge rounded to 30 mm and face B's cloud 5 mm in front of it: the sweep puts facet B
    back on the face, so along the rounded part its cells lie more than 2 spacings off the cloud,
    and so do the fitted patch's cells at the same (u, v) (the fitted facet B is pulled in by the
    rounding). Cells over the cloud along their normal keep them: the L crack is one crack of its
    true length. Without that rule (the demo's crack 2 lost its 130 mm leg on the pier's +y face,
    -24 %) it is cut at the edge."""
    from damagemap.measure import grid

    views = _floater_views(exact_views, 0.03, 0.005)
    cloud, res = _measure(views, sweep_rel=0.05)
    c = max(res.cracks, key=lambda k: k.length_m)
    assert len(res.cracks) == 1 and c.faces == 2
    assert c.length_m == pytest.approx(TRUE_LENGTH, rel=0.03)
    monkeypatch.setattr(grid, "FOOTPRINT_DEPTH_SPACINGS", 0)
    _, old = _measure(views, sweep_rel=0.05)
    assert max(k.length_m for k in old.cracks) < 0.6 * TRUE_LENGTH


def test_cells_whose_cloud_turns_away_are_voted_with_its_normal():
    """surface_normals: a cell over a cloud that turns less than ``turn_deg`` from its facet keeps
    the facet's normal; one turned more (a rounded edge, the next face) takes the cloud's mean
    normal; a cell with no cloud within 3 spacings keeps its facet's."""
    from scipy.spatial import cKDTree

    from damagemap.measure.grid import surface_normals

    sp = 0.002
    pts, nrm = [], []
    for k, deg in enumerate((10.0, 45.0, 90.0)):  # how far the cloud's normals turn under cells 0, 1, 2
        a = np.radians(deg)
        for d in np.linspace(-sp, sp, 3):
            pts.append([0.0, 0.1 * k + d, 0.0])
            nrm.append([np.cos(a), np.sin(a), 0.0])
    tree, cloud_nrm = cKDTree(np.array(pts)), np.array(nrm, np.float32)
    cells = np.array([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.2, 0.0], [0.0, 0.5, 0.0]])
    facet = np.tile([1.0, 0.0, 0.0], (4, 1))
    out = surface_normals(tree, cloud_nrm, cells, facet, spacing=sp, turn_deg=30.0)
    assert np.allclose(out[[0, 3]], facet[[0, 3]])
    assert np.allclose(out[1], [np.cos(np.radians(45)), np.sin(np.radians(45)), 0.0], atol=1e-6)
    assert np.allclose(out[2], [0.0, 1.0, 0.0], atol=1e-6)
    assert np.allclose(surface_normals(tree, cloud_nrm, cells, facet, spacing=sp, turn_deg=50.0)[1], facet[1])
