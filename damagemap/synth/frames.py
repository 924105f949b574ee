"""Move a rendered toy scene into another world frame: far from the origin, or geo-referenced (ECEF).

``move_scene(folder, rotation=R, offset_m=t)`` applies the rigid map ``x -> R x + t`` (metres,
``R`` a 3x3 rotation) to everything in the scene folder that has world coordinates: each frame's
``transform_matrix`` (OpenGL camera-to-world) in ``transforms.json`` and ``test/transforms.json``,
and, in ``gt.json``, the crack polylines, the marker corners and the structure's ``bounds`` (the
moved box's corners, so no longer axis-aligned when ``R`` is not the identity: ``bounds`` then
holds the two moved corners ``lo`` and ``hi``). Images, masks and z-depth maps are unchanged (a
rigid map does not change what any camera sees). ``gt.json`` records the map under
``"world_from_local"`` (4x4); :func:`~damagemap.synth.load_world` is for scenes in their local
frame and refuses a moved one.

:func:`enu_to_ecef` gives the rotation and offset of a local east-north-up frame (z up, like the
toy scenes) at a latitude / longitude on the WGS84 ellipsoid, so a scene can be placed where a
geo-referenced survey would put it (~6.4e6 m from the origin).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from damagemap.atomic import read_json, write_json

WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


def enu_to_ecef(lat_deg: float, lon_deg: float, height_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3, 3) and offset (3,) mapping local ENU metres at (lat, lon, height) to ECEF."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * math.sin(lat) ** 2)
    offset = np.array([(n + height_m) * math.cos(lat) * math.cos(lon), (n + height_m) * math.cos(lat) * math.sin(lon),
                       (n * (1 - WGS84_E2) + height_m) * math.sin(lat)])
    east = np.array([-math.sin(lon), math.cos(lon), 0.0])
    north = np.array([-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)])
    up = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])
    return np.stack([east, north, up], axis=1), offset


def _map(rotation: np.ndarray, offset: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation, offset
    return m


def _move_transforms(path: Path, world_from_local: np.ndarray) -> None:
    if not path.exists():
        return
    data = read_json(path)
    for frame in data["frames"]:
        frame["transform_matrix"] = (world_from_local @ np.asarray(frame["transform_matrix"], float)).tolist()
    write_json(path, data)


def move_scene(folder: str | Path, *, rotation: np.ndarray | None = None, offset_m=(0.0, 0.0, 0.0)) -> Path:
    """Apply ``x -> rotation @ x + offset_m`` to the scene in ``folder`` in place (see the module
    docstring); returns ``folder``. Moving a scene twice composes the maps."""
    folder = Path(folder)
    rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9) \
            or np.linalg.det(rotation) < 0:
        raise ValueError("rotation must be a proper 3x3 rotation matrix")
    m = _map(rotation, np.asarray(offset_m, dtype=np.float64))
    for sub in ("transforms.json", "test/transforms.json"):
        _move_transforms(folder / sub, m)
    gt_path = folder / "gt.json"
    if gt_path.exists():
        gt = read_json(gt_path)

        def move(points):
            return (np.asarray(points, float) @ rotation.T + m[:3, 3]).tolist()

        for c in gt["cracks"]:
            c["polyline"] = move(c["polyline"])
        for mk in gt["markers"]:
            mk["corners"] = move(mk["corners"])
        gt["bounds"] = move(gt["bounds"])
        gt["ground_bounds"] = move(gt["ground_bounds"])
        gt["world_from_local"] = (m @ np.asarray(gt.get("world_from_local", np.eye(4)), float)).tolist()
        write_json(gt_path, gt)
    return folder
