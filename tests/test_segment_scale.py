"""Automatic input scale (``upscale="auto"``, damagemap/segment/scale.py): the width probe, the
rule, and the shipped weights on cracks wider than they were trained on."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.errors import InputError
from damagemap.segment.scale import (FINE_PX, FUSE_REACH_PX, FUSE_WIDE_PX, MIN_SKELETON_PX, THIN_PX, choose_scale,
                                    crack_width_px, fuse_fine, fuse_scales, parse_upscale, thin_cracks)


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


@pytest.mark.parametrize("width", [3, 4, 7, 17, 21])
@pytest.mark.parametrize("angle", [44.5, 45.5])
def test_width_of_a_bar_near_45_degrees(width, angle):
    """Zhang thinning erased a third of these bars' skeletons (hypothesis found 3 px at 44.5 deg
    reading 4.06 px; 7 px read 10.0, the wide/thin cut): the width now takes the longer of the
    mask's and its 90-degree-turned copy's skeleton."""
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


@pytest.mark.parametrize("value, expected", [("auto", "auto"), (" AUTO ", "auto"), ("fine", "fine"), (" Fine", "fine"),
                                             ("1.5", 1.5), (0.5, 0.5),
                                             ("0.25", 0.25), (4, 4.0)])
def test_parse_upscale_accepts_auto_and_numbers_in_range(value, expected):
    assert parse_upscale(value) == expected


@pytest.mark.parametrize("value", ["abc", "", "0.1", "5", None, "nan"])
def test_parse_upscale_rejects_the_rest(value):
    with pytest.raises(InputError, match="upscale must be 'auto', 'fine' or a number within 0.25..4"):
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
    """Measured when written (eighth session, before the fusion): x1 strict F1 0.747, recall 0.60
    (the net traces the wide crack's borders), F1@2px 0.948; auto 0.943, 0.953, 0.995."""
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
        main(["segment", str(d / "images"), "--out", str(tmp_path / "f"), "--upscale", "fine"])
    assert info.value.code == 0 and "(fine)" in capsys.readouterr().out
    with pytest.raises(SystemExit) as info:
        main(["segment", str(d / "images"), "--out", str(tmp_path / "n"), "--upscale", "big"])
    assert info.value.code == 2 and "upscale must be 'auto'" in capsys.readouterr().err
    assert not (tmp_path / "n").exists()


def test_fusion_keeps_the_wide_crack_shrunk_and_its_hairline_sharp():
    """Wide crack: the shrunk map (x1 only traces its borders). A hairline the shrunk pass finds,
    thin: the x1 map around it. A x1 crack the shrunk pass does not find (x1's false cracks in
    enlarged texture): left out."""
    full, shrunk = np.zeros((300, 400), np.float32), np.zeros((300, 400), np.float32)
    wide = _bar(30, 300, 0, 400)[50:350]                       # rows 135-164, 30 px wide
    full[wide] = 0.3
    full[135:138] = full[162:165] = 0.9                        # x1 traces the two borders
    shrunk[wide] = 0.95
    full[20:22, 50:350] = 0.8                                  # a hairline, sharp at x1
    shrunk[18:24, 50:350] = 0.6                                # found, blurred, by the shrunk pass
    full[250:252, 50:350] = 0.8                                # a false x1 crack: shrunk gives 0.2
    shrunk[248:254, 50:350] = 0.2
    out = fuse_scales(full, shrunk)
    assert out.dtype == np.float32 and out.shape == full.shape
    np.testing.assert_array_equal(out[wide], shrunk[wide])
    np.testing.assert_array_equal(out[10:30], full[10:30])
    assert (out[240:260] < 0.5).all()


def test_fusion_gives_thin_shrunk_cracks_the_x1_map():
    full, shrunk = np.zeros((200, 200), np.float32), np.zeros((200, 200), np.float32)
    shrunk[95:101, 20:180] = 0.7                                # 6 px: within x1's range
    full[97:99, 20:180] = 0.9                                   # x1's sharper, thinner crack
    out = fuse_scales(full, shrunk)
    assert crack_width_px(shrunk >= 0.5) <= FUSE_WIDE_PX
    np.testing.assert_array_equal(out, full)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.0, 1.0, None]))
def test_fusion_is_bounded_by_its_inputs(seed, const):
    """Every fused value is one of the two maps' values; exact 0 and 1 survive."""
    rng = np.random.default_rng(seed)
    full = rng.random((64, 96), dtype=np.float32) ** 3
    shrunk = rng.random((64, 96), dtype=np.float32) ** 3 if const is None else np.full((64, 96), const, np.float32)
    out = fuse_scales(full, shrunk)
    assert ((out == full) | (out == shrunk)).all()
    assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
    np.testing.assert_array_equal(fuse_scales(shrunk, shrunk), shrunk)


def test_fusion_keeps_hairlines_beside_a_wide_crack_on_real_maps(very_wide, tmp_path):
    """A very close toy view (15-50 px cracks) beside an ordinary one (1-4 px cracks) in one image,
    predicted at x1 and at x0.5: the fused map keeps x1's hairlines and x0.5's wide cracks. Measured
    when written (strict F1, thin half / wide half): x1 0.914 / 0.720, x0.5 alone 0.743 / 0.955, fused
    0.914 / 0.955. The 32 px either side of the seam are not scored (the seam is an edge no photo has)."""
    from damagemap.scene import read_image, read_probability_png
    from damagemap.segment.infer import as_rgb, predict_strnet
    from damagemap.segment.metrics import evaluate
    from damagemap.segment.weights import load_model
    from damagemap.synth import make_scene

    _, wide_images, wide_trues = very_wide
    d = make_scene(tmp_path / "pier", kind="pier", seed=102, views=2, size=(640, 480), test_views=0)
    model = load_model(None)
    probs, trues = {"x1": [], "x0.5": [], "fused": []}, []
    for w_img, w_true, t_img in zip(wide_images, wide_trues, sorted((d / "images").glob("*.png"))):
        rgb = np.concatenate([as_rgb(read_image(t_img)), as_rgb(read_image(w_img))], 1)
        trues.append(np.concatenate([read_probability_png(d / "masks" / t_img.name) >= 0.5, w_true], 1))
        full, half = predict_strnet(model, rgb), predict_strnet(model, rgb, upscale=0.5)
        probs["x1"].append(full)
        probs["x0.5"].append(half)
        probs["fused"].append(fuse_scales(full, half))

    def f1_strict(name, side):  # the halves, less 32 px either side of the seam
        cut = np.s_[:, :608] if side == "thin" else np.s_[:, 672:]
        return evaluate([p[cut] for p in probs[name]], [t[cut] for t in trues], sweep=(0.5,))["overall"].f1

    f1 = {(n, side): round(f1_strict(n, side), 3) for n in probs for side in ("thin", "wide")}
    assert f1["fused", "thin"] >= f1["x1", "thin"] - 0.01 and f1["fused", "thin"] > f1["x0.5", "thin"] + 0.1, f1
    assert f1["fused", "wide"] >= f1["x0.5", "wide"] - 0.01 and f1["fused", "wide"] > f1["x1", "wide"] + 0.1, f1


# ---- fine: thin cracks from the x2 pass --------------------------------------------------------
def test_thin_cracks_picks_the_thin_components_only():
    full = np.zeros((200, 300), np.float32)
    full[40:43, 20:280] = 0.9                                   # 3 px: thin
    full[100:112, 20:280] = 0.9                                 # 12 px: not thin
    full[160, 150] = 0.7                                        # a speck: too short to measure, counts as thin
    thin = thin_cracks(full)
    assert thin[40:43, 20:280].all() and not thin[100:112].any() and thin[160, 150]
    assert thin.sum() == 3 * 260 + 1
    assert not thin_cracks(np.zeros((50, 50), np.float32)).any()


def test_fine_fusion_takes_the_x2_map_over_thin_cracks_and_what_continues_them():
    """x1 draws a 1.5 px crack 3 px wide and stops at column 200; x2 draws it 2 px wide and
    follows it to 260 (one component): both come from x2. A x2 crack touching no thin x1 crack
    (x2's false crack in enlarged texture) and the wide x1 crack keep the x1 map."""
    full, fine = np.zeros((200, 300), np.float32), np.zeros((200, 300), np.float32)
    full[39:42, 20:200] = 0.9
    fine[40:42, 20:260] = 0.9
    full[100:112, 20:280] = 0.9                                 # wide: x2 halves its border mass
    fine[102:110, 20:280] = 0.9
    fine[160:162, 50:250] = 0.8                                 # x2 only
    out = fuse_fine(full, fine, thin_cracks(full))
    np.testing.assert_array_equal(out[30:50], fine[30:50])
    np.testing.assert_array_equal(out[95:200], full[95:200])
    assert out.dtype == np.float32
    assert abs((out[30:50] >= 0.5).sum() / (full[30:50] >= 0.5).sum() - 480 / 540) < 1e-9


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.0, 1.0, None]))
def test_fine_fusion_is_bounded_by_its_inputs(seed, const):
    """Every value is one of the two maps'; exact 0 and 1 survive; no thin crack: x1 unchanged."""
    rng = np.random.default_rng(seed)
    full = rng.random((64, 96), dtype=np.float32) ** 3
    fine = rng.random((64, 96), dtype=np.float32) ** 3 if const is None else np.full((64, 96), const, np.float32)
    thin = thin_cracks(full)
    out = fuse_fine(full, fine, thin)
    assert ((out == full) | (out == fine)).all()
    assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
    np.testing.assert_array_equal(fuse_fine(full, fine, np.zeros_like(thin)), full)


def _crack_mass_errors(prob: np.ndarray, true: np.ndarray, reach: float = 6.0) -> list[tuple[float, float]]:
    """(true mass, |log(predicted / true mass)|) of each crack of a view: a connected piece of the
    true coverage, with the pixels within ``reach`` px of it (nearest piece)."""
    from scipy import ndimage

    lab, n = ndimage.label(ndimage.binary_dilation(true >= 0.05, iterations=3))
    dist, idx = ndimage.distance_transform_edt(lab == 0, return_indices=True)
    near = lab[idx[0], idx[1]] * (dist <= reach)
    out = []
    for c in range(1, n + 1):
        t = float(true[near == c].sum())
        if t >= 30:
            out.append((t, abs(float(np.log(prob[near == c].sum() / t)))))
    return out


def test_fine_measures_thin_cracks_closer_to_their_true_width(tmp_path):
    """The pipeline's views of an unseen pier (480x360, ~2 mm/px: cracks 1.5-3.5 px). The x1 net
    draws strokes no thinner than ~2.5 px, so thin cracks hold too much probability and wide ones
    a little too little; the x2 pass of ``fine`` is closer for each crack. Measured when written
    (3 views, 8 cracks, mass-weighted mean |log(predicted / true mass)|): auto 0.173, fine 0.088;
    seeds 104-106: 0.129 / 0.045, 0.174 / 0.082, 0.143 / 0.099 (docs/benchmarks/segment.md,
    "Sixteenth session")."""
    from damagemap.scene import read_probability_png
    from damagemap.segment import segment_images
    from damagemap.synth import make_scene

    d = make_scene(tmp_path / "pier", kind="pier", seed=103, views=3, size=(480, 360), test_views=0)
    images = sorted((d / "images").glob("*.png"))
    trues = [read_probability_png(d / "masks" / p.name) for p in images]
    chosen = []
    fine = segment_images(images, upscale="fine", chosen=chosen)
    auto = segment_images(images)
    assert chosen == [2.0] * len(images)

    def error(probs):
        r = np.array([e for p, t in zip(probs, trues) for e in _crack_mass_errors(p, t)])
        assert len(r) >= 6
        return float(np.average(r[:, 1], weights=r[:, 0]))

    e_auto, e_fine = error(auto), error(fine)
    assert e_fine < 0.75 * e_auto, (e_auto, e_fine)


def test_fine_leaves_wide_crack_images_alone(very_wide):
    """Shrunk images: the wide cracks keep the shrunk map (the x1 map's thin cracks get x2)."""
    from damagemap.segment import segment_images

    _, images, _ = very_wide
    chosen = []
    fine = segment_images(images[:1], upscale="fine", chosen=chosen)[0]
    auto = segment_images(images[:1])[0]
    assert chosen[0] < 1
    wide = auto >= 0.5
    assert np.abs(fine[wide] - auto[wide]).max() < 0.5 and ((fine >= 0.5) == wide).mean() > 0.99


def test_the_shipped_file_has_a_width_cut_for_the_fine_pass():
    from damagemap.segment.infer import upscale_bias
    from damagemap.segment.scale import FINE_SCALE
    from damagemap.segment.weights import load_model, weights_meta
    from damagemap.segment import DEFAULT_WEIGHTS

    assert "area = true area" in weights_meta(DEFAULT_WEIGHTS)["upscale_calibrated_on"][f"{FINE_SCALE:g}"]
    assert abs(upscale_bias(load_model(None), FINE_SCALE)) < 1.0  # ~ the x1 cut's (fitted: -0.08)
    assert FINE_PX * FINE_SCALE <= 10.0 and FUSE_REACH_PX >= 1    # enlarged thin cracks stay in range
