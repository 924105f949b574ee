"""The photos and camera given to ``sfm``: image listing and checks, ``--intrinsics`` parsing.

``list_images`` returns sorted names of readable images (PNG, JPEG, TIFF, BMP); ``image_sizes``
groups them by (width, height) in pixels; ``parse_intrinsics`` reads ``fx,fy,cx,cy`` in pixels
(pixel-corner origin) or takes them from a transforms.json; ``find_valid_masks`` pairs the photos
with their validity masks (``--valid-masks``, :mod:`damagemap.valid`). Bad input raises InputError.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from damagemap.errors import InputError
from damagemap.sfm.poses import IMAGE_SUFFIXES


def list_images(folder: Path) -> list[str]:
    """Sorted image names in ``folder`` (PNG, JPEG, TIFF, BMP), checked to be readable."""
    from PIL import Image, UnidentifiedImageError

    if not folder.is_dir():
        raise InputError("image folder not found", folder)
    names = sorted(p.name for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if len(names) < 2:
        raise InputError(f"structure from motion needs at least 2 images, found {len(names)}", folder)
    for name in names:
        try:
            with Image.open(folder / name) as img:
                img.verify()
        except (UnidentifiedImageError, OSError, SyntaxError) as err:
            raise InputError(f"unreadable image ({err.__class__.__name__})", folder / name) from None
    return names


def image_sizes(folder: Path, names: list[str]) -> dict[tuple[int, int], list[str]]:
    from PIL import Image

    sizes: dict[tuple[int, int], list[str]] = {}
    for name in names:
        with Image.open(folder / name) as img:
            sizes.setdefault(img.size, []).append(name)
    return sizes


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` (pixels, pixel-corner origin) or the path of a transforms.json to take them from."""
    path = Path(text)
    if path.suffix == ".json" or path.is_dir():
        from damagemap.scene import load_scene

        cam = load_scene(path, require_images=False).cameras[0]
        if cam.has_distortion:
            raise InputError("its camera has distortion; --intrinsics takes a pinhole camera", path)
        return (cam.fx, cam.fy, cam.cx, cam.cy)
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--intrinsics {text!r}: expected 'fx,fy,cx,cy' or a transforms.json") from None
    if len(vals) != 4 or not all(np.isfinite(vals)) or vals[0] <= 0 or vals[1] <= 0:
        raise InputError(f"--intrinsics {text!r}: expected four finite numbers 'fx,fy,cx,cy' with fx, fy > 0")
    return vals  # type: ignore[return-value]


def find_valid_masks(mask_dir: Path, folder: Path, names: list[str]) -> dict[str, Path]:
    """Validity mask of each photo that has one in ``mask_dir``: ``<name>.png`` (COLMAP's naming,
    ``012.jpg.png``) or ``<stem>.png`` (``012.png``). Each is checked (grey, the photo's
    size); a folder that holds a mask for none of the photos is an error."""
    from damagemap.scene import image_size
    from damagemap.valid import read_mask_file

    if not mask_dir.is_dir():
        raise InputError("validity mask folder not found", mask_dir)
    found: dict[str, Path] = {}
    for name in names:
        for cand in (mask_dir / f"{name}.png", (mask_dir / name).with_suffix(".png")):
            if cand.is_file():
                read_mask_file(cand, image_size(folder / name))
                found[name] = cand
                break
    if not found:
        raise InputError(f"no validity mask named like the photos (<name>.png or <stem>.png, e.g. {names[0]}.png)",
                         mask_dir)
    return found
