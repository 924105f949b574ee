"""Rendering a trained run for any cameras, in the scene frame and units.

- :func:`load_run` -> a :class:`Run` (model in eval mode, config, frame).
- :func:`render_camera` renders one :class:`~damagemap.cameras.Camera` in chunks of rays: RGB (H, W, 3)
  float32 in [0, 1], accumulation (H, W), and z-depth (H, W) in scene units (expected depth along
  the unit ray, converted with ``z = t * (d · optical axis)``), plus the median depth's z.
- :func:`render_depth_maps` is what ``extract --run`` calls: z-depth with NaN where accumulation
  < ``min_accumulation``, where expected and median depth disagree (a ray that saw two surfaces),
  and, for contracted fields, where the point lies outside the field's region ``[-1, 1]^3`` (the
  background: sky and far ground, which the contracted grid resolves too coarsely to measure).
- :func:`render` writes ``<frame stem>.png`` (and ``<frame stem>.npy`` z-depth) for the frames of a
  transforms.json, all at once (a failure leaves the output folder as it was).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from damagemap.cameras import Camera
from damagemap.errors import InputError
from damagemap.field.config import FieldConfig
from damagemap.field.frame import FieldFrame

#: Expected and median depth may differ by this fraction of the depth (plus 2 pixels' footprint)
#: before a pixel's depth is called inconsistent.
DEPTH_CONSISTENCY = 0.02


@dataclass
class Run:
    model: object  # damagemap.field.model.FieldModel
    cfg: FieldConfig
    frame: FieldFrame
    step: int
    device: str


def check_device(device: str) -> str:
    import torch

    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise InputError(f"unknown device {device!r} (expected cpu or cuda)")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"--device {device}: no CUDA GPU is available on this machine (use --device cpu)")
    return device


def load_run(run_dir: str | Path, *, device: str = "cpu") -> Run:
    from damagemap.field.checkpoint import load_checkpoint, read_frame
    from damagemap.field.model import FieldModel

    run_dir = Path(run_dir)
    device = check_device(device)
    frame = read_frame(run_dir)
    payload = load_checkpoint(run_dir)
    cfg = payload["config"]
    model = FieldModel(cfg, payload["num_images"])
    try:
        model.load_state_dict(payload["model"])
    except (RuntimeError, KeyError) as err:
        raise InputError(f"checkpoint does not match its config ({str(err).splitlines()[0]})",
                         run_dir / "checkpoint.pt") from None
    model.to(device).eval()
    return Run(model, cfg, frame, int(payload["step"]), device)


#: rays per forward pass when rendering. On the 2-core CPU 2,048 rendered the demo's depth 10-30 % faster
#: than 4,096 (and 16,384 1.5x slower): the working set stays in cache; every pixel bitwise the same
#: (docs/benchmarks/field.md, session 10). On a GPU a larger chunk keeps it busy.
RENDER_CHUNK_CPU = 2048
RENDER_CHUNK_GPU = 1 << 16


def default_chunk(device) -> int:
    return RENDER_CHUNK_CPU if str(device).startswith("cpu") else RENDER_CHUNK_GPU


def render_camera(run: Run, camera: Camera, *, chunk: int | None = None, progress=None,
                  depth_only: bool = False) -> dict[str, np.ndarray]:
    """Render ``camera`` (scene frame). Returns ``rgb`` (H,W,3) (not with ``depth_only``),
    ``accumulation``, ``depth`` and ``median_depth`` (H,W) z-depth in scene units; all float32."""
    import torch

    chunk = chunk or default_chunk(run.device)
    h, w = camera.height, camera.width
    origins, dirs = camera.rays(camera.pixel_centers().reshape(-1, 2), unit=True)
    cos = dirs @ camera.optical_axis
    o_field = torch.from_numpy(run.frame.points_to_field(origins).astype(np.float32))
    d_field = torch.from_numpy(dirs.astype(np.float32))
    out = {k: [] for k in ("accumulation", "depth", "median_depth") + (() if depth_only else ("rgb",))}
    with torch.inference_mode():
        for start in range(0, len(origins), chunk):
            sl = slice(start, start + chunk)
            res = run.model(o_field[sl].to(run.device), d_field[sl].to(run.device), None, training=False,
                            depth_only=depth_only)
            for k in out:
                out[k].append(res[k].float().cpu().numpy())
            if progress is not None:
                progress(min(start + chunk, len(origins)), len(origins))
    to_z = lambda t: (np.concatenate(t) / run.frame.scale * cos).reshape(h, w).astype(np.float32)  # noqa: E731
    result = {"accumulation": np.concatenate(out["accumulation"]).reshape(h, w),
              "depth": to_z(out["depth"]), "median_depth": to_z(out["median_depth"])}
    if not depth_only:
        result["rgb"] = np.concatenate(out["rgb"]).reshape(h, w, 3).clip(0.0, 1.0).astype(np.float32)
    return result


def consistent_depth(rendered: dict[str, np.ndarray], camera: Camera, *, min_accumulation: float) -> np.ndarray:
    """Expected z-depth with NaN where accumulation is low or expected and median depth disagree."""
    z, zm, acc = rendered["depth"], rendered["median_depth"], rendered["accumulation"]
    tol = DEPTH_CONSISTENCY * zm + 2.0 * camera.ground_sampling_distance(zm)
    ok = (acc >= min_accumulation) & np.isfinite(z) & (z > 0) & (np.abs(z - zm) <= tol)
    return np.where(ok, z, np.nan).astype(np.float32)


def outside_region(z: np.ndarray, camera: Camera, frame: FieldFrame) -> np.ndarray:
    """(H, W) bool: pixels whose z-depth ``z`` (scene units) back-projects outside ``[-1, 1]^3`` of the field frame."""
    out = np.zeros(z.shape, dtype=bool)
    pts, rc = camera.depth_to_points(z)
    if len(pts):
        out[rc[:, 0], rc[:, 1]] = np.abs(frame.points_to_field(pts)).max(axis=1) > 1.0
    return out


def upsample_depth(z: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of a z-depth map with NaN holes to ``shape`` (H, W); a pixel stays NaN unless
    all four source pixels it interpolates are finite (no depth is invented across an edge)."""
    import cv2

    if z.shape == tuple(shape):
        return z
    ok = np.isfinite(z)
    size = (int(shape[1]), int(shape[0]))
    filled = cv2.resize(np.where(ok, z, 0.0).astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
    weight = cv2.resize(ok.astype(np.float32), size, interpolation=cv2.INTER_LINEAR)
    return np.where(weight > 0.999, filled / np.maximum(weight, 1e-6), np.nan).astype(np.float32)


def _check_scale(scale: float) -> None:
    if not 0.0 < scale <= 1.0:
        raise InputError(f"depth render scale must be in (0, 1], got {scale}")


def camera_depth(run, cam: Camera, *, chunk: int | None = None, min_accumulation: float = 0.5, scale: float = 1.0,
                 rgb: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """One camera's (H, W) float32 z-depth (scene units and frame; NaN where accumulation <
    ``min_accumulation``, the depth is inconsistent or, contracted, outside the field's region),
    (H, W) float32 accumulation, and with ``rgb`` its (H, W, 3) colour (rendered at full size).

    ``scale`` < 1 renders the depth at that fraction of the camera's size (``scale**2`` of the
    rays) and resizes it bilinearly (:func:`upsample_depth`), and the accumulation, to the camera's size.
    """
    import cv2

    _check_scale(scale)
    small = cam if scale == 1.0 else cam.scaled(scale)
    rendered = render_camera(run, small, chunk=chunk, depth_only=not (rgb and small is cam))
    z = consistent_depth(rendered, small, min_accumulation=min_accumulation)
    if run.cfg.contract:  # with far = 1000 the sky is density at the contracted shell: no surface
        z[outside_region(z, small, run.frame)] = np.nan
    acc = rendered["accumulation"].astype(np.float32)
    if small is not cam:
        z = upsample_depth(z, (cam.height, cam.width))
        acc = cv2.resize(acc, (cam.width, cam.height), interpolation=cv2.INTER_LINEAR)
    colour = None
    if rgb:
        colour = rendered["rgb"] if small is cam else render_camera(run, cam, chunk=chunk)["rgb"]
    return z, acc, colour


def render_depth_maps(run_dir: Path, cameras: list[Camera], *, device: str = "cpu", chunk: int | None = None,
                      min_accumulation: float = 0.5, scale: float = 1.0,
                      progress=None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """:func:`camera_depth` of each camera: lists of (H, W) float32 z-depth and accumulation.
    ``progress``, when given, is called as ``progress(done_cameras, total_cameras)``."""
    run = load_run(run_dir, device=device)
    depths, accs = [], []
    for i, cam in enumerate(cameras):
        z, acc, _ = camera_depth(run, cam, chunk=chunk, min_accumulation=min_accumulation, scale=scale)
        depths.append(z)
        accs.append(acc)
        if progress is not None:
            progress(i + 1, len(cameras))
    return depths, accs


def render(run_dir: str | Path, cameras_json: str | Path, out_dir: str | Path, *, depth: bool = False,
           rgb: bool = True, depth_scale: float = 1.0, min_accumulation: float = 0.5, device: str = "cpu",
           frames: list[str] | None = None, progress=None) -> list[Path]:
    """Render the frames of ``cameras_json`` (a transforms.json; images need not exist) into ``out_dir``.

    Writes ``<stem>.png`` (RGB, unless ``rgb`` is False) and with ``depth`` ``<stem>.npy``
    (:func:`camera_depth`: float32 z-depth in scene units, NaN where there is no surface) and
    ``field_depth.json`` (the run, scale and threshold): ``extract --depth OUT_DIR`` then measures
    that depth as a field's, as ``extract --run`` does, without rendering again. ``frames``: only
    the frames of these names. Returns the written paths; the folder appears whole or not at all.
    """
    import json

    from damagemap.atomic import staged_dir
    from damagemap.field import FIELD_DEPTH_MANIFEST
    from damagemap.scene import load_scene, write_image

    if not (rgb or depth):
        raise InputError("nothing to render: give rgb and/or depth")
    _check_scale(depth_scale)  # before any output folder is made
    run = load_run(run_dir, device=device)
    scene = load_scene(cameras_json, require_images=False)
    todo = scene.frames if frames is None else [f for f in scene.frames if f.name in set(frames)]
    out_dir = Path(out_dir)
    written = []
    with staged_dir(out_dir) as stage:
        for i, frame in enumerate(todo):
            if depth:
                z, _acc, colour = camera_depth(run, frame.camera, min_accumulation=min_accumulation,
                                               scale=depth_scale, rgb=rgb)
                np.save(stage / f"{frame.name}.npy", z)
                written.append(out_dir / f"{frame.name}.npy")
            else:
                colour = render_camera(run, frame.camera)["rgb"]
            if rgb:
                write_image(stage / f"{frame.name}.png", np.round(colour * 255.0).astype(np.uint8))
                written.append(out_dir / f"{frame.name}.png")
            if progress is not None:
                progress(i + 1, len(todo))
        if depth:
            (stage / FIELD_DEPTH_MANIFEST).write_text(json.dumps(
                {"run": str(Path(run_dir).resolve()), "depth_scale": depth_scale,
                 "min_accumulation": min_accumulation, "frames": [f.name for f in todo]}, indent=1))
            written.append(out_dir / FIELD_DEPTH_MANIFEST)
    return written
