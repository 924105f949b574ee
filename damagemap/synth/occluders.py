"""Passers-by for a toy scene: a box in front of the structure in some training views, and the
validity masks that hide it (:mod:`damagemap.valid`).

``add_occluders(scene, share=, seed=)`` edits a scene folder written by
:func:`damagemap.synth.make_scene`. In ``share`` of its training views, drawn from ``seed``, it puts
one axis-aligned box between the camera and the surface it looks at: 35-60 % of the way (75-90 %
for one that stands, below), off the optical axis by up to a fifth of the view, about a sixth of
the view wide and half of it high.
It is grey with thin dark vertical stripes, 3 px wide at 20 px spacing, the look of a crack to a
segmenter. The box is different in every view, as a person walking past would be, or, with
``persist`` = k, stands for k consecutive views (someone who stood still), so that the views see it
as consistently as the structure.

Each occluded pixel (its centre ray meets the box before any surface) gets, in that view only:

- ``images/``: the box's shaded colour. The ray is cast through the pixel centre only, so the
  edges are hard and the valid pixels are exactly the unchanged ones;
- ``depth/``: the box's z-depth, as a depth sensor would see it;
- ``masks/``: 0, the crack coverage that is visible there;
- ``valid/<name>.png``: 0. With ``with_masks`` the frame also names it as ``mask_path``.

``occluders.json`` records the views, the boxes (world coordinates, metres) and the share. gt.json
is unchanged: the occluders are no part of the structure. Deterministic per ``seed``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from damagemap.errors import InputError

STRIPE_PX, PERIOD_PX = 3.0, 20.0  # dark stripes as wide as a thin crack, at this spacing (pixels)
BASE_RGB = np.array([0.55, 0.55, 0.58])
STRIPE_RGB = np.array([0.08, 0.08, 0.09])


def _place(camera, depth: np.ndarray, rng: np.random.Generator,
           way: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """A box (lo, hi) in front of what ``camera`` sees at its image centre, ``way`` (a range of
    fractions) of the way there (see the module docstring)."""
    h, w = depth.shape
    centre = depth[h // 4: 3 * h // 4, w // 4: 3 * w // 4]
    z = float(np.nanmedian(centre)) if np.isfinite(centre).any() else 1.0
    zo = z * rng.uniform(*way)
    u = w / 2 + rng.uniform(-0.2, 0.2) * w
    v = h / 2 + rng.uniform(-0.1, 0.1) * h
    origin, direction = camera.rays(np.array([[u, v]]))
    c = origin[0] + direction[0] * zo  # z-depth zo along the optical axis
    half = np.array([w / 12 * zo / camera.fx, w / 12 * zo / camera.fx, h / 4 * zo / camera.fy])
    return c - half, c + half


def _shade(points: np.ndarray, normals: np.ndarray, lo: np.ndarray, px_m: float, sun: np.ndarray) -> np.ndarray:
    """Grey with dark vertical stripes (world x + y along the faces), lit like the structure."""
    along = (points[:, 0] - lo[0]) + (points[:, 1] - lo[1])
    stripe = np.mod(along / px_m, PERIOD_PX) < STRIPE_PX
    albedo = np.where(stripe[:, None], STRIPE_RGB, BASE_RGB)
    light = 0.5 + 0.5 * np.clip(normals @ sun, 0.0, None)
    return albedo * light[:, None]


def _groups(n: int, share: float, persist: int, rng: np.random.Generator) -> list[list[int]]:
    """Runs of ``persist`` consecutive views (indices < n), about ``share`` of the views in all."""
    runs = max(0, int(round(share * n / persist)))
    starts = np.arange(0, n - persist + 1, persist)
    picked = sorted(rng.choice(starts, size=min(runs, len(starts)), replace=False).tolist()) if runs else []
    return [list(range(s, s + persist)) for s in picked]


def add_occluders(scene: str | Path, *, share: float = 0.3, seed: int = 0, with_masks: bool = True,
                  persist: int = 1) -> list[str]:
    """Put a passer-by into ``share`` of the training views of the toy scene ``scene`` (see the
    module docstring); returns the names of the views it is in. ``persist`` > 1 keeps each box
    standing for that many consecutive views (placed from the first): someone who stood still
    while the photos were taken, seen from several sides like the structure."""
    from damagemap.atomic import write_json
    from damagemap.scene import load_scene, read_depth, read_image, read_probability_png, write_image, \
        write_probability_png
    from damagemap.synth.geometry import FACE_NORMALS, Box, intersect_box
    from damagemap.synth.make import load_world

    scene = Path(scene)
    if not 0.0 <= share <= 1.0:
        raise InputError(f"--occluders must be a share of the views in [0, 1], got {share}")
    if persist < 1:
        raise InputError(f"a passer-by must stand for at least 1 view, got {persist}")
    if (scene / "occluders.json").exists():
        raise InputError("the scene already has occluders", scene / "occluders.json")
    world = load_world(scene)
    sc = load_scene(scene)
    rng = np.random.default_rng(seed + 104_729)
    data = json.loads((scene / "transforms.json").read_text(encoding="utf-8"))
    record = []
    views = [(k, k == group[0]) for group in _groups(len(sc.frames), share, persist, rng) for k in group]
    for k, first in views:
        frame = sc.frames[k]
        cam = frame.camera
        depth_path = sc.depth_path(frame)
        if depth_path is None or depth_path.suffix != ".npy":
            raise InputError("occluders need the toy scene's depth/<name>.npy", scene / "depth")
        depth = read_depth(depth_path, (cam.height, cam.width))
        if first:  # one that stands is near the structure, where the next views see it too
            lo, hi = _place(cam, depth, rng, (0.35, 0.6) if persist == 1 else (0.75, 0.9))
        origins, dirs = cam.rays(cam.pixel_centers().reshape(-1, 2))  # dirs: unit z-depth component
        t, face = intersect_box(Box(tuple(lo), tuple(hi)), origins, dirs)
        front = (t < np.nan_to_num(depth.ravel(), nan=np.inf)).reshape(depth.shape)
        if not front.any():
            continue
        hit = front.ravel()
        points = origins[hit] + dirs[hit] * t[hit, None]
        rgb = read_image(frame.image_path).astype(np.float64) / 255.0
        rgb[front] = _shade(points, FACE_NORMALS[face[hit]], lo, float(np.median(t[hit])) / cam.fx, world.sun)
        write_image(frame.image_path, np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8))
        depth[front] = t.reshape(depth.shape)[front]
        np.save(depth_path, depth.astype(np.float32))
        prob = read_probability_png(sc.mask_path(frame))
        prob[front] = 0.0
        write_probability_png(sc.mask_path(frame), prob)
        write_image(scene / "valid" / f"{frame.name}.png", np.where(front, 0, 255).astype(np.uint8))
        if with_masks:
            entry = next(e for e in data["frames"] if Path(e["file_path"]).stem == frame.name)
            entry["mask_path"] = f"valid/{frame.name}.png"
        record.append({"view": frame.name, "lo": lo.tolist(), "hi": hi.tolist(), "pixels": int(front.sum())})
    write_json(scene / "transforms.json", data)
    write_json(scene / "occluders.json", {"share": share, "seed": seed, "persist": persist, "with_masks": with_masks,
                                          "boxes": record})
    return [r["view"] for r in record]
