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
