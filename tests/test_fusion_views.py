"""fusion.load_views: a scene folder written to disk and read back; bad files name themselves."""

from __future__ import annotations

import numpy as np
import pytest

from damagemap.cameras import Camera, look_at
from damagemap.errors import InputError
from damagemap.fusion import load_views, points_from_depth, vote
from damagemap.scene import load_scene, write_image, write_probability_png, write_transforms

W, H = 40, 30


def _write_scene(root, n=2):
    cams, paths = [], []
    for i in range(n):
        eye = np.array([0.2 * i, 0.0, 2.0])
        cams.append(Camera(W, H, 40.0, 40.0, W / 2, H / 2, look_at(eye, eye - [0, 0, 2.0], (0, 1, 0))))
        paths.append(f"images/f{i}.png")
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[..., 0] = 10 * i + 5
        write_image(root / paths[-1], rgb)
        prob = np.zeros((H, W))
        prob[:, W // 2 - 2: W // 2 + 2] = 1.0
        write_probability_png(root / "masks" / f"f{i}.png", prob)
        (root / "depth").mkdir(exist_ok=True)
        np.save(root / "depth" / f"f{i}.npy", np.full((H, W), 2.0, np.float32))
    write_transforms(root / "transforms.json", cams, paths, units="m")
    return root


def test_load_views_reads_everything(tmp_path):
    views = load_views(load_scene(_write_scene(tmp_path)))
    assert views.names == ["f0", "f1"] and len(views) == 2
    assert views.probs[0].dtype == np.float32 and views.probs[0].shape == (H, W)
    assert views.probs[0][0, W // 2] == 1.0 and views.probs[0][0, 0] == 0.0
    assert np.all(views.depths[1] == 2.0)
    assert views.colors[1][0, 0].tolist() == [15, 0, 0]
    cloud = points_from_depth(views)
    assert np.allclose(cloud.points[:, 2], 0.0, atol=1e-9)  # the plane z = 0, 2 m below both cameras
    assert set(np.unique(cloud.colors[:, 0])) <= {5, 10, 15}  # averaged red of the two views
    res = vote(cloud.points, cloud.normals, views)
    assert res.views.max() == 2 and 0.0 < res.prob.mean() < 0.5


def test_without_colors(tmp_path):
    views = load_views(load_scene(_write_scene(tmp_path)), with_colors=False)
    assert views.colors is None
    assert np.all(points_from_depth(views).colors == 128)


def test_missing_mask_names_the_file(tmp_path):
    _write_scene(tmp_path)
    (tmp_path / "masks" / "f1.png").unlink()
    with pytest.raises(InputError, match=r"masks/f1\.png.*no crack-probability mask"):
        load_views(load_scene(tmp_path))


def test_missing_depth_names_the_file(tmp_path):
    _write_scene(tmp_path)
    (tmp_path / "depth" / "f0.npy").unlink()
    with pytest.raises(InputError, match=r"depth/f0\.npy.*no depth map"):
        load_views(load_scene(tmp_path))


def test_wrong_sizes_name_the_file(tmp_path):
    _write_scene(tmp_path)
    np.save(tmp_path / "depth" / "f1.npy", np.ones((H, W + 1), np.float32))
    with pytest.raises(InputError, match=r"depth/f1\.npy.*41x30.*40x30"):
        load_views(load_scene(tmp_path))
    np.save(tmp_path / "depth" / "f1.npy", np.ones((H, W), np.float32))
    write_probability_png(tmp_path / "masks" / "f0.png", np.zeros((H + 2, W)))
    with pytest.raises(InputError, match=r"masks/f0\.png"):
        load_views(load_scene(tmp_path))


def test_custom_dirs(tmp_path):
    _write_scene(tmp_path)
    (tmp_path / "masks").rename(tmp_path / "probs")
    with pytest.raises(InputError):
        load_views(load_scene(tmp_path))
    assert len(load_views(load_scene(tmp_path), masks_dir=tmp_path / "probs")) == 2


def test_no_depth_folder_leaves_nan_depths_for_the_caller(tmp_path):
    import shutil

    _write_scene(tmp_path)
    shutil.rmtree(tmp_path / "depth")
    views = load_views(load_scene(tmp_path))
    assert all(np.isnan(d).all() for d in views.depths)
    with pytest.raises(InputError, match="no depth map of the 2 view"):
        points_from_depth(views)
    views.depths = [np.full((H, W), 2.0, np.float32)] * 2  # e.g. rendered from a field
    assert len(points_from_depth(views)) > 0


def test_local_frame_is_cached_until_the_cameras_change(tmp_path):
    """The voting frame (cameras shifted by their mean centre) is built once per set of cameras:
    the plane sweep votes ~1,000 small grids on one ViewSet (session 10). Replacing a camera must
    rebuild it, and the votes must not depend on whether it came from the cache."""
    views = load_views(load_scene(_write_scene(tmp_path, n=3)))
    offset, cams = views.local_frame()
    assert np.allclose(offset, [0.2, 0.0, 2.0])
    assert np.allclose(cams[0].center, views.cameras[0].center - offset)
    again = views.local_frame()
    assert again[1] is cams  # the same list: cached
    pts = np.array([[0.2, 0.0, 0.0], [0.0, 0.0, 0.0]])
    first, second = vote(pts, None, views).prob, vote(pts, None, views).prob
    assert np.array_equal(first, second) and first.max() > 0
    moved = views.cameras[2].with_pose(look_at(np.array([1.0, 0.0, 2.0]), np.array([1.0, 0.0, 0.0]), (0, 1, 0)))
    views.cameras[2] = moved
    offset2, cams2 = views.local_frame()
    assert cams2 is not cams and np.allclose(offset2, [(0.0 + 0.2 + 1.0) / 3, 0.0, 2.0])
    assert np.allclose(cams2[2].center, moved.center - offset2)


def test_camera_projection_matrix_is_computed_once_and_read_only():
    cam = Camera(W, H, 40.0, 40.0, W / 2, H / 2, look_at(np.array([0.0, 0.0, 2.0]), np.zeros(3), (0, 1, 0)))
    pts = np.array([[0.1, 0.0, 0.0], [0.0, 0.05, 0.5]])
    before = cam.world_to_camera_cv(pts)
    assert np.allclose(before, pts @ np.linalg.inv(cam.cv_world_from_camera)[:3, :3].T
                       + np.linalg.inv(cam.cv_world_from_camera)[:3, 3])
    with pytest.raises(ValueError):
        cam._cv_camera_from_world[0, 0] = 5.0
    assert np.array_equal(cam.world_to_camera_cv(pts), before)
    assert cam.cv_camera_from_world.flags.writeable  # the public property still hands out a fresh array
