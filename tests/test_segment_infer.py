"""Inference (tiling, TTA, odd inputs), metrics, classical baseline, folder I/O and the CLI verbs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from damagemap.errors import InputError
from damagemap.segment import DEFAULT_WEIGHTS, segment_images
from damagemap.segment.infer import DIHEDRAL, _forward, as_rgb, fuse_batchnorm, predict_strnet
from damagemap.segment.metrics import counts, evaluate, scores
from damagemap.segment.model import STRNet

torch.set_num_threads(1)


def crack_image(h: int = 96, w: int = 128, *, seed: int = 0, width: int = 3):
    """Grey noisy concrete with one dark diagonal crack of ``width`` px: (rgb uint8, truth bool)."""
    rng = np.random.default_rng(seed)
    img = rng.normal(150, 8, (h, w)).clip(0, 255)
    yy, xx = np.mgrid[:h, :w]
    truth = np.abs((yy - 0.5 * xx - h * 0.2)) < width / 2
    img[truth] = 70
    rgb = np.repeat(img[..., None], 3, axis=2).astype(np.uint8)
    return rgb, truth


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    m = STRNet().eval()
    if DEFAULT_WEIGHTS.exists():
        from damagemap.segment.weights import load_model

        m = load_model()
    return m


def test_shipped_weights_exist_and_are_small():
    assert DEFAULT_WEIGHTS.exists()
    assert DEFAULT_WEIGHTS.stat().st_size < 6_000_000


def test_tta_is_the_mean_of_the_eight_transformed_passes(model):
    rgb = as_rgb(crack_image(48, 64)[0])  # not square: rotated passes are 64 x 48
    got = predict_strnet(model, rgb, tta=True)
    x = torch.from_numpy(rgb.transpose(2, 0, 1)[None].copy())
    passes = []
    with torch.no_grad():
        for k, flip in DIHEDRAL:
            xt = torch.flip(x, dims=(3,)) if flip else x
            logits = model(torch.rot90(xt, k, dims=(2, 3))) - getattr(model, "logit_bias", 0.0)
            y = torch.rot90(torch.sigmoid(logits), -k, dims=(2, 3))
            passes.append((torch.flip(y, dims=(3,)) if flip else y)[0, 0].numpy())
    assert len(passes) == 8
    np.testing.assert_allclose(got, np.mean(passes, axis=0), atol=1e-5)
    plain = predict_strnet(model, rgb)
    assert not np.allclose(got, plain, atol=1e-4)  # the transforms do change the answer


def test_tiled_equals_untiled_within_tolerance(model):
    rgb = as_rgb(crack_image(136, 200, seed=3)[0])
    whole = predict_strnet(model, rgb, tile=256)
    tiled = predict_strnet(model, rgb, tile=96, overlap=32, batch=3)
    assert tiled.shape == whole.shape == (136, 200)
    diff = np.abs(tiled - whole)
    assert diff.mean() < 0.03, diff.mean()
    assert np.mean(diff > 0.25) < 0.01


def test_batchnorm_folding_keeps_the_output(model):
    import copy

    x = torch.rand(1, 3, 32, 48)
    with torch.no_grad():
        a = torch.sigmoid(model(x))
        b = torch.sigmoid(fuse_batchnorm(copy.deepcopy(model))(x))
    assert torch.allclose(a, b, atol=1e-4)


def test_grey_rgba_16bit_float_and_tiny_images(model):
    rgb, _ = crack_image(40, 56)
    grey = rgb[..., 0]
    rgba = np.dstack([rgb, np.full(grey.shape, 255, np.uint8)])
    p_rgb = segment_images([rgb])[0]
    p_grey, p_rgba, p_16, p_f = segment_images([grey, rgba, grey.astype(np.uint16) * 257, grey / 255.0])
    for p in (p_grey, p_rgba, p_16, p_f):
        assert p.shape == (40, 56) and p.dtype == np.float32
        np.testing.assert_allclose(p, p_rgb, atol=1e-5)
    for shape in [(1, 1), (3, 5), (7, 9, 3), (9, 700, 3)]:
        out = segment_images([np.full(shape, 120, np.uint8)])[0]
        assert out.shape == shape[:2] and np.isfinite(out).all() and 0 <= out.min() <= out.max() <= 1


@pytest.mark.parametrize("bad", [np.zeros((0, 5, 3), np.uint8), np.zeros((4, 4, 2), np.uint8),
                                 np.full((8, 8), np.nan)])
def test_bad_arrays_raise_input_error(bad):
    with pytest.raises(InputError):
        segment_images([bad])


def test_metrics_by_hand():
    true = np.zeros((10, 10), bool)
    true[:, 4:6] = True                      # 20 crack pixels
    pred = np.zeros_like(true)
    pred[:, 5:7] = True                      # shifted by one pixel
    c = counts(pred, true, tol_px=2)
    s = scores(c)
    assert (c["tp"], c["fp"], c["fn"]) == (10, 10, 10)
    assert s.precision == s.recall == s.f1 == pytest.approx(0.5)
    assert s.miou == pytest.approx(0.5 * (10 / 30 + 70 / 90))
    assert s.f1_tol == pytest.approx(1.0)
    far = np.zeros_like(true)
    far[:, 9] = True                         # 3 px away from column 6... 4 px from column 5
    assert scores(counts(far, true, tol_px=2)).f1_tol == pytest.approx(0.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000))
def test_tolerant_scores_never_below_strict(seed):
    rng = np.random.default_rng(seed)
    true = rng.random((16, 16)) > 0.8
    pred = rng.random((16, 16)) > 0.7
    s = scores(counts(pred, true))
    assert s.precision_tol >= s.precision - 1e-12 and s.recall_tol >= s.recall - 1e-12
    assert 0 <= s.miou <= 1
    same = scores(counts(true, true))
    assert same.f1 == same.f1_tol == same.miou == 1.0


def test_evaluate_finds_the_best_threshold():
    true = np.zeros((20, 20), bool)
    true[5:8] = True
    prob = np.where(true, 0.72, 0.6).astype(np.float32)  # only thresholds in (0.6, 0.72] separate
    r = evaluate([prob], [true], threshold=0.5)
    assert r["overall"].precision == pytest.approx(60 / 400)
    assert 0.6 < r["best_threshold"] <= 0.72 and r["best_f1"] == pytest.approx(1.0)


def test_classical_baseline_finds_a_line_and_ignores_pores():
    from damagemap.segment.classical import classical_probability

    rgb, truth = crack_image(128, 160, width=3)
    rng = np.random.default_rng(1)
    img = rgb.astype(np.int32)
    for y, x in rng.integers(4, 120, (25, 2)):  # dark pores, 3x3
        if not truth[y - 3:y + 4, x - 3:x + 4].any():
            img[y - 1:y + 2, x - 1:x + 2] = 70
    prob = classical_probability(as_rgb(img.astype(np.uint8)))
    s = scores(counts(prob >= 0.5, truth))
    assert s.f1_tol > 0.85, s
    assert segment_images([img.astype(np.uint8)], method="classical")[0].shape == truth.shape


def test_strnet_segments_a_synthetic_crack():
    rgb, truth = crack_image(128, 160, width=4, seed=2)
    prob = segment_images([rgb])[0]
    s = scores(counts(prob >= 0.5, truth))
    assert s.f1_tol > 0.7, s


def _folder(tmp_path, n=2):
    d = tmp_path / "imgs"
    d.mkdir()
    truths = tmp_path / "true"
    truths.mkdir()
    for i in range(n):
        rgb, t = crack_image(48, 64, seed=i)
        Image.fromarray(rgb).save(d / f"v{i}.jpg" if i % 2 else d / f"v{i}.png")
        Image.fromarray((t * 255).astype(np.uint8)).save(truths / f"v{i}.png")
    return d, truths


def test_segment_folder_and_eval_cli(tmp_path, capsys):
    from damagemap.cli import main

    d, truths = _folder(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["segment", str(d), "--out", str(tmp_path / "masks"), "--method", "classical"])
    assert e.value.code == 0
    files = sorted(p.name for p in (tmp_path / "masks").iterdir())
    assert files == ["v0.png", "v1.png"]
    assert np.asarray(Image.open(tmp_path / "masks" / "v1.png")).shape == (48, 64)
    with pytest.raises(SystemExit) as e:
        main(["segment-eval", str(tmp_path / "masks"), str(truths)])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "overall (2)" in out and "best threshold" in out


def test_unreadable_image_exits_2_and_writes_nothing(tmp_path, capsys):
    from damagemap.cli import main

    d, _ = _folder(tmp_path)
    (d / "v9.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(SystemExit) as e:
        main(["segment", str(d), "--out", str(tmp_path / "masks"), "--method", "classical"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "v9.png" in err and len(err.strip().splitlines()) == 1
    assert not any(p.suffix == ".png" for p in (tmp_path / "masks").rglob("*")) if (tmp_path / "masks").exists() else True


def test_corrupt_weights_via_cli_exit_2(tmp_path):
    from damagemap.cli import main

    d, _ = _folder(tmp_path, n=1)
    (tmp_path / "w.pt").write_bytes(b"garbage")
    with pytest.raises(SystemExit) as e:
        main(["segment", str(d), "--out", str(tmp_path / "m"), "--weights", str(tmp_path / "w.pt")])
    assert e.value.code == 2


def test_shipped_weights_on_crackforest_test_images(shared_dir):
    from damagemap.scene import read_probability_png

    cf = shared_dir / "data" / "crackforest"
    stems = ["081", "090", "100", "110"]
    probs = segment_images([cf / "images" / f"{s}.jpg" for s in stems])
    trues = [read_probability_png(cf / "masks" / f"{s}.png") > 0.5 for s in stems]
    r = evaluate(probs, trues, sweep=(0.5,))
    assert r["overall"].f1_tol > 0.7, r["overall"]
    assert r["overall"].f1 > 0.45, r["overall"]


def test_packaged_weight_names_resolve_and_a_real_file_wins(tmp_path, monkeypatch):
    from damagemap.segment.weights import PACKAGED, load_model, resolve_weights

    assert resolve_weights(None) == DEFAULT_WEIGHTS == resolve_weights("default")
    cf = resolve_weights("crackforest")
    assert cf == PACKAGED["crackforest"] and cf.is_file() and cf.stat().st_size < 6_000_000
    assert load_model("crackforest").upscale_bias.keys() == {"1.5"}
    monkeypatch.chdir(tmp_path)
    (tmp_path / "crackforest").write_bytes(b"not weights")   # a user's own file of that name
    assert resolve_weights("crackforest") == Path("crackforest")
    with pytest.raises(InputError, match="crackforest"):
        load_model("crackforest")


def test_crackforest_weights_beat_the_default_on_crackforest_test_images(shared_dir):
    """Four test-split images (081-118: never trained on, no threshold chosen on them): the
    CrackForest-only file scores strict F1 0.674 here, the default 0.607 (full split: 0.734 / 0.706)."""
    from damagemap.scene import read_probability_png

    cf = shared_dir / "data" / "crackforest"
    stems = ["081", "090", "100", "110"]
    trues = [read_probability_png(cf / "masks" / f"{s}.png") > 0.5 for s in stems]
    images = [cf / "images" / f"{s}.jpg" for s in stems]
    default = evaluate(segment_images(images), trues, sweep=(0.5,))["overall"]
    special = evaluate(segment_images(images, weights="crackforest"), trues, sweep=(0.5,))["overall"]
    assert special.f1 > default.f1 + 0.03 and special.f1_tol > default.f1_tol, (special, default)


def test_shipped_weights_ignore_toy_pier_edges_and_keep_crack_widths(tmp_path):
    """An unseen toy pier (seed 100, never trained on) at 320x240: box edges and the ground contact
    line in view, true crack = coverage >= 0.5. The first shipped weights scored F1@2px 0.54 here."""
    import cv2

    from damagemap.scene import read_probability_png
    from damagemap.synth import make_scene

    d = make_scene(tmp_path / "pier", kind="pier", seed=100, views=6, size=(320, 240), test_views=0)
    imgs = sorted((d / "images").glob("*.png"))
    trues = [read_probability_png(d / "masks" / p.name) >= 0.5 for p in imgs]
    probs = segment_images(imgs)
    s = evaluate(probs, trues, sweep=(0.5,))["overall"]
    assert s.f1_tol > 0.8 and s.precision_tol > 0.75, s
    band = [cv2.dilate(t.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0 for t in trues]
    mass = sum(float(p[b].sum()) for p, b in zip(probs, band)) / sum(int(t.sum()) for t in trues)
    assert 0.7 < mass < 1.4, mass  # probability mass near the cracks ~ their true pixel count (width)


def test_parallel_workers_give_the_same_maps_in_order(tmp_path):
    imgs = [crack_image(64, 96, seed=i)[0] for i in range(4)]
    one = segment_images(imgs)
    two = segment_images(imgs, workers=2)
    assert len(two) == 4 and torch.get_num_threads() == 1  # the module's setting is restored
    for a, b in zip(one, two):
        np.testing.assert_allclose(a, b, atol=1e-5)
    d, _ = _folder(tmp_path, n=3)
    from damagemap.segment import segment_folder

    written = segment_folder(d, tmp_path / "m", workers=2)
    assert [p.name for p in written] == ["v0.png", "v1.png", "v2.png"]
    back = np.asarray(Image.open(tmp_path / "m" / "v2.png"), np.float32) / 255
    ref = segment_images([d / "v2.png"])[0]
    assert np.abs(back - ref).max() <= 1 / 255 + 1e-6


class _Pointwise(torch.nn.Module):
    """A network without spatial context (1x1 conv): its map does not depend on tiles or bands."""

    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 1, 1)
        with torch.no_grad():
            self.conv.weight.copy_(torch.tensor([-6.0, -6.0, -6.0]).view(1, 3, 1, 1))
            self.conv.bias.fill_(7.0)

    def forward(self, x):
        return self.conv(x)


def test_an_upscaled_pass_of_a_tall_image_runs_in_bounded_bands(monkeypatch):
    """Past ``BAND_PIXELS`` (at the enlarged size) the image is enlarged band by band (row bands
    overlapping by ``BAND_OVERLAP``): no resize is larger than the bound, and for a network
    without spatial context the blended bands give the whole-image map (up to the bicubic rows at
    each band's edge, which get the ramp's floor weight)."""
    import damagemap.segment.infer as infer

    rng = np.random.default_rng(3)
    rgb = rng.random((700, 96, 3), dtype=np.float32)
    rgb[:, 40:43] = 0.05                                        # dark lines across and along the bands
    rgb[186:189] = rgb[400:402] = 0.05
    model = _Pointwise().eval()
    whole = infer._predict_upscaled(model, rgb, 2.0, bias=0.0)
    sizes = []
    real = infer._resized_pass
    monkeypatch.setattr(infer, "_resized_pass", lambda m, x, s, **kw: sizes.append(x.shape[0]) or real(m, x, s, **kw))
    monkeypatch.setattr(infer, "BAND_PIXELS", 256 * 96 * 4)
    banded = infer._predict_upscaled(model, rgb, 2.0, bias=0.0)
    assert len(sizes) == 4 and max(sizes) <= 256, sizes   # 4 bands of 223 rows (overlaps of 64), not one of 700
    assert banded.shape == whole.shape and banded.dtype == np.float32
    assert np.abs(banded - whole).max() < 0.02 and ((banded >= 0.5) == (whole >= 0.5)).mean() > 0.999
