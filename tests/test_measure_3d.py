"""3-D measurement: instances, facets, unfolding over an edge, end to end with fusion.

The hand-made scene is a convex box corner: face A is the plane x = 0 (y <= 0, normal +x), face B
the plane y = 0 (x <= 0, normal +y), their edge the z axis. A crack is a polyline in the
*unfolded* surface coordinates (u = z up the edge, v = -y on face A, v = x on face B, so v < 0 is
face B): the geodesic (on-surface) distance of a surface point to it is the plane distance in
(u, v). Views are ray-cast against the two faces with 3 x 3 supersampling, so the masks hold the
true area coverage and the depth maps the true z-depth.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from damagemap.cameras import Camera, look_at
from damagemap.measure import MeasureParams, fit_patch, measure_cracks, orientation_deg


def _unfolded(points):
    """(N, 3) surface points -> (N, 2) (u, v); NaN rows stay NaN."""
    on_a = points[:, 0] >= points[:, 1]  # x = 0 face has x >= y
    v = np.where(on_a, -points[:, 1], points[:, 0])
    return np.stack([points[:, 2], v], axis=-1)


def _hit(cam: Camera, uv_pix):
    o, d = cam.rays(uv_pix)
    best = np.full(len(d), np.inf)
    pts = np.full((len(d), 3), np.nan)
    for axis in (0, 1):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[:, axis] / d[:, axis]
        p = o + t[:, None] * d
        other = p[:, 1 - axis]
        ok = (t > 0) & (other <= 0) & (other >= -0.4) & (p[:, 2] >= 0) & (p[:, 2] <= 0.5) & (t < best)
        best = np.where(ok, t, best)
        pts[ok] = p[ok]
    return pts, best  # best = z-depth (directions have unit optical-axis component)


def _crack_distance(uv, crack_uv, widths):
    from scipy.spatial import cKDTree

    arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(crack_uv, axis=0), axis=1))])
    s = np.linspace(0, arc[-1], int(arc[-1] / 1e-4) + 2)
    dense = np.stack([np.interp(s, arc, crack_uv[:, k]) for k in (0, 1)], axis=-1)
    wd = np.interp(s, arc, widths)
    ok = np.all(np.isfinite(uv), axis=1)
    out = np.full(len(uv), np.inf)
    dist, idx = cKDTree(dense).query(uv[ok])
    out[ok] = dist - 0.5 * wd[idx]
    # blunt ends: nothing beyond the end tangents
    t0 = (crack_uv[1] - crack_uv[0]) / np.linalg.norm(crack_uv[1] - crack_uv[0])
    t1 = (crack_uv[-1] - crack_uv[-2]) / np.linalg.norm(crack_uv[-1] - crack_uv[-2])
    beyond = ((uv - crack_uv[0]) @ t0 < 0) | ((uv - crack_uv[-1]) @ t1 > 0)
    out[beyond] = np.inf
    return out


def corner_views(crack_uv, widths, *, n_views=6, size=(200, 160), ss=3):
    """ViewSet of the box corner with a crack of ``widths`` (m) along ``crack_uv`` (K, 2)."""
    from damagemap.fusion import ViewSet

    w, h = size
    f = 0.5 / 0.002  # 2 mm per pixel at 0.5 m
    cams, probs, depths = [], [], []
    for k in range(n_views):
        az = math.radians(15 + 60 * k / max(n_views - 1, 1))  # between +x (face A) and +y (face B)
        eye = np.array([0.5 * math.cos(az), 0.5 * math.sin(az), 0.2 + 0.08 * (k % 3 - 1)])
        target = np.array([-0.03 * math.sin(az), -0.03 * math.cos(az), 0.2])
        cam = Camera(w, h, f, f, w / 2, h / 2, look_at(eye, target))
        prob, depth = render_view(cam, crack_uv, widths, ss=ss)
        cams.append(cam)
        probs.append(prob)
        depths.append(depth)
    return ViewSet(cams, probs, depths, None, [f"v{k}" for k in range(n_views)])


def render_view(cam, crack_uv, widths, *, ss=3):
    """One view of the box corner: the crack's exact coverage of each pixel (``ss`` x ``ss``
    supersampled), (H, W), and the true depth, (H, W), 0 where the ray misses the box."""
    centres = cam.pixel_centers().reshape(-1, 2)
    off = (np.arange(ss) + 0.5) / ss - 0.5
    cover = np.zeros(len(centres))
    for du in off:
        for dv in off:
            pts, _ = _hit(cam, centres + [du, dv])
            cover += _crack_distance(_unfolded(pts), crack_uv, widths) <= 0
    _, z = _hit(cam, centres)
    shape = (cam.height, cam.width)
    return (cover / ss ** 2).reshape(shape), np.where(np.isfinite(z), z, 0.0).reshape(shape)


def _measure(views, **params):
    from damagemap.fusion import points_from_depth, vote

    cloud = points_from_depth(views)
    votes = vote(cloud.points, cloud.normals, views)
    return cloud, measure_cracks(cloud, votes, views, params=MeasureParams(**params))


@pytest.fixture(scope="module")
def l_crack():
    """L-shaped crack: 0.15 m horizontal on face A to the edge, then 0.1414 m at 45 deg down
    face B; 6 mm wide."""
    crack = np.array([[0.2, 0.15], [0.2, 0.0], [0.1, -0.1]])
    views = corner_views(crack, np.full(3, 0.006))
    return crack, _measure(views), views


def test_l_crack_over_an_edge_is_one_crack_of_both_legs(l_crack):
    crack, (cloud, res), _ = l_crack
    true_len = 0.15 + math.hypot(0.1, 0.1)
    assert len(res.cracks) == 1
    c = res.cracks[0]
    assert c.faces == 2
    assert c.length_m == pytest.approx(true_len, rel=0.02)
    assert c.mean_width_m == pytest.approx(0.006, abs=0.0003)
    assert c.mean_width_dt_m == pytest.approx(0.006, abs=0.0015)  # quantised to +-1 cell
    # the polyline lies on the surface (within a millimetre of face A or face B) and near the crack
    poly = c.polyline
    assert np.all(np.minimum(np.abs(poly[:, 0]), np.abs(poly[:, 1])) < 0.001)
    uv = _unfolded(poly)
    assert np.median(np.abs(_crack_distance(uv, crack, np.zeros(3)))) < 0.001
    assert c.width_profile_m.shape == (len(poly),)
    # std error of the fused width over the views + integration quantisation: finite, sub-mm, and
    # at least the quantisation term (0.25 cell / sqrt(12))
    assert 0.25 * 0.001 / math.sqrt(12) * 0.9 < c.width_uncertainty_m < 0.001
    assert c.width_class == ">0.4 mm" and c.n_views >= 3
    assert (res.point_crack_id == 0).sum() == c.n_points > 0
    d = c.to_dict()
    json.dumps(d)
    assert {"id", "length_m", "mean_width_m", "max_width_m", "width_uncertainty_m", "orientation_deg",
            "centroid", "normal", "polyline", "n_points", "n_views", "width_class"} <= set(d)


def test_grid_cell_twice_as_coarse_same_length_and_width(l_crack):
    """The grid is a sampling of the surface, not a unit: cells twice as large (~2 mm instead of
    ~1 mm) measure the same crack, in metres."""
    _, (cloud, fine), views = l_crack
    _, coarse = _measure(views, grid_cell_m=cloud.spacing_m)  # the default is spacing / 2
    (a,), (b,) = fine.cracks, coarse.cracks
    assert b.length_m == pytest.approx(a.length_m, rel=0.015)
    assert b.mean_width_m == pytest.approx(a.mean_width_m, abs=0.0002)


def test_crack_on_one_face_is_one_facet():
    crack = np.array([[0.15, 0.2], [0.25, 0.05]])  # face A only, rising at 45 deg
    cloud, res = _measure(corner_views(crack, np.array([0.004, 0.004]), n_views=5))
    (c,) = res.cracks
    assert c.faces == 1
    assert c.length_m == pytest.approx(math.hypot(0.1, 0.15), rel=0.02)
    assert c.mean_width_m == pytest.approx(0.004, abs=0.0003)
    assert c.normal @ [1.0, 0.0, 0.0] > 0.99
    # u = z, v = -y: the crack runs from (z .15, y -.2) to (z .25, y -.05); seen from +x, +y is
    # to the right, so it rises to the right at atan(0.1 / 0.15)
    assert c.orientation_deg == pytest.approx(math.degrees(math.atan2(0.1, 0.15)), abs=2.0)


def test_unfolding_is_an_isometry():
    rng = np.random.default_rng(0)
    a = np.stack([np.zeros(300), -rng.uniform(0, 0.3, 300), rng.uniform(0, 0.4, 300)], axis=-1)
    b = np.stack([-rng.uniform(0, 0.3, 300), np.zeros(300), rng.uniform(0, 0.4, 300)], axis=-1)
    normals = np.concatenate([np.tile([1.0, 0, 0], (300, 1)), np.tile([0, 1.0, 0], (300, 1))])
    patch = fit_patch(np.concatenate([a, b]), normals)
    assert patch.n_facets == 2
    uv = patch.to_2d(np.concatenate([a, b]))
    back, nrm = patch.to_3d(uv)
    assert np.allclose(back, np.concatenate([a, b]), atol=1e-9)
    assert np.allclose(nrm, normals, atol=1e-9)
    # distance from the edge is preserved on both faces (|v| = distance to the z axis)
    assert np.allclose(np.abs(uv[:, 1]), np.hypot(*np.concatenate([a, b])[:, :2].T), atol=1e-9)


def test_width_classes():
    from damagemap.measure import width_class

    assert width_class(0.00005) == "<=0.1 mm"
    assert width_class(0.00025) == "0.2-0.3 mm"
    assert width_class(0.0004) == "0.3-0.4 mm"
    assert width_class(0.005) == ">0.4 mm"
    assert width_class(0.00015, (0.15, 0.3)) == "<=0.15 mm"


def test_orientation_from_horizontal():
    n = np.array([0.0, -1.0, 0.0])  # a wall facing -y: seen from -y, +x is to the left
    assert orientation_deg(np.array([0.0, 0.0, 1.0]), n) == pytest.approx(90.0)
    assert orientation_deg(np.array([1.0, 0.0, 0.0]), n) % 180 == pytest.approx(0.0, abs=1e-9)


def test_empty_input_gives_zero_cracks():
    from damagemap.fusion import DenseCloud, VoteResult

    z = np.zeros(0, np.float32)
    cloud = DenseCloud(np.zeros((0, 3)), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), 0.002,
                       np.zeros(0, np.int32))
    res = measure_cracks(cloud, VoteResult(z, z.astype(np.int32), z, z, z), views=None)
    assert res.cracks == [] and res.point_crack_id.shape == (0,)


def _measure_scene(folder):
    from damagemap.evaluate import evaluate_cracks, format_table
    from damagemap.fusion import load_views, points_from_depth, vote
    from damagemap.scene import load_scene

    views = load_views(load_scene(folder))
    cloud = points_from_depth(views)
    votes = vote(cloud.points, cloud.normals, views)
    res = measure_cracks(cloud, votes, views, params=MeasureParams())
    truth = json.loads((folder / "gt.json").read_text())["cracks"]
    ev = evaluate_cracks([c.to_dict() for c in res.cracks], truth)
    print(format_table(ev))
    return res, truth, ev


@pytest.fixture(scope="module")
def pier16(tmp_path_factory):
    """The tiny pier (240x180, 4 mm per pixel, cracks 6-12 mm) with 16 views instead of 8: with 8,
    parts of the pier's faces are seen by no view at all (holes in the cloud several cm wide)."""
    from damagemap.synth import make_scene

    return make_scene(tmp_path_factory.mktemp("pier16"), kind="pier", seed=0, views=16, size=(240, 180),
                      test_views=0, gsd_m=0.004, crack_width_mm=(6.0, 12.0))


def test_pier_all_cracks_found_and_measured(pier16):
    res, truth, ev = _measure_scene(pier16)
    length_err = ev.median_abs_length_error_rel()
    width_err = ev.median_abs_mean_width_error_m()
    print(f"pier16: median |length error| {length_err * 100:.2f} %, median |width error| {width_err * 1e3:.3f} mm")
    assert ev.missed == 0 and ev.false_ids == []
    # a crack measured over two facets is one that truly crosses an edge (one of them only reaches
    # a few mm over it, under the 5 mm that counts as a facet)
    crosses = {m.measured_id: next(t["crosses_edge"] for t in truth if t["id"] == m.true_id) for m in ev.matches}
    assert all(crosses[c.id] for c in res.cracks if c.faces == 2)
    assert sum(c.faces == 2 for c in res.cracks) >= sum(t["crosses_edge"] for t in truth) - 1
    # 4 mm per pixel, 16 views: looser than the full-size benchmark (docs/benchmarks/measure.md)
    assert length_err < 0.03
    assert width_err < 0.0003


def test_tiny_pier_unseen_gaps_split_cracks_but_nothing_is_invented(tiny_pier):
    """With 8 views some crack stretches are seen by no view: those cracks come out in pieces.
    Every true crack is still found and every measured piece lies on a true crack."""
    from damagemap.evaluate import polyline_distance

    res, truth, ev = _measure_scene(tiny_pier)
    assert ev.missed == 0
    for c in res.cracks:
        assert min(polyline_distance(c.polyline, np.asarray(t["polyline"])) for t in truth) < 0.002
    # pieces never add up to more than the true crack
    for t in truth:
        pieces = [c.length_m for c in res.cracks
                  if polyline_distance(c.polyline, np.asarray(t["polyline"])) < 0.002]
        assert sum(pieces) < 1.03 * t["length_m"]


@pytest.mark.parametrize("on_b, facets", [(6, 1), (30, 2)])
def test_a_second_facet_needs_a_share_of_the_crack(on_b, facets):
    """A crack of 1,500 points on face A that ends at the edge: 6 of its points on face B (a
    field's noise at the edge; 0.4 %) do not make face B a facet of it, 30 (2 %) do."""
    rng = np.random.default_rng(5)
    a = np.stack([np.zeros(3000), -rng.uniform(0, 0.2, 3000), rng.uniform(0.05, 0.3, 3000)], axis=1)
    b = np.stack([-rng.uniform(0, 0.2, 3000), np.zeros(3000), rng.uniform(0.05, 0.3, 3000)], axis=1)
    nrm = np.concatenate([np.tile([1.0, 0, 0], (3000, 1)), np.tile([0, 1.0, 0], (3000, 1))])
    s = np.linspace(0.002, 0.15, 1500 - on_b)
    crack = np.concatenate([np.stack([np.zeros_like(s), -s, np.full_like(s, 0.2)], axis=1),
                            np.stack([-np.linspace(0.001, 0.004, on_b), np.zeros(on_b), np.full(on_b, 0.2)], axis=1)])
    patch = fit_patch(np.concatenate([a, b]), nrm, crack_points=crack)
    assert patch.n_facets == facets
    assert patch.normals[0] @ [1.0, 0, 0] > 0.999
    # the old rule (3 points, no share) took face B in both cases
    assert fit_patch(np.concatenate([a, b]), nrm, crack_points=crack, min_crack_share=0.0).n_facets == 2


@pytest.mark.parametrize("reach_b, facets", [(0.004, 1), (0.05, 2)])
def test_a_second_facet_needs_the_crack_to_reach_into_it(reach_b, facets):
    """Session 16: a crack ending 7 mm from a field's rounded edge had 25 of its points (1.6 %, over
    the share) within 4.2 mm of the edge line on the other side. 30 points of 1,500 that reach 4 mm
    into face B are not a facet at a 10 mm minimum reach; 30 that reach 50 mm into it are."""
    rng = np.random.default_rng(5)
    a = np.stack([np.zeros(3000), -rng.uniform(0, 0.2, 3000), rng.uniform(0.05, 0.3, 3000)], axis=1)
    b = np.stack([-rng.uniform(0, 0.2, 3000), np.zeros(3000), rng.uniform(0.05, 0.3, 3000)], axis=1)
    nrm = np.concatenate([np.tile([1.0, 0, 0], (3000, 1)), np.tile([0, 1.0, 0], (3000, 1))])
    s = np.linspace(0.002, 0.15, 1470)
    crack = np.concatenate([np.stack([np.zeros_like(s), -s, np.full_like(s, 0.2)], axis=1),
                            np.stack([-np.linspace(0.001, reach_b, 30), np.zeros(30), np.full(30, 0.2)], axis=1)])
    pts = np.concatenate([a, b])
    assert fit_patch(pts, nrm, crack_points=crack, min_crack_extent=0.01).n_facets == facets
    assert fit_patch(pts, nrm, crack_points=crack).n_facets == 2  # the share rule alone takes face B
