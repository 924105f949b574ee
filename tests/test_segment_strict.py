"""Third session's strict-F1 work: native-scale labelled windows, the threshold sweep's reuse of the
truth's tolerance band, and the CLI's --pair-scale parsing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.segment.data import Sampler, random_window
from damagemap.segment.metrics import _near, counts


def _find(img: np.ndarray, win: np.ndarray) -> list[tuple[int, int]]:
    """Every (y, x) where ``win`` is an exact sub-array of ``img``."""
    s = win.shape[0]
    return [(y, x) for y in range(img.shape[0] - s + 1) for x in range(img.shape[1] - s + 1)
            if np.array_equal(img[y:y + s, x:x + s], win)]


def test_native_scale_windows_are_exact_crops_of_image_and_label():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (48, 56, 3), dtype=np.uint8)
    lab = rng.random((48, 56)) < 0.3
    for k in range(5):
        win, wl = random_window(img, lab, np.random.default_rng(k), size=32, scale=(1.0, 1.0))
        spots = _find(img, win)
        assert len(spots) == 1
        y, x = spots[0]
        assert np.array_equal(wl, lab[y:y + 32, x:x + 32])
    # the default rescale range resamples, so a window is (almost surely) no exact crop
    moved = [not _find(img, random_window(img, lab, np.random.default_rng(k), size=32)[0]) for k in range(5)]
    assert sum(moved) >= 4


def test_sampler_pair_scale_reaches_the_real_windows():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (40, 40, 3), dtype=np.uint8)
    lab = np.zeros((40, 40), bool)
    lab[10:13, :] = True                       # a 3-px band: 120 of 1600 pixels
    native = Sampler([(img, lab)], [], [], size=32, synth_fraction=0.0, seed=3, pair_scale=(1.0, 1.0))
    zoomed = Sampler([(img, lab)], [], [], size=32, synth_fraction=0.0, seed=3, pair_scale=(2.0, 2.0))
    def thickness(sampler):  # the band's largest thickness across it over 12 windows
        labs = [sampler.sample()[1] for _ in range(12)]
        return max(min(lab.sum(0).max(), lab.sum(1).max()) for lab in labs)

    assert thickness(native) == 3             # the label's own 3 px (rotations and flips keep it)
    assert thickness(zoomed) in (6, 7)        # twice the scale, twice the band


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), tol=st.sampled_from([1.0, 2.0, 3.0]))
def test_counts_with_a_precomputed_band_equal_counts_without(seed, tol):
    rng = np.random.default_rng(seed)
    true = rng.random((24, 30)) < 0.1
    pred = rng.random((24, 30)) < 0.15
    assert counts(pred, true, tol_px=tol, near_true=_near(true, tol)) == counts(pred, true, tol_px=tol)


def test_train_rejects_a_bad_pair_scale(tmp_path):
    from damagemap.segment.train import TrainConfig, train_strnet

    with pytest.raises(ValueError, match="pair_scale"):
        train_strnet(tmp_path, tmp_path / "w.pt", log=None, config=TrainConfig(pair_scale=(1.4, 0.6), crop=32))


def test_cli_pair_scale_must_be_two_numbers(tmp_path):
    from typer.testing import CliRunner

    from damagemap.cli import app

    r = CliRunner().invoke(app, ["segment-train", str(tmp_path), "--out", str(tmp_path / "w.pt"),
                                 "--pair-scale", "one"])
    assert r.exit_code == 2
    assert "--pair-scale" in r.output and not (tmp_path / "w.pt").exists()


def test_cli_loss_weights_must_not_both_be_zero(tmp_path):
    from typer.testing import CliRunner

    from damagemap.cli import app

    for weights in (["--tversky-weight", "0", "--bce-weight", "0"], ["--bce-weight", "-1"]):
        r = CliRunner().invoke(app, ["segment-train", str(tmp_path), "--out", str(tmp_path / "w.pt"), *weights])
        assert r.exit_code == 2, r.output
        assert "--bce-weight" in r.output and not (tmp_path / "w.pt").exists()


# ---- upscaled inference ---------------------------------------------------------------------------

def _crack(h: int = 40, w: int = 56, seed: int = 0):
    rng = np.random.default_rng(seed)
    img = rng.normal(0.6, 0.03, (h, w)).clip(0, 1)
    yy, xx = np.mgrid[:h, :w]
    truth = np.abs(yy - 0.4 * xx - 8) < 1.5
    img[truth] = 0.25
    return np.repeat(img[..., None], 3, axis=2).astype(np.float32), truth


@pytest.fixture(scope="module")
def net():
    import torch

    from damagemap.segment.model import STRNet

    torch.manual_seed(0)
    m = STRNet().eval()
    m.logit_bias, m.upscale_bias = 0.0, {}
    return m


def test_upscaled_prediction_is_the_area_mean_of_the_bigger_map(net):
    import cv2

    from damagemap.segment.infer import predict_strnet

    rgb, _ = _crack()
    got = predict_strnet(net, rgb, upscale=2.0)
    big = cv2.resize(rgb, (112, 80), interpolation=cv2.INTER_CUBIC).clip(0, 1)
    ref = predict_strnet(net, big).reshape(40, 2, 56, 2).mean(axis=(1, 3))  # x2 area = 2x2 block mean
    assert got.shape == (40, 56) and got.dtype == np.float32
    np.testing.assert_allclose(got, ref, atol=1e-5)
    np.testing.assert_array_equal(predict_strnet(net, rgb, upscale=1.0), predict_strnet(net, rgb))


@settings(max_examples=20, deadline=None)
@given(t=st.floats(0.05, 0.95))
def test_the_upscale_bias_moves_the_cut_to_one_half(net, t):
    from damagemap.segment.infer import _predict_upscaled, predict_strnet

    rgb, _ = _crack(seed=1)
    raw = _predict_upscaled(net, rgb, 1.5, bias=0.0)
    net.upscale_bias = {"1.5": float(np.log(t / (1 - t)))}
    try:
        shifted = predict_strnet(net, rgb, upscale=1.5)
    finally:
        net.upscale_bias = {}
    margin = np.abs(raw - t) > 1e-4   # float rounding right at the cut
    np.testing.assert_array_equal((shifted >= 0.5)[margin], (raw >= t)[margin])


def test_calibrate_upscale_stores_a_threshold_that_loads(tmp_path):
    from PIL import Image

    from damagemap.segment.model import STRNet
    from damagemap.segment.calibrate import calibrate_upscale_threshold
    from damagemap.segment.weights import load_model, save_weights, weights_meta

    (tmp_path / "d" / "images").mkdir(parents=True)
    (tmp_path / "d" / "masks").mkdir()
    for i in range(2):
        rgb, truth = _crack(seed=i)
        Image.fromarray((rgb * 255).astype(np.uint8)).save(tmp_path / "d" / "images" / f"{i:03d}.png")
        Image.fromarray(truth.astype(np.uint8) * 255).save(tmp_path / "d" / "masks" / f"{i:03d}.png")
    w = tmp_path / "w.pt"
    save_weights(STRNet(), w, meta={"logit_bias": 0.3})
    t = calibrate_upscale_threshold(w, tmp_path / "d", upscale=1.5, thresholds=[0.3, 0.5, 0.7], log=None)
    assert t in (0.3, 0.5, 0.7)
    meta = weights_meta(w)
    assert meta["logit_bias"] == 0.3                       # the 1x calibration is kept
    assert load_model(w).upscale_bias == {"1.5": pytest.approx(np.log(t / (1 - t)))}


def test_bad_upscale_is_an_input_error():
    from damagemap.errors import InputError
    from damagemap.segment import segment_images

    with pytest.raises(InputError, match="upscale"):
        segment_images([np.zeros((32, 32, 3), np.uint8)], upscale=10.0)


def test_cli_segment_upscale_writes_full_size_masks(tmp_path):
    from PIL import Image
    from typer.testing import CliRunner

    from damagemap.cli import app
    from damagemap.scene import read_probability_png

    (tmp_path / "in").mkdir()
    rgb, _ = _crack(36, 50)
    Image.fromarray((rgb * 255).astype(np.uint8)).save(tmp_path / "in" / "a.png")
    r = CliRunner().invoke(app, ["segment", str(tmp_path / "in"), "--out", str(tmp_path / "out"), "--upscale", "1.5"])
    assert r.exit_code == 0, r.output
    assert read_probability_png(tmp_path / "out" / "a.png").shape == (36, 50)
