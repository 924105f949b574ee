"""``damagemap demo`` on a small toy pier: every default stage runs and the evaluation is written."""

import json

import pytest

from damagemap.cli import main


def test_demo_runs_end_to_end_and_reports_its_inputs(tmp_path, capsys):
    from damagemap.demo import demo

    res = demo(tmp_path, views=10, size=(240, 180), masks="truth", depth="truth", log=print)
    printed = capsys.readouterr().out
    assert "TRUE masks + TRUE depth maps" in printed and "found" in printed
    assert res["missed"] == 0
    for f in ("cloud.ply", "cracks.json", "mesh.ply", "report.html"):
        assert (tmp_path / "extract" / f).is_file()
    saved = json.loads((tmp_path / "evaluation.json").read_text())
    assert saved["masks"] == "truth" and saved["depth"] == "truth" and saved["found"] == res["found"]
    assert saved["resolution_m"] == pytest.approx(0.002) and "err@px %" in printed  # the 1-px course


def test_demo_rejects_unknown_inputs(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["demo", "--out", str(tmp_path), "--depth", "lidar"])
    assert exit_info.value.code == 2 and "--depth must be" in capsys.readouterr().err


def test_a_field_short_of_steps_gets_a_hint_with_the_budget_that_would_do():
    from damagemap.demo import REFERENCE_STEPS, slow_field_note

    assert slow_field_note(REFERENCE_STEPS, 240.0) is None and slow_field_note(1100, 240.0) is None
    note = slow_field_note(695, 240.0)  # session 19's slow host
    assert "only 695 steps in 240 s" in note and "--train-seconds 490" in note  # 240 * 1400 / 695 = 483.5
    assert slow_field_note(0, 240.0) is None  # a run that resumed past its budget: nothing to scale
