"""Spatial bins under a memory cap: the binned extract equals the in-memory one."""

from __future__ import annotations

import json

import numpy as np
import pytest

from damagemap.export.ply import read_ply, write_ply, write_ply_chunks


def test_binned_extract_is_the_in_memory_extract(tiny_pier, tmp_path):
    from damagemap.extract import ExtractParams, extract

    a = extract(tiny_pier, tmp_path / "a", params=ExtractParams(stride=2))
    b = extract(tiny_pier, tmp_path / "b", params=ExtractParams(stride=2, max_memory_mb=2.0))
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    bins = summary["spatial_bins"]
    assert bins["bins"] >= 4, bins  # the cap really split the cloud
    assert 0.8 < bins["estimated_points"] / a.n_points < 1.25  # the strided probe's estimate
    assert bins["neighbourhood_points"] < a.n_points  # measure saw only the cracks' surroundings
    assert b.n_points == a.n_points and b.n_crack_points == a.n_crack_points
    pa, pb = read_ply(tmp_path / "a" / "cloud.ply"), read_ply(tmp_path / "b" / "cloud.ply")
    oa, ob = np.lexsort(pa["points"].T[::-1]), np.lexsort(pb["points"].T[::-1])
    assert np.array_equal(pa["points"][oa], pb["points"][ob])  # same points, bitwise, up to order
    assert np.array_equal(pa["normals"][oa], pb["normals"][ob])
    assert np.array_equal(pa["colors"][oa], pb["colors"][ob])
    assert set(pa["scalars"]) == set(pb["scalars"]) >= {"crack_prob", "views", "crack_id", "support"}
    for key, values in pa["scalars"].items():  # same votes, same crack ids
        assert np.array_equal(values[oa], pb["scalars"][key][ob]), key
    ca = json.loads((tmp_path / "a" / "cracks.json").read_text())["cracks"]
    cb = json.loads((tmp_path / "b" / "cracks.json").read_text())["cracks"]
    assert ca == cb and len(ca) >= 5  # same cracks, every figure
    assert (tmp_path / "a" / "cracks.ply").read_bytes() == (tmp_path / "b" / "cracks.ply").read_bytes()
    assert not list(tmp_path.glob("damagemap-bins-*"))  # the disk-backed bins are removed


def test_plan_bins_partitions_space(tiny_wall):
    from damagemap.fusion import load_views, points_from_depth
    from damagemap.fusion.bins import plan_bins
    from damagemap.fusion.points import local_offset
    from damagemap.scene import load_scene

    views = load_views(load_scene(tiny_wall))
    cloud = points_from_depth(views, stride=2)
    plan = plan_bins(views, voxel_m=cloud.spacing_m, stride=2, max_points=len(cloud.points) / 6)
    assert 5 <= len(plan.boxes) <= 16
    assert 0.8 < plan.est_points / len(cloud.points) < 1.25
    keys = np.floor((cloud.points - local_offset(views)) / cloud.spacing_m)
    got = plan.assign(keys)
    for k, (lo, hi) in enumerate(plan.boxes):  # a key's bin is the one box holding it
        inside = np.all((keys >= lo) & (keys < hi), axis=1)
        assert np.array_equal(inside, got == k)
    los, his = np.stack([b[0] for b in plan.boxes]), np.stack([b[1] for b in plan.boxes])
    assert np.all(los.min(axis=0) == -np.inf) and np.all(his.max(axis=0) == np.inf)  # outer faces unbounded
    sizes = np.bincount(got, minlength=len(plan.boxes))
    assert sizes.max() < 2.0 * len(cloud.points) / 6  # bins near the requested size


def test_write_ply_chunks_is_write_ply_byte_for_byte(tmp_path):
    rng = np.random.default_rng(3)
    for large in (False, True):
        n = 257
        pts = rng.normal(size=(n, 3)) + (6.4e6 if large else 0.0)
        nrm = rng.normal(size=(n, 3)).astype(np.float32)
        col = rng.integers(0, 256, (n, 3)).astype(np.uint8)
        sc = {"crack_prob": rng.random(n).astype(np.float32), "crack_id": rng.integers(-1, 9, n).astype(np.int32)}
        write_ply(tmp_path / "a.ply", pts, normals=nrm, colors=col, scalars=sc, comments=["units: m"])
        cuts = [0, 0, 100, 101, n]
        chunks = ({"points": pts[i:j], "normals": nrm[i:j], "colors": col[i:j],
                   "scalars": {k: v[i:j] for k, v in sc.items()}} for i, j in zip(cuts[:-1], cuts[1:]))
        write_ply_chunks(tmp_path / "b.ply", chunks, n=n, large=large, scalars={"crack_prob": "f4", "crack_id": "i4"},
                         comments=["units: m"])
        assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()
    back = read_ply(tmp_path / "b.ply")
    assert np.array_equal(back["points"], pts) and np.array_equal(back["scalars"]["crack_id"], sc["crack_id"])
    with pytest.raises(ValueError, match="held 3 points"):
        write_ply_chunks(tmp_path / "c.ply", iter([{"points": pts[:3]}]), n=4, large=True, normals=False, colors=False)
    assert not (tmp_path / "c.ply").exists()  # atomic: nothing half-written
