"""``--quality`` on ``extract`` and ``demo``: the preset reaches the library, bad names exit 2."""

from __future__ import annotations

import json

from conftest import run_cli


def test_extract_quality_draft_uses_the_preset(tiny_pier, tmp_path, capsys):
    from damagemap.quality import preset

    code, out, _ = run_cli(["extract", str(tiny_pier), "--out", str(tmp_path / "o"), "--quality", "draft",
                            "--max-memory-mb", "1"], capsys)
    assert code == 0, out
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    draft = preset("draft")
    assert summary["settings"]["extract"]["stride"] == draft["stride"]
    assert summary["settings"]["extract"]["max_views"] == draft["max_views"]
    assert summary["settings"]["extract"]["max_memory_mb"] == 1.0
    assert summary["n_images"] == min(8, draft["max_views"] or 8)
    assert summary["n_cracks"] >= 4 and "cracks" in out


def test_unknown_quality_exits_2(tiny_pier, tmp_path, capsys):
    code, _, err = run_cli(["extract", str(tiny_pier), "--out", str(tmp_path / "o"), "--quality", "ultra"], capsys)
    assert code == 2 and "--quality" in err and not (tmp_path / "o").exists()
    code, _, err = run_cli(["demo", "--out", str(tmp_path / "d"), "--quality", "best"], capsys)
    assert code == 2 and "--quality" in err


def test_demo_draft_segments_only_the_views_it_uses(tmp_path, monkeypatch):
    """The demo with a 4-view draft: STRNet runs on 4 of 10 images, extract fuses those 4."""
    import damagemap.quality as quality
    from damagemap.demo import demo

    monkeypatch.setitem(quality.PRESETS, "draft", {**quality.PRESETS["draft"], "max_views": 4})
    res = demo(tmp_path, views=10, size=(240, 180), masks="strnet", depth="truth", quality="draft", log=lambda s: None)
    assert res["quality"] == "draft"
    assert len(list((tmp_path / "masks_strnet").glob("*.png"))) == 4
    summary = json.loads((tmp_path / "extract" / "summary.json").read_text())
    assert summary["n_images"] == 4 and summary["settings"]["extract"]["stride"] == quality.PRESETS["draft"]["stride"]
    assert res["found"] + res["missed"] == 6  # the evaluation ran against the pier's 6 true cracks
