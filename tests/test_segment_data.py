"""Training-data helpers: stem ranges, inpainting, the crack-paste synthesis trick, the sampler."""

from __future__ import annotations

import numpy as np
import pytest

from damagemap.errors import InputError
from damagemap.segment import data as D


def test_parse_stems():
    assert D.parse_stems("001-003,010") == {"001", "002", "003", "010"}
    assert D.parse_stems(None) is None
    with pytest.raises(InputError):
        D.parse_stems("1-x")


def _pair(seed=0, size=96):
    rng = np.random.default_rng(seed)
    img = rng.normal(160, 6, (size, size, 3)).clip(0, 255).astype(np.uint8)
    lab = np.zeros((size, size), bool)
    lab[:, 40:43] = True
    img[lab] = 60
    return img, lab


def test_inpaint_removes_the_crack():
    img, lab = _pair()
    clean = D.inpaint_cracks(img, lab)
    assert img[lab].mean() < 70 and clean[lab].mean() > 140


def test_paste_darkens_exactly_where_the_label_is():
    img, lab = _pair()
    bg = np.full((128, 128, 3), 170, np.uint8)
    out, pl = D.paste_crack(bg, img, lab, np.random.default_rng(3), scale=(1.0, 1.0))
    assert pl.shape == (128, 128) and 150 < pl.sum() < 600  # a 3 px x ~96-128 px line
    assert out[pl].mean() < 110            # the pasted crack is dark
    far = ~np.asarray(__import__("cv2").dilate(pl.astype(np.uint8), np.ones((9, 9), np.uint8)), bool)
    assert abs(out[far].mean() - 170) < 3  # the background is untouched away from it


def test_sampler_batches_have_labels_and_valid_ranges():
    pairs = [_pair(i) for i in range(3)]
    s = D.Sampler(pairs, [np.full((120, 120, 3), 150, np.uint8)], D.crack_crops(pairs, size=64, per_image=2,
                  rng=np.random.default_rng(0)), size=64, synth_fraction=0.5, seed=1)
    x, y = s.batch(12)
    assert x.shape == (12, 3, 64, 64) and y.shape == (12, 1, 64, 64)
    assert 0 <= x.min() and x.max() <= 1 and set(np.unique(y)) <= {0.0, 1.0}
    assert y.sum() > 0
