"""Importers: COLMAP text/binary, Metashape XML, nerfstudio json; round trips between formats."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from damagemap.cameras import Camera, look_at
from damagemap.errors import InputError
from damagemap.scene import load_scene
from damagemap.sfm.colmap_io import read_colmap_model, write_colmap_model
from damagemap.sfm.importers import import_cameras
from damagemap.sfm.metashape import read_metashape_xml, write_metashape_xml
from damagemap.sfm.poses import PoseSet


def ring_poses(n: int = 6, *, distortion=(0.0, 0.0, 0.0, 0.0), offset=(0.0, 0.0, 0.0)) -> PoseSet:
    rng = np.random.default_rng(3)
    cams, names = [], []
    model = "OPENCV" if any(distortion) else "PINHOLE"
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = np.array([4 * np.cos(a), 4 * np.sin(a), 1.5 + rng.uniform(-0.3, 0.3)]) + offset
        pose = look_at(eye, np.array(offset) + rng.uniform(-0.2, 0.2, 3))
        cams.append(Camera(640, 480, 512.25, 510.5, 321.7, 239.1, pose, model=model, distortion=distortion))
        names.append(f"img_{i:03d}.png")
    pts = rng.uniform(-1, 1, (20, 3)) + offset
    return PoseSet(cams, names, points=pts, colors=rng.integers(0, 255, (20, 3)).astype(np.uint8))


def assert_same_poses(a: PoseSet, b: PoseSet, *, tol: float = 1e-9) -> None:
    assert a.names == b.names
    for ca, cb in zip(a.cameras, b.cameras):
        np.testing.assert_allclose(cb.world_from_camera, ca.world_from_camera, atol=tol)
        np.testing.assert_allclose([cb.fx, cb.fy, cb.cx, cb.cy], [ca.fx, ca.fy, ca.cx, ca.cy], atol=tol)
        np.testing.assert_allclose(cb.distortion, ca.distortion, atol=tol)
        assert (cb.width, cb.height, cb.model) == (ca.width, ca.height, ca.model)


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_round_trip(tmp_path: Path, binary: bool) -> None:
    poses = ring_poses(distortion=(-0.05, 0.01, 0.001, -0.002))
    write_colmap_model(tmp_path, poses, binary=binary)
    back = read_colmap_model(tmp_path)
    assert_same_poses(poses, back)
    np.testing.assert_allclose(back.points, poses.points, atol=1e-12)
    np.testing.assert_array_equal(back.colors, poses.colors)
    assert back.units == "scene units"


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_k3_round_trip_as_full_opencv(tmp_path: Path, binary: bool) -> None:
    poses = ring_poses(distortion=(-0.05, 0.01, 0.001, -0.002, 0.004))
    write_colmap_model(tmp_path, poses, binary=binary)
    if not binary:
        assert " FULL_OPENCV 640 480 " in (tmp_path / "cameras.txt").read_text()
    assert_same_poses(poses, read_colmap_model(tmp_path))


def test_colmap_full_opencv_projects_as_pycolmap(tmp_path: Path) -> None:
    import PIL.Image  # noqa: F401  (before pycolmap: see DESIGN.md)
    import pycolmap

    poses = ring_poses(distortion=(-0.12, 0.03, 0.001, -0.002, -0.01))
    write_colmap_model(tmp_path, poses, binary=True)
    rec = pycolmap.Reconstruction(str(tmp_path))
    x = np.array([[0.3, -0.2, 0.1], [0.9, 0.7, -0.4]])
    for img in rec.images.values():
        cam = poses.cameras[poses.names.index(img.name)]
        assert rec.cameras[img.camera_id].model.name == "FULL_OPENCV"
        uv_colmap = np.array([rec.cameras[img.camera_id].img_from_cam(img.cam_from_world() * p) for p in x])
        np.testing.assert_allclose(uv_colmap, cam.project(x)[0], atol=1e-9)


def test_colmap_rational_distortion_is_refused(tmp_path: Path) -> None:
    write_colmap_model(tmp_path, ring_poses(distortion=(-0.05, 0.01, 0.001, -0.002, 0.004)), binary=False)
    txt = (tmp_path / "cameras.txt").read_text().splitlines()
    txt = [ln[: ln.rindex(" 0.0 0.0 0.0")] + " 0.1 0.0 0.0" if "FULL_OPENCV" in ln else ln for ln in txt]
    (tmp_path / "cameras.txt").write_text("\n".join(txt) + "\n")
    with pytest.raises(InputError, match="rational terms k4-k6"):
        read_colmap_model(tmp_path)


def test_colmap_binary_read_back_by_pycolmap(tmp_path: Path) -> None:
    import PIL.Image  # noqa: F401  (before pycolmap: see DESIGN.md)
    import pycolmap

    poses = ring_poses()
    write_colmap_model(tmp_path / "mine", poses, binary=True)
    rec = pycolmap.Reconstruction(str(tmp_path / "mine"))
    assert rec.num_reg_images() == len(poses.cameras)
    for img in rec.images.values():
        cam = poses.cameras[poses.names.index(img.name)]
        np.testing.assert_allclose(img.projection_center(), cam.center, atol=1e-9)
        np.testing.assert_allclose(rec.cameras[img.camera_id].params, [cam.fx, cam.fy, cam.cx, cam.cy])
        # pycolmap's projection of a world point equals damagemap's
        x = np.array([0.3, -0.2, 0.1])
        uv_colmap = rec.cameras[img.camera_id].img_from_cam(img.cam_from_world() * x)
        np.testing.assert_allclose(uv_colmap, cam.project(x[None])[0][0], atol=1e-9)
    # pycolmap's text writer is read back by ours
    (tmp_path / "theirs").mkdir()
    rec.write_text(str(tmp_path / "theirs"))
    assert_same_poses(poses, read_colmap_model(tmp_path / "theirs"), tol=1e-6)
    (tmp_path / "theirs_bin").mkdir()
    rec.write_binary(str(tmp_path / "theirs_bin"))  # COLMAP 3.12+ layout (with rigs.bin, frames.bin)
    assert_same_poses(poses, read_colmap_model(tmp_path / "theirs_bin"), tol=1e-12)


def test_colmap_malformed_files(tmp_path: Path) -> None:
    write_colmap_model(tmp_path, ring_poses(), binary=True)
    data = (tmp_path / "images.bin").read_bytes()
    (tmp_path / "images.bin").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"images.bin: (truncated|corrupt) binary file"):
        read_colmap_model(tmp_path)
    txt = tmp_path / "txt"
    write_colmap_model(txt, ring_poses(), binary=False)
    (txt / "cameras.txt").write_text("1 PINHOLE 640 480 500 500\n")
    with pytest.raises(InputError, match="cameras.txt.*PINHOLE needs 4 parameters, got 2"):
        read_colmap_model(txt)
    (txt / "cameras.txt").write_text("1 OPENCV_FISHEYE 640 480 500 500 320 240 0 0 0 0\n")
    with pytest.raises(InputError, match="OPENCV_FISHEYE is not supported"):
        read_colmap_model(txt)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty: not a COLMAP model"):
        read_colmap_model(tmp_path / "empty")


METASHAPE_XML = """<?xml version="1.0" encoding="UTF-8"?>
<document version="1.5.0"><chunk label="Chunk 1">
 <sensors><sensor id="0" label="cam" type="frame"><resolution width="640" height="480"/>
  <calibration type="frame" class="adjusted"><resolution width="640" height="480"/>
   <f>1000</f><cx>10</cx><cy>-4</cy><b1>5</b1><k1>-0.1</k1><k2>0.02</k2><k3>0.005</k3><p1>0.001</p1><p2>0.002</p2>
  </calibration></sensor></sensors>
 <components><component id="0"><transform>
   <rotation>0 -1 0 1 0 0 0 0 1</rotation><translation>6378137.5 20.25 -3.0</translation><scale>2</scale>
 </transform></component></components>
 <cameras>
  <camera id="0" sensor_id="0" label="a"><transform>1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1</transform></camera>
  <group id="1"><camera id="1" sensor_id="0" label="b"><transform>1 0 0 1 0 1 0 0 0 0 1 0 0 0 0 1</transform></camera></group>
  <camera id="2" sensor_id="0" label="not_aligned"/>
 </cameras></chunk></document>
"""


def metashape_project(point_cam: np.ndarray) -> np.ndarray:
    """Metashape's frame-camera model written out by hand (manual, appendix C)."""
    f, cx, cy, b1, b2, k1, k2, k3, p1, p2 = 1000, 10, -4, 5, 0, -0.1, 0.02, 0.005, 0.001, 0.002
    x, y = point_cam[0] / point_cam[2], point_cam[1] / point_cam[2]
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
    xd = x * rad + p1 * (r2 + 2 * x * x) + 2 * p2 * x * y
    yd = y * rad + p2 * (r2 + 2 * y * y) + 2 * p1 * x * y
    return np.array([320 + cx + xd * f + xd * b1 + yd * b2, 240 + cy + yd * f])


def test_metashape_conventions_by_hand(tmp_path: Path) -> None:
    path = tmp_path / "cams.xml"
    path.write_text(METASHAPE_XML)
    poses = read_metashape_xml(path)
    assert poses.names == ["a", "b"]  # the unaligned camera is skipped
    a, b = poses.cameras
    assert (a.fx, a.fy, a.cx, a.cy) == (1005.0, 1000.0, 330.0, 236.0)
    assert a.distortion == (-0.1, 0.02, 0.002, 0.001, 0.005)  # p1/p2 swapped into OpenCV order, k3 kept
    assert poses.units == "m" and poses.scale_source == "metashape"
    # ECEF-sized translation: re-centred on the mean camera centre, kept in float64
    np.testing.assert_allclose(poses.world_offset, [6378137.5, 21.25, -3.0])
    np.testing.assert_allclose(a.center + poses.world_offset, [6378137.5, 20.25, -3.0], atol=1e-9)
    # camera b sits 1 chunk unit along chunk x: world = 2 * R @ (1, 0, 0) + t = t + (0, 2, 0)
    np.testing.assert_allclose(b.center + poses.world_offset, [6378137.5, 22.25, -3.0], atol=1e-9)
    # projection of a point 3 m in front of camera a, off-axis, equals Metashape's formula
    p_cam = np.array([0.4, -0.3, 3.0])
    p_world = a.cv_world_from_camera[:3, :3] @ p_cam + a.center
    np.testing.assert_allclose(a.project(p_world[None])[0][0], metashape_project(p_cam), atol=1e-9)


def test_metashape_reads_the_adjusted_calibration_and_refuses_other_sensor_kinds(tmp_path: Path) -> None:
    initial = ('<calibration type="frame" class="initial"><resolution width="640" height="480"/>'
               "<f>900</f></calibration>")
    xml = METASHAPE_XML.replace('<resolution width="640" height="480"/>\n  <calibration',
                                '<resolution width="640" height="480"/>\n  ' + initial + "<calibration", 1)
    assert xml.count("<calibration") == 2 and xml.index('class="initial"') < xml.index('class="adjusted"')
    unused = '<sensor id="7" label="pano" type="spherical"><resolution width="8000" height="4000"/></sensor>'
    xml = xml.replace("</sensors>", unused + "</sensors>")
    (tmp_path / "two.xml").write_text(xml)
    a = read_metashape_xml(tmp_path / "two.xml").cameras[0]  # the unused spherical sensor is no error
    assert (a.fx, a.fy) == (1005.0, 1000.0) and a.distortion[0] == -0.1
    (tmp_path / "fish.xml").write_text(METASHAPE_XML.replace('type="frame">', 'type="fisheye">', 1))
    with pytest.raises(InputError, match="sensor 0 is a fisheye sensor"):
        read_metashape_xml(tmp_path / "fish.xml")


def test_metashape_round_trip_geo_referenced(tmp_path: Path) -> None:
    ecef = (4_100_000.0, 500_000.0, 4_800_000.0)
    poses = ring_poses(distortion=(-0.05, 0.01, 0.001, -0.002), offset=ecef)
    rot = look_at([0, 0, 0], [1, 2, 0.5])[:3, :3]
    write_metashape_xml(tmp_path / "c.xml", poses, chunk_scale=37.5, chunk_rotation=rot, chunk_translation=ecef)
    back = read_metashape_xml(tmp_path / "c.xml")
    assert back.units == "m" and float(np.max(np.abs(back.centers))) < 10
    for ca, cb in zip(poses.cameras, back.cameras):
        np.testing.assert_allclose(cb.center + back.world_offset, ca.center, atol=1e-7)  # 0.1 um at 6e6 m
        np.testing.assert_allclose(cb.world_from_camera[:3, :3], ca.world_from_camera[:3, :3], atol=1e-12)
        assert (cb.fx, cb.cx, *cb.distortion) == pytest.approx((ca.fx, ca.cx, *ca.distortion))


def test_metashape_refuses_entities_and_malformed(tmp_path: Path) -> None:
    bomb = tmp_path / "bomb.xml"
    bomb.write_text('<?xml version="1.0"?><!DOCTYPE d [<!ENTITY a "aaaa"><!ENTITY b "&a;&a;">]><document>&b;</document>')
    with pytest.raises(InputError, match="bomb.xml: XML with a DOCTYPE or entity declarations is refused"):
        read_metashape_xml(bomb)
    bad = tmp_path / "bad.xml"
    bad.write_text("<document><chunk></document>")
    with pytest.raises(InputError, match="bad.xml: malformed XML"):
        read_metashape_xml(bad)
    nochunk = tmp_path / "x.xml"
    nochunk.write_text("<document/>")
    with pytest.raises(InputError, match="no <chunk>"):
        read_metashape_xml(nochunk)


def test_import_nerfstudio_with_missing_images_and_round_trip(tmp_path: Path) -> None:
    from damagemap.scene import write_image, write_transforms

    poses = ring_poses(4)
    src = tmp_path / "ns"
    for name in poses.names[:3]:  # the 4th image is missing
        write_image(src / "images" / name, np.zeros((480, 640, 3), np.uint8))
    write_transforms(src / "transforms.json", poses.cameras, [f"images/{n}" for n in poses.names])
    with pytest.warns(UserWarning, match="1 of 4 images not found"):
        got = import_cameras(src, tmp_path / "out", copy_images=True)
    assert len(got.cameras) == 4
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = load_scene(tmp_path / "out")
    assert [f.name for f in scene.frames] == ["img_000", "img_001", "img_002"]
    np.testing.assert_allclose(scene.frames[2].camera.world_from_camera, poses.cameras[2].world_from_camera)
    # nerfstudio -> COLMAP (binary) -> scene: the same cameras
    write_colmap_model(tmp_path / "colmap", got, binary=True)
    import_cameras(tmp_path / "colmap", tmp_path / "out2", images=src / "images")
    scene2 = load_scene(tmp_path / "out2")
    for f1, f2 in zip(scene.frames, scene2.frames):
        np.testing.assert_allclose(f2.camera.world_from_camera, f1.camera.world_from_camera, atol=1e-9)
        assert f2.image_path.read_bytes() == f1.image_path.read_bytes()


def test_import_nerfstudio_keeps_k3_and_warns_of_k4(tmp_path: Path) -> None:
    from damagemap.sfm.nerfstudio import read_nerfstudio

    poses = ring_poses(2)
    frames = [{"file_path": f"images/{n}", "transform_matrix": c.world_from_camera.tolist()}
              for n, c in zip(poses.names, poses.cameras)]
    data = {"camera_model": "OPENCV", "fl_x": 500.0, "fl_y": 500.0, "cx": 320.0, "cy": 240.0, "w": 640, "h": 480,
            "k1": -0.1, "k2": 0.02, "k3": -0.004, "p1": 0.001, "p2": 0.0, "frames": frames}
    (tmp_path / "transforms.json").write_text(json.dumps(data))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # k3 is the camera model's own: no warning
        got, _ = read_nerfstudio(tmp_path)
    assert got.cameras[0].distortion == (-0.1, 0.02, 0.001, 0.0, -0.004)
    (tmp_path / "transforms.json").write_text(json.dumps({**data, "k4": 0.001}))
    with pytest.warns(UserWarning, match="distortion k4 is not representable"):
        read_nerfstudio(tmp_path)


def test_import_blender_transforms(tmp_path: Path) -> None:
    """NeRF-synthetic's form: transforms_train.json, camera_angle_x, no w/h, './train/r_0' without suffix."""
    from PIL import Image

    poses = ring_poses(3)
    cams = [Camera(64, 48, 40.0, 40.0, 32.0, 24.0, c.world_from_camera) for c in poses.cameras]
    (tmp_path / "train").mkdir()
    frames = []
    for i, cam in enumerate(cams):
        Image.fromarray(np.full((48, 64, 4), 60 * i, np.uint8)).save(tmp_path / "train" / f"r_{i}.png")
        frames.append({"file_path": f"./train/r_{i}", "transform_matrix": cam.world_from_camera.tolist()})
    src = tmp_path / "transforms_train.json"
    src.write_text(json.dumps({"camera_angle_x": 2.0 * np.arctan(64 / 80.0), "frames": frames}))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every image is found
        got = import_cameras(src, tmp_path / "out", copy_images=True)  # the images: next to the names
    assert got.names == ["r_0.png", "r_1.png", "r_2.png"]
    assert_same_poses(got, PoseSet(cams, got.names))
    scene = load_scene(tmp_path / "out")
    assert [f.image_path.read_bytes() for f in scene.frames] == [(tmp_path / "train" / n).read_bytes() for n in got.names]


def test_import_cameras_cli(tmp_path: Path) -> None:
    path = tmp_path / "cams.xml"
    path.write_text(METASHAPE_XML)
    run = [sys.executable, "-m", "damagemap", "import-cameras"]
    ok = subprocess.run(run + [str(path), "--out", str(tmp_path / "s")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "2 cameras" in ok.stdout and "m" in ok.stdout
    data = json.loads((tmp_path / "s" / "transforms.json").read_text())
    assert data["units"] == "m" and data["world_offset"] == [6378137.5, 21.25, -3.0] and len(data["frames"]) == 2
    (tmp_path / "e.xml").write_text('<!DOCTYPE x [<!ENTITY e SYSTEM "file:///etc/passwd">]><document>&e;</document>')
    bad = subprocess.run(run + [str(tmp_path / "e.xml"), "--out", str(tmp_path / "s2")], capture_output=True, text=True)
    assert bad.returncode == 2 and "entity" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "s2" / "transforms.json").exists()
