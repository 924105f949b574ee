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


def _edge_scene(size=(120, 160)):
    """A bright box on a dark ground (one long straight edge at row 70) plus a thin crack."""
    h, w = size
    rng = np.random.default_rng(4)
    img = np.full((h, w, 3), 70, np.float32)
    img[:70] = 170
    img = (img + rng.normal(0, 3, img.shape)).clip(0, 255).astype(np.uint8)
    lab = np.zeros((h, w), bool)
    lab[10:60, 100:102] = True
    img[lab] = 90
    return img, lab


def test_edge_points_find_the_structure_edge_not_the_crack():
    img, lab = _edge_scene()
    e = D.edge_points(img, lab)
    assert len(e) > 100                                   # the 160-px box edge
    assert np.all(np.abs(e[:, 0] - 69.5) <= 2.5), np.unique(e[:, 0])  # all of them on it
    assert not np.any((np.abs(e[:, 1] - 100.5) < 8) & (e[:, 0] < 64))  # none beside the crack


def test_sampler_toy_windows_centre_on_edges_with_their_true_labels():
    img, lab = _edge_scene()
    toy = [(img, lab, D.edge_points(img, lab))]
    s = D.Sampler([_pair()], [], [], size=48, toy=toy, toy_fraction=1.0, toy_edge=1.0, seed=2)
    for _ in range(10):
        win, wl = s._toy_sample(s.rng)
        assert win.shape == (48, 48, 3)
        rows = np.abs(win.astype(int).mean(axis=(1, 2))[1:] - win.astype(int).mean(axis=(1, 2))[:-1])
        assert rows.max() > 50                            # the window holds the box edge
    s.toy_edge = 0.0                    # then 85 % crack-centred windows (with their labels), 15 % random
    hits = [s._toy_sample(s.rng)[1].sum() for _ in range(20)]
    assert sum(h > 0 for h in hits) >= 13 and max(hits) <= lab.sum()
