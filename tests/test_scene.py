"""Scene folder I/O: transforms.json round trips, masks, depth, and bad input."""

import json
import warnings

import numpy as np
import pytest
from PIL import Image

from damagemap.cameras import Camera, look_at
from damagemap.errors import InputError
from damagemap.scene import (load_scene, read_depth, read_image, read_probability_png, write_image,
                             write_probability_png, write_transforms)


def _cams(n=3, model="PINHOLE", dist=(0, 0, 0, 0)):
    return [Camera(40, 30, 35.0, 36.0, 20.5, 15.25, look_at([np.cos(i), np.sin(i), 1.0], [0, 0, 0]),
                   model=model, distortion=dist) for i in range(n)]


def _write_scene(root, cams, missing=()):
    (root / "images").mkdir(parents=True)
    paths = []
    for i, _ in enumerate(cams):
        paths.append(f"images/{i:04d}.png")
        if i not in missing:
            write_image(root / paths[-1], np.full((30, 40, 3), 100, np.uint8))
    write_transforms(root / "transforms.json", cams, paths, units="m", scale_source="given")


@pytest.mark.parametrize("model, dist", [("PINHOLE", (0, 0, 0, 0)), ("OPENCV", (0.1, -0.02, 0.001, -0.002)),
                                         ("OPENCV", (0.1, -0.02, 0.001, -0.002, 0.015))])
def test_transforms_round_trip(tmp_path, model, dist):
    cams = _cams(model=model, dist=dist)
    _write_scene(tmp_path, cams)
    scene = load_scene(tmp_path)
    assert scene.is_metric and scene.scale_source == "given"
    assert [f.name for f in scene.frames] == ["0000", "0001", "0002"]
    for a, b in zip(cams, scene.cameras):
        assert np.allclose(a.world_from_camera, b.world_from_camera)
        assert (a.fx, a.fy, a.cx, a.cy, a.model, a.distortion) == (b.fx, b.fy, b.cx, b.cy, b.model, b.distortion)


def test_per_frame_intrinsics_override(tmp_path):
    cams = _cams()
    _write_scene(tmp_path, cams)
    data = json.loads((tmp_path / "transforms.json").read_text())
    data["frames"][1]["fl_x"] = 99.0
    (tmp_path / "transforms.json").write_text(json.dumps(data))
    scene = load_scene(tmp_path)
    assert scene.cameras[1].fx == 99.0 and scene.cameras[0].fx == 35.0


def test_missing_images_are_skipped_with_warning(tmp_path):
    _write_scene(tmp_path, _cams(4), missing=(1, 3))
    with pytest.warns(UserWarning, match="skipped 2 frame"):
        scene = load_scene(tmp_path)
    assert [f.name for f in scene.frames] == ["0000", "0002"]


def test_all_images_missing_is_an_error(tmp_path):
    _write_scene(tmp_path, _cams(2), missing=(0, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError, match="no usable frames"):
            load_scene(tmp_path)


@pytest.mark.parametrize("mutate, msg", [
    (lambda d: d["frames"][0].update(transform_matrix=[[float("nan")] * 4] * 4), "NaN"),
    (lambda d: d["frames"][0].update(transform_matrix=[[0.0] * 4] * 4), "not a rotation"),
    (lambda d: d.update(camera_model="FISHEYE_624"), "unknown camera_model"),
    (lambda d: d.pop("fl_x"), "missing 'fl_x'"),
])
def test_bad_transforms_name_the_file(tmp_path, mutate, msg):
    _write_scene(tmp_path, _cams())
    data = json.loads((tmp_path / "transforms.json").read_text())
    mutate(data)
    (tmp_path / "transforms.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match=msg) as err:
        load_scene(tmp_path)
    assert "transforms.json" in str(err.value) and "\n" not in str(err.value)


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(InputError, match="transforms.json not found"):
        load_scene(tmp_path)
    (tmp_path / "transforms.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_scene(tmp_path)
    bad = tmp_path / "x.png"
    bad.write_bytes(b"\x89PNG garbage")
    with pytest.raises(InputError, match="unreadable image"):
        read_image(bad)


def test_masks_8_and_16_bit(tmp_path):
    prob = np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4)
    write_probability_png(tmp_path / "m8.png", prob, bits=8)
    write_probability_png(tmp_path / "m16.png", prob, bits=16)
    assert np.allclose(read_probability_png(tmp_path / "m8.png"), prob, atol=0.5 / 255 + 1e-6)
    assert np.allclose(read_probability_png(tmp_path / "m16.png"), prob, atol=0.5 / 65535 + 1e-7)
    assert read_probability_png(tmp_path / "m8.png").max() == 1.0
    with pytest.raises(InputError, match="mask is 4x3, its image is 5x3"):
        read_probability_png(tmp_path / "m8.png", (3, 5))


def test_depth_npy_and_png_mm(tmp_path):
    d = np.array([[1.0, 0.0], [np.inf, 2.5]], dtype=np.float32)
    np.save(tmp_path / "d.npy", d)
    got = read_depth(tmp_path / "d.npy", (2, 2))
    assert got[0, 0] == 1.0 and got[1, 1] == 2.5 and np.isnan(got[0, 1]) and np.isnan(got[1, 0])
    Image.fromarray(np.array([[1500, 0]], dtype=np.uint16)).save(tmp_path / "d.png")
    got = read_depth(tmp_path / "d.png")
    assert got[0, 0] == pytest.approx(1.5) and np.isnan(got[0, 1])
    with pytest.raises(InputError, match="depth map is 2x2, its image is 3x2"):
        read_depth(tmp_path / "d.npy", (2, 3))


def test_image_modes_are_converted(tmp_path):
    for mode, arr in [("L", np.full((4, 5), 7, np.uint8)), ("RGBA", np.full((4, 5, 4), 9, np.uint8)),
                      ("I;16", np.full((4, 5), 4000, np.uint16))]:
        Image.fromarray(arr).save(tmp_path / f"{mode[:2]}.png")
        rgb = read_image(tmp_path / f"{mode[:2]}.png")
        assert rgb.shape == (4, 5, 3) and rgb.dtype == np.uint8


def _blender_scene(root, cams, *, angle_y=False, suffix=".png"):
    """The Blender / instant-ngp form: the field of view for the focal length, no w/h, no suffix."""
    (root / "train").mkdir(parents=True)
    frames = []
    for i, cam in enumerate(cams):
        Image.fromarray(np.full((cam.height, cam.width, 4), 200, np.uint8)).save(root / "train" / f"r_{i}{suffix}")
        frames.append({"file_path": f"./train/r_{i}", "rotation": 0.0123, "transform_matrix": cam.world_from_camera.tolist()})
    data = {"camera_angle_x": 2.0 * np.arctan(cams[0].width / (2.0 * cams[0].fx)), "frames": frames}
    if angle_y:
        data["camera_angle_y"] = 2.0 * np.arctan(cams[0].height / (2.0 * cams[0].fy))
    (root / "transforms_train.json").write_text(json.dumps(data))
    return root / "transforms_train.json"


@pytest.mark.parametrize("angle_y", [False, True])
def test_blender_transforms_read_their_focal_length_from_the_field_of_view(tmp_path, angle_y):
    cams = [Camera(40, 30, 35.0, 36.0 if angle_y else 35.0, 20.0, 15.0, c.world_from_camera) for c in _cams()]
    scene = load_scene(_blender_scene(tmp_path, cams, angle_y=angle_y))
    assert [f.name for f in scene.frames] == ["r_0", "r_1", "r_2"]
    assert all(f.image_path.suffix == ".png" for f in scene.frames)
    pts = np.array([[0.1, -0.05, 0.0], [0.0, 0.0, 0.2]])
    for want, got in zip(cams, scene.cameras):
        assert (got.width, got.height, got.cx, got.cy) == (40, 30, 20.0, 15.0)
        assert got.fx == pytest.approx(35.0, rel=1e-12) and got.fy == pytest.approx(want.fy, rel=1e-12)
        np.testing.assert_allclose(got.project(pts)[0], want.project(pts)[0], atol=1e-9)


def test_explicit_focal_length_wins_over_the_field_of_view(tmp_path):
    path = _blender_scene(tmp_path, _cams())
    data = json.loads(path.read_text())
    data.update(fl_x=50.0, w=40, h=30)  # instant-ngp writes both
    path.write_text(json.dumps(data))
    cam = load_scene(path).cameras[0]
    assert (cam.fx, cam.fy) == (50.0, 50.0)


@pytest.mark.parametrize("mutate, msg", [
    (lambda d: d.update(camera_angle_x=3.2), r"'camera_angle_x' must be a field of view in radians in \(0, pi\)"),
    (lambda d: d.update(camera_angle_x=0.0), "'camera_angle_x' must be"),
    (lambda d: d.update(camera_angle_x="wide"), "'camera_angle_x' is not a number"),
    (lambda d: d.pop("camera_angle_x"), r"missing 'fl_x' \(or 'camera_angle_x'\)"),
])
def test_bad_blender_transforms_name_the_file(tmp_path, mutate, msg):
    path = _blender_scene(tmp_path, _cams())
    data = json.loads(path.read_text())
    mutate(data)
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=msg) as err:
        load_scene(path)
    assert "transforms_train.json" in str(err.value) and "\n" not in str(err.value)


def test_size_from_a_missing_image_is_an_error(tmp_path):
    path = _blender_scene(tmp_path, _cams())
    (tmp_path / "train" / "r_1.png").unlink()
    with pytest.raises(InputError, match="missing 'w' and no image to read the size from .frame 1 './train/r_1'"):
        load_scene(path, require_images=False)


def _exif_jpeg(path, width, height, orientation):
    img = Image.fromarray(np.full((height, width, 3), 120, np.uint8))
    exif = img.getexif()
    exif[0x0112] = orientation
    img.save(path, exif=exif)


def test_exif_orientation_is_not_applied_and_a_turned_camera_is_named(tmp_path):
    from damagemap.scene import check_image_size, exif_orientation, image_size

    _exif_jpeg(tmp_path / "turned.jpg", 40, 30, 6)  # stored 40x30, shown 30x40
    _exif_jpeg(tmp_path / "plain.jpg", 40, 30, 1)
    assert exif_orientation(tmp_path / "turned.jpg") == 6 and exif_orientation(tmp_path / "plain.jpg") == 1
    assert read_image(tmp_path / "turned.jpg").shape == (30, 40, 3) and image_size(tmp_path / "turned.jpg") == (30, 40)
    cam, turned = _cams(1)[0], Camera(30, 40, 35.0, 35.0, 15.0, 20.0, np.eye(4))
    check_image_size(tmp_path / "turned.jpg", (30, 40, 3), cam)  # as stored: fine
    with pytest.raises(InputError, match="image is 40x30, its camera says 30x40; its EXIF orientation tag turns it"):
        check_image_size(tmp_path / "turned.jpg", (30, 40), turned)
    with pytest.raises(InputError, match=r"plain.jpg: image is 40x30, its camera says 30x40$"):
        check_image_size(tmp_path / "plain.jpg", (30, 40), turned)


def test_deep_grey_images_share_one_scale_by_their_bit_depth(tmp_path):
    """Two 12-bit photos in 16-bit files (maxima 4000 and 2500) keep their relative brightness."""
    from damagemap.scene import grey_to_8bit

    for name, top in (("a", 4000), ("b", 2500)):
        arr = np.linspace(0, top, 20).astype(np.uint16).reshape(4, 5)
        Image.fromarray(arr).save(tmp_path / f"{name}.png")
        rgb = read_image(tmp_path / f"{name}.png")
        np.testing.assert_array_equal(rgb[..., 0], np.round(arr / 4095.0 * 255.0).astype(np.uint8))
    full = np.array([[0, 30000, 65535]], dtype=np.uint16)
    assert grey_to_8bit(full).tolist() == [[0, 117, 255]]  # 16 bits: / 65535
    assert grey_to_8bit(np.array([[0, 200]], dtype=np.uint16)).tolist() == [[0, 200]]  # 8 bits of values: as they are
    assert grey_to_8bit(np.array([[0.0, 0.5, np.nan]]), float_image=True).tolist() == [[0, 128, 0]]
    assert grey_to_8bit(np.array([[0.0, 4.0]]), float_image=True).tolist() == [[0, 255]]
    assert grey_to_8bit(np.zeros((2, 2), np.int32)).tolist() == [[0, 0], [0, 0]]
    assert grey_to_8bit(np.array([[-5, 100]], np.int32)).tolist() == [[0, 100]]
