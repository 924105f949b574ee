"""Validity masks (transforms.json ``mask_path``, nerfstudio's meaning) and the alpha channel.

Unit tests of :mod:`damagemap.valid`, then each stage that reads them: the field (rays, held-out
metrics, the sparse prior's features, auto's statistics), fusion (no point, no vote) and
``segment`` (probability 0), each against the same scene without the masks. Import, sfm and
undistortion: tests/test_valid_sfm.py.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from damagemap.errors import InputError
from damagemap.scene import load_scene, read_depth, read_probability_png, write_image, write_probability_png
from damagemap.valid import ALPHA_CUT, read_alpha, read_valid, without_invalid

sys.path.insert(0, str(Path(__file__).parent))
from test_field_train import TINY, H, W, make_plane_scene  # noqa: E402


def _save(path: Path, arr: np.ndarray, mode: str | None = None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr, mode).save(path) if mode else Image.fromarray(arr).save(path)
    return path


# ---- reading ---------------------------------------------------------------------------------
def test_mask_file_nonzero_is_valid_and_alpha_below_the_cut_is_not(tmp_path):
    rgb = np.full((6, 8, 3), 90, np.uint8)
    alpha = np.full((6, 8), 255, np.uint8)
    alpha[0, :] = ALPHA_CUT - 1
    alpha[1, :] = ALPHA_CUT
    image = _save(tmp_path / "a.png", np.dstack([rgb, alpha]))
    keep = np.full((6, 8), 7, np.uint8)
    keep[:, 0] = 0
    mask = _save(tmp_path / "m.png", keep)
    valid = read_valid(image, mask, (6, 8))
    expect = np.ones((6, 8), bool)
    expect[0, :] = False
    expect[:, 0] = False
    assert valid.dtype == bool and np.array_equal(valid, expect)
    assert np.array_equal(read_valid(image, None, (6, 8)), alpha >= ALPHA_CUT)
    assert np.array_equal(read_valid(_save(tmp_path / "rgb.png", rgb), mask, (6, 8)), keep != 0)


def test_every_pixel_valid_reads_as_none(tmp_path):
    rgb = np.full((6, 8, 3), 90, np.uint8)
    assert read_valid(_save(tmp_path / "rgb.jpg", rgb), None, (6, 8)) is None
    assert read_alpha(tmp_path / "rgb.jpg") is None
    opaque = _save(tmp_path / "o.png", np.dstack([rgb, np.full((6, 8), 255, np.uint8)]))
    assert read_valid(opaque, _save(tmp_path / "m.png", np.full((6, 8), 255, np.uint8)), (6, 8)) is None


def test_grey_alpha_and_palette_transparency_are_read(tmp_path):
    la = np.dstack([np.full((4, 5), 50, np.uint8), np.array([[0, 255, 255, 255, 255]] * 4, np.uint8)])
    assert read_valid(_save(tmp_path / "la.png", la, "LA"), None, (4, 5))[:, 0].tolist() == [False] * 4
    pal = Image.fromarray(np.array([[0, 1, 1], [1, 1, 0]], np.uint8), "P")
    pal.putpalette([0, 0, 0, 200, 200, 200] + [0] * 762)
    pal.info["transparency"] = 0
    pal.save(tmp_path / "p.png", transparency=0)
    assert read_valid(tmp_path / "p.png", None, (2, 3)).tolist() == [[False, True, True], [True, True, False]]


def test_grey_masks_in_any_form_read_alike(tmp_path):
    keep = np.full((6, 8), 255, np.uint8)
    keep[2:4, 1:5] = 0
    image = _save(tmp_path / "i.png", np.zeros((6, 8, 3), np.uint8))
    pal = Image.fromarray((keep > 0).astype(np.uint8), "P")
    pal.putpalette([0, 0, 0, 255, 255, 255] + [0] * 762)
    pal.save(tmp_path / "p.png")
    forms = [_save(tmp_path / "l.png", keep), _save(tmp_path / "rgb.png", np.dstack([keep] * 3)),
             _save(tmp_path / "la.png", np.dstack([keep, np.zeros_like(keep)]), "LA"),
             _save(tmp_path / "i16.png", keep.astype(np.uint16) * 257), tmp_path / "p.png",
             _save(tmp_path / "bw.png", keep > 0)]
    for path in forms:
        assert np.array_equal(read_valid(image, path, (6, 8)), keep > 0), path.name


def test_bad_masks_name_their_file(tmp_path):
    image = _save(tmp_path / "i.png", np.zeros((6, 8, 3), np.uint8))
    colour = np.zeros((6, 8, 3), np.uint8)
    colour[0, 0, 1] = 9
    with pytest.raises(InputError, match=r"m\.png.*must be grey"):
        read_valid(image, _save(tmp_path / "m.png", colour), (6, 8))
    with pytest.raises(InputError, match=r"s\.png.*validity mask is 4x6, its image is 8x6"):
        read_valid(image, _save(tmp_path / "s.png", np.zeros((6, 4), np.uint8)), (6, 8))
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match=r"bad\.png.*unreadable"):
        read_valid(image, tmp_path / "bad.png", (6, 8))


def test_scene_reads_and_writes_mask_path(tmp_path):
    root = make_plane_scene(tmp_path / "s", n=3, n_test=0)
    data = json.loads((root / "transforms.json").read_text())
    data["frames"][1]["mask_path"] = "valid/001.png"
    (root / "transforms.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"transforms\.json.*validity mask of frame 1 .*missing"):
        load_scene(root)
    _save(root / "valid" / "001.png", np.full((H, W), 255, np.uint8))
    frames = load_scene(root).frames
    assert [f.valid_path for f in frames] == [None, (root / "valid" / "001.png").resolve(), None]
    from damagemap.scene import write_transforms

    write_transforms(tmp_path / "t.json", [f.camera for f in frames], [str(f.image_path) for f in frames],
                     valid_paths=[None, "valid/001.png", None])
    written = json.loads((tmp_path / "t.json").read_text())["frames"]
    assert ["mask_path" in fr for fr in written] == [False, True, False]
    assert written[1]["mask_path"] == "valid/001.png"


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), frac=st.sampled_from([0.01, 0.5, 0.99]))
def test_metrics_ignore_whatever_lies_under_the_mask(seed, frac):
    """PSNR / SSIM / MSE over valid pixels: a prediction wrong only where nothing counts is perfect."""
    from damagemap.field.losses import mse, psnr, ssim

    rng = np.random.default_rng(seed)
    true = rng.random((12, 14, 3))
    valid = rng.random((12, 14)) > frac
    valid[0, 0], valid[-1, -1] = True, False
    pred = np.where(valid[..., None], true, rng.random((12, 14, 3)) * 1e3 - 500)  # far outside [0, 1]
    assert mse(pred, true, valid) == 0.0 and psnr(pred, true, valid) == 100.0 and ssim(pred, true, valid) == 1.0
    assert mse(pred, true) > 0.0
    noisy = np.clip(true + 0.1 * rng.normal(size=true.shape), 0, 1)
    assert mse(noisy, true, valid) == pytest.approx(np.mean(((noisy - true) ** 2)[valid]))


def test_without_invalid_marks_no_surface():
    depth = np.full((3, 4), 2.0, np.float32)
    assert without_invalid(depth, None) is depth
    valid = np.ones((3, 4), bool)
    valid[1, 2] = False
    out = without_invalid(depth, valid)
    assert np.isnan(out[1, 2]) and np.isfinite(out[valid]).all() and np.all(depth == 2.0)


# ---- the field -------------------------------------------------------------------------------
def test_rays_come_from_valid_pixels_only(tmp_path):
    from damagemap.cameras import Camera, look_at
    from damagemap.field.frame import FieldFrame
    from damagemap.field.trainer import RayBatcher

    cams = [Camera(W, H, 30.0, 30.0, W / 2, H / 2, look_at([0.1 * i, 0, 1], [0, 0, 0], (0, 1, 0))) for i in range(3)]
    images = [np.full((H, W, 3), 40 * (i + 1), np.uint8) for i in range(3)]
    valid = [np.zeros((H, W), bool), None, np.zeros((H, W), bool)]
    valid[0][5:9, 10:30] = True
    valid[2][:, :3] = True
    for img, v in zip(images, valid):
        if v is not None:
            img[~v] = (255, 0, 255)
    frame = FieldFrame(center=np.zeros(3), scale=1.0)
    batcher = RayBatcher(cams, images, frame, seed=3, valid=valid)
    _, _, rgb, idx = batcher.sample(20_000)
    colours = (rgb.numpy() * 255).round().astype(int)
    assert not np.any(np.all(colours == (255, 0, 255), axis=1)), "a ray through an invalid pixel"
    counts = np.bincount(idx.numpy(), minlength=3)
    sizes = [80, H * W, 3 * H]
    assert np.allclose(counts / counts.sum(), np.array(sizes) / sum(sizes), atol=0.02)  # uniform over valid pixels
    same = [RayBatcher(cams, images, frame, seed=3, valid=v).sample(500) for v in (None, [None] * 3)]
    assert all(np.array_equal(a.numpy(), b.numpy()) for a, b in zip(*same))  # no masks: the old draws, bit for bit


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), density=st.sampled_from([0.0, 1e-3, 0.3, 1.0]))
def test_ray_draws_land_on_valid_pixels_whatever_the_masks(seed, density):
    """Random masks, some views with no valid pixel or a single one: every ray's pixel is valid
    and a view without a valid pixel is never drawn."""
    from damagemap.cameras import Camera, look_at
    from damagemap.field.frame import FieldFrame
    from damagemap.field.trainer import RayBatcher

    rng = np.random.default_rng(seed)
    cams = [Camera(W, H, 30.0, 30.0, W / 2, H / 2, look_at([0.1 * i, 0, 1], [0, 0, 0], (0, 1, 0))) for i in range(4)]
    valid = [rng.random((H, W)) < density for _ in cams]
    valid[rng.integers(0, 4)] = np.zeros((H, W), bool)
    valid[rng.integers(0, 4)][rng.integers(0, H), rng.integers(0, W)] = True  # at least one valid pixel
    images = []
    for v in valid:  # each pixel's colour encodes its row, column and validity
        img = np.zeros((H, W, 3), np.uint8)
        img[..., 0], img[..., 1] = np.arange(H)[:, None], np.arange(W)[None, :]
        img[..., 2] = np.where(v, 255, 0)
        images.append(img)
    batcher = RayBatcher(cams, images, FieldFrame(center=np.zeros(3), scale=1.0), seed=seed, valid=valid)
    _, d, rgb, idx = batcher.sample(2_000)
    colours = (rgb.numpy() * 255).round().astype(int)
    assert np.all(colours[:, 2] == 255), "a ray through an invalid pixel"
    empty = [i for i, v in enumerate(valid) if not v.any()]
    assert not np.isin(idx.numpy(), empty).any()
    for i in np.unique(idx.numpy()):  # the ray goes through the pixel its colour names
        sel = idx.numpy() == i
        uv, _ = cams[i].project(cams[i].center + d.numpy()[sel].astype(np.float64))
        assert np.all(np.floor(uv[:, 0]) == colours[sel, 1]) and np.all(np.floor(uv[:, 1]) == colours[sel, 0])


def occlude(root: Path, *, with_valid: bool, alpha: bool = False, seed: int = 0) -> None:
    """A magenta block (a passer-by) in every training image of the plane scene, masked out (by a
    ``mask_path`` file, or by ``alpha``) or not (``benchmarks/bench_valid.py`` uses it too)."""
    rng = np.random.default_rng(seed)
    data = json.loads((root / "transforms.json").read_text())
    for fr in data["frames"]:
        path = root / fr["file_path"]
        img = np.asarray(Image.open(path)).copy()
        y, x = rng.integers(0, H - 12), rng.integers(0, W - 16)
        img[y:y + 12, x:x + 16] = (255, 0, 255)
        keep = np.full((H, W), 255, np.uint8)
        keep[y:y + 12, x:x + 16] = 0
        if alpha:
            _save(path, np.dstack([img, keep]))
            continue
        _save(path, img)
        if with_valid:
            fr["mask_path"] = f"valid/{path.stem}.png"
            _save(root / fr["mask_path"], keep)
    (root / "transforms.json").write_text(json.dumps(data))


def test_a_masked_passer_by_does_not_reach_the_field(tmp_path):
    """150 tiny steps on the analytic plane (held-out views are clean): the occluder masked out (by a
    mask file or by alpha) trains as well as no occluder; left in, it costs > 5 dB."""
    from damagemap.field import train

    psnr = {}
    for tag in ("clean", "occluded", "masked", "alpha"):
        root = make_plane_scene(tmp_path / tag)
        if tag != "clean":
            occlude(root, with_valid=tag == "masked", alpha=tag == "alpha")
        m = train(root, tmp_path / f"run_{tag}", preset="fast", iters=150, overrides=TINY)
        psnr[tag] = m["eval"]["psnr"]
    assert psnr["masked"] > psnr["occluded"] + 5.0 and psnr["alpha"] > psnr["occluded"] + 5.0, psnr
    assert psnr["masked"] > psnr["clean"] - 3.0 and psnr["alpha"] > psnr["clean"] - 3.0, psnr


def test_held_out_metrics_count_valid_pixels_and_fully_masked_scenes_are_refused(tmp_path):
    from damagemap.field import train

    root = make_plane_scene(tmp_path / "s")
    occlude(root / "test", with_valid=True)
    m = train(root, tmp_path / "run", preset="fast", iters=5, overrides=TINY)
    assert [p["valid_fraction"] for p in m["eval"]["per_image"]] == [1 - 12 * 16 / (H * W)] * 2
    assert "valid_fraction" not in m["eval"]
    data = json.loads((root / "transforms.json").read_text())
    for fr in data["frames"]:
        fr["mask_path"] = "none.png"
    _save(root / "none.png", np.zeros((H, W), np.uint8))
    (root / "transforms.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match="fewer than 2 images have a valid pixel"):
        train(root, tmp_path / "run2", preset="fast", iters=5, overrides=TINY)
    assert not (tmp_path / "run2").exists()


def test_sparse_features_come_from_valid_pixels_only(tiny_wall):
    from damagemap.scene import read_image
    from damagemap.sfm.sparse_depth import sparse_points

    scene = load_scene(tiny_wall)
    images = [read_image(f.image_path) for f in scene.frames]
    valid = []
    for img in images:
        v = np.zeros(img.shape[:2], bool)
        v[:, : img.shape[1] // 2] = True
        valid.append(v)
    full = sparse_points(scene.cameras, images)
    half = sparse_points(scene.cameras, images, valid=valid)
    assert 0 < len(half) < len(full)
    for k in range(len(half)):
        uv, _ = scene.cameras[half.camera[k]].project(half.points[k][None])
        assert uv[0, 0] < images[0].shape[1] // 2 + 1.0  # within the reprojection tolerance of the valid half


def test_scene_statistics_look_at_valid_pixels_only(tmp_path):
    """auto's statistics: a black occluder over most of half the views reads as varying exposure,
    and no depth under it as an unbounded scene, unless the masks leave those pixels out."""
    from damagemap.field.frame import analyse_scene
    from damagemap.field.trainer import _load_images

    root = make_plane_scene(tmp_path / "s")
    data = json.loads((root / "transforms.json").read_text())
    keep = np.full((H, W), 255, np.uint8)
    keep[:, : W * 4 // 5] = 0
    for k, fr in enumerate(data["frames"]):
        if k % 2:
            img = np.asarray(Image.open(root / fr["file_path"])).copy()
            img[keep == 0] = 0
            _save(root / fr["file_path"], img)
            depth = np.load(root / "depth" / f"{k:03d}.npy")
            depth[keep == 0] = np.nan
            np.save(root / "depth" / f"{k:03d}.npy", depth)
    (root / "transforms.json").write_text(json.dumps(data))
    before = analyse_scene(load_scene(root), _load_images(load_scene(root))[0])
    for k, fr in enumerate(data["frames"]):
        if k % 2:
            fr["mask_path"] = f"valid/{k:03d}.png"
            _save(root / fr["mask_path"], keep)
    (root / "transforms.json").write_text(json.dumps(data))
    scene = load_scene(root)
    images, valid = _load_images(scene)
    after = analyse_scene(scene, images, valid=valid)
    assert before.exposure_varies and not before.bounded
    assert not after.exposure_varies and after.bounded


# ---- fusion and extract ----------------------------------------------------------------------
def false_crack(root: Path, dst: Path, *, with_valid: bool, pick: float = 0.5, length_px: int = 60) -> Path:
    """``root`` copied with a crack that is not there: a ``length_px`` line of view 0 on the surface,
    far from every true crack (``pick`` in [0, 1) chooses among the places), drawn into the
    probability masks of the views that see it (as a segmenter would mark a cable or a passer-by's
    edge); with ``with_valid`` each such view's validity mask hides it (9x9 px around).
    ``benchmarks/bench_valid.py`` uses it too."""
    shutil.copytree(root, dst)
    scene = load_scene(dst)
    f0 = scene.frames[0]
    prob0 = read_probability_png(scene.mask_path(f0))
    z0 = read_depth(scene.depth_path(f0), prob0.shape)
    free = (cv2.dilate((prob0 > 0.02).astype(np.uint8), np.ones((41, 41), np.uint8)) == 0) & np.isfinite(z0)
    n = length_px
    starts = [(v, u) for v in range(20, prob0.shape[0] - 20, 4) for u in range(20, prob0.shape[1] - n - 20, 4)
              if free[v, u:u + n].all()]
    v, u = starts[int(pick * len(starts))]
    o, d = f0.camera.rays(np.stack([np.arange(u, u + n) + 0.5, np.full(n, v + 0.5)], -1))
    line = o + d * z0[v, u:u + n, None]
    data = json.loads((dst / "transforms.json").read_text())
    stamped = 0
    for k, f in enumerate(scene.frames):
        p = read_probability_png(scene.mask_path(f))
        z = read_depth(scene.depth_path(f), p.shape)
        uv, pz = f.camera.project(line)
        inside = (pz > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < p.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < p.shape[0])
        seen = inside.copy()
        seen[inside] = np.abs(z[uv[inside, 1].astype(int), uv[inside, 0].astype(int)] - pz[inside]) < 0.02 * pz[inside]
        if not seen.any():
            continue
        band = np.zeros(p.shape, np.uint8)
        cv2.polylines(band, [np.round(uv[seen] - 0.5).astype(np.int32)], False, 1, 2)
        p[band > 0] = 1.0
        write_probability_png(scene.mask_path(f), p)
        stamped += 1
        if with_valid:
            data["frames"][k]["mask_path"] = f"valid/{f.name}.png"
            _save(dst / "valid" / f"{f.name}.png", (cv2.dilate(band, np.ones((9, 9), np.uint8)) == 0).astype(np.uint8) * 255)
    assert stamped >= 2
    (dst / "transforms.json").write_text(json.dumps(data))
    return dst


@pytest.mark.filterwarnings("ignore:the measure stage needs")
@pytest.mark.parametrize("max_memory_mb", [None, 2.0])
def test_a_masked_false_crack_makes_no_crack(tiny_pier, tmp_path, max_memory_mb):
    """Without the validity masks the drawn line is found as an extra crack; with them it is not, and
    every true crack is still found (in memory, and in spatial bins under a memory cap)."""
    from damagemap.evaluate import evaluate_files
    from damagemap.extract import ExtractParams, extract

    params = ExtractParams(stride=2, max_memory_mb=max_memory_mb)
    found = {}
    for with_valid in (False, True):
        scene = false_crack(tiny_pier, tmp_path / f"scene_{with_valid}", with_valid=with_valid)
        out = tmp_path / f"out_{with_valid}"
        extract(scene, out, params=params)
        found[with_valid] = evaluate_files(out / "cracks.json", tiny_pier / "gt.json")
        summary = json.loads((out / "summary.json").read_text())
        assert ("spatial_bins" in summary) == (max_memory_mb is not None)
        masked = sum("mask_path" in fr for fr in json.loads((scene / "transforms.json").read_text())["frames"])
        assert summary["n_masked_images"] == masked and (masked >= 2) == with_valid
    assert found[False].missed == 0 and len(found[False].false_ids) == 1
    assert found[True].missed == 0 and found[True].false_ids == []
    if max_memory_mb is None:  # the report says how many images had pixels masked out
        from damagemap.export.report import write_report

        html = Path(write_report(tmp_path / "out_True")).read_text()
        assert f"images with pixels masked out</th><td>{masked}" in html.replace("\n", "")


def test_views_have_no_depth_where_nothing_counts(tmp_path):
    from damagemap.fusion import load_views, points_from_depth, stream_views

    root = make_plane_scene(tmp_path / "s", n=3, n_test=0)
    for i in range(3):
        write_probability_png(root / "masks" / f"{i:03d}.png", np.zeros((H, W)))
    keep = np.full((H, W), 255, np.uint8)
    keep[:, :10] = 0
    _occlude_with(root, 1, keep)
    views = load_views(load_scene(root))
    assert views.valid[0] is None and views.valid[1].sum() == (W - 10) * H
    assert np.isnan(views.depths[1][:, :10]).all() and np.isfinite(views.depths[1][:, 10:]).all()
    assert np.isfinite(views.depths[0]).all()
    streamed = stream_views(load_scene(root))
    assert all(np.array_equal(streamed.depths[i], views.depths[i], equal_nan=True) for i in range(3))
    rendered = views.without_invalid([np.ones((H, W), np.float32)] * 3)
    assert np.isnan(rendered[1][:, :10]).all() and np.isfinite(rendered[2]).all()
    assert len(points_from_depth(views).points) > 0


def _occlude_with(root: Path, k: int, keep: np.ndarray) -> None:
    data = json.loads((root / "transforms.json").read_text())
    data["frames"][k]["mask_path"] = f"valid/{k:03d}.png"
    _save(root / data["frames"][k]["mask_path"], keep)
    (root / "transforms.json").write_text(json.dumps(data))


# ---- segment ---------------------------------------------------------------------------------
def test_segment_writes_zero_where_nothing_counts(tmp_path):
    from damagemap.segment.api import segment_folder

    root = make_plane_scene(tmp_path / "s", n=2, n_test=0)
    keep = np.full((H, W), 255, np.uint8)
    keep[:5] = 0
    _occlude_with(root, 0, keep)
    img = np.full((H, W, 3), 200, np.uint8)
    img[:, 18:21] = 20  # a dark line: the classical filter's crack
    write_image(root / "images" / "000.png", img)
    write_image(root / "images" / "001.png", img)
    segment_folder(root, tmp_path / "m", method="classical")
    masked, plain = (read_probability_png(tmp_path / "m" / f"{i:03d}.png") for i in range(2))
    assert plain[:5, 18:21].min() > 0.0 and masked[:5].max() == 0.0
    assert np.array_equal(masked[5:], plain[5:])
    # a plain folder of RGBA images: the alpha channel is the mask
    _save(tmp_path / "rgba" / "a.png", np.dstack([img, keep]))
    segment_folder(tmp_path / "rgba", tmp_path / "m2", method="classical")
    assert read_probability_png(tmp_path / "m2" / "a.png")[:5].max() == 0.0
