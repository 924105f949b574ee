"""The one PLY writer/reader of damagemap (on plyfile), following DESIGN.md's cloud contract.

Vertex properties: ``x y z`` (float32, or float64 when any |coordinate| > 1e5 so that
geo-referenced clouds keep millimetres), optional ``nx ny nz`` (float32), optional
``red green blue`` (uchar), and scalars, each stored as ``scalar_<name>`` (float32 unless integer)
so CloudCompare's loader keeps them. Optional faces (``vertex_indices``) for meshes. Files are
binary little-endian and written atomically.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from damagemap.atomic import atomic_path
from damagemap.errors import InputError

SCALAR_PREFIX = "scalar_"
LARGE_COORDINATE = 1e5
# CloudCompare tests these substrings before "scal": a scalar whose name holds one is misread.
_RESERVED = ("red", "green", "blue", "nx", "ny", "nz")


def _check_scalar_name(name: str) -> None:
    if not re.fullmatch(r"[A-Za-z0-9_]+", name):
        raise ValueError(f"scalar name {name!r} must be letters, digits and underscores")
    if any(r in name for r in _RESERVED):
        raise ValueError(f"scalar name {name!r} contains one of {_RESERVED}, which CloudCompare misreads")


def write_ply(path: str | Path, points: np.ndarray, *, normals: np.ndarray | None = None,
              colors: np.ndarray | None = None, scalars: dict[str, np.ndarray] | None = None,
              faces: np.ndarray | None = None, comments: list[str] | None = None) -> Path:
    """Write a point cloud or mesh.

    Args:
        points: (N, 3) positions in scene units.
        normals: (N, 3) unit normals, optional.
        colors: (N, 3) uint8 RGB (or floats in [0, 1]), optional.
        scalars: name -> (N,) values; written as ``scalar_<name>`` (float32, or int32 if integer).
        faces: (F, 3) vertex indices of triangles, optional.
        comments: header comments (e.g. units).
    """
    from plyfile import PlyData, PlyElement

    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    n = len(points)
    big = n > 0 and float(np.nanmax(np.abs(points))) > LARGE_COORDINATE
    pos_type = "f8" if big else "f4"
    dtype = [("x", pos_type), ("y", pos_type), ("z", pos_type)]
    columns: list[np.ndarray] = [points[:, 0], points[:, 1], points[:, 2]]
    if normals is not None:
        normals = np.asarray(normals)
        if normals.shape != (n, 3):
            raise ValueError(f"normals must be ({n}, 3), got {normals.shape}")
        dtype += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
        columns += [normals[:, 0], normals[:, 1], normals[:, 2]]
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != (n, 3):
            raise ValueError(f"colors must be ({n}, 3), got {colors.shape}")
        if colors.dtype != np.uint8:
            colors = np.clip(np.round(colors * 255.0), 0, 255).astype(np.uint8)
        dtype += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        columns += [colors[:, 0], colors[:, 1], colors[:, 2]]
    for name, values in (scalars or {}).items():
        _check_scalar_name(name)
        values = np.asarray(values)
        if values.shape != (n,):
            raise ValueError(f"scalar {name!r} must have shape ({n},), got {values.shape}")
        kind = "i4" if np.issubdtype(values.dtype, np.integer) or values.dtype == bool else "f4"
        dtype.append((SCALAR_PREFIX + name, kind))
        columns.append(values)
    vertex = np.empty(n, dtype=dtype)
    for (name, _), col in zip(dtype, columns):
        vertex[name] = col
    elements = [PlyElement.describe(vertex, "vertex")]
    if faces is not None:
        faces = np.asarray(faces, dtype=np.int32)
        face = np.empty(len(faces), dtype=[("vertex_indices", "i4", (faces.shape[1],))])
        face["vertex_indices"] = faces
        elements.append(PlyElement.describe(face, "face"))
    ply = PlyData(elements, text=False, byte_order="<", comments=list(comments or []))
    with atomic_path(path) as tmp:
        ply.write(str(tmp))
    return Path(path)



def write_ply_chunks(path: str | Path, chunks, *, n: int, large: bool, normals: bool = True, colors: bool = True,
                     scalars: dict[str, str] | None = None, comments: list[str] | None = None) -> Path:
    """Write a point cloud of ``n`` points from ``chunks`` without holding it in memory.

    ``chunks`` yields dicts with ``points`` (k, 3) and, as declared, ``normals`` (k, 3), ``colors``
    (k, 3) uint8 and ``scalars`` {name: (k,)}; ``scalars`` here maps each name to ``"i4"`` or
    ``"f4"`` and ``large`` picks float64 positions (what :func:`write_ply` does when any
    |coordinate| > 1e5). The file is byte for byte what :func:`write_ply` writes for the
    concatenated arrays (a test holds them equal). Written atomically; a chunk count that does not
    add up to ``n`` raises ValueError.
    """
    from plyfile import PlyData, PlyElement

    pos_type = "f8" if large else "f4"
    dtype = [("x", pos_type), ("y", pos_type), ("z", pos_type)]
    if normals:
        dtype += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    if colors:
        dtype += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    for name, kind in (scalars or {}).items():
        _check_scalar_name(name)
        if kind not in ("i4", "f4"):
            raise ValueError(f"scalar {name!r}: kind must be 'i4' or 'f4', got {kind!r}")
        dtype.append((SCALAR_PREFIX + name, kind))
    header = PlyData([PlyElement.describe(np.empty(0, dtype=dtype), "vertex")], text=False, byte_order="<",
                     comments=list(comments or [])).header
    header = header.replace("element vertex 0\n", f"element vertex {int(n)}\n", 1)
    written = 0
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write((header + "\n").encode("ascii"))
        for chunk in chunks:
            pts = np.asarray(chunk["points"])
            k = len(pts)
            vertex = np.empty(k, dtype=dtype)
            vertex["x"], vertex["y"], vertex["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
            if normals:
                nrm = np.asarray(chunk["normals"])
                vertex["nx"], vertex["ny"], vertex["nz"] = nrm[:, 0], nrm[:, 1], nrm[:, 2]
            if colors:
                col = np.asarray(chunk["colors"], dtype=np.uint8)
                vertex["red"], vertex["green"], vertex["blue"] = col[:, 0], col[:, 1], col[:, 2]
            for name in scalars or {}:
                vertex[SCALAR_PREFIX + name] = np.asarray(chunk["scalars"][name])
            vertex.astype(vertex.dtype.newbyteorder("<"), copy=False).tofile(fh)  # no copy of the rows when native
            written += k
        if written != n:
            raise ValueError(f"write_ply_chunks: chunks held {written} points, n = {n}")
    return Path(path)

def read_ply(path: str | Path) -> dict[str, np.ndarray | dict]:
    """Read a PLY written by :func:`write_ply` (or any PLY with vertices).

    Returns ``{"points": (N, 3) float64, "normals": (N, 3) | None, "colors": (N, 3) uint8 | None,
    "scalars": {name without prefix: (N,)}, "faces": (F, 3) | None, "comments": [...]}``.
    """
    from plyfile import PlyData, PlyParseError

    path = Path(path)
    if not path.exists():
        raise InputError("file not found", path)
    try:
        ply = PlyData.read(str(path))
    except (PlyParseError, ValueError, OSError, EOFError, IndexError) as err:
        raise InputError(f"not a readable PLY ({err.__class__.__name__}: {err})", path) from None
    if "vertex" not in ply:
        raise InputError("PLY has no vertex element", path)
    v = ply["vertex"].data
    names = v.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise InputError("PLY vertices have no x, y, z", path)
    out: dict = {"points": np.stack([v["x"], v["y"], v["z"]], axis=-1).astype(np.float64)}
    out["normals"] = np.stack([v["nx"], v["ny"], v["nz"]], axis=-1).astype(np.float32) if "nx" in names else None
    out["colors"] = np.stack([v["red"], v["green"], v["blue"]], axis=-1).astype(np.uint8) if "red" in names else None
    skip = {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha"}
    out["scalars"] = {n[len(SCALAR_PREFIX):] if n.startswith(SCALAR_PREFIX) else n: np.asarray(v[n])
                      for n in names if n not in skip}
    faces = None
    if "face" in ply and len(ply["face"].data):
        fdata = ply["face"].data
        key = "vertex_indices" if "vertex_indices" in fdata.dtype.names else fdata.dtype.names[0]
        faces = np.vstack([np.asarray(f, dtype=np.int64) for f in fdata[key]])
    out["faces"] = faces
    out["comments"] = list(ply.comments)
    return out


def load_polydata(path: str | Path):
    """A ``pyvista.PolyData`` with every scalar in ``point_data`` (``pv.read`` drops them)."""
    import pyvista as pv

    data = read_ply(path)
    pts = data["points"]
    if data["faces"] is not None:
        f = data["faces"]
        cells = np.hstack([np.full((len(f), 1), f.shape[1]), f]).ravel()
        mesh = pv.PolyData(pts, cells)
    else:
        mesh = pv.PolyData(pts)
    if data["normals"] is not None:
        mesh.point_data["Normals"] = data["normals"]
    if data["colors"] is not None:
        mesh.point_data["RGB"] = data["colors"]
    for name, values in data["scalars"].items():
        mesh.point_data[name] = values
    return mesh
