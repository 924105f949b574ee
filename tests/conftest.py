"""Shared fixtures. Tests needing ../shared skip cleanly when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

# Property tests explore new random examples on every developer run; CI (CI=true) replays a fixed
# sequence so that a submission's result does not depend on the draw.
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not (SHARED / "data").is_dir():
        pytest.skip("../shared/data is not present")
    return SHARED


# ---- toy scenes (damagemap.synth), generated once per test session ---------------------------
# 8 training + 2 test views at 240x180, 4 mm per pixel, cracks 6-12 mm wide (>= 1.5 px), so every
# crack is several pixels wide and the scene renders in about a second.
TINY_SCENE = dict(views=8, size=(240, 180), test_views=2, gsd_m=0.004, crack_width_mm=(6.0, 12.0))


@pytest.fixture(scope="session")
def tiny_pier(tmp_path_factory) -> Path:
    """Path to a toy box-pier scene folder (transforms.json, images/, masks/, depth/, test/, gt.json)."""
    from damagemap.synth import make_scene

    return make_scene(tmp_path_factory.mktemp("tiny_pier"), kind="pier", seed=0, **TINY_SCENE)


@pytest.fixture(scope="session")
def tiny_wall(tmp_path_factory) -> Path:
    """Path to a toy wall scene folder (same layout as ``tiny_pier``)."""
    from damagemap.synth import make_scene

    return make_scene(tmp_path_factory.mktemp("tiny_wall"), kind="wall", seed=0, **TINY_SCENE)


# ---- the CLI as a user runs it --------------------------------------------------------------
def run_cli(argv, capsys):
    """``damagemap ARGV`` in process: (exit status, stdout, stderr)."""
    from damagemap.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    captured = capsys.readouterr()
    return exit_info.value.code, captured.out, captured.err


@pytest.fixture
def warnings_shown(monkeypatch):
    """Warnings printed on stderr as Python prints them outside pytest (through
    ``warnings.formatwarning``), instead of recorded by pytest."""
    import sys
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        monkeypatch.setattr(warnings, "showwarning", show)
        yield


# ---- CloudCompare, the second PLY reader (installed by `make sysdeps`) -------------------------
def cloudcompare_fields(ply_path: Path, work: Path) -> list[str] | None:
    """Column names CloudCompare's command-line loader keeps for ``ply_path`` (None if absent)."""
    import shutil
    import subprocess

    exe = shutil.which("CloudCompare")
    if exe is None:
        return None
    out = work / (ply_path.stem + "_cc.asc")
    subprocess.run([exe, "-SILENT", "-AUTO_SAVE", "OFF", "-O", str(ply_path), "-C_EXPORT_FMT", "ASC",
                    "-ADD_HEADER", "-SAVE_CLOUDS", "FILE", str(out)], check=True, timeout=120,
                   env={"QT_QPA_PLATFORM": "offscreen", "PATH": "/usr/bin:/bin", "HOME": str(work)},
                   capture_output=True)
    return out.read_text().splitlines()[0].lstrip("/").split()


def build_sfm_pier(root: Path) -> Path:
    """12 cameras (320x240) on a 100 deg arc round the synth pier at two heights, the 0.10 m ground
    markers in view; images named 0000-0011 in azimuth order (two heights per azimuth)."""
    import math

    from damagemap.atomic import write_json
    from damagemap.cameras import Camera, look_at
    from damagemap.synth import build, write_views
    from damagemap.synth.make import ground_truth

    spec = build("pier", seed=3, gsd_m=0.002, markers=True, crack_width_mm=(3.0, 9.0), n_cracks=2)
    assert spec.markers[0].size_m == 0.10
    az0 = math.atan2(spec.markers[0].center[1], spec.markers[0].center[0])
    cams = []
    for k in range(12):
        az = az0 - 0.9 + 1.8 * (k // 2) / 5
        z, z_target = (0.75, 0.45) if k % 2 == 0 else (1.25, 0.25)
        eye = [1.3 * math.cos(az), 1.3 * math.sin(az), z]
        cams.append(Camera(320, 240, 333.0, 333.0, 160.0, 120.0, look_at(eye, [0.0, 0.0, z_target])))
    write_views(root, spec.world, cams, supersample=2)
    write_json(root / "gt.json", ground_truth(spec, seed=3, gsd_m=0.002, size=(320, 240)))
    return root
