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
