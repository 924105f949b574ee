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


def test_demo_rejects_unknown_inputs(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["demo", "--out", str(tmp_path), "--depth", "lidar"])
    assert exit_info.value.code == 2 and "--depth must be" in capsys.readouterr().err
