"""Read and write COLMAP sparse models (text and binary), without pycolmap.

COLMAP conventions (DESIGN.md): an image's ``(qvec, tvec)`` is **world-to-camera** with OpenCV
camera axes (x right, y down, z forward), ``qvec = (w, x, y, z)``, camera centre ``-Rᵀt``; the
principal point is measured from the pixel corner, the same origin as :mod:`damagemap.cameras`.
Poses are converted to damagemap's camera-to-world OpenGL matrices with ``OPENGL_FROM_OPENCV``.

Camera models read: SIMPLE_PINHOLE, PINHOLE (-> "PINHOLE"), SIMPLE_RADIAL, RADIAL, OPENCV, and
FULL_OPENCV whose rational terms k4-k6 are zero (-> "OPENCV" with k1 k2 p1 p2 k3). Others raise
:class:`InputError`. Written: PINHOLE, OPENCV, and FULL_OPENCV (k4-k6 zero) when k3 is not zero.
Files: ``cameras``, ``images``, ``points3D`` with ``.txt`` or ``.bin`` (binary: little-endian,
the layout of COLMAP's ``ReadCamerasBinary`` etc.). Every malformed file raises a one-line
:class:`InputError` naming it.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

import numpy as np

from damagemap.cameras import OPENGL_FROM_OPENCV, Camera
from damagemap.errors import InputError
from damagemap.sfm.poses import PoseSet

# model id -> (name, number of params)
MODELS = {0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
          4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
          8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12)}
MODEL_IDS = {name: (mid, n) for mid, (name, n) in MODELS.items()}


# ---- rotations --------------------------------------------------------------------------------
def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """(4,) quaternion (w, x, y, z), any norm -> (3, 3) rotation."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotmat_to_quat(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) unit quaternion (w, x, y, z) with w >= 0."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(r, dtype=np.float64)).as_quat()
    q = np.array([w, x, y, z])
    return -q if q[0] < 0 else q


# ---- cameras <-> COLMAP parameters ------------------------------------------------------------
def camera_from_colmap(model: str, width: int, height: int, params: np.ndarray, cam_from_world: np.ndarray,
                       *, where: str) -> Camera:
    """A damagemap Camera from COLMAP intrinsics and a (4, 4) world-to-camera (OpenCV axes)."""
    p = [float(v) for v in params]
    if model == "SIMPLE_PINHOLE":
        fx = fy = p[0]; cx, cy = p[1:3]; dist = None
    elif model == "PINHOLE":
        fx, fy, cx, cy = p; dist = None
    elif model == "SIMPLE_RADIAL":
        fx = fy = p[0]; cx, cy = p[1:3]; dist = (p[3], 0.0, 0.0, 0.0)
    elif model == "RADIAL":
        fx = fy = p[0]; cx, cy = p[1:3]; dist = (p[3], p[4], 0.0, 0.0)
    elif model == "OPENCV":
        fx, fy, cx, cy = p[:4]; dist = tuple(p[4:8])
    elif model == "FULL_OPENCV" and not any(p[9:12]):
        fx, fy, cx, cy = p[:4]; dist = tuple(p[4:9])
    elif model == "FULL_OPENCV":
        raise InputError(f"camera model FULL_OPENCV with rational terms k4-k6 {p[9:12]} is not supported ({where}); "
                         "undistort the model first (colmap image_undistorter)")
    else:
        raise InputError(f"camera model {model} is not supported ({where}); use SIMPLE_PINHOLE, PINHOLE, "
                         "SIMPLE_RADIAL, RADIAL, OPENCV or FULL_OPENCV, or undistort the model first")
    world_from_camera = np.linalg.inv(cam_from_world) @ OPENGL_FROM_OPENCV
    try:
        return Camera(int(width), int(height), fx, fy, cx, cy, world_from_camera,
                      model="PINHOLE" if dist is None else "OPENCV", distortion=dist or (0.0,) * 4)
    except InputError as err:
        raise InputError(f"{err} ({where})") from None


def colmap_params(camera: Camera) -> tuple[str, list[float]]:
    """COLMAP model name and parameter list of a damagemap camera."""
    if camera.model == "OPENCV" and camera.distortion[4] != 0.0:  # k3: only FULL_OPENCV has it
        return "FULL_OPENCV", [camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion, 0.0, 0.0, 0.0]
    if camera.model == "OPENCV":
        return "OPENCV", [camera.fx, camera.fy, camera.cx, camera.cy, *camera.distortion[:4]]
    return "PINHOLE", [camera.fx, camera.fy, camera.cx, camera.cy]


def _pose_matrix(qvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quat_to_rotmat(qvec)
    m[:3, 3] = tvec
    return m


# ---- reading ----------------------------------------------------------------------------------
def _model_files(folder: Path) -> tuple[str, Path, Path, Path]:
    for ext in (".bin", ".txt"):
        files = [folder / f"{n}{ext}" for n in ("cameras", "images", "points3D")]
        if files[0].exists() and files[1].exists():
            return ext, files[0], files[1], files[2]
    raise InputError("not a COLMAP model folder (no cameras.bin/images.bin or cameras.txt/images.txt)", folder)


def read_colmap_model(folder: str | Path) -> PoseSet:
    """Read a COLMAP model folder (``.bin`` preferred over ``.txt``) into a :class:`PoseSet`.

    Registered images only, in name order; points3D when present. The frame's scale is unknown.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("COLMAP model folder not found", folder)
    ext, cam_path, img_path, pts_path = _model_files(folder)
    binary = ext == ".bin"
    intrinsics = _read_cameras_bin(cam_path) if binary else _read_cameras_txt(cam_path)
    images = _read_images_bin(img_path) if binary else _read_images_txt(img_path)
    points, colors = (None, None)
    if pts_path.exists():
        points, colors = _read_points_bin(pts_path) if binary else _read_points_txt(pts_path)
    cameras, names = [], []
    for name, qvec, tvec, cam_id in sorted(images, key=lambda im: im[0]):
        if cam_id not in intrinsics:
            raise InputError(f"image {name} refers to camera {cam_id}, which is not in {cam_path.name}", img_path)
        model, w, h, params = intrinsics[cam_id]
        cameras.append(camera_from_colmap(model, w, h, params, _pose_matrix(qvec, tvec),
                                          where=f"{img_path}: image {name}"))
        names.append(name)
    if not cameras:
        raise InputError("the model has no registered images", img_path)
    return PoseSet(cameras, names, points=points, colors=colors, units="scene units", scale_source="unknown")


def _data_lines(path: Path) -> list[tuple[int, str]]:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError("not a COLMAP text file (not UTF-8 text)", path) from None
    return [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if not ln.lstrip().startswith("#")]


def _read_cameras_txt(path: Path) -> dict[int, tuple[str, int, int, np.ndarray]]:
    cams = {}
    for lineno, line in _data_lines(path):
        parts = line.split()
        if not parts:
            continue
        try:
            cam_id, model, w, h = int(parts[0]), parts[1], int(parts[2]), int(parts[3])
            params = np.array([float(v) for v in parts[4:]])
        except (IndexError, ValueError):
            raise InputError(f"line {lineno}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...'", path) from None
        if model not in MODEL_IDS:
            raise InputError(f"line {lineno}: unknown camera model {model!r}", path)
        if len(params) != MODEL_IDS[model][1]:
            raise InputError(f"line {lineno}: {model} needs {MODEL_IDS[model][1]} parameters, got {len(params)}", path)
        cams[cam_id] = (model, w, h, params)
    return cams


def _read_images_txt(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    lines = _data_lines(path)
    images, i = [], 0
    while i < len(lines):
        lineno, line = lines[i]
        parts = line.split()
        if not parts:  # a blank header line: COLMAP writes one line per image plus one of points
            i += 1
            continue
        try:
            vals = [float(v) for v in parts[1:8]]
            image = (" ".join(parts[9:]), np.array(vals[:4]), np.array(vals[4:7]), int(parts[8]))
            int(parts[0])
        except (IndexError, ValueError):
            raise InputError(f"line {lineno}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME'", path) from None
        if not image[0] or not np.all(np.isfinite(vals)) or np.linalg.norm(image[1]) < 1e-12:
            raise InputError(f"line {lineno}: missing name, or non-finite or zero quaternion", path)
        images.append(image)
        i += 2  # skip the POINTS2D line
    return images


def _read_points_txt(path: Path) -> tuple[np.ndarray, np.ndarray]:
    xyz, rgb = [], []
    for lineno, line in _data_lines(path):
        parts = line.split()
        if not parts:
            continue
        try:
            xyz.append([float(v) for v in parts[1:4]])
            rgb.append([int(v) for v in parts[4:7]])
        except ValueError:
            raise InputError(f"line {lineno}: expected 'POINT3D_ID X Y Z R G B ERROR TRACK...'", path) from None
        if len(xyz[-1]) != 3 or len(rgb[-1]) != 3:
            raise InputError(f"line {lineno}: expected 'POINT3D_ID X Y Z R G B ERROR TRACK...'", path)
    return np.array(xyz, dtype=np.float64).reshape(-1, 3), np.clip(np.array(rgb), 0, 255).astype(np.uint8).reshape(-1, 3)


class _Reader:
    """Bounds-checked little-endian reads: a truncated file is an InputError, not a crash."""

    def __init__(self, path: Path):
        self.path = path
        self.data = path.read_bytes()
        self.pos = 0

    def read(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.pos + size > len(self.data):
            raise InputError(f"truncated binary file (needed {size} bytes at offset {self.pos})", self.path)
        out = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return out

    def count(self, n: int, item_size: int) -> int:
        if n < 0 or self.pos + n * item_size > len(self.data):
            raise InputError(f"corrupt binary file (count {n} at offset {self.pos} exceeds the file)", self.path)
        return n

    def string(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise InputError("truncated binary file (unterminated image name)", self.path)
        raw, self.pos = self.data[self.pos:end], end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError("corrupt binary file (image name is not UTF-8)", self.path) from None


def _read_cameras_bin(path: Path) -> dict[int, tuple[str, int, int, np.ndarray]]:
    r = _Reader(path)
    (n,) = r.read("Q")
    cams = {}
    for _ in range(r.count(n, 24)):
        cam_id, model_id, w, h = r.read("iiQQ")
        if model_id not in MODELS:
            raise InputError(f"camera {cam_id}: unknown model id {model_id}", path)
        name, nparams = MODELS[model_id]
        cams[cam_id] = (name, w, h, np.array(r.read(f"{nparams}d")))
    if r.pos != len(r.data):
        raise InputError(f"corrupt binary file ({len(r.data) - r.pos} trailing bytes)", path)
    return cams


def _read_images_bin(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    r = _Reader(path)
    (n,) = r.read("Q")
    images = []
    for _ in range(r.count(n, 64)):
        vals = r.read("i7di")
        name = r.string()
        (npts,) = r.read("Q")
        r.pos += 24 * r.count(npts, 24)  # (x, y, point3D_id) per keypoint, not needed here
        q, t = np.array(vals[1:5]), np.array(vals[5:8])
        if not np.all(np.isfinite(vals[1:8])) or np.linalg.norm(q) < 1e-12:
            raise InputError(f"image {name}: non-finite pose or zero quaternion", path)
        images.append((name, q, t, vals[8]))
    return images


def _read_points_bin(path: Path) -> tuple[np.ndarray, np.ndarray]:
    r = _Reader(path)
    (n,) = r.read("Q")
    xyz = np.empty((r.count(n, 51), 3))
    rgb = np.empty((n, 3), dtype=np.uint8)
    for i in range(n):
        vals = r.read("Q3d3BdQ")
        xyz[i], rgb[i] = vals[1:4], vals[4:7]
        r.pos += 8 * r.count(vals[8], 8)
    return xyz, rgb


# ---- writing ----------------------------------------------------------------------------------
def _shared_intrinsics(cameras: list[Camera]) -> tuple[list[tuple[str, int, int, list[float]]], list[int]]:
    """Unique intrinsics (COLMAP camera ids from 1) and each image's camera id."""
    unique: list[tuple[str, int, int, list[float]]] = []
    ids = []
    for cam in cameras:
        model, params = colmap_params(cam)
        key = (model, cam.width, cam.height, params)
        if key not in unique:
            unique.append(key)
        ids.append(unique.index(key) + 1)
    return unique, ids


def write_colmap_model(folder: str | Path, poses: PoseSet, *, binary: bool = False) -> Path:
    """Write ``poses`` as a COLMAP model (cameras, images, points3D) in ``folder``.

    Images get no 2D keypoints; points3D get empty tracks (enough for COLMAP to load the model as
    a prior, e.g. for ``point_triangulator``).
    """
    from damagemap.atomic import atomic_path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    intrinsics, cam_ids = _shared_intrinsics(poses.cameras)
    extrinsics = []
    for cam in poses.cameras:
        cfw = cam.cv_camera_from_world
        extrinsics.append((rotmat_to_quat(cfw[:3, :3]), cfw[:3, 3]))
    points = np.zeros((0, 3)) if poses.points is None else np.asarray(poses.points, dtype=np.float64)
    colors = (np.full((len(points), 3), 128, np.uint8) if poses.colors is None
              else np.asarray(poses.colors, dtype=np.uint8))
    ext = ".bin" if binary else ".txt"
    writers = (_write_bin if binary else _write_txt)
    for kind in ("cameras", "images", "points3D"):
        with atomic_path(folder / f"{kind}{ext}") as tmp, open(tmp, "wb") as fh:
            writers[kind](fh, intrinsics, cam_ids, poses.names, extrinsics, points, colors)
    return folder


def _txt_cameras(fh: BinaryIO, intrinsics, cam_ids, names, extrinsics, points, colors) -> None:
    lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    lines += [f"{i + 1} {m} {w} {h} " + " ".join(repr(float(p)) for p in params)
              for i, (m, w, h, params) in enumerate(intrinsics)]
    fh.write(("\n".join(lines) + "\n").encode())


def _txt_images(fh: BinaryIO, intrinsics, cam_ids, names, extrinsics, points, colors) -> None:
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "#   POINTS2D[] as (X, Y, POINT3D_ID)"]
    for i, ((q, t), cid, name) in enumerate(zip(extrinsics, cam_ids, names)):
        lines.append(f"{i + 1} " + " ".join(repr(float(v)) for v in (*q, *t)) + f" {cid} {name}")
        lines.append("")
    fh.write(("\n".join(lines) + "\n").encode())


def _txt_points(fh: BinaryIO, intrinsics, cam_ids, names, extrinsics, points, colors) -> None:
    lines = ["# 3D point list with one line of data per point:",
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    lines += [f"{i + 1} {p[0]!r} {p[1]!r} {p[2]!r} {c[0]} {c[1]} {c[2]} 0.0"
              for i, (p, c) in enumerate(zip(points.tolist(), colors.tolist()))]
    fh.write(("\n".join(lines) + "\n").encode())


def _bin_cameras(fh: BinaryIO, intrinsics, cam_ids, names, extrinsics, points, colors) -> None:
    fh.write(struct.pack("<Q", len(intrinsics)))
    for i, (m, w, h, params) in enumerate(intrinsics):
        fh.write(struct.pack("<iiQQ", i + 1, MODEL_IDS[m][0], w, h) + struct.pack(f"<{len(params)}d", *params))


def _bin_images(fh: BinaryIO, intrinsics, cam_ids, names, extrinsics, points, colors) -> None:
    fh.write(struct.pack("<Q", len(names)))
    for i, ((q, t), cid, name) in enumerate(zip(extrinsics, cam_ids, names)):
        fh.write(struct.pack("<i7di", i + 1, *q, *t, cid) + name.encode() + b"\0" + struct.pack("<Q", 0))


def _bin_points(fh: BinaryIO, intrinsics, cam_ids, names, extrinsics, points, colors) -> None:
    fh.write(struct.pack("<Q", len(points)))
    for i, (p, c) in enumerate(zip(points.tolist(), colors.tolist())):
        fh.write(struct.pack("<Q3d3BdQ", i + 1, *p, *c, 0.0, 0))


_write_txt = {"cameras": _txt_cameras, "images": _txt_images, "points3D": _txt_points}
_write_bin = {"cameras": _bin_cameras, "images": _bin_images, "points3D": _bin_points}
