"""Wide cracks (seventh session): training windows zoomed so thin labelled cracks become wide ones
(``Sampler(wide_fraction=...)``, ``segment-train --wide-fraction``), the shipped weights on close-up
views, and the width calibration (``--calibrate-width``)."""

from __future__ import annotations

import numpy as np
import pytest

from damagemap.segment.data import Sampler


def _band_image(h=64, w=64):
    rng = np.random.default_rng(1)
    img = rng.integers(120, 200, (h, w, 3), dtype=np.uint8)
    lab = np.zeros((h, w), bool)
    lab[:, 30:33] = True                        # a 3-px vertical crack
    img[lab] = 30
    return img, lab


def _width(lab: np.ndarray) -> float:
    """Area over the longer extent: the band's thickness whichever way a rotation turned it."""
    return lab.sum() / max(lab.any(0).sum(), lab.any(1).sum())


def _widths(sampler: Sampler, n: int = 16) -> list[float]:
    return [_width(lab) for lab in (sampler.sample()[1] for _ in range(n)) if lab.any()]


def test_wide_windows_of_real_pairs_are_zoomed():
    pair = _band_image()
    native = Sampler([pair], [], [], size=32, synth_fraction=0.0, seed=3, pair_scale=(1.0, 1.0))
    wide = Sampler([pair], [], [], size=32, synth_fraction=0.0, seed=3, pair_scale=(1.0, 1.0),
                   wide_fraction=1.0, wide_scale=(3.0, 3.0))
    assert np.median(_widths(native)) == 3.0
    assert 8.0 <= np.median(_widths(wide)) <= 10.0   # three times the band


def test_wide_fraction_zero_leaves_the_samples_unchanged():
    """Older runs' commands give the same samples: no random number is drawn for the zoom."""
    pair = _band_image()
    a = Sampler([pair], [], [], size=32, synth_fraction=0.0, seed=5, pair_scale=(1.0, 1.0))
    b = Sampler([pair], [], [], size=32, synth_fraction=0.0, seed=5, pair_scale=(1.0, 1.0),
                wide_fraction=0.0, wide_scale=(2.0, 4.0))
    for _ in range(6):
        (xa, la), (xb, lb) = a.sample(), b.sample()
        assert np.array_equal(xa, xb) and np.array_equal(la, lb)


def test_wide_windows_of_synthesised_samples_paste_wider_cracks():
    img, lab = _band_image(96, 96)
    bg = np.full((96, 96, 3), 160, np.uint8)
    crop = (img[16:80, 0:64], lab[16:80, 0:64])
    kw = dict(size=64, synth_fraction=1.0, seed=2)
    native = Sampler([(img, lab)], [bg], [crop], **kw)
    wide = Sampler([(img, lab)], [bg], [crop], **kw, wide_fraction=1.0, wide_scale=(3.0, 3.0))
    assert np.median(_widths(wide, 40)) > 2.0 * np.median(_widths(native, 40))


def test_wide_toy_zooms_the_toy_windows_only_when_asked():
    img, lab = _band_image()
    toy = [(img, lab, np.zeros((0, 2), np.int32))]
    kw = dict(size=32, synth_fraction=0.0, seed=4, toy=toy, toy_fraction=1.0, wide_fraction=1.0, wide_scale=(3.0, 3.0))
    assert np.median(_widths(Sampler([(img, lab)], [], [], **kw))) == 3.0
    assert 8.0 <= np.median(_widths(Sampler([(img, lab)], [], [], **kw, wide_toy=True))) <= 10.0


@pytest.mark.parametrize("kw, match", [(dict(wide_scale=(4.0, 1.5)), "wide_scale"),
                                       (dict(wide_fraction=1.5), "wide_fraction")])
def test_train_rejects_bad_wide_options(tmp_path, kw, match):
    from damagemap.segment.train import TrainConfig, train_strnet

    with pytest.raises(ValueError, match=match):
        train_strnet(tmp_path, tmp_path / "w.pt", log=None, config=TrainConfig(crop=32, **kw))


def test_cli_wide_scale_must_be_two_numbers(tmp_path):
    from typer.testing import CliRunner

    from damagemap.cli import app

    r = CliRunner().invoke(app, ["segment-train", str(tmp_path), "--out", str(tmp_path / "w.pt"),
                                 "--wide-scale", "3"])
    assert r.exit_code == 2
    assert "--wide-scale" in r.output and not (tmp_path / "w.pt").exists()


def test_shipped_weights_segment_wide_close_up_cracks(tmp_path):
    """An unseen toy pier (seed 100) photographed close: 960x720, 6-18 mm cracks on a 1 mm texture,
    so the true masks are ~8 px wide (CrackForest's are ~3). The weights before the seventh session
    traced only the cracks' dark borders here: F1@2px 0.738, recall 0.50, widths about half."""
    from damagemap.scene import read_probability_png
    from damagemap.segment import segment_images
    from damagemap.segment.metrics import evaluate
    from damagemap.synth import make_scene

    d = make_scene(tmp_path / "close", kind="pier", seed=100, views=3, size=(960, 720), test_views=0,
                   gsd_m=0.001, crack_width_mm=(6.0, 18.0))
    images = sorted((d / "images").glob("*.png"))
    trues = [read_probability_png(d / "masks" / p.name) >= 0.5 for p in images]
    probs = segment_images(images)
    s = evaluate(probs, trues, sweep=(0.5,))["overall"]
    assert s.f1_tol > 0.95 and s.recall > 0.9 and s.precision > 0.9, s
    area = sum(int((p >= 0.5).sum()) for p in probs) / sum(int(t.sum()) for t in trues)
    assert 0.85 < area < 1.15, area          # widths neither halved nor swollen


def _pairs_folder(root, n=3, size=48):
    """A tiny labelled folder (images/, masks/) of dark 3-px lines, and the same pairs as arrays."""
    from PIL import Image

    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    pairs = []
    for i in range(n):
        img, lab = _band_image(size, size)
        Image.fromarray(img).save(root / "images" / f"{i:03d}.png")
        Image.fromarray(lab.astype(np.uint8) * 255).save(root / "masks" / f"{i:03d}.png")
        pairs.append((img, lab))
    return pairs


def test_width_calibration_cuts_where_the_toy_area_is_true(tmp_path, monkeypatch):
    """``calibrate_threshold(for_width=True)``: among the thresholds, the one whose predicted
    crack area on the toy pairs is nearest their true area, checked against a direct count."""
    from damagemap.segment import calibrate as C
    from damagemap.segment import train as T
    from damagemap.segment.infer import as_rgb, fuse_batchnorm, predict_strnet
    from damagemap.segment.model import STRNet
    from damagemap.segment.weights import load_model, save_weights, weights_meta

    pairs = _pairs_folder(tmp_path / "d")
    monkeypatch.setattr(T, "render_toy_pairs", lambda seeds: pairs)   # stands in for rendered toy views
    out = tmp_path / "w.pt"
    save_weights(STRNet().eval(), out)
    ths = [0.3, 0.4, 0.5, 0.6, 0.7]
    t = C.calibrate_threshold(out, tmp_path / "d", toy_pairs="1", thresholds=ths, for_width=True, log=None)
    fast = fuse_batchnorm(load_model(tmp_path / "w.pt"))
    fast.logit_bias = 0.0
    probs = [predict_strnet(fast, as_rgb(i)) for i, _ in pairs]
    true = sum(int(lab.sum()) for _, lab in pairs)
    gap = {th: abs(sum(int((p >= th).sum()) for p in probs) / true - 1.0) for th in ths}
    assert gap[t] == min(gap.values()) and len(set(gap.values())) > 1, gap
    meta = weights_meta(out)
    assert meta["calibrated_for"] == "toy crack area = true area" and meta["calibrated_threshold"] == t
    with pytest.raises(ValueError, match="toy_pairs"):
        C.calibrate_threshold(out, tmp_path / "d", thresholds=ths, for_width=True, log=None)


def test_cli_calibrate_width_needs_toy_pairs(tmp_path):
    from typer.testing import CliRunner

    from damagemap.cli import app

    r = CliRunner().invoke(app, ["segment-train", str(tmp_path), "--out", str(tmp_path / "w.pt"),
                                 "--calibrate-only", "--calibrate-width"])
    assert r.exit_code == 2 and "--toy-pairs" in r.output and not (tmp_path / "w.pt").exists()
