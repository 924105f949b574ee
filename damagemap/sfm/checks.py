"""SfM stage 3: self-checks of a mapped model that its reprojection error cannot see, and the rebuild they call for.

A model can reproject every point to 0.2 px and still be wrong. On a 28-view toy pier the global
mapper tied the cameras of one face to the rest through a single camera; with no 3D point seen
from both sides, the scale of that face about the shared camera is free, and GLOMAP's positioning
set it wrong (cameras 1-9 m off, docs/benchmarks/sfm.md, session 24), while every self-check
passed. Two checks see it:

- **Rigid pieces** (:func:`rigid_pieces`): images tied into one rigid body by the model's points.
  Three images that see 5 or more common points form a rigid triplet; two triplets that share two
  images share their scale, and so do two pieces that share two images. A model of several pieces
  has a free scale at each camera two pieces share (a hinge); images in no triplet ("loose") are
  held by pairs only.
- **Contradicted pairs** (:func:`sampson_px`): verified image pairs whose inlier matches the
  model's poses violate: the median Sampson distance over the pair's inliers, in pixels, is above
  the threshold the verification itself used (COLMAP's 4 px). On the true poses of the toy piers,
  1-3 pairs of 15-18 inliers in 80-165 are contradicted (false matches); wrongly tied pieces
  contradict pairs of up to 139 inliers that cross between them.

A model of one piece is trusted whatever its false matches. A model of several pieces (or with
loose images) is *hinged*: by default :func:`rebuild_from` keeps one piece (the largest with the
fewest strong contradictions inside it) and lets COLMAP's incremental mapper register the other
images onto it (PnP against its points, then triangulation), dropping those it cannot. Hinged
models with nothing against them were wrong in 2 of the 3 measured (docs/benchmarks/sfm.md,
session 25: a 20-view pier 21.6 deg off, a 24-view pier 3.4 deg off; another 24-view pier right
to 0.37 % of the scene), and nothing in the data told them apart.

What is reported (and, with rebuilding off, decides between "likely wrong" and "unchecked") is the
evidence that a hinge is wrong (:attr:`ModelCheck.doubted`):
- a contradicted pair crosses between two pieces (or reaches a loose image);
- any contradicted pair is *strong*: ``STRONG_INLIERS`` or more inliers (false matches have
  15-18, a wrong model's contradicted pairs 34-139);
- its final bundle adjustment diverged (:func:`damagemap.sfm.mapping.bundle_adjust`). The
  24-view pier reprojected to 0.257 px and no pair contradicted it, but the adjustment, free to
  move the hinges' scales, diverged to 3e153 px.

Frames: keypoints in COLMAP's pixel convention (corner origin, as damagemap), poses are COLMAP
``cam_from_world`` (OpenCV axes); the kernels take plain arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path

import numpy as np

#: Points three images must see in common to form a rigid triplet.
MIN_TRIPLET_POINTS = 5
#: A contradicted pair with this many inliers or more is the model's error, not a false match:
#: twice COLMAP's 15 needed to verify a pair (false matches on the toy piers' true poses: 15-18).
STRONG_INLIERS = 30
#: A track longer than this contributes the triplets of this many of its images (evenly spread),
#: so the cost stays linear in the points.
MAX_TRACK_IMAGES = 10


@dataclass
class ModelCheck:
    """What :func:`check_model` found. Image names throughout; ``pieces`` largest first."""

    pieces: list[list[str]]
    loose: list[str]
    pairs: int
    contradicted: list[tuple[str, str, int, float]] = field(default_factory=list)  # (a, b, inliers, median px)
    diverged: bool = False  # the final bundle adjustment diverged (free scales at the hinges)

    def crossing(self) -> list[tuple[str, str, int, float]]:
        """Contradicted pairs whose images lie in different pieces or include a loose image."""
        home = {}
        for k, piece in enumerate(self.pieces):
            for name in piece:
                home.setdefault(name, set()).add(k)
        return [c for c in self.contradicted
                if c[0] not in home or c[1] not in home or not home[c[0]] & home[c[1]]]

    def strong(self) -> list[tuple[str, str, int, float]]:
        """Contradicted pairs of ``STRONG_INLIERS`` or more inliers, wherever they lie."""
        return [c for c in self.contradicted if c[2] >= STRONG_INLIERS]

    @property
    def hinged(self) -> bool:
        """Several pieces, or loose images: something is tied at single cameras."""
        return len(self.pieces) > 1 or bool(self.loose)

    @property
    def doubted(self) -> bool:
        """Hinged, and the evidence (a crossing or strong contradicted pair, or a diverged
        adjustment) says a hinge is wrong: :func:`reported_doubt` of this check's report, the one
        home of that rule."""
        return reported_doubt(self.to_json()) is not None

    def keep_piece(self) -> list[str]:
        """The piece to rebuild from: the largest with the fewest strong contradicted pairs inside."""
        def inside(piece: list[str]) -> int:
            names = set(piece)
            return sum(a in names and b in names for a, b, _, _ in self.strong())

        return min(self.pieces, key=lambda p: (inside(p), -len(p))) if self.pieces else []

    def to_json(self) -> dict:
        return {"rigid_pieces": [len(p) for p in self.pieces], "loose_images": self.loose,
                "verified_pairs": self.pairs, "contradicted_pairs": len(self.contradicted),
                "contradicted_crossing": [[a, b, n, round(px, 1)] for a, b, n, px in self.crossing()],
                "contradicted_strong": [[a, b, n, round(px, 1)] for a, b, n, px in self.strong()],
                "bundle_adjustment_diverged": self.diverged}

    def describe(self) -> str:
        """One line for a warning."""
        out = []
        if self.hinged:
            out.append(f"the model is {len(self.pieces)} rigid piece(s) of {[len(p) for p in self.pieces]} images"
                       + (f" and {len(self.loose)} loose image(s)" if self.loose else "")
                       + " tied at single cameras (no shared points fix their relative scale)")
        cross = self.crossing()
        strong = [c for c in self.strong() if c not in cross]
        if cross:
            out.append(f"{len(cross)} verified pair(s) between them contradict the poses "
                       f"({', '.join(f'{a}-{b} {px:.0f} px' for a, b, _, px in cross[:4])})")
        if strong:
            out.append(f"{len(strong)} well-matched pair(s) (>= {STRONG_INLIERS} inliers) contradict the poses "
                       f"({', '.join(f'{a}-{b} {n} inliers {px:.0f} px' for a, b, n, px in strong[:4])})")
        if self.diverged and self.hinged:
            out.append("bundle adjustment diverged on it (nothing fixes the scale at the hinges)")
        return "; ".join(out)


def rigid_pieces(tracks: list[set], images: set, *, min_points: int = MIN_TRIPLET_POINTS) -> tuple[list[set], set]:
    """Rigid pieces of ``images`` from point ``tracks`` (each the set of images seeing one point).

    Returns (pieces largest first, loose images: in no rigid triplet). Two pieces may share one
    image (a hinge), never two.
    """
    count: dict[tuple, int] = {}
    for track in tracks:
        ims = sorted(set(track) & images)
        if len(ims) < 3:
            continue
        if len(ims) > MAX_TRACK_IMAGES:
            ims = [ims[int(k)] for k in np.linspace(0, len(ims) - 1, MAX_TRACK_IMAGES).round()]
        for tri in combinations(ims, 3):
            count[tri] = count.get(tri, 0) + 1
    triplets = [t for t, c in count.items() if c >= min_points]
    # triplets sharing an image pair share their scale: the connected components of that relation
    owner: dict[tuple, int] = {}
    links = []
    for k, tri in enumerate(triplets):
        for edge in combinations(tri, 2):
            links.append((owner.setdefault(edge, k), k))
    pieces: dict[int, set] = {}
    if triplets:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        a, b = np.array(links).T
        _, label = connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(len(triplets),) * 2),
                                        directed=False)
        for k, tri in enumerate(triplets):
            pieces.setdefault(int(label[k]), set()).update(tri)
    merged = _merge_sharing_two(list(pieces.values()))
    ordered = sorted(merged, key=lambda p: (-len(p), min(p)))
    return ordered, set(images) - set().union(*ordered) if ordered else set(images)


def _merge_sharing_two(pieces: list[set]) -> list[set]:
    """Merge pieces that share two or more images: two common camera poses fix the similarity
    between them, though no triplet spans both."""
    pieces = [set(p) for p in pieces]
    merged = True
    while merged:
        merged = False
        for a, b in combinations(range(len(pieces)), 2):
            if len(pieces[a] & pieces[b]) >= 2:
                pieces[a] |= pieces.pop(b)
                merged = True
                break
    return pieces


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def sampson_px(rays1: np.ndarray, rays2: np.ndarray, cam1_from_world: np.ndarray, cam2_from_world: np.ndarray,
               focal_px: float) -> np.ndarray:
    """Sampson distance (pixels) of matched normalised image points under two poses.

    ``rays1, rays2``: (N, 2) normalised coordinates (x/z, y/z in each camera, OpenCV axes);
    ``cam*_from_world``: (3, 4) or (4, 4) world-to-camera poses; ``focal_px`` converts to pixels.
    Two cameras at one centre have no epipolar geometry: inf.
    """
    t1, t2 = np.asarray(cam1_from_world, float)[:3], np.asarray(cam2_from_world, float)[:3]
    rot = t2[:, :3] @ t1[:, :3].T
    trans = t2[:, 3] - rot @ t1[:, 3]
    norm = np.linalg.norm(trans)
    if not norm > 1e-12 * max(1.0, np.abs(t1[:, 3]).max(), np.abs(t2[:, 3]).max()):
        return np.full(len(rays1), np.inf)
    ess = _skew(trans / norm) @ rot
    x1 = np.c_[np.asarray(rays1, float), np.ones(len(rays1))]
    x2 = np.c_[np.asarray(rays2, float), np.ones(len(rays2))]
    ex1, etx2 = x1 @ ess.T, x2 @ ess
    num = np.sum(x2 * ex1, axis=1) ** 2
    den = ex1[:, 0] ** 2 + ex1[:, 1] ** 2 + etx2[:, 0] ** 2 + etx2[:, 1] ** 2
    return np.sqrt(num / np.maximum(den, 1e-300)) * focal_px


def check_model(pycolmap, db: Path, rec, *, diverged: bool = False) -> ModelCheck:
    """Run both checks on ``rec`` against the verified pairs in ``db`` (the database it was mapped
    from); ``diverged``: its final bundle adjustment diverged (recorded in the check)."""
    max_px = float(pycolmap.TwoViewGeometryOptions().ransac.max_error)
    reg = {i for i, im in rec.images.items() if im.has_pose}
    tracks = [{e.image_id for e in p.track.elements} for p in rec.points3D.values()]
    pieces, loose = rigid_pieces(tracks, reg)
    name = {i: rec.images[i].name for i in reg}
    contradicted, pairs = [], 0
    database = pycolmap.Database.open(db)
    try:
        keypoints: dict[int, np.ndarray] = {}
        pair_ids, geometries = database.read_two_view_geometries()
        for pair_id, geom in zip(pair_ids, geometries):
            i1, i2 = pycolmap.pair_id_to_image_pair(pair_id)
            matches = np.asarray(geom.inlier_matches)
            if i1 not in reg or i2 not in reg or len(matches) == 0:
                continue
            for i in (i1, i2):
                if i not in keypoints:
                    keypoints[i] = np.asarray(database.read_keypoints(i))[:, :2]
            im1, im2 = rec.images[i1], rec.images[i2]
            cam1, cam2 = rec.cameras[im1.camera_id], rec.cameras[im2.camera_id]
            dist = sampson_px(cam1.cam_from_img(keypoints[i1][matches[:, 0]]),
                              cam2.cam_from_img(keypoints[i2][matches[:, 1]]),
                              im1.cam_from_world().matrix(), im2.cam_from_world().matrix(),
                              0.5 * (cam1.mean_focal_length() + cam2.mean_focal_length()))
            pairs += 1
            median = float(np.median(dist))
            if median > max_px:
                contradicted.append((name[i1], name[i2], len(matches), median))
    finally:
        database.close()
    return ModelCheck([sorted(name[i] for i in p) for p in pieces], sorted(name[i] for i in loose), pairs,
                      sorted(contradicted), diverged)


def rebuild_from(pycolmap, rec, keep: list[str], db: Path, folder: Path, work: Path, options) -> object:
    """Keep the images ``keep`` of ``rec`` (and their points) and let COLMAP's incremental mapper
    register the other images of ``db`` onto them. Returns the largest resulting model (``rec``
    itself is not changed)."""
    from damagemap.sfm.mapping import best_model, incremental_options

    rec, keep_set = pycolmap.Reconstruction(rec), set(keep)
    for image in list(rec.images.values()):
        if image.has_pose and image.name not in keep_set:
            rec.deregister_frame(image.frame_id)
    core, out = work / "core", work / "rebuilt"
    core.mkdir(exist_ok=True)
    out.mkdir(exist_ok=True)
    rec.write(core)
    models = pycolmap.incremental_mapping(db, folder, out, options=incremental_options(pycolmap, options),
                                          input_path=core)
    return best_model(models) if models else rec


def reported_doubt(checks: dict) -> str | None:
    """From a transforms.json ``sfm.checks`` report (:meth:`ModelCheck.to_json`): why a hinged
    model's poses are likely wrong, or None (one piece, or no evidence): the report's form of
    :attr:`ModelCheck.doubted`."""
    pieces = checks.get("rigid_pieces")
    if pieces is None or not (len(pieces) > 1 or checks.get("loose_images")):  # not hinged
        return None
    if checks.get("contradicted_crossing"):
        return (f"{len(checks['contradicted_crossing'])} verified image pair(s) contradict how the poses' "
                "pieces are tied: the poses are likely wrong")
    if checks.get("contradicted_strong"):
        return (f"{len(checks['contradicted_strong'])} well-matched image pair(s) contradict the poses: "
                "the poses are likely wrong")
    if checks.get("bundle_adjustment_diverged"):
        return ("bundle adjustment diverged on rigid pieces tied at single cameras: the scale at those "
                "cameras is free, the poses are likely wrong")
    return None


def pose_provenance(meta: dict) -> dict:
    """How a scene's poses were made, from its transforms.json (``Scene.meta``), for extract's
    summary.json and report: ``{"poses": one line, "pose_warning": a line or None}``; ``{}`` for a
    scene that ``damagemap sfm`` did not write."""
    sfm = meta.get("sfm")
    if not isinstance(sfm, dict) or "registered" not in sfm:
        return {}
    line = (f"damagemap sfm: {sfm['registered']}/{sfm.get('total', '?')} images registered "
            f"({sfm.get('mapper', '?')} mapper), mean reprojection error {float(sfm.get('mean_reprojection_px', 0)):.3f} px")
    checks, warning = sfm.get("checks") or {}, None
    pieces, loose = checks.get("rigid_pieces"), checks.get("loose_images") or []
    if pieces is not None:
        if len(pieces) == 1 and not loose:
            line += "; one rigid piece"
        else:
            line += f"; {len(pieces)} rigid pieces {pieces}" + (f", {len(loose)} loose image(s)" if loose else "")
            warning = reported_doubt(checks) or (
                "the poses are rigid pieces tied at single cameras: the scale at those cameras is not "
                "fixed by shared points, so lengths across pieces are unchecked")
        rebuilt = checks.get("rebuilt")
        if rebuilt:
            line += (f"; rebuilt from one of its rigid pieces {rebuilt['before'].get('rigid_pieces')}, "
                     f"{len(rebuilt.get('dropped', []))} image(s) left out")
    return {"poses": line, "pose_warning": warning}
