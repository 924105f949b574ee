"""The split modules keep their old import paths, and stay light to import.

sfm/pipeline.py and export/mesh.py were split along their stages (docs/benchmarks/tidy.md); every
name others import from the old path must be the very object of its new home, and importing the
old path must not pull in the heavy libraries (pycolmap, pymeshlab, open3d, torch).
"""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

HOMES = {
    "damagemap.export.mesh": {
        "damagemap.export.mesh_cloud": ["cloud_spacing", "local_spacing", "poisson_depth", "estimate_normals",
                                        "MIN_DEPTH", "MAX_DEFAULT_DEPTH"],
        "damagemap.export.mesh_scalars": ["transfer_scalars", "triangle_areas", "area_above", "crack_areas",
                                          "CRACK_THRESHOLD"],
        "damagemap.export.mesh_cleanup": ["MAX_HOLE_EDGES"],
    },
    "damagemap.sfm.pipeline": {
        "damagemap.sfm.options": ["SfmOptions", "SfmResult", "Progress"],
        "damagemap.sfm.inputs": ["parse_intrinsics", "list_images", "image_sizes"],
        "damagemap.sfm.mapping": ["mapper_agreement_deg", "MAX_MAPPER_DISAGREEMENT_DEG"],
    },
    "damagemap.segment.model": {"damagemap.segment.blocks": ["Swish", "HSigmoid", "HSwish", "STRModule",
                                                             "SqueezeExcite", "AttentionBlock"]},
    "damagemap.segment.train": {"damagemap.segment.calibrate": ["calibrate_threshold", "calibrate_upscale_threshold",
                                                                "area_ratio"]},
}


@pytest.mark.parametrize("old", sorted(HOMES))
def test_old_paths_re_export_the_new_homes_objects(old):
    module = importlib.import_module(old)
    for home, names in HOMES[old].items():
        new = importlib.import_module(home)
        for name in names:
            assert getattr(module, name) is getattr(new, name), f"{old}.{name} is not {home}.{name}"
    public = getattr(module, "__all__", [])
    assert all(hasattr(module, name) for name in public)


def test_split_modules_import_without_heavy_libraries():
    code = ("import sys, damagemap.export.mesh, damagemap.sfm.pipeline, damagemap.cli; "
            "print(sorted(m for m in ('pycolmap', 'pymeshlab', 'open3d', 'torch', 'cv2') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"
