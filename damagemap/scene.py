"""Scene folder I/O (nerfstudio's transforms.json convention, see DESIGN.md "Contracts").

A scene folder holds ``transforms.json``, the images it names, and optionally ``masks/<stem>.png``
(crack probability, 8- or 16-bit) and ``depth/<stem>.npy`` (float32 z-depth in scene units; 0 or
non-finite = no surface) or ``depth/<stem>.png`` (16-bit, millimetres). Held-out views, when
present, are a scene folder of their own under ``test/``.

Poses in transforms.json are camera-to-world in OpenGL axes (see :mod:`damagemap.cameras`).
Intrinsics are nerfstudio's ``fl_x``/``fl_y``/``cx``/``cy``/``w``/``h`` (pixels, pixel-corner
origin), top-level or per frame. The Blender / instant-ngp form is read too: ``camera_angle_x``
(and ``camera_angle_y``), the full field of view in radians, stands for a missing ``fl_x``
(``fl_y``), and a missing ``w``/``h`` is read from the image's header.
A frame's ``mask_path`` is nerfstudio's validity mask (0 = ignore the pixel; it is no crack mask):
see :mod:`damagemap.valid`, which also reads the images' alpha channel.
Extension keys: ``"units": "m"`` when the frame is metric, ``"scale_source"``.
Images are read as stored: an EXIF orientation tag is not applied (pycolmap reads them so too),
and a camera whose size is the image's turned by its tag gets an error that says so.
Every problem with a file raises :class:`~damagemap.errors.InputError` naming it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from damagemap.atomic import read_json, write_json
from damagemap.cameras import CAMERA_MODELS, Camera, check_pose
from damagemap.errors import InputError

INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")  # OpenCV order (nerfstudio names)


@dataclass(frozen=True)
class Frame:
    """One image of a scene: its camera and where its files are."""

    name: str  # image stem, the key for masks/ and depth/
    image_path: Path
    camera: Camera
    valid_path: Path | None = None  # the frame's ``mask_path``: which pixels count (see damagemap.valid)


@dataclass
class Scene:
    """A loaded scene folder. ``units`` is "m" for a metric scene, else "scene units"."""

    root: Path
    frames: list[Frame]
    units: str = "scene units"
    scale_source: str = "unknown"
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def is_metric(self) -> bool:
        return self.units == "m"

    @property
    def cameras(self) -> list[Camera]:
        return [f.camera for f in self.frames]

    def mask_path(self, frame: Frame, masks_dir: Path | None = None) -> Path:
        return Path(masks_dir or self.root / "masks") / f"{frame.name}.png"

    def depth_path(self, frame: Frame, depth_dir: Path | None = None) -> Path | None:
        base = Path(depth_dir or self.root / "depth")
        for ext in (".npy", ".png"):
            if (base / f"{frame.name}{ext}").exists():
                return base / f"{frame.name}{ext}"
        return None


def _number(d: dict, key: str, where: str) -> float:
    try:
        value = float(d[key])
    except KeyError:
        raise InputError(f"missing '{key}' ({where})") from None
    except (TypeError, ValueError):
        raise InputError(f"'{key}' is not a number ({where})") from None
    if not math.isfinite(value):
        raise InputError(f"'{key}' is not finite ({where})")
    return value


FRAME_KEYS = INTRINSIC_KEYS + DISTORTION_KEYS + ("camera_model", "camera_angle_x", "camera_angle_y")


def _focal(merged: dict, key: str, angle_key: str, size: int, where: str) -> float | None:
    """``key`` in pixels, or the focal length that gives the field of view ``angle_key`` (radians)."""
    if key in merged:
        return _number(merged, key, where)
    if angle_key not in merged:
        return None
    angle = _number(merged, angle_key, where)
    if not 0.0 < angle < math.pi:
        raise InputError(f"'{angle_key}' must be a field of view in radians in (0, pi), got {angle!r} ({where})")
    return 0.5 * size / math.tan(0.5 * angle)


def _size(merged: dict, where: str, image_path: Path | None) -> tuple[int, int]:
    """(w, h) in pixels: from the entries, else from the image's header (Blender's transforms)."""
    if "w" in merged and "h" in merged:
        return int(_number(merged, "w", where)), int(_number(merged, "h", where))
    key = "w" if "w" not in merged else "h"
    if image_path is None or not image_path.exists():
        raise InputError(f"missing '{key}' and no image to read the size from ({where})")
    h, w = image_size(image_path)
    return w, h


def _camera_from_entries(shared: dict, frame: dict, where: str, image_path: Path | None = None) -> Camera:
    merged = {**shared, **{k: v for k, v in frame.items() if k in FRAME_KEYS}}
    model = str(merged.get("camera_model", "PINHOLE")).upper()
    if model == "SIMPLE_PINHOLE":
        model = "PINHOLE"
    if model not in CAMERA_MODELS:
        raise InputError(f"unknown camera_model {merged.get('camera_model')!r} ({where}); supported: {', '.join(CAMERA_MODELS)}")
    w, h = _size(merged, where, image_path)
    fx = _focal(merged, "fl_x", "camera_angle_x", w, where)
    if fx is None:
        raise InputError(f"missing 'fl_x' (or 'camera_angle_x') ({where})")
    fy = _focal(merged, "fl_y", "camera_angle_y", h, where)
    fy = fx if fy is None else fy
    cx = _number(merged, "cx", where) if "cx" in merged else w / 2.0
    cy = _number(merged, "cy", where) if "cy" in merged else h / 2.0
    dist = tuple(_number(merged, k, where) if k in merged else 0.0 for k in DISTORTION_KEYS)
    if "transform_matrix" not in frame:
        raise InputError(f"missing 'transform_matrix' ({where})")
    try:
        pose = np.array(frame["transform_matrix"], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"'transform_matrix' is not a numeric matrix ({where})") from None
    pose = check_pose(pose, source=where)
    return Camera(w, h, fx, fy, cx, cy, pose, model=model, distortion=dist if model == "OPENCV" else (0.0,) * 4)


def _image_path(base: Path, file_path: str) -> Path:
    """The image a frame names; a name without a suffix (Blender's ``./train/r_0``) matches any."""
    image_path = (base / file_path).resolve()
    if not image_path.exists() and image_path.suffix == "":
        candidates = sorted(image_path.parent.glob(image_path.name + ".*"))
        image_path = candidates[0] if candidates else image_path
    return image_path


def _valid_path(base: Path, entry: dict, where: str, path: Path, *, check: bool) -> Path | None:
    """The frame's ``mask_path`` (nerfstudio's validity mask), resolved; with ``check`` it must exist."""
    if entry.get("mask_path") in (None, ""):
        return None
    if not isinstance(entry["mask_path"], str):
        raise InputError(f"'mask_path' is not a file name ({where})", path)
    valid_path = (base / entry["mask_path"]).resolve()
    if check and not valid_path.exists():
        raise InputError(f"the validity mask of {where} is missing: {valid_path}", path)
    return valid_path


def load_scene(root: str | Path, *, require_images: bool = True) -> Scene:
    """Read ``root/transforms.json`` (``root`` may also be the json file itself).

    Frames whose image is missing are skipped with a warning (``require_images=False`` keeps them,
    e.g. to render cameras that have no photo). A scene left with no frame is an error.
    """
    root = Path(root)
    path = root if root.suffix == ".json" else root / "transforms.json"
    if not path.exists():
        raise InputError("transforms.json not found", path)
    data = read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list):
        raise InputError("expected an object with a 'frames' list", path)
    base = path.parent
    frames: list[Frame] = []
    missing: list[str] = []
    for i, entry in enumerate(data["frames"]):
        if not isinstance(entry, dict) or "file_path" not in entry:
            raise InputError(f"frame {i} has no 'file_path'", path)
        where = f"frame {i} '{entry['file_path']}'"
        image_path = _image_path(base, str(entry["file_path"]))
        try:
            camera = _camera_from_entries(data, entry, where, image_path)
        except InputError as err:
            raise InputError(str(err), path) from None
        if require_images and not image_path.exists():
            missing.append(str(entry["file_path"]))
            continue
        valid_path = _valid_path(base, entry, where, path, check=require_images)
        frames.append(Frame(Path(entry["file_path"]).stem, image_path, camera, valid_path))
    if missing:
        warnings.warn(f"{path}: skipped {len(missing)} frame(s) whose image is missing: {', '.join(missing[:5])}"
                      + (" ..." if len(missing) > 5 else ""), stacklevel=2)
    if not frames:
        raise InputError("no usable frames (every image is missing)" if missing else "no frames", path)
    names = [f.name for f in frames]
    if len(set(names)) != len(names):
        raise InputError("two frames share an image stem; masks/ and depth/ need unique stems", path)
    meta = {k: v for k, v in data.items() if k != "frames"}
    return Scene(base, frames, units="m" if data.get("units") == "m" else "scene units",
                 scale_source=str(data.get("scale_source", "unknown")), meta=meta)


def camera_to_entries(camera: Camera) -> dict[str, Any]:
    """The transforms.json keys of a camera's intrinsics."""
    d: dict[str, Any] = {"camera_model": camera.model, "fl_x": camera.fx, "fl_y": camera.fy,
                         "cx": camera.cx, "cy": camera.cy, "w": camera.width, "h": camera.height}
    if camera.model == "OPENCV":
        d.update(zip(DISTORTION_KEYS, camera.distortion))
    return d


def write_transforms(path: str | Path, cameras: list[Camera], file_paths: list[str], *, units: str | None = None,
                     scale_source: str = "unknown", extra: dict[str, Any] | None = None,
                     valid_paths: list[str | None] | None = None) -> None:
    """Write a transforms.json atomically. Intrinsics shared by all cameras go to the top level;
    ``valid_paths`` (relative to the json's folder, None for a frame without one) become the
    frames' ``mask_path``."""
    if len(cameras) != len(file_paths) or (valid_paths is not None and len(valid_paths) != len(cameras)):
        raise ValueError("cameras, file_paths and valid_paths differ in length")
    entries = [camera_to_entries(c) for c in cameras]
    shared = {k: v for k, v in entries[0].items() if all(e.get(k) == v for e in entries)} if entries else {}
    data: dict[str, Any] = dict(shared)
    if units == "m":
        data["units"] = "m"
    data["scale_source"] = scale_source
    data.update(extra or {})
    valid_paths = valid_paths or [None] * len(cameras)
    data["frames"] = [
        {"file_path": fp, **({"mask_path": vp} if vp else {}), **{k: v for k, v in e.items() if k not in shared},
         "transform_matrix": c.world_from_camera.tolist()}
        for c, fp, vp, e in zip(cameras, file_paths, valid_paths, entries)
    ]
    write_json(path, data)


# ---- images, masks, depth --------------------------------------------------------------------
def open_image(path: Path):
    from PIL import Image, UnidentifiedImageError

    if not path.exists():
        raise InputError("file not found", path)
    try:
        img = Image.open(path)
        img.load()
    except (UnidentifiedImageError, OSError, SyntaxError) as err:
        raise InputError(f"unreadable image ({err.__class__.__name__})", path) from None
    return img


EXIF_ORIENTATION = 0x0112  # 5-8 turn the stored pixels by 90 degrees for display


def _header(path: Path) -> tuple[tuple[int, int], str, bool]:
    """(width, height), PIL's mode and whether a transparent colour is named: the header only."""
    from PIL import Image, UnidentifiedImageError

    if not path.exists():
        raise InputError("image not found", path)
    try:
        with Image.open(path) as img:
            return img.size, img.mode, "transparency" in img.info
    except (UnidentifiedImageError, OSError, SyntaxError) as err:
        raise InputError(f"unreadable image ({err.__class__.__name__})", path) from None


def image_size(path: str | Path) -> tuple[int, int]:
    """(height, width) in pixels of an image file as stored, read from its header only."""
    (width, height), _, _ = _header(Path(path))
    return height, width


def image_mode(path: str | Path) -> tuple[str, bool]:
    """PIL's mode of an image file and whether it names a transparent colour, from its header only."""
    _, mode, transparency = _header(Path(path))
    return mode, transparency


def exif_orientation(path: str | Path) -> int:
    """The image's EXIF orientation tag (1 = as stored; 1 also when there is none or it is unreadable)."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            value = int(img.getexif().get(EXIF_ORIENTATION, 1))
    except (OSError, ValueError, TypeError, SyntaxError):
        return 1
    return value if 1 <= value <= 8 else 1


def check_image_size(path: str | Path, shape: tuple[int, ...], camera: Camera) -> None:
    """Raise InputError unless an image of ``shape`` (H, W, ...) is ``camera``'s size.

    When the camera's size is the image's turned by 90 degrees and the image carries an EXIF
    orientation tag that turns it, the error says so: the poses were made from turned images.
    """
    h, w = shape[:2]
    if (h, w) == (camera.height, camera.width):
        return
    msg = f"image is {w}x{h}, its camera says {camera.width}x{camera.height}"
    if (w, h) == (camera.height, camera.width) and exif_orientation(path) >= 5:
        msg += ("; its EXIF orientation tag turns it by 90 degrees and damagemap reads pixels as stored, "
                "as COLMAP does: save the photos with the turn applied (e.g. `mogrify -auto-orient`) and "
                "make the poses from those")
    raise InputError(msg, path)


def read_image(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB. Grey, RGBA, palette and 16-bit images are converted (see :func:`grey_to_8bit`);
    the alpha channel is read as a validity mask by :mod:`damagemap.valid`."""
    path = Path(path)
    img = open_image(path)
    if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        arr = grey_to_8bit(np.asarray(img), float_image=img.mode == "F")
        return np.repeat(arr[..., None], 3, axis=-1)
    return np.asarray(img.convert("RGB"))


def grey_to_8bit(arr: np.ndarray, *, float_image: bool = False) -> np.ndarray:
    """A grey image of more than 8 bits as uint8, scaled by the whole bits its values need
    (``2**ceil(log2(max + 1)) - 1``, at least 255), not by its own maximum: every image of a
    sequence of 12-bit photos in 16-bit files gets the same scale, so their brightness agrees.
    A float image is taken as [0, 1] when it lies in it, else scaled by its maximum. NaN -> 0."""
    arr = np.nan_to_num(np.asarray(arr, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    top = float(arr.max()) if arr.size else 0.0
    if float_image:
        full = 1.0 if top <= 1.0 else top
    else:
        full = 2.0 ** max(8, math.ceil(math.log2(max(top, 0.0) + 1.0))) - 1.0
    return np.clip(np.round(arr * (255.0 / full)), 0, 255).astype(np.uint8)


def read_probability_png(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) float32 in [0, 1] from an 8- or 16-bit PNG (colour images use their first channel)."""
    path = Path(path)
    img = open_image(path)
    arr = np.asarray(img)
    if arr.ndim == 3:
        arr = arr[..., 0]
    if arr.dtype == np.uint8:
        prob = arr.astype(np.float32) / 255.0
    elif arr.dtype in (np.uint16, np.int32, np.int16) or img.mode.startswith("I"):
        prob = arr.astype(np.float32) / 65535.0
    elif arr.dtype == bool:
        prob = arr.astype(np.float32)
    else:
        raise InputError(f"unsupported mask pixel type {arr.dtype}", path)
    if shape is not None and prob.shape != tuple(shape):
        raise InputError(f"mask is {prob.shape[1]}x{prob.shape[0]}, its image is {shape[1]}x{shape[0]}", path)
    return np.clip(prob, 0.0, 1.0)


def read_depth(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W) float32 z-depth in scene units, NaN where there is no surface.

    ``.npy`` holds z-depth in scene units; a 16-bit ``.png`` holds millimetres (0 = none).
    """
    path = Path(path)
    if not path.exists():
        raise InputError("depth map not found", path)
    if path.suffix == ".npy":
        try:
            depth = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as err:
            raise InputError(f"unreadable .npy ({err})", path) from None
        if depth.ndim == 3 and depth.shape[-1] == 1:
            depth = depth[..., 0]
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
            raise InputError(f"expected a 2-D numeric depth array, got shape {depth.shape} {depth.dtype}", path)
        depth = depth.astype(np.float32)
    elif path.suffix == ".png":
        arr = np.asarray(open_image(path))
        if arr.ndim != 2 or arr.dtype != np.uint16:
            raise InputError("a depth PNG must be single-channel 16-bit (millimetres)", path)
        depth = arr.astype(np.float32) / 1000.0
    else:
        raise InputError("depth maps must be .npy (scene units) or 16-bit .png (mm)", path)
    if shape is not None and depth.shape != tuple(shape):
        raise InputError(f"depth map is {depth.shape[1]}x{depth.shape[0]}, its image is {shape[1]}x{shape[0]}", path)
    depth = depth.copy()
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    return depth


def write_probability_png(path: str | Path, prob: np.ndarray, *, bits: int = 8) -> None:
    """Write a (H, W) probability in [0, 1] as an 8- or 16-bit PNG, atomically."""
    from PIL import Image

    from damagemap.atomic import atomic_path

    p = np.clip(np.nan_to_num(np.asarray(prob, dtype=np.float64)), 0.0, 1.0)
    arr = (np.round(p * 255.0).astype(np.uint8) if bits == 8 else np.round(p * 65535.0).astype(np.uint16))
    with atomic_path(path) as tmp:
        Image.fromarray(arr).save(tmp, format="PNG")


def write_image(path: str | Path, rgb: np.ndarray) -> None:
    from PIL import Image

    from damagemap.atomic import atomic_path

    with atomic_path(path) as tmp:
        Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(tmp, format="PNG")
