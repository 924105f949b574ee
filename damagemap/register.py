"""Two inspections' clouds brought into one frame: the rigid transform from the *after* frame to the *before*.

``compare --register`` needs it when the two captures were posed apart (two SfM runs each with its
own gauge, or geo-references a few centimetres apart). Input: two ``cloud.ply`` files (``extract``'s
output: ``x y z``, ``red green blue``, ``scalar_crack_prob``), both **metric** (a rigid transform
keeps millimetres; two scale-free reconstructions differ in scale too, which this does not solve).
Output: :class:`Registration`, ``transform`` (4, 4) float64 mapping after-frame points into the
before frame (``p_before = R @ p_after + t``), with its quality.

Steps (open3d), about the before cloud's first point so geo-referenced coordinates keep their
precision:

1. both clouds voxel-downsampled, at ``voxel_m`` (default 4 mm: the toy scenes' 2 mm GSD twice)
   and at five times it, crack points (``crack_prob`` >= 0.5) left out: they are what changed;
2. starts: the identity (frames already shared or close) and, with ``coarse``, ``tries``
   FPFH + RANSAC global registrations of the coarse clouds' points *off a plane* (edges, corners,
   the structure's foot): a ground or a wall face matches itself under any slide or turn within
   it and, being most of the points, outvotes the rest. Each run is seeded and draws from one
   NumPy random stream (:mod:`damagemap.register_ransac`), so the starts repeat exactly, loaded
   CPU or not (the final transform to ~1e-15: Open3D's ICP sums on threads); Open3D's parallel
   RANSAC, used before, returned other poses on a loaded CPU;
3. the identity and each RANSAC start that is not near an earlier one (:func:`_worth_refining`)
   refined by point-to-plane ICP on the coarse clouds and scored there, then
   the best pose's symmetric twins likewise (:func:`_turns`: a square pier fits itself turned);
   the best ``FINE_CANDIDATES`` refined again on the fine clouds and scored there. (Open3D's
   coloured ICP was tried first: from the true pose it drifted 14 mm on the toy pier, where
   point-to-plane moved 0.04 mm);
4. along the motion the shapes pin least (the weakest eigenvector of ICP's normal matrix: a wall
   face and the ground pin nothing along the wall) the grey-level correlation is searched
   (:func:`_slide`): the texture pins what the shape leaves free;
5. ``score`` = ``fitness`` (share of after points with a before point within 1.5 voxels) times the
   correlation of the two clouds' grey levels over those pairs; the best fine score wins. A box's
   symmetric poses fit its shape equally well; only the right one also matches the texture. A
   ``score`` under ``GOOD_SCORE`` first gets ``RETRY_TRIES`` more RANSAC starts, seeded on
   (steps 2-5 again for the new ones), and is reported as doubtful if it stays there.

``benchmarks/bench_register.py`` measures it on the toy scenes (docs/benchmarks/compare.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from damagemap.errors import InputError
from damagemap.rigid import rotation_angle_deg

VOXEL_M = 0.004
COARSE_VOXELS = 5.0  # the global step and the first refinement work at this many voxels
EDGE_VARIATION = 0.02  # smallest covariance eigenvalue over their sum: 0 on a plane, 1/3 isotropic
MIN_POINTS = 100  # after downsampling, each side
MAX_POINTS = 200_000  # each side, fine level: a random share beyond (a ground 8 m wide is 4 M at 4 mm)
COARSE_MAX_POINTS = 50_000  # each side, coarse level (each start is refined there)
TRIES = 10  # RANSAC runs (cheap: edges only); each distinct pose they find is refined on the coarse clouds
FINE_CANDIDATES = 2  # the best this many by their coarse score are refined on the fine clouds
SLIDE_VOXELS = 15  # the weakest motion is searched this far either way (_slide)
SLIDE_POINTS = 50_000  # after points (an even share) whose grey levels the search correlates
#: RANSAC starts within (degrees, coarse voxels at the after cloud's centroid) of an earlier kept
#: one are not refined, nor those within NEAR_OTHER of a refined pose (the identity's among them).
#: One 10 deg / 10 voxel rule for all had merged every start on wall 0 moved 5 deg / 100 mm (0.1 deg
#: from the truth) into the identity, which ICP slid to the wrong place: only the retry round found
#: it (docs/benchmarks/compare.md, session 26)
NEAR_FRESH, NEAR_OTHER = (10.0, 10.0), (3.0, 3.0)
#: below this the result is reported as doubtful. Right registrations of the toy piers and walls
#: score 0.74-0.89 (moved copies and two SfM runs); a wall slid 0.53 m along itself, where RANSAC
#: on a loaded CPU found no better start, scored 0.32 (docs/benchmarks/compare.md, session 23)
GOOD_SCORE = 0.5
RETRY_TRIES = 20  # when the best score is doubtful, this many more RANSAC runs (seeded on from TRIES)


@dataclass
class Registration:
    """The after->before rigid transform and how well it fits."""

    transform: np.ndarray  # (4, 4) float64, after frame -> before frame
    fitness: float  # share of after points with a before point within 1.5 voxels
    rmse_m: float  # RMS distance of those pairs
    colour_corr: float  # grey-level correlation of those pairs
    voxel_m: float
    slide_m: float = 0.0  # how far the texture moved it along a motion the shapes leave free (_slide)
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the before cloud's centroid
    candidates: list[dict] = field(default_factory=list)  # every start's coarse score; the fine ones' figures

    @property
    def score(self) -> float:
        return self.fitness * max(self.colour_corr, 0.0)

    @property
    def rotation_deg(self) -> float:
        return rotation_angle_deg(self.transform[:3, :3])

    @property
    def centre_shift_m(self) -> float:
        """How far it moves the structure (its translation alone depends on the frame's origin: ECEF)."""
        return float(np.linalg.norm(apply(self.transform, self.centre)[0] - self.centre))

    def to_dict(self) -> dict:
        return {"transform": self.transform.tolist(), "fitness": self.fitness, "rmse_m": self.rmse_m,
                "colour_corr": self.colour_corr, "score": self.score, "voxel_m": self.voxel_m,
                "slide_m": self.slide_m, "rotation_deg": self.rotation_deg, "centre": self.centre.tolist(),
                "centre_shift_m": self.centre_shift_m, "candidates": self.candidates}


def apply(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points mapped by a (4, 4) transform."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    return pts @ transform[:3, :3].T + transform[:3, 3]


def _cloud(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Points (float64) and colours (0..1) of a cloud.ply, crack points left out."""
    from damagemap.export.ply import read_ply

    data = read_ply(path)
    if data["colors"] is None:
        raise InputError("cloud has no red/green/blue (registration matches texture)", path)
    keep = np.ones(len(data["points"]), bool)
    prob = data["scalars"].get("crack_prob")
    if prob is not None:
        keep &= ~(np.asarray(prob) >= 0.5)
    pts = data["points"][keep]
    if len(pts) < MIN_POINTS:
        raise InputError(f"cloud has {len(pts)} non-crack points, too few to register", path)
    return pts, data["colors"][keep].astype(np.float64) / 255.0


def _o3d_cloud(pts: np.ndarray, rgb: np.ndarray, voxel: float, cap: int = MAX_POINTS):
    """Voxel-downsampled: an open3d cloud of at most ``cap`` points (a seeded random share) with
    normals, and a KD tree of every downsampled point with their grey levels (N,), for the figures."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(rgb)
    pc = pc.voxel_down_sample(voxel)
    full = (cKDTree(np.asarray(pc.points).copy()), np.asarray(pc.colors).mean(axis=1))
    if len(pc.points) > cap:
        pc = pc.select_by_index(np.sort(np.random.default_rng(0).choice(len(pc.points), cap, replace=False)).tolist())
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    return pc, full


def _figures(src, dst: tuple, transform: np.ndarray, dist: float) -> tuple[float, float, float]:
    """fitness, rmse and grey-level correlation of cloud ``src`` moved by ``transform`` against every
    downsampled before point ``dst`` (KD tree, grey)."""
    d, j = dst[0].query(apply(transform, np.asarray(src.points)), distance_upper_bound=dist)
    ok = np.isfinite(d)
    if ok.sum() < 3:
        return 0.0, float("nan"), 0.0
    gs, gd = np.asarray(src.colors)[ok].mean(axis=1), dst[1][j[ok]]
    corr = float(np.corrcoef(gs, gd)[0, 1]) if gs.std() > 0 and gd.std() > 0 else 0.0
    return float(ok.mean()), float(np.sqrt(np.mean(d[ok] ** 2))), corr


def _edges(pc, voxel: float):
    """Indices of the points off a plane: surface variation over ``EDGE_VARIATION``."""
    import open3d as o3d

    pc.estimate_covariances(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=50))
    ev = np.linalg.eigvalsh(np.asarray(pc.covariances))
    return np.nonzero(ev[:, 0] / np.maximum(ev.sum(axis=1), 1e-30) > EDGE_VARIATION)[0]


def _off_plane(pc, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """The points off a plane (:func:`_edges`) of ``pc`` (m, 3) and their FPFH features (m, 33),
    computed once per cloud for every round of :func:`_coarse` and for :func:`_turns`."""
    import open3d as o3d

    param = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    fpfh, idx = o3d.pipelines.registration.compute_fpfh_feature(pc, param), _edges(pc, voxel)
    return np.asarray(pc.points)[idx], np.asarray(fpfh.data)[:, idx].T


def _coarse(src: tuple, dst: tuple, voxel: float, tries: int, first_seed: int = 0) -> list[np.ndarray]:
    """``tries`` FPFH + RANSAC global registrations (seeded ``first_seed``, ``first_seed + 1``, ...)
    of the points off a plane, ``src`` and ``dst`` as :func:`_off_plane` returns them.

    A ground or a wall face matches itself under any slide or turn within it and outweighs the rest;
    its edges, corners and the structure's foot do not.
    """
    from damagemap.register_ransac import ransac

    (ps, fs), (pd, fd) = src, dst
    if min(len(ps), len(pd)) < 3:
        return []
    return [ransac(ps, pd, fs, fd, dist=1.5 * voxel, seed=k) for k in range(first_seed, first_seed + tries)]


def _turns(pts: np.ndarray) -> list[np.ndarray]:
    """Quarter, half and three-quarter turns about the principal axes of ``pts`` (a cloud's points
    off a plane), through their centroid: a square pier's, a box's or a cylinder's symmetries, which
    RANSAC and ICP cannot tell from the truth by shape. Only the half of those points nearest their
    median count: the noisy border of a wide ground is "off a plane" too, and far out."""
    from scipy.spatial.transform import Rotation

    if len(pts) < 6:
        return []
    far = np.linalg.norm(pts - np.median(pts, axis=0), axis=1)
    pts = pts[far <= np.median(far)]
    centre = pts.mean(axis=0)
    _, axes = np.linalg.eigh(np.cov((pts - centre).T))
    out = []
    for axis in axes.T:
        for deg in (90.0, 180.0, 270.0):
            t = np.eye(4)
            t[:3, :3] = Rotation.from_rotvec(np.radians(deg) * axis).as_matrix()
            t[:3, 3] = centre - t[:3, :3] @ centre
            out.append(t)
    return out


def _refine(src, dst, init: np.ndarray, dists: tuple[float, ...]) -> np.ndarray:
    """Point-to-plane ICP from ``init`` at each correspondence distance of ``dists`` in turn."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    t = init
    for dist in dists:
        result = reg.registration_icp(src, dst, dist, t, reg.TransformationEstimationPointToPlane(),
                                      reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7,
                                                                 max_iteration=40))
        if result.fitness == 0:  # no pairs within dist: this candidate is far off
            break
        t = np.asarray(result.transformation, np.float64)
    return t


def _weakest(src, dst_tree, transform: np.ndarray, dist: float) -> tuple[np.ndarray, float, np.ndarray, float]:
    """The motion point-to-plane ICP pins least, about the paired points' centroid: (6,) twist
    (rotation per unit length, translation; unit norm), its eigenvalue over the largest, the centroid
    and the length scale that makes rotation and translation comparable."""
    p = apply(transform, np.asarray(src.points))
    n = np.asarray(src.normals) @ transform[:3, :3].T
    d, _ = dst_tree.query(p, distance_upper_bound=dist)
    p, n = p[np.isfinite(d)], n[np.isfinite(d)]
    if len(p) < 6:
        return np.zeros(6), 1.0, np.zeros(3), 1.0
    centre = p.mean(axis=0)
    scale = float(np.sqrt(((p - centre) ** 2).sum(axis=1).mean())) or 1.0
    jac = np.hstack([np.cross(p - centre, n) / scale, n])
    w, v = np.linalg.eigh(jac.T @ jac)
    return v[:, 0], float(w[0] / w[-1]) if w[-1] > 0 else 1.0, centre, scale


def _moved_along(twist: np.ndarray, s: float, centre: np.ndarray, scale: float) -> np.ndarray:
    """The (4, 4) motion ``s`` metres along ``twist`` (as :func:`_weakest` returns it)."""
    from scipy.spatial.transform import Rotation

    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(s * twist[:3] / scale).as_matrix()
    m[:3, 3] = s * twist[3:] + centre - m[:3, :3] @ centre
    return m


def _slide(src, dst: tuple, transform: np.ndarray, voxel: float) -> tuple[np.ndarray, float, float]:
    """The texture pins what the shapes leave free: along the motion ICP pins least (a wall on the
    ground slides along itself: its eigenvalue is ~1e-4 of the largest; a box turns about its axis,
    ~1e-2), the grey-level correlation is searched ``SLIDE_VOXELS`` either way a voxel at a time,
    then a quarter voxel about the best; 0 is on both grids, so a pose the texture already fits best
    stays put. Returns the transform, the slide (metres) and the eigenvalue ratio."""
    twist, ratio, centre, scale = _weakest(src, dst[0], transform, 1.5 * voxel)
    step = max(1, len(src.points) // SLIDE_POINTS)
    probe = src.select_by_index(list(range(0, len(src.points), step))) if step > 1 else src

    def corr(s: float) -> float:
        return _figures(probe, dst, _moved_along(twist, s, centre, scale) @ transform, 1.5 * voxel)[2]

    steps = np.arange(-SLIDE_VOXELS, SLIDE_VOXELS + 1) * voxel
    best = float(steps[int(np.argmax([corr(s) for s in steps]))])
    fine = best + np.arange(-4, 5) * voxel / 4
    best = float(fine[int(np.argmax([corr(s) for s in fine]))])
    return _moved_along(twist, best, centre, scale) @ transform, best, ratio


def _near(t: np.ndarray, u: np.ndarray, deg: float, metres: float, centre: np.ndarray) -> bool:
    """Two poses within ``deg`` degrees of each other that move ``centre`` (the after cloud's
    centroid) to within ``metres``. (At the origin, a turn's lever arm counts: RANSAC's starts 1 deg
    apart on the toy pier were ~100 mm apart there.)"""
    moved = (t[:3, :3] - u[:3, :3]) @ centre + t[:3, 3] - u[:3, 3]
    return rotation_angle_deg(t[:3, :3] @ u[:3, :3].T) < deg and float(np.linalg.norm(moved)) < metres


def _worth_refining(fresh: list[tuple[str, np.ndarray]], others: list[np.ndarray], big: float,
                    centre: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The RANSAC starts ``fresh`` that ICP would not bring to a pose it reaches anyway: those not
    within ``NEAR_FRESH`` of an earlier kept one (RANSAC lands near one pose often, scattered by a
    degree or two) nor within ``NEAR_OTHER`` of ``others`` (poses already refined: the identity's
    among them); :func:`_near` about ``centre``."""
    out: list[tuple[str, np.ndarray]] = []
    for name, t in fresh:
        if not (any(_near(t, u, NEAR_OTHER[0], NEAR_OTHER[1] * big, centre) for u in others)
                or any(_near(t, u, NEAR_FRESH[0], NEAR_FRESH[1] * big, centre) for _, u in out)):
            out.append((name, t))
    return out


def _fine(rows: list[dict], src, dst, dst_all, voxel_m: float) -> dict:
    """Refine the best ``FINE_CANDIDATES`` rows by their coarse score (not yet refined) on the fine
    clouds, with the slide search; the best refined row by its score."""
    rows.sort(key=lambda r: -r["coarse_score"])
    for row in rows[:FINE_CANDIDATES]:
        if "score" in row:
            continue
        row["t"], slide, ratio = _slide(src, dst_all, _refine(src, dst, row["t"], (2.0 * voxel_m, voxel_m)), voxel_m)
        fit, rmse, corr = _figures(src, dst_all, row["t"], 1.5 * voxel_m)
        row.update(fitness=fit, rmse_m=rmse, colour_corr=corr, score=fit * max(corr, 0.0), slide_m=slide,
                   weakest_ratio=ratio)
    return max((r for r in rows if "score" in r), key=lambda r: r["score"])


def register_clouds(before: str | Path, after: str | Path, *, voxel_m: float = VOXEL_M, coarse: bool = True,
                    tries: int = TRIES) -> Registration:
    """The after->before transform of the module docstring for two ``cloud.ply`` files."""
    if not voxel_m > 0:
        raise ValueError(f"voxel_m must be > 0, got {voxel_m}")
    pb, cb = _cloud(Path(before))
    pa, ca = _cloud(Path(after))
    origin = pb[0].copy()
    pb, pa = pb - origin, pa - origin
    big = COARSE_VOXELS * voxel_m
    (dst_c, dst_c_all), (src_c, _) = (_o3d_cloud(p, c, big, COARSE_MAX_POINTS) for p, c in ((pb, cb), (pa, ca)))
    for name, pc in ((before, dst_c), (after, src_c)):
        if len(pc.points) < MIN_POINTS:
            raise InputError(f"{len(pc.points)} points at a {big * 1000:g} mm voxel, too few to register", name)
    rows: list[dict] = []

    def try_start(name: str, init: np.ndarray) -> None:
        t = _refine(src_c, dst_c, init, (4.0 * big, 2.0 * big, big))
        fit, _, corr = _figures(src_c, dst_c_all, t, 1.5 * big)
        rows.append({"start": name, "coarse_score": fit * max(corr, 0.0), "t": t})

    def round_of(starts: list[tuple[str, np.ndarray]], fresh: list[tuple[str, np.ndarray]]) -> None:
        """Refine ``starts`` and the RANSAC starts ``fresh`` worth it, then the best pose's twins."""
        for name, init in starts:
            try_start(name, init)
        for name, init in _worth_refining(fresh, [r["t"] for r in rows], big, centre):
            try_start(name, init)
        if coarse:
            lead = max(rows, key=lambda r: r["coarse_score"])
            for k, turn in enumerate(twins):
                try_start(f"{lead['start']}+turn{k}", turn @ lead["t"])

    (dst, dst_all), (src, _) = _o3d_cloud(pb, cb, voxel_m), _o3d_cloud(pa, ca, voxel_m)
    centre = np.asarray(src_c.points).mean(axis=0)
    sides = (_off_plane(src_c, big), _off_plane(dst_c, big)) if coarse else None
    twins = _turns(sides[1][0]) if coarse else []  # the before structure's own symmetries, for every round
    ransac = [(f"ransac{k}", t) for k, t in enumerate(_coarse(*sides, big, tries))] if coarse else []
    round_of([("identity", np.eye(4))], ransac)
    best = _fine(rows, src, dst, dst_all, voxel_m)
    if coarse and best["score"] < GOOD_SCORE:  # doubtful: more seeded starts before saying so
        more = _coarse(*sides, big, RETRY_TRIES, first_seed=tries)
        round_of([], [(f"ransac{tries + k}", t) for k, t in enumerate(more)])
        best = _fine(rows, src, dst, dst_all, voxel_m)
    t = best["t"]
    # back about the true origin: p_b - o = R (p_a - o) + t'  =>  p_b = R p_a + (t' + o - R o)
    full = t.copy()
    full[:3, 3] = t[:3, 3] + origin - t[:3, :3] @ origin
    return Registration(full, best["fitness"], best["rmse_m"], best["colour_corr"], voxel_m, best["slide_m"],
                        pb.mean(axis=0) + origin,
                        [{k: v for k, v in r.items() if k != "t"} for r in rows])
