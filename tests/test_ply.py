"""PLY contract: every scalar survives plyfile, open3d and CloudCompare's command-line loader."""

import numpy as np
import pytest

from conftest import cloudcompare_fields

from damagemap.errors import InputError
from damagemap.export.ply import load_polydata, read_ply, write_ply


def _cloud(n=200, offset=0.0, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.random((n, 3)) + offset
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    col = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    sc = {"crack_prob": rng.random(n).astype(np.float32), "views": rng.integers(0, 9, n).astype(np.int32),
          "crack_id": np.where(rng.random(n) < 0.5, -1, 3).astype(np.int32)}
    return pts, nrm, col, sc


def test_round_trip_plyfile_and_pyvista(tmp_path):
    pts, nrm, col, sc = _cloud()
    write_ply(tmp_path / "c.ply", pts, normals=nrm, colors=col, scalars=sc, comments=["units m"])
    got = read_ply(tmp_path / "c.ply")
    assert np.allclose(got["points"], pts, atol=1e-6) and np.array_equal(got["colors"], col)
    assert np.allclose(got["normals"], nrm, atol=1e-6) and got["comments"] == ["units m"]
    for k, v in sc.items():
        assert np.allclose(got["scalars"][k], v)
    mesh = load_polydata(tmp_path / "c.ply")
    assert mesh.n_points == 200 and set(sc) <= set(mesh.point_data.keys())
    assert np.allclose(mesh.point_data["crack_prob"], sc["crack_prob"])


def test_open3d_reads_scalars(tmp_path):
    import open3d as o3d

    pts, nrm, col, sc = _cloud()
    write_ply(tmp_path / "c.ply", pts, normals=nrm, colors=col, scalars=sc)
    pc = o3d.t.io.read_point_cloud(str(tmp_path / "c.ply"))
    assert np.allclose(pc.point.positions.numpy(), pts, atol=1e-6)
    assert np.allclose(pc.point["scalar_crack_prob"].numpy().ravel(), sc["crack_prob"])


def test_large_coordinates_are_float64(tmp_path):
    pts, *_ = _cloud(offset=6.4e6)
    write_ply(tmp_path / "geo.ply", pts)
    got = read_ply(tmp_path / "geo.ply")
    assert np.abs(got["points"] - pts).max() < 1e-6  # float32 would lose ~0.5 m here


def test_mesh_faces_and_empty_cloud(tmp_path):
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    write_ply(tmp_path / "t.ply", pts, faces=np.array([[0, 1, 2]]), scalars={"crack_prob": np.zeros(3)})
    assert read_ply(tmp_path / "t.ply")["faces"].tolist() == [[0, 1, 2]]
    assert load_polydata(tmp_path / "t.ply").n_cells == 1
    write_ply(tmp_path / "e.ply", np.zeros((0, 3)), scalars={"crack_prob": np.zeros(0)})
    assert read_ply(tmp_path / "e.ply")["points"].shape == (0, 3)


def test_bad_names_and_files(tmp_path):
    with pytest.raises(ValueError, match="CloudCompare misreads"):
        write_ply(tmp_path / "x.ply", np.zeros((1, 3)), scalars={"reduced": np.zeros(1)})
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(InputError, match="bad.ply"):
        read_ply(tmp_path / "bad.ply")
    assert not list(tmp_path.glob(".x.ply*")), "a failed write must leave no temporary file"


def test_cloudcompare_keeps_every_scalar(tmp_path):
    pts, nrm, col, sc = _cloud()
    write_ply(tmp_path / "c.ply", pts, normals=nrm, colors=col, scalars=sc)
    header = cloudcompare_fields(tmp_path / "c.ply", tmp_path)
    if header is None:
        pytest.skip("CloudCompare is not installed (make sysdeps installs it)")
    assert {"crack_prob", "views", "crack_id"} <= set(header), header
    assert {"R", "G", "B", "Nx"} <= set(header)
