"""Validity masks on the way into a scene: ``import-cameras`` (nerfstudio's ``mask_path``,
``--valid-masks``), ``sfm --valid-masks`` (no SIFT feature there) and the black border that
undistortion invents (:mod:`damagemap.valid`, :mod:`damagemap.sfm.undistort`)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from damagemap.errors import InputError
from damagemap.scene import load_scene
from damagemap.valid import read_valid

sys.path.insert(0, str(Path(__file__).parent))
from test_field_train import H, W, make_plane_scene  # noqa: E402
from test_valid import _occlude_with, _save  # noqa: E402


def test_nerfstudio_import_carries_the_masks(tmp_path):
    from damagemap.sfm.importers import import_cameras

    src = make_plane_scene(tmp_path / "src", n=3, n_test=0)
    keep = np.full((H, W), 255, np.uint8)
    keep[:4] = 0
    _occlude_with(src, 2, keep)
    for copy in (False, True):
        out = tmp_path / f"out_{copy}"
        import_cameras(src / "transforms.json", out, copy_images=copy)
        frames = load_scene(out).frames
        assert [f.valid_path is None for f in frames] == [True, True, False]
        assert frames[2].valid_path.is_relative_to(out.resolve()) == copy
        assert np.array_equal(read_valid(frames[2].image_path, frames[2].valid_path, (H, W)), keep != 0)


def test_undistortion_masks_the_border_it_invents(tmp_path):
    """Pincushion k1 > 0: the corners of the undistorted image lie off the photo. Exactly the pixels
    whose bilinear sample reaches past the photo's outer pixel centres are invalid, the mask
    travels into the scene folder sfm writes, and a mask the photo already had is undistorted too."""
    from damagemap.cameras import Camera
    from damagemap.sfm.pipeline import _write
    from damagemap.sfm.poses import PoseSet
    from damagemap.sfm.undistort import undistort_folder

    cams = [Camera(80, 60, 70.0, 70.0, 40.0, 30.0, np.eye(4), model="OPENCV", distortion=(0.2, 0.0, 0.0, 0.0))] * 2
    rng = np.random.default_rng(0)
    for name in ("a.png", "b.png"):
        _save(tmp_path / "photos" / name, rng.integers(0, 255, (60, 80, 3), dtype=np.uint8))
    own = np.full((60, 80), 255, np.uint8)
    own[25:35, 35:45] = 0  # b's own mask: a hole in the middle
    poses = PoseSet(cams, ["a.png", "b.png"], valid_paths=[None, _save(tmp_path / "own.png", own)])
    done = undistort_folder(poses, tmp_path / "photos", tmp_path / "work" / "undistorted")
    cam = cams[0]
    xy = (cam.pixel_centers() - [cam.cx, cam.cy]) / [cam.fx, cam.fy]
    src = cam.normalized_to_pixel(xy.reshape(-1, 2)).reshape(60, 80, 2)
    inside = ((src[..., 0] >= 0.5) & (src[..., 0] <= 79.5) & (src[..., 1] >= 0.5) & (src[..., 1] <= 59.5))
    a = read_valid(tmp_path / "work" / "undistorted" / "a.png", done.valid_paths[0], (60, 80))
    edge = np.stack([src[..., 0] - 0.5, src[..., 0] - 79.5, src[..., 1] - 0.5, src[..., 1] - 59.5], -1)
    margin = np.abs(edge).min(axis=-1) < 1e-3  # a sample right on the outer pixel centres: either way
    assert 0 < (~a).sum() < 0.3 * a.size and np.array_equal(a[~margin], inside[~margin])
    b = read_valid(tmp_path / "work" / "undistorted" / "b.png", done.valid_paths[1], (60, 80))
    assert (~b & a).sum() >= 80 and not b[30, 40]  # the hole, moved by the undistortion
    _write(done, tmp_path / "scene", tmp_path / "work" / "undistorted")
    shutil.rmtree(tmp_path / "work")  # the scene folder holds its own copies
    frames = load_scene(tmp_path / "scene").frames
    assert [f.valid_path.relative_to((tmp_path / "scene").resolve()).as_posix() for f in frames] == \
        ["valid/a.png", "valid/b.png"]
    assert np.array_equal(read_valid(frames[0].image_path, frames[0].valid_path, (60, 80)), a)


def test_sfm_detects_no_feature_where_a_mask_is_zero(tiny_wall, tmp_path):
    import PIL.Image  # noqa: F401  (before pycolmap, as damagemap.sfm.pipeline does)
    import pycolmap

    from damagemap.sfm.features import extract_features
    from damagemap.sfm.inputs import find_valid_masks
    from damagemap.sfm.options import SfmOptions
    from damagemap.sfm.pipeline import _colmap_masks

    folder = tiny_wall / "images"
    names = sorted(p.name for p in folder.iterdir())[:2]
    h, w = np.asarray(Image.open(folder / names[0])).shape[:2]
    keep = np.full((h, w), 255, np.uint8)
    keep[:, : w // 2] = 0
    _save(tmp_path / "valid" / f"{Path(names[0]).stem}.png", keep)  # <stem>.png; the other photo has none
    valid = find_valid_masks(tmp_path / "valid", folder, names)
    assert list(valid) == [names[0]]
    xs = {}
    for with_masks in (False, True):
        db = tmp_path / f"{with_masks}.db"
        masks = _colmap_masks(valid, folder, names, tmp_path / "colmap_masks") if with_masks else None
        extract_features(pycolmap, db, folder, names, SfmOptions(), False, lambda *a: None, masks)
        database = pycolmap.Database.open(db)
        xs[with_masks] = {im.name: database.read_keypoints(im.image_id)[:, 0] for im in database.read_all_images()}
        database.close()
    assert (xs[False][names[0]] < w // 2).sum() > 50  # features on both halves without the mask
    assert len(xs[True][names[0]]) > 50 and xs[True][names[0]].min() >= w // 2 - 1
    assert len(xs[True][names[1]]) == len(xs[False][names[1]])  # no mask: as before
    with pytest.raises(InputError, match=r"no validity mask named like the photos"):
        find_valid_masks(tmp_path, folder, names)
    _save(tmp_path / "bad" / f"{names[1]}.png", np.zeros((h, w + 1), np.uint8))
    with pytest.raises(InputError, match=r"validity mask is"):
        find_valid_masks(tmp_path / "bad", folder, names)


def test_sfm_with_a_poster_carried_past_recovers_the_poses_when_masked(tmp_path):
    """The tiny sfm pier (12 views) with one poster pasted at a new place in every photo: its
    features match between views but move against the scene. Unmasked, the global mapper builds
    on it (median rotation error 111 deg, no marker seen twice; docs/benchmarks/valid.md); with
    --valid-masks over it the poses come back metric. The scene's frames name their masks."""
    from conftest import build_sfm_pier

    from damagemap.sfm.accuracy import pose_errors
    from damagemap.sfm.pipeline import SfmOptions, sfm

    root = build_sfm_pier(tmp_path / "pier")
    photos = carry_poster(root / "images", tmp_path / "photos", tmp_path / "valid")
    with pytest.warns(UserWarning):  # the corner camera the rebuild leaves out
        res = sfm(photos, tmp_path / "scene", options=SfmOptions(marker_size_m=0.10, valid_masks=str(tmp_path / "valid")))
    assert res.registered >= 11 and res.poses.units == "m"
    est, true = load_scene(tmp_path / "scene"), {f.name: f for f in load_scene(root).frames}
    e = pose_errors(np.array([f.camera.world_from_camera for f in est.frames]),
                    np.array([true[f.name].camera.world_from_camera for f in est.frames]))
    assert np.median(e["rotation_deg"]) < 3.0 and abs(e["scale"] - 1.0) < 0.03, e["rotation_deg"]
    for f in est.frames:
        hole = np.asarray(Image.open(tmp_path / "valid" / f"{f.name}.png")) == 0
        valid = read_valid(f.image_path, f.valid_path, hole.shape)
        ys, xs = np.nonzero(hole)
        assert not valid[int(ys.mean()), int(xs.mean())]  # the poster's middle, undistorted with the photo
        assert valid.mean() > 0.9


def carry_poster(src: Path, photos: Path, masks: Path, seed: int = 0) -> Path:
    """``src``'s photos with one 40x50 px poster pasted at a random place in each, into ``photos``;
    its validity masks (``<stem>.png``, 0 on the poster) into ``masks``."""
    rng = np.random.default_rng(seed)
    poster = np.kron(rng.integers(0, 255, (10, 8, 3)), np.ones((5, 5, 1))).astype(np.uint8)
    for p in sorted(src.iterdir()):
        img = np.asarray(Image.open(p)).copy()
        y, x = rng.integers(0, img.shape[0] - 50), rng.integers(0, img.shape[1] - 40)
        img[y:y + 50, x:x + 40] = poster
        _save(photos / p.name, img)
        keep = np.full(img.shape[:2], 255, np.uint8)
        keep[y:y + 50, x:x + 40] = 0
        _save(masks / f"{p.stem}.png", keep)
    return photos


def test_import_cameras_names_the_masks_of_a_colmap_model(tmp_path):
    """A COLMAP model and COLMAP's mask folder (``<name>.png``) -> a scene whose frames name them;
    a mask of the wrong size is a one-line error (exit 2) and nothing is written."""
    from damagemap.cameras import Camera, look_at
    from damagemap.sfm.colmap_io import write_colmap_model
    from damagemap.sfm.poses import PoseSet

    cams = [Camera(32, 24, 30.0, 30.0, 16.0, 12.0, look_at([np.cos(a), np.sin(a), 1.0], [0, 0, 0]))
            for a in (0.0, 0.5, 1.0)]
    names = ["a.jpg", "b.jpg", "c.jpg"]
    write_colmap_model(tmp_path / "model", PoseSet(cams, names))
    for name in names:
        _save(tmp_path / "images" / name, np.full((24, 32, 3), 128, np.uint8))
    keep = np.full((24, 32), 255, np.uint8)
    keep[:6] = 0
    _save(tmp_path / "masks" / "b.jpg.png", keep)  # COLMAP's naming; a and c have none
    run = [sys.executable, "-m", "damagemap", "import-cameras", str(tmp_path / "model"), "--images",
           str(tmp_path / "images")]
    ok = subprocess.run(run + ["--out", str(tmp_path / "s"), "--valid-masks", str(tmp_path / "masks"), "--copy-images"],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    frames = load_scene(tmp_path / "s").frames
    assert [f.valid_path is not None for f in frames] == [False, True, False]
    assert frames[1].valid_path == (tmp_path / "s" / "valid" / "b.png").resolve()
    assert np.array_equal(read_valid(frames[1].image_path, frames[1].valid_path, (24, 32)), keep > 0)
    _save(tmp_path / "masks" / "b.jpg.png", keep[:, :30])
    bad = subprocess.run(run + ["--out", str(tmp_path / "s2"), "--valid-masks", str(tmp_path / "masks")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "b.jpg.png" in bad.stderr and "validity mask is 30x24" in bad.stderr
    assert not (tmp_path / "s2").exists()
