"""A set of posed cameras in one frame, the common currency of the SfM pipeline and importers.

:class:`PoseSet` holds damagemap :class:`~damagemap.cameras.Camera` objects (camera-to-world,
OpenGL axes, pixel-corner origin: the one camera model) with their image names, optional sparse
points, and what is known about the frame's scale:

- ``units`` is ``"m"`` only when the frame is metric (markers, a scaled Metashape chunk...),
  otherwise ``"scene units"``;
- ``world_offset`` (3,) float64, metres or scene units: for geo-referenced inputs (e.g. ECEF,
  ~6e6 m) the poses are re-centred, ``original = stored + world_offset``; it is written to
  transforms.json as the extension key ``"world_offset": [x, y, z]``.

:func:`write_scene` writes a scene folder through :func:`damagemap.scene.write_transforms` (the
one home of transforms.json) and the sparse points through :func:`damagemap.export.ply.write_ply`.
"""

from __future__ import annotations

import os
import shutil
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from damagemap.cameras import Camera

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
LARGE_COORDINATE_M = 1e4  # beyond this, coordinates are re-centred before anything is float32


@dataclass
class PoseSet:
    """Cameras (one per image) in one world frame.

    Attributes:
        cameras: posed cameras, world_from_camera in OpenGL axes.
        names: image file names (relative to the image folder), same length as ``cameras``.
        points: (N, 3) float64 sparse points in the same frame, or None.
        colors: (N, 3) uint8 colours of ``points``, or None.
        units: "m" for a metric frame, else "scene units".
        scale_source: "markers", "given", "metashape", "unknown", ...
        world_offset: (3,) float64 added back to get the source's coordinates, or None.
        meta: other facts to record in transforms.json (extension keys).
        valid_paths: per camera, the file of its validity mask (:mod:`damagemap.valid`) or None;
            ``valid_paths is None`` when no camera has one.
    """

    cameras: list[Camera]
    names: list[str]
    points: np.ndarray | None = None
    colors: np.ndarray | None = None
    units: str = "scene units"
    scale_source: str = "unknown"
    world_offset: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    valid_paths: list[Path | None] | None = None

    def __post_init__(self) -> None:
        if len(self.cameras) != len(self.names):
            raise ValueError(f"{len(self.cameras)} cameras but {len(self.names)} names")
        if self.valid_paths is not None and len(self.valid_paths) != len(self.names):
            raise ValueError(f"{len(self.names)} names but {len(self.valid_paths)} valid_paths")

    @property
    def centers(self) -> np.ndarray:
        """(M, 3) camera centres."""
        return np.array([c.center for c in self.cameras]).reshape(-1, 3)

    def transformed(self, scale: float, rotation: np.ndarray, translation: np.ndarray) -> PoseSet:
        """The same set under the similarity ``x -> scale * rotation @ x + translation``."""
        rotation = np.asarray(rotation, dtype=np.float64)
        translation = np.asarray(translation, dtype=np.float64)
        cams = []
        for cam in self.cameras:
            m = cam.world_from_camera.copy()
            m[:3, :3] = rotation @ m[:3, :3]
            m[:3, 3] = scale * rotation @ m[:3, 3] + translation
            cams.append(cam.with_pose(m))
        pts = None if self.points is None else scale * self.points @ rotation.T + translation
        return replace(self, cameras=cams, points=pts)

    def recentred(self, *, threshold: float = LARGE_COORDINATE_M) -> PoseSet:
        """Subtract the mean camera centre when coordinates exceed ``threshold`` (geo-referenced)."""
        centers = self.centers
        if len(centers) == 0 or float(np.max(np.abs(centers))) <= threshold:
            return self
        offset = np.round(centers.mean(axis=0), 3)  # a round offset reads better and is exact
        moved = self.transformed(1.0, np.eye(3), -offset)
        prior = np.zeros(3) if self.world_offset is None else self.world_offset
        return replace(moved, world_offset=prior + offset)


def _relative_file_path(image: Path, out: Path) -> str:
    return Path(os.path.relpath(image.resolve(), out.resolve())).as_posix()


def _find_image(image_dir: Path, name: str) -> Path | None:
    path = image_dir / name
    if path.exists():
        return path
    if path.suffix == "" or path.suffix.lower() not in IMAGE_SUFFIXES:  # Metashape labels: no extension
        for cand in sorted(path.parent.glob(path.name + ".*")) if path.parent.is_dir() else []:
            if cand.suffix.lower() in IMAGE_SUFFIXES:
                return cand
    return None


def write_scene(poses: PoseSet, out: str | Path, *, image_dir: str | Path | None,
                copy_images: bool = False) -> Path:
    """Write ``out/transforms.json`` (and ``out/sparse.ply`` when there are points).

    ``file_path`` of each frame points at ``image_dir / name``: relative to ``out`` when the
    images stay where they are, or ``images/<name>`` when ``copy_images`` copies them into
    ``out/images``; so does ``mask_path`` at the frame's validity mask (copied into ``out/valid``).
    Images that are not found are still written as frames (``load_scene`` skips them with a
    warning) and counted in a warning here.
    """
    from damagemap.export.ply import write_ply
    from damagemap.scene import write_transforms

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    poses = poses.recentred()
    file_paths, missing = [], 0
    for name in poses.names:
        src = _find_image(Path(image_dir), name) if image_dir is not None else None
        if src is None:
            missing += 1
            file_paths.append(f"images/{name}" if copy_images or image_dir is None
                              else _relative_file_path(Path(image_dir) / name, out))
            continue
        name = str(Path(name).with_suffix(src.suffix)) if src.suffix != Path(name).suffix else name
        if copy_images:
            dest = out / "images" / name
            dest.parent.mkdir(parents=True, exist_ok=True)
            if src.resolve() != dest.resolve():
                shutil.copy2(src, dest)
            file_paths.append(f"images/{Path(name).as_posix()}")
        else:
            file_paths.append(_relative_file_path(src, out))
    if missing:
        warnings.warn(f"{out}: {missing} of {len(poses.names)} images not found; their frames are kept", stacklevel=2)
    extra: dict[str, Any] = dict(poses.meta)
    if poses.world_offset is not None:
        extra["world_offset"] = [float(v) for v in poses.world_offset]
    if poses.points is not None and len(poses.points):
        write_ply(out / "sparse.ply", poses.points, colors=poses.colors,
                  comments=[f"units {poses.units}", "sparse SfM points, same frame as transforms.json"])
        extra["ply_file_path"] = "sparse.ply"
    write_transforms(out / "transforms.json", poses.cameras, file_paths, units=poses.units,
                     scale_source=poses.scale_source, extra=extra,
                     valid_paths=_valid_file_paths(poses, out, copy_images))
    return out / "transforms.json"


def _valid_file_paths(poses: PoseSet, out: Path, copy: bool) -> list[str | None] | None:
    """The frames' ``mask_path`` entries: relative to ``out``, or ``valid/<name>`` copied there."""
    if poses.valid_paths is None:
        return None
    paths: list[str | None] = []
    for name, src in zip(poses.names, poses.valid_paths):
        if src is None:
            paths.append(None)
        elif copy and Path(src).exists():
            dest = out / "valid" / Path(name).with_suffix(Path(src).suffix)
            dest.parent.mkdir(parents=True, exist_ok=True)
            if Path(src).resolve() != dest.resolve():
                shutil.copy2(src, dest)
            paths.append(dest.relative_to(out).as_posix())
        else:
            paths.append(_relative_file_path(Path(src), out))
    return paths
