"""Marker corners, triangulation, marker frame and pose-error kernels: hand answers and properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.cameras import Camera, look_at
from damagemap.sfm.accuracy import pose_errors, rotation_angle_deg, similarity_align
from damagemap.sfm.markers import detect_markers, marker_frame, marker_side, triangulate_markers, triangulate_point
from damagemap.sfm.poses import PoseSet


def render_marker(h_from_unit: np.ndarray, *, marker_id: int = 7, size=(240, 320), ss: int = 8) -> np.ndarray:
    """A DICT_4X4_50 marker (unit square = its black square) with a white quiet zone, mapped by
    the homography ``h_from_unit`` (marker unit coords -> damagemap pixels), area-sampled ``ss``²."""
    import cv2

    bits = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), marker_id, 6) > 127
    h, w = size
    u = (np.arange(w * ss) + 0.5) / ss
    v = (np.arange(h * ss) + 0.5) / ss
    uu, vv = np.meshgrid(u, v)
    q = np.linalg.inv(h_from_unit) @ np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
    x, y = q[0] / q[2], q[1] / q[2]
    cell_x, cell_y = np.floor(x * 6).astype(int), np.floor(y * 6).astype(int)
    inside = (cell_x >= 0) & (cell_x < 6) & (cell_y >= 0) & (cell_y < 6)
    val = np.full(x.shape, 0.92)
    val[inside] = np.where(bits[cell_y[inside], cell_x[inside]], 0.92, 0.05)
    quiet = (x > -0.3) & (x < 1.3) & (y > -0.3) & (y < 1.3)
    val[~quiet] = 0.6
    img = val.reshape(h, ss, w, ss).mean(axis=(1, 3))
    return np.round(img * 255).astype(np.uint8)


def homography(corners: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.getPerspectiveTransform(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32), corners.astype(np.float32))


@pytest.mark.parametrize("corners", [
    np.array([[100.3, 60.7], [180.1, 70.2], [170.6, 150.4], [95.2, 140.9]]),   # rotated, perspective
    np.array([[60.5, 100.5], [240.5, 110.5], [220.5, 140.5], [80.5, 132.5]]),  # strongly foreshortened
])
def test_detect_markers_sub_pixel_corners(corners: np.ndarray) -> None:
    img = render_marker(homography(corners))
    found = detect_markers(img, dictionary="DICT_4X4_50")
    assert list(found) == [7]
    err = np.linalg.norm(found[7] - corners, axis=1)
    assert err.max() < 0.08, err  # OpenCV's own SUBPIX refinement is 0.09-0.26 px off here


def test_detect_markers_none_and_bad_dictionary() -> None:
    from damagemap.errors import InputError

    assert detect_markers(np.full((100, 100), 128, np.uint8)) == {}
    with pytest.raises(InputError, match="unknown ArUco dictionary"):
        detect_markers(np.zeros((10, 10), np.uint8), dictionary="DICT_NOPE")


def _cams(n: int = 5) -> list[Camera]:
    return [Camera(320, 240, 300.0, 300.0, 160.0, 120.0, look_at([3 * np.cos(a), 3 * np.sin(a), 2.0], [0, 0, 0]))
            for a in np.linspace(0, 1.5, n)]


@settings(max_examples=30, deadline=None)
@given(st.tuples(*[st.floats(-0.5, 0.5)] * 3))
def test_triangulate_point_exact_without_noise(p: tuple[float, float, float]) -> None:
    cams = _cams()
    x = np.array(p)
    uvs = np.array([c.project(x[None])[0][0] for c in cams])
    np.testing.assert_allclose(triangulate_point(cams, uvs), x, atol=1e-9)


def test_triangulate_point_drops_outlier_view() -> None:
    cams, x = _cams(), np.array([0.1, -0.2, 0.3])
    uvs = np.array([c.project(x[None])[0][0] for c in cams])
    uvs[2] += [15.0, -9.0]
    np.testing.assert_allclose(triangulate_point(cams, uvs), x, atol=1e-9)
    assert triangulate_point(cams[:1], uvs[:1]) is None


def test_marker_frame_scale_and_up_by_hand() -> None:
    """A 0.2 m ground marker seen by cameras whose frame is scaled by 1/4 and tilted."""
    rng = np.random.default_rng(0)
    side = 0.2
    corners_m = np.array([[0, 0, 0], [side, 0, 0], [side, -side, 0], [0, -side, 0]], float) + [0.3, 0.1, 0]
    cams_m = [Camera(320, 240, 300.0, 300.0, 160.0, 120.0, look_at([2 * np.cos(a), 2 * np.sin(a), 1.5], [0, 0, 0.3]))
              for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    tilt = look_at([0, 0, 0], [1, 0.2, 0.3])[:3, :3]
    world = PoseSet(cams_m, [f"{i}.png" for i in range(8)], points=rng.uniform(-1, 1, (20, 3)))
    scene = world.transformed(0.25, tilt, np.array([5.0, -2.0, 1.0]))  # what SfM might return
    dets = [{3: c.project(0.25 * corners_m @ tilt.T + [5.0, -2.0, 1.0])[0]} for c in scene.cameras]
    markers = triangulate_markers(scene.cameras, dets)
    assert marker_side(markers[3]) == pytest.approx(0.25 * side, rel=1e-9)
    s, r, t, report = marker_frame(scene, markers, size_m=side)
    assert s == pytest.approx(4.0, rel=1e-9) and report["up_from"] == "ground markers"
    metric = scene.transformed(s, r, t)
    np.testing.assert_allclose(r @ (tilt @ [0, 0, 1.0]), [0, 0, 1], atol=1e-9)  # up is +z again
    corners_new = s * markers[3] @ r.T + t
    np.testing.assert_allclose(corners_new[:, 2], 0.0, atol=1e-9)  # ground markers at z = 0
    # distances are metric again
    for a, b in zip(metric.cameras, cams_m):
        assert np.linalg.norm(a.center - corners_new[0]) == pytest.approx(np.linalg.norm(b.center - corners_m[0]))


@settings(max_examples=30, deadline=None)
@given(st.floats(0.01, 100.0), st.integers(0, 10_000))
def test_similarity_align_recovers_similarity(scale: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(10, 3))
    rot = look_at([0, 0, 0], rng.normal(size=3), up=rng.normal(size=3))[:3, :3]
    t = rng.normal(size=3) * 10
    s, r, tt = similarity_align(src, scale * src @ rot.T + t)
    assert s == pytest.approx(scale, rel=1e-9)
    np.testing.assert_allclose(r, rot, atol=1e-9)
    np.testing.assert_allclose(tt, t, atol=1e-7 * max(1.0, scale))


def test_pose_errors_by_hand() -> None:
    true = np.array([look_at([np.cos(a) * 4, np.sin(a) * 4, 1.0], [0, 0, 0]) for a in np.linspace(0, 3, 6)])
    est = true.copy()
    est[:, :3, 3] = est[:, :3, 3] * 0.5  # half scale, same rotations
    turn = np.eye(4)
    c, s = np.cos(np.radians(2.0)), np.sin(np.radians(2.0))
    turn[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    est[0] = est[0] @ turn  # camera 0 turned by 2 deg about its own axis
    e = pose_errors(est, true)
    assert e["scale"] == pytest.approx(2.0)
    np.testing.assert_allclose(e["rotation_deg"], [2.0, 0, 0, 0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(e["position"], 0.0, atol=1e-9)
    assert rotation_angle_deg(np.diag([1.0, -1.0, -1.0])) == pytest.approx(180.0)
