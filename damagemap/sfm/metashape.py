"""Read and write Agisoft Metashape camera XML (File > Export > Cameras > "Agisoft XML").

Conventions (DESIGN.md, Metashape's manual, appendix "Camera models"):

- Per sensor ``calibration``: ``f, cx, cy, b1, b2, k1..k4, p1, p2`` in pixels; a sensor may hold
  an ``initial`` and an ``adjusted`` one, and the adjusted one is read. Only ``type="frame"``
  sensors are read (fisheye, spherical and cylindrical ones raise when a camera uses them).
  damagemap's camera: ``fx = f + b1``, ``fy = f``, pixel ``cx = w/2 + cx``, ``cy = h/2 + cy``
  (pixel-corner origin, the same as :mod:`damagemap.cameras`). Metashape's ``p1, p2`` are **swapped** relative to
  OpenCV: OpenCV ``p1 = P2``, ``p2 = P1``. ``k3`` is OpenCV's (the r^6 term; Metashape fits it by
  default). Skew ``b2`` and ``k4`` (r^8) have no place in the damagemap camera: they are dropped
  with a warning when not negligible.
- A camera's ``transform`` is camera-to-chunk with OpenCV axes (z forward, y down). The chunk
  transform (``chunk/components/component/transform`` or ``chunk/transform``) holds
  ``rotation`` R (3x3), ``translation`` t and ``scale`` s: ``world = s * R @ x_chunk + t``.
  The scale is applied (nerfstudio's importer drops it).
- A chunk with a transform that has a scale is taken as metric (``units = "m"``,
  ``scale_source = "metashape"``): Metashape only writes one after referencing or scale bars.
- Geo-referenced chunks are ECEF (~6e6 m): everything is float64, and the result is re-centred
  (``PoseSet.recentred``), the offset kept as ``world_offset`` (transforms.json
  ``"world_offset": [x, y, z]``; original = stored + offset).

The XML is untrusted: a document with ``<!DOCTYPE`` or ``<!ENTITY`` is refused before parsing.
"""

from __future__ import annotations

import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from damagemap.cameras import OPENGL_FROM_OPENCV, Camera
from damagemap.errors import InputError
from damagemap.sfm.poses import PoseSet


def _parse(path: Path) -> ET.Element:
    if not path.is_file():
        raise InputError("Metashape XML not found", path)
    raw = path.read_bytes()
    head = raw.upper()
    if b"<!DOCTYPE" in head or b"<!ENTITY" in head:
        raise InputError("XML with a DOCTYPE or entity declarations is refused (untrusted input)", path)
    try:
        return ET.fromstring(raw)
    except ET.ParseError as err:
        raise InputError(f"malformed XML ({err})", path) from None


def _floats(elem: ET.Element | None, n: int, what: str, path: Path) -> np.ndarray:
    if elem is None or elem.text is None:
        raise InputError(f"missing {what}", path)
    try:
        vals = np.array([float(v) for v in elem.text.split()], dtype=np.float64)
    except ValueError:
        raise InputError(f"{what} is not a list of numbers", path) from None
    if vals.size != n or not np.all(np.isfinite(vals)):
        raise InputError(f"{what} must hold {n} finite numbers, got {vals.size}", path)
    return vals


def _child_float(elem: ET.Element, tag: str, path: Path, default: float = 0.0) -> float:
    child = elem.find(tag)
    return default if child is None else float(_floats(child, 1, f"<{tag}>", path)[0])


def _calibration(sensor: ET.Element) -> ET.Element | None:
    """The sensor's ``class="adjusted"`` calibration (the one alignment optimised), else any that
    is not ``initial``, else the initial one (a pre-calibrated, fixed sensor)."""
    cals = sensor.findall("calibration")
    adjusted = [c for c in cals if c.get("class") == "adjusted"]
    not_initial = [c for c in cals if c.get("class") != "initial"]
    return (adjusted or not_initial or cals or [None])[0]


def _sensor_intrinsics(sensor: ET.Element, path: Path) -> dict:
    sid = sensor.get("id")
    kind = sensor.get("type", "frame")
    if kind != "frame":
        raise InputError(f"sensor {sid} is a {kind} sensor; only frame sensors fit damagemap's camera model "
                         "(pinhole with OpenCV distortion)", path)
    calib = _calibration(sensor)
    res = calib.find("resolution") if calib is not None else None
    res = sensor.find("resolution") if res is None else res
    if calib is None or res is None:
        raise InputError(f"sensor {sid} has no calibration or resolution", path)
    try:
        w, h = int(res.get("width")), int(res.get("height"))
    except (TypeError, ValueError):
        raise InputError(f"sensor {sid}: resolution width/height are not integers", path) from None
    f = _child_float(calib, "f", path, default=float("nan"))
    if not np.isfinite(f):
        raise InputError(f"sensor {sid}: calibration has no <f>", path)
    vals = {k: _child_float(calib, k, path) for k in ("cx", "cy", "b1", "b2", "k1", "k2", "k3", "k4", "p1", "p2")}
    if abs(vals["b2"]) > 1e-6 * f or abs(vals["k4"]) > 1e-6:
        warnings.warn(f"{path}: sensor {sid}: skew b2 and k4 are not representable and were dropped", stacklevel=3)
    dist = (vals["k1"], vals["k2"], vals["p2"], vals["p1"], vals["k3"])  # Metashape P1/P2 are OpenCV p2/p1
    return {"width": w, "height": h, "fx": f + vals["b1"], "fy": f, "cx": w / 2.0 + vals["cx"],
            "cy": h / 2.0 + vals["cy"], "model": "OPENCV" if any(dist) else "PINHOLE", "distortion": dist}


def _chunk_transform(chunk: ET.Element, path: Path) -> tuple[float, np.ndarray, np.ndarray, bool]:
    elem = chunk.find("components/component/transform")
    if elem is None:
        elem = chunk.find("transform")
    if elem is None:
        return 1.0, np.eye(3), np.zeros(3), False
    rot = _floats(elem.find("rotation"), 9, "chunk <rotation>", path).reshape(3, 3) \
        if elem.find("rotation") is not None else np.eye(3)
    if abs(np.linalg.det(rot) - 1.0) > 1e-6 or not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6):
        raise InputError("chunk <rotation> is not a rotation matrix", path)
    trans = _floats(elem.find("translation"), 3, "chunk <translation>", path) \
        if elem.find("translation") is not None else np.zeros(3)
    has_scale = elem.find("scale") is not None
    scale = _child_float(elem, "scale", path, default=1.0)
    if scale <= 0:
        raise InputError(f"chunk <scale> must be positive, got {scale}", path)
    return scale, rot, trans, has_scale


def read_metashape_xml(path: str | Path) -> PoseSet:
    """Aligned cameras of the first chunk of a Metashape XML, in the world frame (see module doc).

    Cameras without a ``transform`` (not aligned) are skipped; image names are the camera labels
    (Metashape writes labels without extension; the scene loader finds ``<label>.*``).
    """
    path = Path(path)
    root = _parse(path)
    chunk = root if root.tag == "chunk" else root.find("chunk")
    if chunk is None:
        raise InputError("no <chunk> element: not a Metashape cameras XML", path)
    sensors = {s.get("id"): s for s in chunk.iter("sensor")}
    if not sensors:
        raise InputError("no <sensor> with a calibration", path)
    intrinsics: dict[str, dict] = {}  # read when a camera uses the sensor: an unused one may be of any kind
    scale, rot, trans, metric = _chunk_transform(chunk, path)
    world_from_chunk = np.eye(4)
    world_from_chunk[:3, :3], world_from_chunk[:3, 3] = rot, trans
    cameras, names = [], []
    cams_elem = chunk.find("cameras")
    for cam in (cams_elem.iter("camera") if cams_elem is not None else []):
        label = cam.get("label") or f"camera_{cam.get('id')}"
        if cam.find("transform") is None or cam.get("enabled", "true").lower() == "false":
            continue
        if cam.get("sensor_id") not in sensors:
            raise InputError(f"camera {label} refers to unknown sensor {cam.get('sensor_id')}", path)
        chunk_from_cam = _floats(cam.find("transform"), 16, f"camera {label} <transform>", path).reshape(4, 4)
        r = chunk_from_cam[:3, :3]
        if abs(np.linalg.det(r) - 1.0) > 1e-4:
            raise InputError(f"camera {label}: <transform> rotation is not a rotation", path)
        pose = np.eye(4)
        pose[:3, :3] = rot @ r
        pose[:3, 3] = scale * rot @ chunk_from_cam[:3, 3] + trans
        sid = cam.get("sensor_id")
        if sid not in intrinsics:
            intrinsics[sid] = _sensor_intrinsics(sensors[sid], path)
        intr = intrinsics[sid]
        cameras.append(Camera(world_from_camera=pose @ OPENGL_FROM_OPENCV, **intr))
        names.append(label)
    if not cameras:
        raise InputError("no aligned camera (every <camera> lacks a <transform>)", path)
    poses = PoseSet(cameras, names, units="m" if metric else "scene units",
                    scale_source="metashape" if metric else "unknown")
    return poses.recentred()


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def write_metashape_xml(path: str | Path, poses: PoseSet, *, chunk_scale: float = 1.0,
                        chunk_rotation: np.ndarray | None = None, chunk_translation: np.ndarray | None = None) -> Path:
    """Write ``poses`` as a Metashape cameras XML whose chunk transform is the given similarity.

    ``world_offset`` is added back first, so a re-centred import writes the original coordinates.
    Camera transforms are expressed in the chunk frame: ``x_chunk = Rᵀ (x_world - t) / s``.
    Used for round-trip tests and for handing poses to Metashape users.
    """
    from damagemap.atomic import write_text

    rot = np.eye(3) if chunk_rotation is None else np.asarray(chunk_rotation, dtype=np.float64)
    trans = np.zeros(3) if chunk_translation is None else np.asarray(chunk_translation, dtype=np.float64)
    offset = np.zeros(3) if poses.world_offset is None else np.asarray(poses.world_offset, dtype=np.float64)
    metric = poses.units == "m" or chunk_scale != 1.0  # a <scale> marks the chunk as metric on reading
    sensor_keys: list[tuple] = []
    cam_lines = []
    for i, (cam, name) in enumerate(zip(poses.cameras, poses.names)):
        key = (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, cam.distortion)
        if key not in sensor_keys:
            sensor_keys.append(key)
        world_from_cv = cam.cv_world_from_camera
        chunk_from_cam = np.eye(4)
        chunk_from_cam[:3, :3] = rot.T @ world_from_cv[:3, :3]
        chunk_from_cam[:3, 3] = rot.T @ (world_from_cv[:3, 3] + offset - trans) / chunk_scale
        label = Path(name).with_suffix("").as_posix()
        cam_lines.append(f'      <camera id="{i}" sensor_id="{sensor_keys.index(key)}" label="{label}">'
                         f"<transform>{_fmt(chunk_from_cam)}</transform></camera>")
    sensor_lines = []
    for sid, (w, h, fx, fy, cx, cy, (k1, k2, p1, p2, k3)) in enumerate(sensor_keys):
        sensor_lines.append(
            f'      <sensor id="{sid}" label="sensor {sid}" type="frame">\n'
            f'        <resolution width="{w}" height="{h}"/>\n'
            f'        <calibration type="frame" class="adjusted"><resolution width="{w}" height="{h}"/>'
            f"<f>{fy!r}</f><cx>{cx - w / 2.0!r}</cx><cy>{cy - h / 2.0!r}</cy><b1>{fx - fy!r}</b1>"
            f"<k1>{k1!r}</k1><k2>{k2!r}</k2><k3>{k3!r}</k3><p1>{p2!r}</p1><p2>{p1!r}</p2></calibration>\n"
            "      </sensor>")
    text = "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>', '<document version="1.5.0">', '  <chunk label="Chunk 1" enabled="true">',
        f'    <sensors next_id="{len(sensor_keys)}">', *sensor_lines, "    </sensors>",
        '    <components next_id="1" active_id="0"><component id="0" label="Component 1"><transform>'
        f"<rotation locked=\"false\">{_fmt(rot)}</rotation><translation locked=\"false\">{_fmt(trans)}</translation>"
        + (f"<scale locked=\"true\">{chunk_scale!r}</scale>" if metric else "")
        + "</transform></component></components>",
        f'    <cameras next_id="{len(cam_lines)}" next_group_id="0">', *cam_lines, "    </cameras>",
        "  </chunk>", "</document>", ""])
    write_text(path, text)
    return Path(path)
