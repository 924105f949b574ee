"""Read a nerfstudio ``transforms.json`` (the format damagemap's scene folder extends).

Poses are camera-to-world with OpenGL axes, exactly damagemap's convention, so reading is
:func:`damagemap.scene.load_scene` with ``require_images=False``: frames whose image is missing
are kept as cameras (the importer reports how many), never a crash. Keys nerfstudio writes that
damagemap ignores (``applied_transform``, ``orientation_override``) are kept in ``meta`` only when
they are damagemap extension keys (``units``, ``scale_source``, ``world_offset``). Distortion
``k1, k2, p1, p2, k3`` is the camera model's; ``k4`` is not representable and is dropped with a
warning. The Blender / instant-ngp form (``camera_angle_x``, no ``w``/``h``, file paths without a
suffix, e.g. ``transforms_train.json``) reads as the scene folder does (:mod:`damagemap.scene`).
A frame's ``mask_path`` (validity mask, :mod:`damagemap.valid`) is carried to the scene written.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np

from damagemap.errors import InputError
from damagemap.sfm.poses import PoseSet


def read_nerfstudio(path: str | Path) -> tuple[PoseSet, Path]:
    """Cameras of a nerfstudio transforms.json and the folder their ``names`` are relative to."""
    from damagemap.scene import load_scene

    path = Path(path)
    path = path / "transforms.json" if path.is_dir() else path
    scene = load_scene(path, require_images=False)
    data = json.loads(path.read_text(encoding="utf-8"))
    dropped = [k for k in ("k4",) if abs(float(data.get(k, 0.0) or 0.0)) > 1e-9]  # nerfstudio's r^8 term
    if dropped:
        warnings.warn(f"{path}: distortion {', '.join(dropped)} is not representable and was dropped", stacklevel=2)
    absolute = [f.image_path for f in scene.frames]  # resolved; a suffix-less name has its image's suffix
    common = Path(os.path.commonpath([str(a.parent) for a in absolute]))
    names = [a.relative_to(common).as_posix() for a in absolute]
    offset = data.get("world_offset")
    if offset is not None:
        offset = np.asarray(offset, dtype=np.float64)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise InputError("'world_offset' must be three finite numbers", path)
    valid = [f.valid_path for f in scene.frames]
    poses = PoseSet(scene.cameras, names, units=scene.units, scale_source=scene.scale_source, world_offset=offset,
                    valid_paths=valid if any(v is not None for v in valid) else None)
    return poses, common
