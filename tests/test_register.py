"""``compare --register``: two clouds brought into one frame, against an exactly known transform.

The clouds are a textured box on a ground patch, sampled twice at random (two captures sample a
surface differently), at a 20 mm voxel so each registration takes seconds; the toy scenes' figures
at 4 mm are ``benchmarks/bench_register.py``'s.
"""

from __future__ import annotations

import importlib.util
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli
from scipy.spatial.transform import Rotation

from damagemap.errors import InputError
from damagemap.export.ply import write_ply
from damagemap.register import apply, register_clouds, rotation_angle_deg

_spec = importlib.util.spec_from_file_location(
    "bench_register", Path(__file__).resolve().parents[1] / "benchmarks" / "bench_register.py")
bench_register = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_register)
a_move = bench_register.a_move  # a turn of DEG degrees about a seeded axis, a shift of MM mm: one home

VOXEL = 0.02
BOX = np.array([[-0.3, -0.3, 0.0], [0.3, 0.3, 1.2]])


def grey(p: np.ndarray) -> np.ndarray:
    """A texture without the box's symmetries: smooth, varied, a function of position only."""
    return 0.5 + 0.2 * np.sin(7.0 * p[:, 0] + 3.0 * p[:, 2]) * np.cos(5.0 * p[:, 1] - 2.0 * p[:, 2]) \
        + 0.15 * np.sin(11.0 * p[:, 0] * p[:, 1] + 4.0 * p[:, 2] + 1.0)


def sample_scene(seed: int, spacing: float = 0.008) -> np.ndarray:
    """Random points on the box's four sides and top and on a 2 m x 2 m ground patch around it."""
    rng = np.random.default_rng(seed)
    (x0, y0, z0), (x1, y1, z1) = BOX

    def face(n, a, b):  # n points uniform on the rectangle spanned by ranges a and b
        return rng.uniform(a[0], a[1], n), rng.uniform(b[0], b[1], n)

    parts = []
    side = int(0.6 * 1.2 / spacing ** 2)
    for fixed, axis in ((x0, 0), (x1, 0), (y0, 1), (y1, 1)):
        u, z = face(side, (x0, x1), (z0, z1))
        p = np.zeros((side, 3))
        p[:, axis], p[:, 1 - axis], p[:, 2] = fixed, u, z
        parts.append(p)
    u, v = face(int(0.36 / spacing ** 2), (x0, x1), (y0, y1))
    parts.append(np.c_[u, v, np.full_like(u, z1)])
    n = int(4.0 / spacing ** 2)
    g = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), np.zeros(n)]
    parts.append(g[~((np.abs(g[:, 0]) < 0.3) & (np.abs(g[:, 1]) < 0.3))])
    return np.vstack(parts)


def sample_wall(seed: int, spacing: float = 0.008, shift: float = 0.0) -> np.ndarray:
    """Random points on a wall face (y = 0, 2 m long, 1.2 m high) and the ground before it, over
    x in [-1, 1] + ``shift``: nothing of its shape pins a slide along x."""
    rng = np.random.default_rng(seed)
    n = int(2.4 / spacing ** 2)
    face = np.c_[rng.uniform(-1, 1, n) + shift, np.zeros(n), rng.uniform(0, 1.2, n)]
    n = int(2.0 / spacing ** 2)
    ground = np.c_[rng.uniform(-1, 1, n) + shift, rng.uniform(-1, 0, n), np.zeros(n)]
    return np.vstack([face, ground])


def write_cloud(path, points: np.ndarray, colour_points: np.ndarray, *, colors: bool = True):
    g = np.clip(grey(colour_points), 0, 1)
    rgb = (np.repeat(g[:, None], 3, axis=1) * 255).astype(np.uint8) if colors else None
    write_ply(path, points, colors=rgb, scalars={"crack_prob": np.zeros(len(points), np.float32)})
    return path


def residual_mm(found: np.ndarray, applied: np.ndarray) -> tuple[float, float]:
    """Angle (deg) and largest displacement (mm) over the box that found x applied leaves."""
    e = found @ applied
    corners = np.array([[x, y, z] for x in BOX[:, 0] for y in BOX[:, 1] for z in BOX[:, 2]])
    return rotation_angle_deg(e[:3, :3]), 1000 * np.linalg.norm(apply(e, corners) - corners, axis=1).max()


@pytest.fixture(scope="module")
def clouds(tmp_path_factory):
    """(before.ply, after points, after's own colour points): two samplings of one scene."""
    d = tmp_path_factory.mktemp("register")
    pb, pa = sample_scene(0), sample_scene(1)
    return write_cloud(d / "before.ply", pb, pb), pa, d


@pytest.mark.parametrize("deg, mm", [(0, 0), (3, 40), (90, 500), (180, 1500)])
def test_a_known_move_is_undone(clouds, deg, mm):
    before, pa, d = clouds
    t = a_move(deg, mm, seed=int(deg))
    after = write_cloud(d / f"after_{deg}.ply", apply(t, pa), pa)
    reg = register_clouds(before, after, voxel_m=VOXEL)
    angle, off = residual_mm(reg.transform, t)
    print(f"move {deg} deg {mm} mm: residual {angle:.4f} deg, {off:.3f} mm; fitness {reg.fitness:.2f}, "
          f"corr {reg.colour_corr:.2f}")
    assert angle < 0.2 and off < 3.0  # at a 20 mm voxel, two random samplings
    assert reg.fitness > 0.6 and reg.colour_corr > 0.8 and reg.score > 0.5


def test_the_texture_picks_among_the_box_symmetric_poses(clouds):
    before, pa, d = clouds
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()  # the box fits itself turned a quarter
    after = write_cloud(d / "after_quarter.ply", apply(t, pa), pa)
    reg = register_clouds(before, after, voxel_m=VOXEL, coarse=False)  # the identity start: the shape fits
    angle, _ = residual_mm(reg.transform, t)
    print(f"identity start only: {angle:.1f} deg off, fitness {reg.fitness:.2f}, score {reg.score:.2f}")
    assert angle > 45 and reg.score < 0.3  # the texture's search along the turn reaches only so far
    reg = register_clouds(before, after, voxel_m=VOXEL)
    assert residual_mm(reg.transform, t)[0] < 0.2 and reg.score > 0.5


def test_the_texture_pins_the_slide_a_wall_leaves_free(tmp_path):
    pb = sample_wall(0)
    pa = sample_wall(1, shift=-0.06)  # the second capture framed 60 mm further left
    t = a_move(2, 0, seed=7)
    t[:3, 3] = [0.06, 0.0, 0.0]  # and posed 60 mm to the right: its overlap with the first is no clue
    before = write_cloud(tmp_path / "b.ply", pb, pb)
    after = write_cloud(tmp_path / "a.ply", apply(t, pa), pa)
    reg = register_clouds(before, after, voxel_m=VOXEL)
    e = reg.transform @ t
    off = 1000 * np.linalg.norm(apply(e, pa) - pa, axis=1).max()
    best = max((c for c in reg.candidates if "score" in c), key=lambda c: c["score"])
    print(f"wall: residual {rotation_angle_deg(e[:3, :3]):.3f} deg, {off:.2f} mm; slide {best['slide_m'] * 1000:.1f} mm, "
          f"weakest/strongest {best['weakest_ratio']:.1e}")
    assert best["weakest_ratio"] < 1e-3 and abs(best["slide_m"]) > 2 * VOXEL  # the shape alone left it off
    assert rotation_angle_deg(e[:3, :3]) < 0.2 and off < 5.0


def test_a_box_needs_no_slide(clouds):
    before, pa, d = clouds
    after = write_cloud(d / "after_still.ply", pa, pa)
    reg = register_clouds(before, after, voxel_m=VOXEL, coarse=False)
    assert reg.candidates[0]["weakest_ratio"] > 1e-3 and reg.candidates[0]["slide_m"] == 0.0


def test_geo_referenced_coordinates_keep_their_millimetres(tmp_path):
    ecef = np.array([4_198_944.0, 174_835.0, 4_781_387.0])  # metres: float32 would keep ~0.5 m
    pb, pa = sample_scene(0), sample_scene(1)
    t = a_move(20, 300, seed=3)
    before = write_cloud(tmp_path / "b.ply", pb + ecef, pb)
    after = write_cloud(tmp_path / "a.ply", apply(t, pa) + ecef, pa)
    # in ECEF the same move is: shift to the local frame, move, shift back
    to_local, back = np.eye(4), np.eye(4)
    to_local[:3, 3], back[:3, 3] = -ecef, ecef
    reg = register_clouds(before, after, voxel_m=VOXEL)
    angle, off = residual_mm(to_local @ reg.transform @ back, t)
    assert angle < 0.2 and off < 3.0
    shift = reg.to_dict()["centre_shift_m"]  # the structure's move, not the 20-degree turn about the origin
    assert 0.05 < shift < 1.0 and np.linalg.norm(reg.transform[:3, 3]) > 1e5


def test_bad_clouds_are_named(clouds, tmp_path):
    before, pa, _ = clouds
    grey_less = write_cloud(tmp_path / "nocolour.ply", pa, pa, colors=False)
    with pytest.raises(InputError, match="no red/green/blue") as err:
        register_clouds(before, grey_less)
    assert "nocolour.ply" in str(err.value)
    few = write_cloud(tmp_path / "few.ply", pa[:50], pa[:50])
    with pytest.raises(InputError, match="too few"):
        register_clouds(before, few)
    with pytest.raises(InputError, match="not found"):
        register_clouds(before, tmp_path / "missing.ply")
    with pytest.raises(ValueError, match="voxel_m"):
        register_clouds(before, before, voxel_m=0.0)


# ---- compare --register ----------------------------------------------------------------------
def extract_folder(path, points, colour_points, cracks, units="m"):
    path.mkdir(parents=True, exist_ok=True)
    write_cloud(path / "cloud.ply", points, colour_points)
    (path / "cracks.json").write_text(json.dumps({"units": units, "cracks": cracks}))
    return path


def crack_on_face(id_, z0, z1, width, t=np.eye(4)):
    """A vertical crack on the box's x = 0.3 face from z0 to z1 (metres), moved by ``t``."""
    poly = np.c_[np.full(40, 0.3), np.linspace(-0.1, 0.1, 40), np.linspace(z0, z1, 40)]
    return {"id": id_, "polyline": apply(t, poly).tolist(), "length_m": float(np.hypot(0.2, z1 - z0)),
            "mean_width_m": width, "max_width_m": 1.2 * width, "width_uncertainty_m": 5e-5, "gsd_m": 0.002,
            "normal": (t[:3, :3] @ [1.0, 0, 0]).tolist()}


def test_compare_register_matches_cracks_a_move_had_parted(tmp_path, capsys):
    pb, pa = sample_scene(0), sample_scene(1)
    t = a_move(60, 800, seed=5)
    before = extract_folder(tmp_path / "before", pb, pb, [crack_on_face(0, 0.4, 0.8, 0.001)])
    after = extract_folder(tmp_path / "after", apply(t, pa), pa,
                           [crack_on_face(4, 0.35, 0.85, 0.0013, t), crack_on_face(5, 0.1, 0.2, 0.001, t)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unregistered, nothing matches: compare warns of a frame mismatch
        code, out, _ = run_cli(["compare", str(before), str(after)], capsys)
    assert code == 0 and "2 new" in out and "1 not found again" in out
    code, out, err = run_cli(["compare", str(before), str(after), "--register", "--voxel-mm", "20",
                              "--out", str(tmp_path / "cmp")], capsys)
    assert code == 0, err
    assert float(re.search(r"registered: ([\d.]+) deg", out).group(1)) == pytest.approx(60, abs=0.1)
    assert "1 longer" in out and "1 wider" in out and "1 new" in out
    data = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    found = np.asarray(data["registration"]["transform"])
    assert residual_mm(found, t)[1] < 3.0
    rows = np.loadtxt(tmp_path / "cmp" / "after_to_before.txt")
    assert rows.shape == (4, 4) and np.allclose(rows, found, atol=1e-9)
    assert [c["status"] for c in data["changes"]] == ["longer, wider", "new"]


def test_compare_register_refuses_what_it_cannot_do(tmp_path, capsys):
    pb = sample_scene(0, spacing=0.03)
    before = extract_folder(tmp_path / "b", pb, pb, [], units="unknown")
    after = extract_folder(tmp_path / "a", pb, pb, [], units="unknown")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code, _, err = run_cli(["compare", str(before), str(after), "--register"], capsys)
    assert code == 2 and "needs metric files" in err
    metric = extract_folder(tmp_path / "m", pb, pb, [])
    (metric / "cloud.ply").unlink()
    code, _, err = run_cli(["compare", str(metric), str(metric), "--register"], capsys)
    assert code == 2 and "cloud.ply not found" in err
    code, _, err = run_cli(["compare", str(metric), str(metric), "--register", "--voxel-mm", "0"], capsys)
    assert code == 2 and "--voxel-mm" in err


def test_a_registration_of_unrelated_clouds_is_called_doubtful(tmp_path, monkeypatch):
    from damagemap.compare import compare_files

    pb = sample_scene(0)
    flat = np.c_[np.random.default_rng(2).uniform(-1, 1, (60000, 2)), np.zeros(60000)]
    before = extract_folder(tmp_path / "b", pb, pb, [])
    other = extract_folder(tmp_path / "o", flat, flat[:, [2, 1, 0]] * 40.0, [])  # another texture
    import damagemap.register as register

    calls = []
    real = register._coarse

    def counted(src, dst, voxel, tries, first_seed=0):
        calls.append((first_seed, tries))
        return real(src, dst, voxel, tries, first_seed)

    monkeypatch.setattr(register, "_coarse", counted)
    with pytest.warns(UserWarning, match="registration doubtful"):
        compare_files(before, other, register=True, voxel_m=VOXEL)
    # doubtful after the first round of RANSAC, so a second round was tried, seeded on from the first
    assert calls == [(0, register.TRIES), (register.TRIES, register.RETRY_TRIES)]


def test_the_global_starts_repeat_exactly(clouds):
    """The RANSAC starts draw from one seeded NumPy stream: the same call gives the same poses bit
    for bit (Open3D's threaded RANSAC, used before, did not on a loaded CPU)."""
    import damagemap.register as register

    _, pa, _ = clouds
    pb = sample_scene(0)
    t = a_move(90, 500, seed=90)
    big = register.COARSE_VOXELS * VOXEL
    grey_b, grey_a = (np.repeat(np.clip(grey(p), 0, 1)[:, None], 3, axis=1) for p in (pb, pa))
    dst, src = register._o3d_cloud(pb, grey_b, big)[0], register._o3d_cloud(apply(t, pa), grey_a, big)[0]
    sides = register._off_plane(src, big), register._off_plane(dst, big)
    first, again = register._coarse(*sides, big, 3), register._coarse(*sides, big, 3)
    assert len(first) == 3
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
        assert np.allclose(a[:3, :3] @ a[:3, :3].T, np.eye(3))


def test_a_ransac_start_near_but_not_at_the_identity_is_still_refined():
    """RANSAC's runs land near one pose, a degree or two apart: refined once. A start 5 deg / 100 mm
    from the identity's refined pose is a pose of its own, which ICP from the identity did not reach
    (wall 0 of bench_register: one 10 deg / 10 voxel rule had merged it into the identity)."""
    import damagemap.register as register

    big = register.COARSE_VOXELS * register.VOXEL_M  # 20 mm
    centre = np.array([0.0, 0.0, 0.6])  # the after cloud's centroid: a turn's lever arm counts from here
    identity, moved = np.eye(4), a_move(5, 100, seed=5)
    tilt = np.eye(4)
    tilt[:3, :3] = Rotation.from_euler("x", 2, degrees=True).as_matrix()
    tilt[:3, 3] = centre - tilt[:3, :3] @ centre  # 2 deg about the centre: the centre stays put
    fresh = [("ransac0", moved), ("ransac1", moved @ tilt), ("ransac2", a_move(1, 20, seed=1))]
    kept = register._worth_refining(fresh, [identity], big, centre)
    assert [name for name, _ in kept] == ["ransac0"]  # ransac1 is ransac0's scatter, ransac2 the identity's
    far = [("ransac3", a_move(30, 300, seed=3))]
    assert [name for name, _ in register._worth_refining(fresh + far, [], big, centre)] == ["ransac0", "ransac3"]
    # the same 2 deg turned about a point 5 m off: 175 mm at the centre, no longer one pose
    lever = tilt.copy()
    lever[:3, 3] = np.array([0.0, 5.0, 0.0]) - tilt[:3, :3] @ np.array([0.0, 5.0, 0.0])
    assert not register._near(lever, identity, 10.0, 0.1, centre)
