"""Toy-scene generator: geometry, ground truth and rendering checked against hand-computed figures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from damagemap.cameras import Camera, look_at
from damagemap.errors import InputError
from damagemap.scene import load_scene, read_depth, read_probability_png
from damagemap.synth import build, make_scene, render_view
from damagemap.synth.cracks import Crack, CrackField
from damagemap.synth.geometry import Box, intersect
from damagemap.synth.render import World

WALL = Box((-1.0, 0.0, 0.0), (1.0, 0.15, 1.2))


def _camera(eye, target, *, w=200, h=150, f=500.0) -> Camera:
    return Camera(w, h, f, f, w / 2.0, h / 2.0, look_at(np.array(eye, float), np.array(target, float)))


def _wall_world(cracks: list[Crack]) -> World:
    return World(box=WALL, ground_half_m=4.0, cracks=CrackField(cracks), seed=0, feature_m=0.002)


# ---- depth --------------------------------------------------------------------------------------
def test_depth_on_a_yawed_wall_view_is_the_analytic_distance():
    # camera 1 m in front of the wall face y = 0, turned by 20 degrees about z
    alpha = math.radians(20.0)
    eye = np.array([0.0, -1.0, 0.6])
    cam = _camera(eye, eye + [math.sin(alpha), math.cos(alpha), 0.0])
    view = render_view(_wall_world([]), cam, supersample=1)
    row = 75
    for col in (10, 100, 190):
        x = (col + 0.5 - cam.cx) / cam.fx  # normalised image x of the pixel centre
        # ray = forward + x * right, forward = (sin a, cos a, 0), right = (cos a, -sin a, 0):
        # its y-speed is cos a - x sin a and the wall is 1 m away along y
        expected = 1.0 / (math.cos(alpha) - x * math.sin(alpha))
        assert view.depth[row, col] == pytest.approx(expected, rel=1e-6)


def test_depth_on_the_ground_and_nan_on_the_sky():
    # camera 0.5 m above the ground, looking horizontally along +x away from the wall
    cam = _camera([0.0, -0.5, 0.5], [1.0, -0.5, 0.5])
    view = render_view(_wall_world([]), cam, supersample=1)
    row = 140
    y = (row + 0.5 - cam.cy) / cam.fy  # below the horizon: the ray drops y per unit of z-depth
    assert view.depth[row, 50] == pytest.approx(0.5 / y, rel=1e-6)
    assert np.isnan(view.depth[10, 50])  # above the horizon: sky


def test_intersect_snaps_points_onto_the_box_face():
    o = np.array([[0.0, -2.0, 0.5], [3.0, 0.05, 0.7]])
    d = np.array([[0.01, 1.0, 0.02], [-1.0, 0.0, 0.0]])
    hits = intersect(WALL, 4.0, o, d)
    assert hits.points[0, 1] == 0.0 and hits.t[0] == pytest.approx(2.0)
    assert hits.points[1, 0] == 1.0 and hits.t[1] == pytest.approx(2.0)
    assert [int(f) for f in hits.face] == [3, 0]  # "-y", "+x"


# ---- coverage -----------------------------------------------------------------------------------
def _straight_crack(width_m: float, *, tilt: float = 0.03) -> Crack:
    z = np.linspace(0.3, 0.9, 601)
    pts = np.stack([0.01 + tilt * (z - 0.3), np.zeros_like(z), z], axis=-1)
    return Crack(0, pts, np.full(len(z), width_m), ("-y",))


@pytest.mark.parametrize("width_mm, supersample", [(6.0, 3), (3.0, 3), (3.0, 5)])
def test_mask_coverage_integrates_to_the_crack_width(width_mm, supersample):
    # fronto-parallel camera 1 m away, f = 500 px: one pixel is exactly 2 mm on the wall
    cam = _camera([0.0, -1.0, 0.6], [0.0, 0.0, 0.6])
    view = render_view(_wall_world([_straight_crack(width_mm / 1000.0)]), cam, supersample=supersample)
    rows = view.mask[20:130]
    widths_mm = rows.sum(axis=1) * 2.0  # coverage summed across the crack x pixel size
    assert widths_mm.mean() == pytest.approx(width_mm, rel=0.03)
    assert np.abs(widths_mm - width_mm).max() < 2.0 / supersample + 1e-6  # one sub-ray column
    assert view.mask[:, :40].max() == 0.0  # far from the crack: exactly zero
    # the crack darkens the image where the mask is full
    full = view.mask > 0.99
    assert full.any()
    assert view.rgb[full].mean() < 0.45 * view.rgb[view.mask == 0].mean()


# ---- crack field: fast path against the obvious reference ------------------------------------
def test_crack_excess_matches_brute_force():
    spec = build("pier", seed=3, gsd_m=0.002, markers=False, crack_width_mm=(3.0, 9.0), n_cracks=None)
    field = spec.world.cracks
    rng = np.random.default_rng(0)
    crack = spec.cracks[0]
    base = crack.points[rng.integers(0, len(crack.points), 400)]
    q = base + rng.normal(0.0, 0.006, base.shape)
    fast = field.excess(q, reach_m=0.05)
    slow = field.excess_reference(q)
    near = slow < 0.05
    assert near.sum() > 300
    np.testing.assert_allclose(fast[near], slow[near], atol=1e-12)


# ---- ground truth -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pier_spec():
    return build("pier", seed=0, gsd_m=0.002, markers=True, crack_width_mm=(3.0, 9.0), n_cracks=None)


def test_gt_cracks_lie_on_the_pier_and_are_measured_exactly(pier_spec):
    assert len(pier_spec.cracks) == 6
    assert {c.orientation for c in pier_spec.cracks} >= {"vertical", "horizontal", "diagonal", "wavy"}
    for c in pier_spec.cracks:
        p = c.points
        # on a vertical face of the 0.6 x 0.6 x 1.2 m box: |x| or |y| is 0.3, the other within it
        on_side = np.isclose(np.maximum(np.abs(p[:, 0]), np.abs(p[:, 1])), 0.3, atol=1e-12)
        assert on_side.all() and (p[:, 2] > 0.05).all() and (p[:, 2] < 1.15).all()
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        assert seg.max() <= 0.002 + 1e-12
        assert c.length_m == pytest.approx(seg.sum(), rel=1e-12)
        assert 0.3 < c.length_m < 0.7
        w = c.widths_m
        assert w.min() >= 0.0012 - 1e-12 and w.max() <= 0.009 + 1e-12
        body = w[(np.arange(len(w)) > 0.2 * len(w)) & (np.arange(len(w)) < 0.8 * len(w))].mean()
        assert w[0] == pytest.approx(max(body / 3.0, 0.0012), rel=0.35)  # tapered tips, ~1/3 of the body
        mean = np.sum(seg * 0.5 * (w[1:] + w[:-1])) / seg.sum()
        assert c.mean_width_m == pytest.approx(mean, rel=1e-12) and c.max_width_m == w.max()


def test_the_edge_crack_has_points_on_two_faces(pier_spec):
    crossing = [c for c in pier_spec.cracks if c.crosses_edge]
    assert crossing
    p = crossing[0].points
    on = {"+x": np.isclose(p[:, 0], 0.3), "-x": np.isclose(p[:, 0], -0.3),
          "+y": np.isclose(p[:, 1], 0.3), "-y": np.isclose(p[:, 1], -0.3)}
    faces = [f for f, m in on.items() if m.sum() >= 20]  # at least 2 cm of crack on each face
    assert len(faces) >= 2 and set(faces) == set(crossing[0].faces)


@pytest.mark.parametrize("kind", ["pier", "wall"])
def test_every_crack_is_seen_by_several_default_views(kind):
    from damagemap.synth import cameras_for

    spec = build(kind, seed=0, gsd_m=0.002, markers=False, crack_width_mm=(3.0, 9.0), n_cracks=None)
    cams = cameras_for(kind, 35, size=(480, 360), gsd_m=0.002, seed=0, test=False)
    for c in spec.cracks:
        pts = c.points[:: max(1, len(c.points) // 40)]
        seen = 0
        for cam in cams:
            uv, z = cam.project(pts)
            inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
            o, d = cam.rays(uv)
            hit = intersect(spec.world.box, 4.0, o, d)
            visible = inside & (np.abs(hit.t - z) < 1e-6)
            seen += visible.mean() >= 0.5
        assert seen >= 4, f"crack {c.id} is seen (half of it) by only {seen} views"


# ---- the written scene --------------------------------------------------------------------------
def test_tiny_pier_folder_is_a_metric_scene_with_true_depth(tiny_pier):
    scene = load_scene(tiny_pier)
    assert scene.is_metric and scene.scale_source == "given" and len(scene.frames) == 8
    test = load_scene(tiny_pier / "test")
    assert len(test.frames) == 2
    train_centres = np.array([c.center for c in scene.cameras])
    for cam in test.cameras:  # held-out views stand elsewhere
        assert np.linalg.norm(train_centres - cam.center, axis=1).min() > 0.05
    gt = json.loads((tiny_pier / "gt.json").read_text())
    assert gt["units"] == "m" and gt["kind"] == "pier" and gt["bounds"] == [[-0.3, -0.3, 0.0], [0.3, 0.3, 1.2]]
    f = scene.frames[0]
    depth = read_depth(scene.depth_path(f), (f.camera.height, f.camera.width))
    pts, _ = f.camera.depth_to_points(depth)
    on_box = np.isclose(np.maximum(np.abs(pts[:, 0]), np.abs(pts[:, 1])), 0.3, atol=1e-5) & (pts[:, 2] < 1.2 + 1e-5)
    on_ground = np.abs(pts[:, 2]) < 1e-5
    assert (on_box | on_ground).mean() > 0.999  # float32 depth, every back-projected point on a surface


def test_gt_polyline_points_project_onto_mask_pixels(tiny_pier):
    scene = load_scene(tiny_pier)
    gt = json.loads((tiny_pier / "gt.json").read_text())
    values = []
    for f in scene.frames:
        cam = f.camera
        mask = read_probability_png(scene.mask_path(f))
        depth = read_depth(scene.depth_path(f))
        for c in gt["cracks"]:
            p = np.array(c["polyline"])[::4]
            w = np.array(c["widths_m"])[::4]
            uv, z = cam.project(p)
            col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
            ok = (z > 0) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
            ok[ok] &= np.abs(depth[row[ok], col[ok]] - z[ok]) < 0.01  # visible, not occluded
            ok &= w / cam.ground_sampling_distance(z) >= 2.0  # at least 2 px wide there
            values += list(mask[row[ok], col[ok]])
    values = np.array(values)
    assert len(values) > 400
    assert (values > 0.5).mean() > 0.97


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    kw = dict(kind="wall", views=2, size=(96, 72), test_views=1, gsd_m=0.01, crack_width_mm=(15.0, 25.0))
    a, b, c = (make_scene(tmp_path / n, seed=s, **kw) for n, s in (("a", 4), ("b", 4), ("c", 5)))
    for rel in ("images/0001.png", "masks/0001.png", "depth/0001.npy", "test/images/0000.png", "gt.json"):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    assert (a / "images/0001.png").read_bytes() != (c / "images/0001.png").read_bytes()
    ga, gc = (json.loads((p / "gt.json").read_text()) for p in (a, c))
    assert ga["cracks"][0]["polyline"] != gc["cracks"][0]["polyline"]


def test_unknown_kind_and_bad_options_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="unknown scene kind 'bridge'"):
        make_scene(tmp_path / "x", kind="bridge")
    with pytest.raises(InputError, match="views"):
        make_scene(tmp_path / "x", views=0)
    for stage in (0.0, 1.5, float("nan")):
        with pytest.raises(InputError, match=r"stage must be in \(0, 1\]"):
            make_scene(tmp_path / "x", stage=stage)
    assert not (tmp_path / "x" / "gt.json").exists()


# ---- markers ------------------------------------------------------------------------------------
def _detect(rgb):
    import cv2

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)
    corners, ids, _ = det.detectMarkers(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
    return {} if ids is None else {int(i): c[0] for i, c in zip(ids.ravel(), corners)}


@pytest.mark.parametrize("kind", ["pier", "wall"])
def test_markers_are_detected_by_opencv_at_their_gt_corners(kind):
    spec = build(kind, seed=1, gsd_m=0.002, markers=True, crack_width_mm=(3.0, 9.0), n_cracks=None)
    assert 4 <= len(spec.markers) <= 6
    for m in spec.markers[:3]:
        normal = -np.cross(m.ex, m.ey)  # out of the surface
        side = np.cross(normal, m.ex)
        eye = m.center + 0.6 * normal + 0.45 * side  # 0.75 m away, about 37 degrees off the normal
        cam = _camera(eye, m.center, w=320, h=240)
        found = _detect(render_view(spec.world, cam, supersample=3).rgb)
        assert m.id in found, f"marker {m.id} not detected"
        uv, _ = cam.project(m.corners)
        # OpenCV puts pixel centres at integers; damagemap at +0.5 (pixel-corner origin)
        err = np.linalg.norm(found[m.id] - (uv - 0.5), axis=1)
        assert err.max() < 0.5, err


def test_no_markers_unless_asked(tiny_pier):
    gt = json.loads((tiny_pier / "gt.json").read_text())
    assert gt["markers"] == []


# ---- CLI ----------------------------------------------------------------------------------------
def test_cli_synth_writes_a_scene_and_prints_cracks(tmp_path, capsys):
    from damagemap.cli import main

    out = tmp_path / "wall"
    with pytest.raises(SystemExit) as ex:
        main(["synth", str(out), "--scene", "wall", "--views", "2", "--size", "96x72", "--test-views", "1",
              "--gsd-mm", "10", "--seed", "2"])
    assert ex.value.code == 0
    text = capsys.readouterr().out
    assert "wall: 2 views + 1 test views at 96x72" in text and text.count("crack ") == 5
    assert len(load_scene(out).frames) == 2 and len(load_scene(out / "test").frames) == 1
    with pytest.raises(SystemExit) as ex:
        main(["synth", str(tmp_path / "b"), "--scene", "bridge"])
    assert ex.value.code == 2


def test_load_world_rebuilds_the_scene_exactly(tmp_path):
    from damagemap.synth import load_world

    out = make_scene(tmp_path / "p", kind="pier", views=2, size=(120, 90), test_views=0, gsd_m=0.008,
                     crack_width_mm=(10.0, 20.0), markers=True, seed=3)
    world = load_world(out)
    scene = load_scene(out)
    f = scene.frames[1]
    view = render_view(world, f.camera, supersample=3)
    from damagemap.scene import read_image

    assert np.array_equal(view.rgb, read_image(f.image_path))
    assert np.array_equal(np.round(view.mask * 255), np.round(read_probability_png(scene.mask_path(f)) * 255))
    np.testing.assert_array_equal(view.depth, read_depth(scene.depth_path(f)))
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(InputError, match="bad.json"):
        load_world(tmp_path / "bad.json")


@pytest.mark.parametrize("kind", ["pier", "wall"])
def test_markers_do_not_change_the_cracks(kind):
    a = build(kind, seed=5, gsd_m=0.002, markers=False, crack_width_mm=(3.0, 9.0), n_cracks=None)
    b = build(kind, seed=5, gsd_m=0.002, markers=True, crack_width_mm=(3.0, 9.0), n_cracks=None)
    assert len(b.markers) >= 4 and not a.markers
    for ca, cb in zip(a.cracks, b.cracks, strict=True):
        assert np.array_equal(ca.points, cb.points) and np.array_equal(ca.widths_m, cb.widths_m)


@pytest.mark.parametrize("kind, twice", [("pier", 0.95), ("wall", 0.7)])
def test_tiny_fixture_rig_sees_every_crack_point_twice(kind, twice):
    """The fixtures' 8 views (240x180, 4 mm/px) see all of every crack, most of it twice (the
    wall's 8 views spread over 1.5 m, so the tops of its highest cracks are in one view only)."""
    from damagemap.synth import cameras_for

    spec = build(kind, seed=0, gsd_m=0.004, markers=False, crack_width_mm=(6.0, 12.0), n_cracks=None)
    cams = cameras_for(kind, 8, size=(240, 180), gsd_m=0.004, seed=0, test=False)
    for c in spec.cracks:
        pts = c.points[::5]
        count = np.zeros(len(pts))
        for cam in cams:
            uv, z = cam.project(pts)
            inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
            o, d = cam.rays(uv)
            count += inside & (np.abs(intersect(spec.world.box, 4.0, o, d).t - z) < 1e-6)
        assert (count >= 1).mean() >= 0.99, f"crack {c.id}: {(count >= 1).mean():.2f} seen"
        assert (count >= 2).mean() >= twice, f"crack {c.id}: {(count >= 2).mean():.2f} seen twice"


def test_rewriting_a_folder_leaves_no_stale_frames(tmp_path):
    kw = dict(kind="pier", size=(64, 48), gsd_m=0.02, crack_width_mm=(20.0, 40.0))
    out = make_scene(tmp_path / "s", views=4, test_views=2, **kw)
    assert (out / "images/0003.png").exists() and (out / "test/depth/0001.npy").exists()
    make_scene(out, views=2, test_views=0, **kw)
    assert sorted(p.name for p in (out / "images").iterdir()) == ["0000.png", "0001.png"]
    assert sorted(p.name for p in (out / "depth").iterdir()) == ["0000.npy", "0001.npy"]
    assert not (out / "test" / "transforms.json").exists() and not list((out / "test").rglob("*.png"))
    assert not list(out.glob(".staging-*"))
    assert len(load_scene(out).frames) == 2


def test_a_failed_run_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    import damagemap.synth.make as make

    kw = dict(kind="wall", size=(64, 48), gsd_m=0.02, crack_width_mm=(20.0, 40.0), test_views=0)
    out = make_scene(tmp_path / "s", views=2, seed=1, **kw)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    original, calls = make.render_view, []

    def failing(*args, **kwargs):  # the second view of the new run fails
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk full")
        return original(*args, **kwargs)

    monkeypatch.setattr(make, "render_view", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        make_scene(out, views=3, seed=2, **kw)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before


def test_ground_has_no_cracks_and_sky_is_plain(tiny_pier):
    from damagemap.scene import read_image
    from damagemap.synth.render import SKY_RGB

    def inner(m):  # pixels whose 8 neighbours share the property (away from silhouettes, where a
        out = m.copy()  # pixel's sub-rays may reach the pier and a crack on it)
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                out &= np.roll(np.roll(m, dr, 0), dc, 1)
        return out

    scene = load_scene(tiny_pier)
    ground_px = sky_px = 0
    for f in scene.frames:
        cam = f.camera
        depth = read_depth(scene.depth_path(f))
        mask = read_probability_png(scene.mask_path(f))
        rgb = read_image(f.image_path)
        pts, rc = cam.depth_to_points(depth)
        ground = np.zeros((cam.height, cam.width), dtype=bool)
        ground[rc[:, 0], rc[:, 1]] = np.abs(pts[:, 2]) < 1e-4
        ground = inner(ground)
        sky = inner(~np.isfinite(depth))
        ground_px += ground.sum()
        sky_px += sky.sum()
        assert mask[ground].max() == 0.0 and mask[sky].max() == 0.0
        assert np.all(np.abs(rgb[sky].astype(int) - np.round(SKY_RGB * 255)) <= 1)
    assert ground_px > 10_000 and sky_px > 1_000
