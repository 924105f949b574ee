"""damagemap.cli_support: the CLI's help order, option parsing, progress bars, summaries and exit statuses."""

from __future__ import annotations

import io
import warnings
from types import SimpleNamespace

import pytest
import typer
from rich.console import Console
from typer.testing import CliRunner

from damagemap.cli_support import (check_choice, count_bars, echo_extract, echo_mesh, echo_train, float_pair,
                                   key_values, pipeline_order, run_app, stage_bars, task_bar)
from damagemap.errors import InputError


def _console() -> Console:
    return Console(file=io.StringIO(), force_terminal=False, width=100, record=True)


def test_pipeline_order_lists_named_verbs_first_then_the_rest_as_defined():
    app = typer.Typer(cls=pipeline_order(("b", "a")))
    for name in ("z", "a", "y", "b"):
        app.command(name)(lambda: None)
    out = CliRunner().invoke(app, ["--help"], env={"COLUMNS": "100"}).output
    listed = [line.split()[1] for line in out.splitlines() if line.startswith("│ ") and len(line.split()) > 1
              and line.split()[1] in "abyz"]
    assert listed == ["b", "a", "z", "y"]


def test_option_parsers():
    assert float_pair("0.6,1.4", "--pair-scale") == (0.6, 1.4)
    with pytest.raises(typer.BadParameter, match="expected LO,HI"):
        float_pair("0.6", "--pair-scale")
    assert check_choice("draft", ("draft", "standard"), "--quality") == "draft"
    with pytest.raises(InputError, match="--quality must be one of draft, standard, got 'x'"):
        check_choice("x", ("draft", "standard"), "--quality")
    assert key_values(["a=1", " b = x=y "], "--set") == {"a": "1", "b": "x=y"}
    with pytest.raises(InputError, match="--set 'c': expected FIELD=VALUE"):
        key_values(["a=1", "c"], "--set")


def test_task_bar_counts_steps_and_sets():
    with task_bar("mesh", 5, console=_console()) as bar:
        for stage in ("read", "normals", "poisson"):
            bar.step(stage)
        assert (bar.task.completed, bar.task.total, bar.task.description) == (3, 5, "poisson")
    con = _console()
    with task_bar("trade", None, transient=False, columns="count", unit=" runs", console=con) as bar:
        bar.set(3, 8)
        bar.advance(2)
        assert (bar.task.completed, bar.task.total) == (5, 8)
    text = con.export_text()
    assert "trade" in text and "5/8 runs" in text
    with pytest.raises(ValueError, match="unknown columns"):
        with task_bar("x", 1, columns="fancy"):
            pass


def test_count_and_stage_bars_draw_one_bar_per_stage():
    con = _console()
    with count_bars(console=con) as progress:
        progress("features", 0, 12)
        progress("features", 12, 12)
        progress("matching", 1, 1)
    text = con.export_text()
    assert "features" in text and "12/12" in text and "matching" in text and "1/1" in text
    con = _console()
    with stage_bars(console=con) as progress:
        progress("fuse", 0.5)
        progress("measure", 2.0)  # clamped to 100 %
    text = con.export_text()
    assert "fuse" in text and "50.0 %" in text and "measure" in text and "100.0 %" in text


def test_summaries_print_mm_for_metric_scenes(capsys):
    crack = {"id": 0, "length_m": 0.4159, "mean_width_m": 0.00716, "max_width_m": 0.00905, "width_class": ">0.4 mm"}
    echo_extract(SimpleNamespace(units="m", n_points=72472, n_crack_points=723, cracks=[crack], dropped=(0, 0)), "ex")
    echo_extract(SimpleNamespace(units="", n_points=10, n_crack_points=1, cracks=[crack], dropped=(2, 1)), "ex")
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "72,472 points, 723 crack points, 1 cracks -> ex"
    assert out[1] == "  crack 0: length 415.9 mm, mean width 7.16 mm, max 9.05 mm, class >0.4 mm"
    assert out[3] == ("  dropped: 2 trace(s) off their own points or seen by too few views, 1 ghost(s) of a "
                      "longer crack (--min-path-support, --min-views, --ghost-share)")
    assert out[4] == "  crack 0: length 0.4 scene units, mean width 0.01 scene units, max 0.01 scene units, class >0.4 mm"
    linked = {**crack, "pieces": 3, "bridged_m": 0.0792}
    echo_extract(SimpleNamespace(units="m", n_points=1, n_crack_points=1, cracks=[linked], dropped=(0, 0)), "ex")
    assert capsys.readouterr().out.splitlines()[1].endswith("class >0.4 mm (3 pieces, 79.2 mm of gaps bridged)")
    res = SimpleNamespace(units="m", n_vertices=4002, n_faces=8000, depth=7, spacing=0.009136, normals_estimated=False,
                          faces_low_support=0, faces_small_components=0, two_manifold=True, boundary_edges=0,
                          area=1.058, crack_area=0.0122151, crack_area_thresholded=0.0121758)
    echo_mesh(res, "mesh.ply")
    assert capsys.readouterr().out.splitlines()[2] == (
        "area 1.058 m²; crack area 12215.1 mm² (probability-weighted), 12175.8 mm² (crack_prob >= 0.5)")
    echo_train({"step": 2000, "train_time_s": 612.4, "rays_per_s": 10503.2}, "run")
    echo_train({"step": 5, "train_time_s": 1.0, "rays_per_s": 99.0, "eval": {"psnr": 22.91, "ssim": 0.8123, "views": 5}}, "r")
    echo_train({"step": 9, "train_time_s": 2.0, "rays_per_s": 9.0, "sparse_depth": {"rows": 24460, "time_s": 2.5}}, "r")
    assert capsys.readouterr().out.splitlines() == [
        "2000 steps in 612 s (10,503 rays/s) -> run",
        "5 steps in 1 s (99 rays/s); held-out PSNR 22.91 dB, SSIM 0.812 on 5 views -> r",
        "9 steps in 2 s (9 rays/s); sparse depth prior on 24,460 rays -> r"]


def _app() -> typer.Typer:
    app = typer.Typer()

    @app.command("ok")
    def ok() -> None:
        typer.echo("fine")

    @app.command("bad")
    def bad(path: str) -> None:
        raise InputError("not a cloud", path)

    @app.command("stop")
    def stop() -> None:
        raise typer.Exit(3)

    @app.command("warn")
    def warn() -> None:
        warnings.warn("scene.json: 2 frames skipped")
        typer.echo("done")

    @app.command("boom")
    def boom() -> None:
        raise ValueError("a bug")

    return app


@pytest.mark.parametrize("argv, status, stderr", [
    (["ok"], 0, ""),
    (["bad", "x.ply"], 2, "damagemap: error: x.ply: not a cloud\n"),
    (["stop"], 3, ""),
    (["warn"], 0, "damagemap: warning: scene.json: 2 frames skipped\n"),
])
def test_run_app_exit_statuses(argv, status, stderr, capsys, warnings_shown):
    with pytest.raises(SystemExit) as exit_:
        run_app(_app(), argv)
    assert exit_.value.code == status
    assert capsys.readouterr().err == stderr


def test_a_warning_outside_pytest_is_one_line():
    """As a user sees it: Python's own showwarning, no file, line or source line."""
    import subprocess
    import sys

    code = ("import warnings, typer\n"
            "from damagemap.cli_support import run_app\n"
            "app = typer.Typer()\n"
            "@app.command()\n"
            "def go():\n"
            "    warnings.warn('masks: inverted?')\n"
            "@app.command()\n"
            "def other():\n"
            "    pass\n"
            "run_app(app, ['go'])\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and run.stderr == "damagemap: warning: masks: inverted?\n", run.stderr


def test_run_app_lets_bugs_through():
    with pytest.raises(ValueError, match="a bug"):
        run_app(_app(), ["boom"])


@pytest.mark.parametrize("argv, message", [(["bad"], "Missing argument 'path'"), (["nope"], "No such command 'nope'")])
def test_run_app_usage_errors_exit_2_without_a_traceback(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        run_app(_app(), argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and message in err and "Traceback" not in err


def test_damagemap_main_usage_error_exits_2(capsys):
    from damagemap.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["mesh"])
    assert exit_.value.code == 2 and "Missing argument 'cloud'" in capsys.readouterr().err


def test_extract_passes_the_ghost_rules_and_checks_their_range(monkeypatch, capsys):
    import dataclasses

    import damagemap.cli as cli
    import damagemap.extract
    from damagemap.measure import MeasureParams

    seen = []

    def fake_extract(scene, out, *, measure_params, **kwargs):
        seen.append(measure_params)
        raise typer.Exit(0)

    monkeypatch.setattr(damagemap.extract, "extract", fake_extract)
    defaults = {f.name: f.default for f in dataclasses.fields(MeasureParams)}
    for extra, support, share, views in [([], defaults["min_path_support"], defaults["ghost_share"], defaults["min_views"]),
                                         (["--min-path-support", "0", "--ghost-share", "0", "--min-views", "0"], 0.0,
                                          None, 0),
                                         (["--ghost-share", "0.9"], defaults["min_path_support"], 0.9, 3)]:
        with pytest.raises(SystemExit) as exit_:
            cli.main(["extract", "scene", "--out", "out", *extra])
        assert exit_.value.code == 0
        assert (seen[-1].min_path_support, seen[-1].ghost_share, seen[-1].min_views) == (support, share, views)
    assert seen[-1].link_gap_m == defaults["link_gap_m"] == 0.04
    with pytest.raises(SystemExit):
        cli.main(["extract", "scene", "--out", "out", "--link-gap-mm", "25"])
    assert seen[-1].link_gap_m == pytest.approx(0.025)
    with pytest.raises(SystemExit) as exit_:
        cli.main(["extract", "scene", "--out", "out", "--ghost-share", "1.5"])
    assert exit_.value.code == 2 and "--ghost-share" in capsys.readouterr().err
