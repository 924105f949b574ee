"""`damagemap sfm` end to end on a tiny toy pier (12 views, 320x240, 5 ground markers) and bad input."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from damagemap.errors import InputError

MARKER_M = 0.10


@pytest.fixture(scope="module")
def tiny_pier(tmp_path_factory) -> Path:
    from conftest import build_sfm_pier

    return build_sfm_pier(tmp_path_factory.mktemp("tiny_pier"))


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "damagemap", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def cli_scene(tiny_pier: Path, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """`damagemap sfm` run once on the tiny pier (default seed and 2 threads, 0.10 m markers)."""
    out = tmp_path_factory.mktemp("cli") / "scene"
    return out, _cli("sfm", str(tiny_pier / "images"), "--out", str(out), "--marker-size", str(MARKER_M))


def test_sfm_cli_recovers_metric_poses(tiny_pier: Path, cli_scene) -> None:
    from damagemap.export.ply import read_ply
    from damagemap.scene import load_scene
    from damagemap.sfm.accuracy import pose_errors

    out, run = cli_scene
    assert run.returncode == 0, run.stderr[-2000:]
    assert not re.search(r"^[IWEF]\d{8} ", run.stderr, re.M), run.stderr[-2000:]  # COLMAP's log stays silent
    summary = [ln for ln in run.stdout.splitlines() if "registered" in ln]
    assert "registered 12/12 images" in run.stdout and "metric scale from 5 marker(s)" in run.stdout, summary
    data = json.loads((out / "transforms.json").read_text())
    assert data["units"] == "m" and data["scale_source"] == "markers" and data["sfm"]["registered"] == 12
    assert 0.0 <= data["sfm"]["mapper_agreement_deg"] < 0.5  # global and incremental models agree
    checks = data["sfm"]["checks"]  # damagemap/sfm/checks.py: one rigid piece, no pair contradicted across it
    assert checks["rigid_pieces"] == [12] and checks["loose_images"] == [] and checks["contradicted_crossing"] == []
    assert checks["verified_pairs"] >= 20 and "rebuilt" not in checks and "one rigid piece" in run.stdout
    est, true = load_scene(out), load_scene(tiny_pier)
    assert [f.name for f in est.frames] == [f.name for f in true.frames]
    assert all(f.image_path.parent == out / "images" for f in est.frames)
    e = pose_errors(np.array([f.camera.world_from_camera for f in est.frames]),
                    np.array([f.camera.world_from_camera for f in true.frames]))
    assert np.median(e["rotation_deg"]) < 0.5
    assert np.median(e["position"]) < 0.005 * e["scene_size"]
    assert abs(e["scale"] - 1.0) < 0.01  # metric from the markers: no scale left to align
    assert abs(est.frames[0].camera.fx / 333.0 - 1.0) < 0.02
    # z-up with the ground markers at z = 0: the true frame up to a turn about z
    np.testing.assert_allclose(e["rotation"][:, 2], [0, 0, 1], atol=0.01)
    ply = read_ply(out / "sparse.ply")
    assert len(ply["points"]) > 100 and np.isfinite(ply["points"]).all()

    # the same poses without a known marker dictionary: scale unknown, said so
    from damagemap.sfm.markers import apply_marker_scale

    with pytest.warns(UserWarning, match="no DICT_6X6_250 marker found"):
        poses, report = apply_marker_scale(est_poses(est), out / "images", size_m=MARKER_M, dictionary="DICT_6X6_250")
    assert poses.units == "scene units" and poses.scale_source == "unknown" and "no DICT_6X6_250" in report["reason"]


def test_sfm_is_reproducible(tiny_pier: Path, cli_scene, tmp_path: Path) -> None:
    """Same images and seed, 2 threads, two processes: bit-identical poses (images are numbered in
    name order before the threaded extractor runs; mapping and bundle adjustment use one thread).
    Before, about 1 run in 8 of this scene registered 11/12 images."""
    from damagemap.scene import load_scene
    from damagemap.sfm.pipeline import SfmOptions, sfm

    assert cli_scene[1].returncode == 0, cli_scene[1].stderr[-2000:]
    res = sfm(tiny_pier / "images", tmp_path / "lib", options=SfmOptions(num_threads=2, marker_size_m=MARKER_M))
    assert res.registered == 12
    a, b = load_scene(cli_scene[0]), load_scene(tmp_path / "lib")
    assert [f.name for f in a.frames] == [f.name for f in b.frames]
    for fa, fb in zip(a.frames, b.frames):
        np.testing.assert_array_equal(fa.camera.world_from_camera, fb.camera.world_from_camera)
        assert (fa.camera.fx, fa.camera.cx, fa.camera.cy) == (fb.camera.fx, fb.camera.cx, fb.camera.cy)


def est_poses(scene):
    from damagemap.sfm.poses import PoseSet

    return PoseSet(scene.cameras, [f.image_path.name for f in scene.frames])


def test_sfm_with_fixed_intrinsics(tiny_pier: Path, tmp_path: Path) -> None:
    from damagemap.sfm.pipeline import SfmOptions, parse_intrinsics, sfm

    assert parse_intrinsics(str(tiny_pier / "transforms.json")) == (333.0, 333.0, 160.0, 120.0)
    res = sfm(tiny_pier / "images", tmp_path / "s", options=SfmOptions(intrinsics=(333.0, 333.0, 160.0, 120.0)))
    assert res.registered == 12 and res.poses.units == "scene units"
    cam = res.poses.cameras[0]
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.model) == (333.0, 333.0, 160.0, 120.0, "PINHOLE")
    assert "scene units (scale unknown" in res.summary()


def test_sfm_bad_input(tmp_path: Path, capfd) -> None:
    import pycolmap

    from damagemap.scene import write_image
    from damagemap.sfm.pipeline import SfmOptions, parse_intrinsics, sfm

    empty = tmp_path / "empty"
    empty.mkdir()
    run = _cli("sfm", str(empty), "--out", str(tmp_path / "o"))
    assert run.returncode == 2 and "needs at least 2 images, found 0" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and not (tmp_path / "o" / "transforms.json").exists()
    rng = np.random.default_rng(0)
    one = tmp_path / "one"
    write_image(one / "a.png", rng.integers(0, 255, (120, 160, 3)))
    with pytest.raises(InputError, match="found 1"):
        sfm(one, tmp_path / "o")
    noise = tmp_path / "noise"  # two unrelated images: no shared features
    write_image(noise / "a.png", rng.integers(0, 255, (120, 160, 3)))
    write_image(noise / "b.png", rng.integers(0, 255, (120, 160, 3)))
    pycolmap.logging.minloglevel, glog = 1, re.compile(r"^[IWEF]\d{8} ", re.M)
    capfd.readouterr()
    with pytest.raises(InputError, match="noise: no two images could be matched.*--colmap-log shows"):
        sfm(noise, tmp_path / "o", options=SfmOptions(affine_sift=False))
    # COLMAP's own "failed" lines would only repeat the error; the caller's glog level comes back
    assert not glog.search(capfd.readouterr().err) and pycolmap.logging.minloglevel == 1
    with pytest.raises(InputError, match=r"could be matched into a model \(.*texture\)"):
        sfm(noise, tmp_path / "o", options=SfmOptions(affine_sift=False, colmap_log=True))
    assert glog.search(capfd.readouterr().err) and pycolmap.logging.minloglevel == 1
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
    write_image(noise / "c.png", rng.integers(0, 255, (100, 160, 3)))
    with pytest.raises(InputError, match="needs images of one size, found 2 sizes"):
        sfm(noise, tmp_path / "o", options=SfmOptions(intrinsics=(100.0, 100.0, 80.0, 60.0)))
    (noise / "d.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="d.png: unreadable image"):
        sfm(noise, tmp_path / "o")
    with pytest.raises(InputError, match="expected four finite numbers"):
        parse_intrinsics("1,2,3")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match="marker size must be positive"):
            from damagemap.sfm.markers import apply_marker_scale
            from damagemap.sfm.poses import PoseSet

            apply_marker_scale(PoseSet([], []), noise, size_m=-1.0)


def test_sfm_mixed_sizes_one_camera_per_size(tiny_pier: Path, tmp_path: Path) -> None:
    """Alternate photos downsized to 280x210: one camera per size (COLMAP's AUTO mode gave each
    of the 12 photos its own camera, 1.0 deg median rotation error), focal within 3 % of truth."""
    from PIL import Image

    from damagemap.sfm.pipeline import sfm

    folder = tmp_path / "mixed"
    folder.mkdir()
    for k, path in enumerate(sorted((tiny_pier / "images").glob("*.png"))):
        img = Image.open(path)
        (img.resize((280, 210), Image.LANCZOS) if k % 2 else img).save(folder / path.name)
    res = sfm(folder, tmp_path / "out")
    assert res.registered == 12
    focal = {c.width: c.fx for c in res.poses.cameras}
    assert len({(c.width, c.fx) for c in res.poses.cameras}) == 2 and set(focal) == {320, 280}
    assert abs(focal[320] / 333.0 - 1) < 0.03 and abs(focal[280] / (333.0 * 280 / 320) - 1) < 0.03


def test_pycolmap_reads_pixels_as_stored_as_damagemap_does(tmp_path):
    """scene.read_image ignores the EXIF orientation tag; the poses are only right if pycolmap does too."""
    from PIL import Image

    from damagemap.scene import read_image

    import pycolmap  # after Pillow, as sfm.pipeline imports it

    (tmp_path / "img").mkdir()
    img = Image.fromarray(np.random.default_rng(0).integers(0, 255, (30, 40, 3), dtype=np.uint8))
    exif = img.getexif()
    exif[0x0112] = 6  # shown turned by 90 degrees
    img.save(tmp_path / "img" / "a.jpg", exif=exif)
    db = tmp_path / "db.db"
    pycolmap.Database.open(db).close()
    pycolmap.import_images(db, tmp_path / "img")
    database = pycolmap.Database.open(db)
    cams = database.read_all_cameras()
    database.close()
    assert [(c.width, c.height) for c in cams] == [(40, 30)]
    assert read_image(tmp_path / "img" / "a.jpg").shape == (30, 40, 3)
