"""damagemap.crack_masks: 0/1 and inverted crack masks from other tools are read as labels or warned of."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image

from damagemap.crack_masks import label_pixels, mask_set_warnings, mask_stats
from damagemap.scene import read_probability_png
from tests.conftest import run_cli


def _label(seed: int = 0, shape=(40, 60)) -> np.ndarray:
    lab = np.zeros(shape, bool)
    rng = np.random.default_rng(seed)
    r = rng.integers(5, shape[0] - 5)
    lab[r:r + 3, 4:-4] = True  # a 3-px crack across the image
    return lab


@settings(max_examples=60, deadline=None)
@given(lab=arrays(bool, (9, 11)), level=st.integers(1, 255))
def test_a_label_marked_by_any_one_value_reads_as_that_label(lab, level):
    prob = lab.astype(np.float32) * np.float32(level / 255.0)
    assert np.array_equal(label_pixels(prob), lab)


@pytest.mark.parametrize("bits, level", [(8, 1), (8, 255), (16, 1), (16, 65535)])
def test_binary_label_pngs_at_either_bit_depth(tmp_path, bits, level):
    lab = _label()
    path = tmp_path / "l.png"
    Image.fromarray((lab * level).astype(np.uint8 if bits == 8 else np.uint16)).save(path)
    assert np.array_equal(label_pixels(read_probability_png(path)), lab)


def test_a_graded_map_under_the_cut_is_no_label():
    prob = np.zeros((20, 20), np.float32)
    prob[5, 5:10] = [0.1, 0.2, 0.3, 0.2, 0.1]  # a faint coverage map: three values, no crack pixel
    assert not label_pixels(prob).any()
    assert not label_pixels(np.zeros((4, 4), np.float32)).any()


def _strnet_like(seed: int, crack: bool) -> np.ndarray:
    rng = np.random.default_rng(seed)
    prob = np.round(rng.exponential(0.002, (40, 60)) * 255) / 255  # small graded background
    if crack:
        prob[_label(seed)] = 0.97
    return prob.astype(np.float32)


def test_probability_maps_with_or_without_cracks_raise_no_warning():
    maps = [_strnet_like(s, crack=s % 3 != 0) for s in range(9)]
    assert mask_set_warnings([mask_stats(p) for p in maps], "m") == []
    assert mask_set_warnings([mask_stats(np.zeros((5, 5), np.float32))] * 3, "m") == []  # crack-free: fine
    close_up = np.ones((40, 60), np.float32)  # one close-up of a wide crack among many views
    assert mask_set_warnings([mask_stats(close_up)] + [mask_stats(p) for p in maps], "m") == []


@pytest.mark.parametrize("full, said", [(255, "only 0 and 1,"), (65535, "only 0 and 1 of 65535,")])
def test_a_set_of_0_1_maps_is_named(full, said):
    maps = [_label(s).astype(np.float32) / full for s in range(4)] + [np.zeros((40, 60), np.float32)]
    out = mask_set_warnings([mask_stats(p) for p in maps], "run/masks")
    assert len(out) == 1 and out[0].startswith("run/masks: every mask holds") and said in out[0]
    assert mask_set_warnings([mask_stats(label_pixels(p)) for p in maps], "t", labels=True) == []


def test_an_inverted_set_is_named_for_maps_and_labels():
    maps = [1.0 - _label(s).astype(np.float32) for s in range(4)]
    for labels in (False, True):
        out = mask_set_warnings([mask_stats(p) for p in maps], "x", labels=labels)
        assert len(out) == 1 and "4 of 4" in out[0] and "inverted" in out[0]


def _masks_from(scene, tmp_path, name: str, convert) -> str:
    out = tmp_path / name
    out.mkdir()
    for p in sorted((scene / "masks").glob("*.png")):
        Image.fromarray(convert(np.asarray(Image.open(p)))).save(out / p.name)
    return str(out)


def test_extract_warns_of_0_1_and_inverted_masks_in_one_line(tiny_pier, tmp_path, capsys, warnings_shown):
    zero_one = _masks_from(tiny_pier, tmp_path, "zero_one", lambda m: (m >= 128).astype(np.uint8))
    inverted = _masks_from(tiny_pier, tmp_path, "inverted", lambda m: 255 - m)
    runs = {"true": [], "zero_one": ["--masks", zero_one], "inverted": ["--masks", inverted],
            "zero_one capped": ["--masks", zero_one, "--max-memory-mb", "20"]}
    said = {}
    for key, extra in runs.items():
        status, out, err = run_cli(["extract", str(tiny_pier), "--out", str(tmp_path / key.replace(" ", "_")),
                                    "--quality", "draft", *extra], capsys)
        assert status == 0, err
        said[key] = [line for line in err.splitlines() if line.startswith("damagemap: warning:")]
    assert said["true"] == []
    for key in ("zero_one", "zero_one capped"):
        assert len(said[key]) == 1 and said[key][0].startswith(f"damagemap: warning: {zero_one}: every mask holds")
    assert len(said["inverted"]) == 1 and "8 of 8 masks" in said["inverted"][0]
    for key, lines in said.items():  # kept in summary.json, for the report
        kept = json.loads((tmp_path / key.replace(" ", "_") / "summary.json").read_text())["input_checks"]["warnings"]
        assert kept == [line.removeprefix("damagemap: warning: ") for line in lines]
    status, _, err = run_cli(["report", str(tmp_path / "zero_one")], capsys)
    assert status == 0, err
    page = (tmp_path / "zero_one" / "report.html").read_text()
    assert page.count("Inputs doubtful: ") == 1 and "binary masks saved as 0/1?" in page


def test_training_pairs_and_eval_read_0_1_labels(tmp_path, capsys, warnings_shown):
    from damagemap.segment.data import load_pairs

    for name, level in (("a", 255), ("b", 1)):
        (tmp_path / name / "images").mkdir(parents=True)
        (tmp_path / name / "masks").mkdir()
        for i in range(3):
            Image.fromarray(np.full((40, 60, 3), 128, np.uint8)).save(tmp_path / name / "images" / f"{i}.png")
            Image.fromarray((_label(i) * level).astype(np.uint8)).save(tmp_path / name / "masks" / f"{i}.png")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a, b = load_pairs(tmp_path / "a"), load_pairs(tmp_path / "b")
    assert all(np.array_equal(la, lb) and la.any() for (_, la), (_, lb) in zip(a, b))
    pred = tmp_path / "pred"
    shutil.copytree(tmp_path / "a" / "masks", pred)
    for true in ("a", "b"):
        status, out, err = run_cli(["segment-eval", str(pred), str(tmp_path / true / "masks")], capsys)
        assert status == 0 and err == ""
        assert out.splitlines()[-2].split()[:5] == ["overall", "(3)", "1.000", "1.000", "1.000"]
