"""``damagemap bench trade`` on one tiny scene and two settings: the files it writes."""

from __future__ import annotations

import csv
import json

import pytest
from conftest import run_cli


def test_bench_trade_writes_table_csv_json_and_pareto_png(tmp_path, capsys):
    from PIL import Image

    settings = tmp_path / "two.json"
    settings.write_text(json.dumps([{"stride": 2, "masks": "truth"}, {"stride": 4, "masks": "truth"}]))
    out, work = tmp_path / "out", tmp_path / "work"
    argv = ["bench", "trade", "--scenes", "1", "--seed0", "3", "--views", "8", "--size", "240", "180",
            "--settings", str(settings), "--out", str(out), "--work", str(work), "--tol-mm", "4"]
    code, stdout, _ = run_cli(argv, capsys)
    assert code == 0, stdout
    assert "2 settings x 1 scene(s), 2 runs" in stdout
    md = (out / "trade.md").read_text()
    assert "damagemap bench trade --scenes 1 --seed0 3" in md and "| s2 vall truth | 1 |" in md and "| s4 vall truth |" in md
    with open(out / "trade.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["setting"] for r in rows] == ["s2 vall truth", "s4 vall truth"]
    data = json.loads((out / "trade.json").read_text())
    assert len(data["rows"]) == 2 and data["seeds"] == [3] and data["scene"]["views"] == 8
    s2, s4 = data["summary"]
    assert s2["points_m"] > 2.5 * s4["points_m"] > 0  # stride 4 samples ~1/4 of stride 2's pixels
    for s in (s2, s4):
        assert s["cpu_s"] > 0 and s["rss_mb"] > 50 and s["n_true"] > 0
        assert 0.0 <= s["iou"] <= 1.0 and s["found"] <= s["n_true"]
    assert s2["found"] >= 1 and s2["iou"] > 0.3  # true masks and depth on a real (tiny) scene
    with Image.open(out / "trade.png") as img:
        assert img.format == "PNG" and img.size[0] > 1000
    lines = (work / "rows.jsonl").read_text().splitlines()
    code, stdout, _ = run_cli(argv, capsys)  # a second call resumes from rows.jsonl: nothing re-run
    assert code == 0 and (work / "rows.jsonl").read_text().splitlines() == lines


def test_bench_trade_bad_settings_file_exits_2(tmp_path, capsys):
    code, _, err = run_cli(["bench", "trade", "--settings", str(tmp_path / "missing.json"), "--out", str(tmp_path)],
                           capsys)
    assert code == 2 and "missing.json" in err


def test_field_setting_is_a_setting_with_its_training_keys():
    from damagemap.bench import FIELD_ROW
    from damagemap.quality import check_setting, label

    full = check_setting(FIELD_ROW)
    assert (full["depth"], full["field_preset"], full["field_iters"]) == ("field", "auto", 300)
    assert label(full) == "s2 vall truth depth field auto 300 it"
    with pytest.raises(ValueError, match="need depth 'field'"):
        check_setting({"field_iters": 10})
    assert "field_preset" not in check_setting({"stride": 2})  # truth-depth settings keep their old keys
