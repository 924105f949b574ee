"""``import_cameras``: poses a user already has (COLMAP model, Metashape XML, nerfstudio json)
-> a damagemap scene folder (transforms.json, optionally images/ and sparse.ply).

Which reader runs is decided by what ``src`` is: a folder with ``cameras.{bin,txt}`` (or a
``sparse/0`` inside) is COLMAP, a ``.xml`` file Metashape, a ``.json`` file or a folder with a
``transforms.json`` nerfstudio. Conventions of each are in their modules.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from damagemap.errors import InputError
from damagemap.sfm.poses import PoseSet, write_scene

SourceKind = Literal["colmap", "metashape", "nerfstudio"]


def detect_source(src: Path) -> tuple[SourceKind, Path]:
    """The kind of ``src`` and the exact file or folder to read."""
    if src.is_file():
        if src.suffix.lower() == ".xml":
            return "metashape", src
        if src.suffix.lower() == ".json":
            return "nerfstudio", src
        raise InputError("unknown camera file type (expected a COLMAP folder, a .xml or a .json)", src)
    if src.is_dir():
        for folder in (src, src / "sparse" / "0", src / "sparse", src / "0"):
            if any((folder / f"cameras{ext}").exists() for ext in (".bin", ".txt")):
                return "colmap", folder
        if (src / "transforms.json").exists():
            return "nerfstudio", src / "transforms.json"
        raise InputError("folder holds no COLMAP model (cameras.bin/.txt) and no transforms.json", src)
    raise InputError("not found", src)


def _guess_image_dir(kind: SourceKind, path: Path) -> Path | None:
    base = path.parent if path.is_file() else path
    for cand in (base / "images", base.parent / "images", base.parent.parent / "images", base):
        if cand.is_dir() and any(p.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif", ".tiff") for p in cand.iterdir()):
            return cand
    return None


def read_cameras(src: str | Path) -> tuple[PoseSet, Path | None, SourceKind]:
    """Read any supported source: the poses, the image folder guessed for them, and the kind."""
    from damagemap.sfm.colmap_io import read_colmap_model
    from damagemap.sfm.metashape import read_metashape_xml
    from damagemap.sfm.nerfstudio import read_nerfstudio

    kind, path = detect_source(Path(src))
    if kind == "colmap":
        return read_colmap_model(path), _guess_image_dir(kind, path), kind
    if kind == "metashape":
        return read_metashape_xml(path), _guess_image_dir(kind, path), kind
    if kind == "nerfstudio":
        poses, image_dir = read_nerfstudio(path)
        return poses, image_dir, kind
    raise InputError(f"unknown source kind {kind!r}", src)


def import_cameras(src: str | Path, out: str | Path, *, images: str | Path | None = None,
                   copy_images: bool = False, valid_masks: str | Path | None = None) -> PoseSet:
    """Convert ``src`` to the scene folder ``out``; returns the poses written.

    ``images`` is the folder the source's image names are relative to (guessed when omitted:
    ``images/`` next to or above the source). Frames whose image is missing are kept.
    ``valid_masks``: a folder of the images' validity masks (``<name>.png`` or ``<stem>.png``,
    :mod:`damagemap.valid`; COLMAP's mask folders use the first), named in the scene.
    """
    poses, guessed, _ = read_cameras(src)
    image_dir = Path(images) if images is not None else guessed
    if images is not None and not image_dir.is_dir():
        raise InputError("image folder not found", image_dir)
    if valid_masks is not None:
        poses = with_valid_masks(poses, image_dir, Path(valid_masks))
    write_scene(poses, out, image_dir=image_dir, copy_images=copy_images)
    return poses


def with_valid_masks(poses: PoseSet, image_dir: Path | None, mask_dir: Path) -> PoseSet:
    """``poses`` with the validity masks in ``mask_dir`` of the images found in ``image_dir``."""
    from dataclasses import replace

    from damagemap.sfm.inputs import find_valid_masks
    from damagemap.sfm.poses import _find_image

    if image_dir is None:
        raise InputError("validity masks need the images (give --images)", mask_dir)
    found = {n: _find_image(image_dir, n) for n in poses.names}
    resolved = {n: p.relative_to(image_dir).as_posix() for n, p in found.items() if p is not None}
    masks = find_valid_masks(mask_dir, image_dir, list(resolved.values())) if resolved else {}
    if not masks:
        raise InputError("no validity mask for an image that was found", mask_dir)
    return replace(poses, valid_paths=[masks.get(resolved.get(n, "")) for n in poses.names])
