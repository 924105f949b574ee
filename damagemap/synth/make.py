"""``make_scene``: write a toy scene folder with exact ground truth (see the package docstring).

Output layout (rendered into a staging folder and moved in only when everything succeeded; frame
files of an earlier, larger scene in the same folder are removed):
``transforms.json`` (PINHOLE, shared intrinsics, OpenGL camera-to-world, ``units="m"``,
``scale_source="given"``), ``images/0000.png`` (RGB 8-bit), ``masks/0000.png`` (8-bit crack
coverage), ``depth/0000.npy`` (float32 z-depth in metres, NaN = sky), ``test/`` (the same layout
for held-out views) and ``gt.json`` (cracks and markers in metres, see :func:`ground_truth`).
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np

from damagemap.atomic import atomic_path, staged_dir, write_json
from damagemap.cameras import Camera
from damagemap.errors import InputError
from damagemap.scene import write_image, write_probability_png, write_transforms
from damagemap.synth.render import World, render_view
from damagemap.synth.scenes import GROUND_HALF_M, SceneSpec, build, cameras_for

KINDS = ("wall", "pier")


def _check(kind: str, views: int, size: tuple[int, int], test_views: int, gsd_m: float,
           crack_width_mm: tuple[float, float], supersample: int, out: Path, stage: float = 1.0) -> None:
    if kind not in KINDS:
        raise InputError(f"unknown scene kind {kind!r} (expected one of {', '.join(KINDS)})", out)
    if views < 1 or test_views < 0:
        raise InputError(f"views must be >= 1 and test_views >= 0, got {views} and {test_views}", out)
    if len(size) != 2 or min(size) < 8:
        raise InputError(f"size must be (width, height) of at least 8 px, got {size}", out)
    if not (0.0 < gsd_m < 0.1):
        raise InputError(f"gsd_m must be in (0, 0.1) metres, got {gsd_m}", out)
    lo, hi = crack_width_mm
    if not (0.0 < lo <= hi < 100.0):
        raise InputError(f"crack_width_mm must be 0 < min <= max < 100, got {crack_width_mm}", out)
    if supersample < 1:
        raise InputError(f"supersample must be >= 1, got {supersample}", out)
    if not (0.0 < stage <= 1.0):
        raise InputError(f"stage must be in (0, 1] (a share of the cracks' growth), got {stage}", out)


def _remove_stale_frames(out: Path, written: set[Path]) -> None:
    """Delete frame files (``NNNN.png`` / ``NNNN.npy`` in images/, masks/, depth/, also under
    test/) left by an earlier, larger scene in ``out`` and not written this time, and the
    passers-by an earlier run added (``occluders.json``, ``valid/``)."""
    import re

    pattern = re.compile(r"\d{4}\.(png|npy)")
    for sub in ("images", "masks", "depth", "test/images", "test/masks", "test/depth"):
        for f in (out / sub).glob("*") if (out / sub).is_dir() else []:
            if pattern.fullmatch(f.name) and f.relative_to(out) not in written:
                f.unlink()
    if "test/transforms.json" not in {str(p) for p in written} and (out / "test" / "transforms.json").exists():
        (out / "test" / "transforms.json").unlink()
    if (out / "occluders.json").exists():  # passers-by of an earlier run (synth.occluders): the views are new
        (out / "occluders.json").unlink()
        shutil.rmtree(out / "valid", ignore_errors=True)


def write_views(folder: Path, world: World, cameras: list[Camera], *, supersample: int,
                progress: Callable[[int], None] | None = None) -> None:
    """Render ``cameras`` into ``folder`` (images/, masks/, depth/, transforms.json)."""
    names = [f"{i:04d}" for i in range(len(cameras))]
    for name, cam in zip(names, cameras):
        view = render_view(world, cam, supersample=supersample)
        write_image(folder / "images" / f"{name}.png", view.rgb)
        write_probability_png(folder / "masks" / f"{name}.png", view.mask)
        with atomic_path(folder / "depth" / f"{name}.npy") as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, view.depth.astype(np.float32))
        if progress is not None:
            progress(1)
    write_transforms(folder / "transforms.json", cameras, [f"images/{n}.png" for n in names], units="m",
                     scale_source="given")


def ground_truth(spec: SceneSpec, *, seed: int, gsd_m: float, size: tuple[int, int],
                 params: dict | None = None) -> dict:
    """The gt.json object. ``bounds`` is the structure's box; ``ground_bounds`` the ground square;
    ``params`` the make_scene arguments (to regenerate it)."""
    box = spec.world.box
    return {"units": "m", "kind": spec.kind, "seed": seed, "gsd_m": gsd_m, "size": list(size),
            "bounds": [list(box.lo), list(box.hi)],
            "ground_bounds": [[-GROUND_HALF_M, -GROUND_HALF_M, 0.0], [GROUND_HALF_M, GROUND_HALF_M, 0.0]],
            "cracks": [c.to_json() for c in spec.cracks], "markers": [m.to_json() for m in spec.markers],
            "params": params or {}}


def load_world(path: str | Path) -> World:
    """Rebuild the exact world of a scene from its ``gt.json`` (``path``: the file or its folder),
    e.g. to render true depth or masks for any other camera with :func:`render_view`."""
    import json

    from damagemap.synth.cracks import Crack, CrackField
    from damagemap.synth.geometry import Box
    from damagemap.synth.markers import Marker

    path = Path(path)
    path = path / "gt.json" if path.is_dir() else path
    try:
        gt = json.loads(path.read_text(encoding="utf-8"))
        if "world_from_local" in gt:  # moved by synth.frames.move_scene: bounds are no longer the box
            raise InputError("scene was moved to another frame (move_scene); load_world needs its local frame", path)
        lo, hi = gt["bounds"]
        cracks = [Crack(int(c["id"]), np.asarray(c["polyline"], dtype=np.float64),
                        np.asarray(c["widths_m"], dtype=np.float64), tuple(c["faces"]), c.get("orientation", "custom"))
                  for c in gt["cracks"]]
        markers = []
        for m in gt["markers"]:
            k = np.asarray(m["corners"], dtype=np.float64)
            size = float(m["size_m"])
            markers.append(Marker(int(m["id"]), size, k[0], (k[1] - k[0]) / size, (k[3] - k[0]) / size))
        half = float(gt["ground_bounds"][1][0]) if "ground_bounds" in gt else GROUND_HALF_M
        return World(box=Box(tuple(lo), tuple(hi)), ground_half_m=half, cracks=CrackField(cracks), markers=markers,
                     seed=int(gt["seed"]), feature_m=float(gt["gsd_m"]))
    except FileNotFoundError:
        raise InputError("gt.json not found", path) from None
    except (ValueError, KeyError, TypeError, IndexError) as err:
        raise InputError(f"not a damagemap gt.json ({err.__class__.__name__}: {err})", path) from None


def make_scene(out: str | Path, *, kind: Literal["wall", "pier"] = "pier", seed: int = 0, views: int = 35,
               size: tuple[int, int] = (480, 360), test_views: int = 5, gsd_m: float = 0.002, markers: bool = False,
               crack_width_mm: tuple[float, float] = (3.0, 9.0), n_cracks: int | None = None, supersample: int = 3,
               stage: float = 1.0, progress: Callable[[int], None] | None = None) -> Path:
    """Write a toy scene into ``out`` and return ``out``. ``progress(k)`` is called per rendered view.

    ``stage`` < 1 draws every crack as it was at that stage of its growth (the middle ``stage`` of
    its course, its widths times ``stage``): the "before" inspection of the ``stage = 1`` scene,
    with the same cameras, texture and crack ids (``damagemap compare``).

    Deterministic per ``seed``: the same arguments give byte-identical files.
    """
    out = Path(out)
    size = (int(size[0]), int(size[1]))
    _check(kind, views, size, test_views, gsd_m, crack_width_mm, supersample, out, stage)
    try:
        spec = build(kind, seed=seed, gsd_m=gsd_m, markers=markers, crack_width_mm=crack_width_mm, n_cracks=n_cracks,
                     stage=stage)
    except RuntimeError as err:  # too many cracks to place apart
        raise InputError(str(err), out) from None
    train = cameras_for(kind, views, size=size, gsd_m=gsd_m, seed=seed, test=False)
    test = cameras_for(kind, test_views, size=size, gsd_m=gsd_m, seed=seed, test=True)
    from threadpoolctl import threadpool_limits

    params = {"views": views, "test_views": test_views, "markers": markers, "crack_width_mm": list(crack_width_mm),
              "n_cracks": n_cracks, "supersample": supersample, **({"stage": stage} if stage != 1.0 else {})}
    # everything is rendered into a staging folder and moved in only when all of it succeeded
    with staged_dir(out) as staging, threadpool_limits(limits=1, user_api="blas"):  # BLAS threads only cost here
        write_views(staging, spec.world, train, supersample=supersample, progress=progress)
        if test:
            write_views(staging / "test", spec.world, test, supersample=supersample, progress=progress)
        write_json(staging / "gt.json", ground_truth(spec, seed=seed, gsd_m=gsd_m, size=size, params=params))
        written = {p.relative_to(staging) for p in staging.rglob("*") if p.is_file()}
    _remove_stale_frames(out, written)
    return out
