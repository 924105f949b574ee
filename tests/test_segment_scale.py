"""Automatic input scale (``upscale="auto"``, damagemap/segment/scale.py): the width probe, the
rule, and the shipped weights on cracks wider than they were trained on."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.errors import InputError
from damagemap.segment.scale import MIN_SKELETON_PX, THIN_PX, choose_scale, crack_width_px, parse_upscale


def _bar(width: int, length: int, angle_deg: float = 0.0, size: int = 400) -> np.ndarray:
    """A straight crack ``width`` px wide (pixel centres within width/2 of its axis) and ``length``
    px long through the middle of the image, at ``angle_deg``."""
    yy, xx = np.mgrid[:size, :size] - size // 2
    a = np.deg2rad(angle_deg)
    along, across = xx * np.cos(a) + yy * np.sin(a), -xx * np.sin(a) + yy * np.cos(a)
    return (-width / 2 < across) & (across <= width / 2) & (np.abs(along) <= length / 2)  # width px per column


@settings(max_examples=40, deadline=None)
@given(width=st.integers(1, 25), angle=st.floats(0, 180))
def test_width_of_a_long_bar_is_its_thickness(width, angle):
    """Area over skeleton length: exact for a long bar up to its round caps and pixel steps."""
    w = crack_width_px(_bar(width, 12 * width + 60, angle))
    assert 0.85 * width - 0.6 <= w <= 1.15 * width + 0.6, w


def test_no_crack_or_specks_say_nothing():
    assert crack_width_px(np.zeros((64, 64), bool)) == 0.0
    specks = np.zeros((64, 64), bool)
    specks[::16, ::16] = True                    # 16 isolated pixels: skeleton < MIN_SKELETON_PX
    assert specks.sum() < MIN_SKELETON_PX and crack_width_px(specks) == 0.0
    assert crack_width_px(np.ones((3, 3), bool)) == 0.0


@settings(max_examples=60, deadline=None)
@given(a=st.floats(0, 200), b=st.floats(0, 200))
def test_the_rule_shrinks_more_for_wider_cracks_and_never_enlarges(a, b):
    lo, hi = sorted((a, b))
    assert 0.35 <= choose_scale(hi) <= choose_scale(lo) <= 1.0
    assert choose_scale(min(lo, THIN_PX)) == 1.0


@pytest.mark.parametrize("value, expected", [("auto", "auto"), (" AUTO ", "auto"), ("1.5", 1.5), (0.5, 0.5),
                                             ("0.25", 0.25), (4, 4.0)])
def test_parse_upscale_accepts_auto_and_numbers_in_range(value, expected):
    assert parse_upscale(value) == expected


@pytest.mark.parametrize("value", ["abc", "", "0.1", "5", None, "nan"])
def test_parse_upscale_rejects_the_rest(value):
    with pytest.raises(InputError, match="upscale must be 'auto' or a number within 0.25..4"):
        parse_upscale(value)


@pytest.fixture(scope="module")
def very_wide(tmp_path_factory):
    """An unseen toy pier (seed 100) photographed very close: 640x480 at 0.4 mm/px, so its 6-18 mm
    cracks are 15-50 px wide (the default file was trained on up to ~15)."""
    from damagemap.scene import read_probability_png
    from damagemap.synth import make_scene

    d = make_scene(tmp_path_factory.mktemp("wide") / "pier", kind="pier", seed=100, views=2, size=(640, 480),
                   test_views=0, gsd_m=0.0004, crack_width_mm=(6.0, 18.0))
    images = sorted((d / "images").glob("*.png"))
    return d, images, [read_probability_png(d / "masks" / p.name) >= 0.5 for p in images]


def test_auto_scale_finds_cracks_wider_than_the_training_range(very_wide):
    """Measured when written: x1 strict F1 0.747, recall 0.60 (the net traces the wide crack's
    borders), F1@2px 0.948; auto 0.943, 0.953, 0.995."""
    from damagemap.segment import segment_images
    from damagemap.segment.metrics import evaluate

    _, images, trues = very_wide
    assert min(crack_width_px(t) for t in trues) > 11
    chosen = []
    auto = evaluate(segment_images(images, chosen=chosen), trues, sweep=(0.5,))["overall"]
    plain = evaluate(segment_images(images, upscale=1.0), trues, sweep=(0.5,))["overall"]
    assert all(s < 1 for s in chosen), chosen
    assert auto.f1_tol > 0.97 and auto.recall > 0.9 and auto.f1 > 0.9, auto
    assert plain.recall < auto.recall - 0.2 and plain.f1 < auto.f1 - 0.1, (plain, auto)


def test_auto_keeps_thin_crack_images_at_full_size(tmp_path):
    """The pipeline's views (480x360, cracks 1-4 px): auto is the plain x1 prediction, bit for bit."""
    from damagemap.segment import segment_images
    from damagemap.synth import make_scene

    d = make_scene(tmp_path / "pier", kind="pier", seed=101, views=3, size=(480, 360), test_views=0)
    images = sorted((d / "images").glob("*.png"))
    chosen = []
    auto = segment_images(images, chosen=chosen)
    assert chosen == [1.0] * len(images)
    for a, b in zip(auto, segment_images(images, upscale=1.0)):
        np.testing.assert_array_equal(a, b)


def test_files_not_trained_wide_are_never_rescaled(very_wide):
    """The rule was fitted for the default file; ``crackforest`` never saw a wide crack."""
    from damagemap.segment import segment_images

    _, images, _ = very_wide
    chosen = []
    auto = segment_images(images[:1], weights="crackforest", chosen=chosen)
    assert chosen == [1.0]
    np.testing.assert_array_equal(auto[0], segment_images(images[:1], weights="crackforest", upscale=1.0)[0])


def test_cli_reports_the_chosen_scales_and_rejects_a_bad_one(very_wide, tmp_path, capsys):
    from damagemap.cli import main

    d, images, _ = very_wide
    with pytest.raises(SystemExit) as info:
        main(["segment", str(d / "images"), "--out", str(tmp_path / "m")])
    out = capsys.readouterr().out
    assert info.value.code == 0 and "(auto)" in out and "x1 for" not in out, out
    assert sorted(p.name for p in (tmp_path / "m").glob("*.png")) == [p.name for p in images]
    with pytest.raises(SystemExit) as info:
        main(["segment", str(d / "images"), "--out", str(tmp_path / "n"), "--upscale", "big"])
    assert info.value.code == 2 and "upscale must be 'auto'" in capsys.readouterr().err
    assert not (tmp_path / "n").exists()
