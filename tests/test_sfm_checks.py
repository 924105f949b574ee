"""SfM self-checks (damagemap/sfm/checks.py): rigid pieces, contradicted pairs, and the rebuild.

The kernels by hand and as properties; then real pycolmap on the tiny pier of
test_sfm_pipeline.py: a healthy model passes, and the same model cut into two pieces tied at one
camera, one piece scaled about that camera (the failure the 28-view pier showed, which every
reprojection-based check passes), is caught and rebuilt onto the true poses.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from damagemap.sfm.checks import ModelCheck, rigid_pieces, sampson_px


def _tracks(triplets: list[tuple], points: int = 5) -> list[set]:
    return [set(t) for t in triplets for _ in range(points)]


def test_rigid_pieces_by_hand() -> None:
    # 0-1-2-3 tied by triplets sharing pairs; 3-4-5 shares only image 3 (a hinge); 6 in pairs only
    tracks = _tracks([(0, 1, 2), (1, 2, 3), (3, 4, 5)]) + [{5, 6}] * 40
    pieces, loose = rigid_pieces(tracks, set(range(7)))
    assert pieces == [{0, 1, 2, 3}, {3, 4, 5}] and loose == {6}
    # one point short of a rigid triplet: 3-4-5 is no piece
    pieces, loose = rigid_pieces(_tracks([(0, 1, 2), (1, 2, 3)]) + _tracks([(3, 4, 5)], 4), set(range(6)))
    assert pieces == [{0, 1, 2, 3}] and loose == {4, 5}
    # two pieces sharing two images (2 and 3) are one: two common poses fix the similarity
    pieces, _ = rigid_pieces(_tracks([(0, 1, 2), (1, 2, 3), (2, 3, 9), (9, 4, 5)]) + _tracks([(2, 3, 7), (3, 7, 8)]),
                             set(range(10)))
    assert pieces[0] >= {0, 1, 2, 3, 7, 8, 9}
    # unregistered images in tracks are ignored; nothing at all
    assert rigid_pieces(_tracks([(0, 1, 2)]), {0, 1}) == ([], {0, 1})
    assert rigid_pieces([], set()) == ([], set())


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sets(st.integers(0, 11), min_size=1, max_size=6), max_size=80), st.integers(1, 4))
def test_rigid_pieces_partition_the_images(tracks: list[set], min_points: int) -> None:
    images = set(range(10))  # 10 and 11 are unregistered
    pieces, loose = rigid_pieces(tracks, images, min_points=min_points)
    covered = set().union(*pieces) if pieces else set()
    assert covered | loose == images and not covered & loose
    assert all(len(p) >= 3 for p in pieces) and [len(p) for p in pieces] == sorted(map(len, pieces), reverse=True)
    assert all(len(a & b) <= 1 for k, a in enumerate(pieces) for b in pieces[k + 1:])


def _cam_from_world(rot: np.ndarray, center: np.ndarray) -> np.ndarray:
    return np.c_[rot, -rot @ center]


def _look(center: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-to-camera rotation (OpenCV axes) of a camera at ``center`` looking at ``target``."""
    z = (target - center) / np.linalg.norm(target - center)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def _two_views(seed: int = 0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.5, 0.5, (50, 3))
    c1, c2 = np.array([2.0, 0.3, 0.2]), np.array([1.6, 1.4, 0.5])
    t1, t2 = _cam_from_world(_look(c1, np.zeros(3)), c1), _cam_from_world(_look(c2, np.zeros(3)), c2)

    def rays(t):
        x = pts @ t[:, :3].T + t[:, 3]
        return x[:, :2] / x[:, 2:]
    return rays(t1), rays(t2), t1, t2, c1, c2


def test_sampson_is_zero_on_true_poses_and_large_on_a_moved_camera() -> None:
    r1, r2, t1, t2, c1, c2 = _two_views()
    assert sampson_px(r1, r2, t1, t2, 500.0).max() < 1e-8
    # a camera slid sideways by a tenth of the baseline violates the epipolar geometry
    moved = _cam_from_world(t2[:, :3], c2 + 0.1 * np.linalg.norm(c2 - c1) * np.array([0.0, 0.0, 1.0]))
    assert np.median(sampson_px(r1, r2, t1, moved, 500.0)) > 4.0
    # slid along the baseline (the scale a pair cannot see): still consistent
    along = _cam_from_world(t2[:, :3], c1 + 3.0 * (c2 - c1))
    assert sampson_px(r1, r2, t1, along, 500.0).max() < 1e-8
    # one centre: no epipolar geometry
    assert np.isinf(sampson_px(r1, r2, t1, _cam_from_world(t2[:, :3], c1), 500.0)).all()
    assert sampson_px(np.zeros((0, 2)), np.zeros((0, 2)), t1, t2, 500.0).shape == (0,)


@settings(max_examples=40, deadline=None)
@given(st.floats(1e-3, 1e6), st.floats(-1e6, 1e6), st.floats(0.1, 10.0))
def test_sampson_is_invariant_to_a_similarity_of_the_world(scale: float, offset: float, focal: float) -> None:
    """Geo-referenced and tiny frames alike: moving and scaling the world changes nothing, to what
    float64 poses hold. A cam_from_world translation of size |offset| carries eps * |offset| of
    rounding, so the baseline's direction (all Sampson sees) is good to about eps * |offset| /
    (scale * baseline): hypothesis found a 1e-3-scale pair 7.8e5 off the origin at 1.3e-5
    relative, the bound below allows 6 times that."""
    r1, r2, t1, t2, c1, c2 = _two_views(1)
    base = sampson_px(r1 + 0.01, r2, t1, t2, focal)
    shift = np.array([offset, -offset, 0.5 * offset])
    s1 = _cam_from_world(t1[:, :3], scale * c1 + shift)
    s2 = _cam_from_world(t2[:, :3], scale * c2 + shift)
    rtol = 1e-5 + 1e-13 * abs(offset) / scale
    np.testing.assert_allclose(sampson_px(r1 + 0.01, r2, s1, s2, focal), base, rtol=rtol, atol=1e-9 * focal)


def test_model_check_calls_for_a_rebuild_only_on_contradicted_hinges() -> None:
    pieces = [["a", "b", "c", "h"], ["h", "x", "y"]]
    inside = ("a", "b", 16, 30.0)  # a false match inside a piece: the piece is still rigid
    across = ("a", "x", 120, 300.0)
    assert not ModelCheck(pieces, [], 10, [inside]).doubted
    assert not ModelCheck([pieces[0]], [], 10, [inside]).doubted  # one piece: trusted
    check = ModelCheck(pieces, [], 10, [inside, across])
    assert check.doubted and check.crossing() == [across]
    assert "2 rigid piece(s)" in check.describe() and "a-x 300 px" in check.describe()
    assert ModelCheck([pieces[0]], ["z"], 10, [("a", "z", 20, 9.0)]).doubted  # at a loose image
    assert check.to_json()["contradicted_crossing"] == [["a", "x", 120, 300.0]]


def test_a_well_matched_contradicted_pair_or_a_diverged_adjustment_is_evidence_anywhere() -> None:
    """The 24-view pier: four pieces hinged at corners, its strong contradicted pairs inside one
    piece (or, on the model before the diverged adjustment, none at all)."""
    from damagemap.sfm.checks import STRONG_INLIERS

    pieces = [["a", "b", "h"], ["h", "x", "y", "k"], ["k", "p", "q"]]
    strong = ("x", "y", STRONG_INLIERS, 190.0)
    weak = ("x", "y", STRONG_INLIERS - 1, 190.0)  # a false match's count: not evidence inside a piece
    assert not ModelCheck(pieces, [], 60, [weak]).doubted
    check = ModelCheck(pieces, [], 60, [strong])
    assert check.doubted and check.crossing() == [] and check.strong() == [strong]
    assert check.keep_piece() == ["a", "b", "h"]  # the largest piece holds the contradiction: not kept
    assert "1 well-matched pair(s)" in check.describe() and "x-y 30 inliers 190 px" in check.describe()
    assert check.to_json()["contradicted_strong"] == [["x", "y", 30, 190.0]]
    assert not ModelCheck([pieces[1]], [], 60, [strong]).doubted  # one piece: nothing to rebuild from
    diverged = ModelCheck(pieces, [], 60, [], diverged=True)
    assert diverged.doubted and diverged.keep_piece() == ["h", "x", "y", "k"]
    assert "diverged" in diverged.describe() and diverged.to_json()["bundle_adjustment_diverged"]
    assert not ModelCheck([pieces[1]], [], 60, [], diverged=True).doubted
    assert ModelCheck([], [], 0, []).keep_piece() == []


def test_pose_provenance_by_hand() -> None:
    from damagemap.sfm.checks import pose_provenance

    assert pose_provenance({}) == {} and pose_provenance({"sfm": {"mapper": "x"}}) == {}
    base = {"registered": 28, "total": 28, "mapper": "global", "mean_reprojection_px": 0.239}
    one = pose_provenance({"sfm": {**base, "checks": {"rigid_pieces": [28], "loose_images": []}}})
    assert one == {"poses": "damagemap sfm: 28/28 images registered (global mapper), mean reprojection "
                            "error 0.239 px; one rigid piece", "pose_warning": None}
    assert pose_provenance({"sfm": base})["pose_warning"] is None  # written before the checks existed
    pieces4 = {"rigid_pieces": [7, 7, 7, 7], "loose_images": []}
    assert "likely wrong" in pose_provenance({"sfm": {**base, "checks": {
        **pieces4, "contradicted_strong": [["a", "b", 86, 190.3]]}}})["pose_warning"]
    assert "diverged" in pose_provenance({"sfm": {**base, "checks": {
        **pieces4, "bundle_adjustment_diverged": True}}})["pose_warning"]
    assert pose_provenance({"sfm": {**base, "checks": {  # one piece: a divergence alone says nothing of hinges
        "rigid_pieces": [28], "loose_images": [], "bundle_adjustment_diverged": True}}})["pose_warning"] is None
    assert pose_provenance({"sfm": {**base, "checks": {  # one piece is trusted, as sfm itself does
        "rigid_pieces": [28], "loose_images": [], "contradicted_strong": [["a", "b", 86, 190.3]]}}})["pose_warning"] is None
    hinged = pose_provenance({"sfm": {**base, "checks": {"rigid_pieces": [22, 8], "loose_images": ["a.png"]}}})
    assert "2 rigid pieces [22, 8], 1 loose image(s)" in hinged["poses"] and "unchecked" in hinged["pose_warning"]
    rebuilt = pose_provenance({"sfm": {**base, "registered": 16, "checks": {
        "rigid_pieces": [16], "loose_images": [], "contradicted_crossing": [],
        "rebuilt": {"before": {"rigid_pieces": [16, 7, 7]}, "dropped": ["x"] * 12}}}})
    assert rebuilt["pose_warning"] is None
    assert rebuilt["poses"].endswith("one rigid piece; rebuilt from one of its rigid pieces [16, 7, 7], "
                                     "12 image(s) left out")


# --- real pycolmap on the tiny pier -------------------------------------------------------------

@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    """The tiny pier of test_sfm_pipeline.py mapped with the global mapper: (pycolmap, database,
    model, image folder, work folder, true scene)."""
    import PIL.Image  # noqa: F401  (before pycolmap, DESIGN.md)
    import pycolmap

    from damagemap.scene import load_scene
    from damagemap.sfm.features import extract_features, match_features
    from damagemap.sfm.inputs import list_images
    from damagemap.sfm.mapping import bundle_adjust, map_images
    from damagemap.sfm.options import SfmOptions, no_progress
    from conftest import build_sfm_pier

    root = build_sfm_pier(tmp_path_factory.mktemp("tiny_pier"))
    folder, work = root / "images", tmp_path_factory.mktemp("work")
    opts = SfmOptions(mapper="global")
    names = list_images(folder)
    pycolmap.logging.minloglevel = 2
    pycolmap.set_random_seed(0)
    db = work / "database.db"
    extract_features(pycolmap, db, folder, names, opts, False, no_progress)
    match_features(pycolmap, db, len(names), opts, no_progress)
    rec, _, _, _ = map_images(pycolmap, db, folder, work, len(names), opts, no_progress)
    rec, _ = bundle_adjust(pycolmap, rec, opts)
    assert rec.num_reg_images() == 12
    return pycolmap, db, rec, folder, work, load_scene(root)


def _centers(rec) -> dict[str, np.ndarray]:
    out = {}
    for im in rec.images.values():
        if im.has_pose:
            m = im.cam_from_world().matrix()
            out[im.name] = -m[:, :3].T @ m[:, 3]
    return out


def _median_error(rec, truth) -> float:
    from damagemap.sfm.accuracy import similarity_align

    est = _centers(rec)
    true = {f"{f.name}.png": f.camera.center for f in truth.frames}
    names = sorted(est)
    e, t = np.array([est[n] for n in names]), np.array([true[n] for n in names])
    s, r, tr = similarity_align(e, t)
    return float(np.median(np.linalg.norm(s * e @ r.T + tr - t, axis=1)))


def test_a_healthy_model_is_one_rigid_piece_with_no_contradicted_pair(mapped) -> None:
    from damagemap.sfm.checks import check_model

    pycolmap, db, rec, *_ = mapped
    check = check_model(pycolmap, db, rec)
    assert check.pieces == [sorted(_centers(rec))] and check.loose == []
    assert check.pairs >= 20 and check.crossing() == [] and not check.doubted


def _hinged(pycolmap, rec, factor: float):
    """A copy of ``rec`` cut into images 0000-0005 and 0005-0011 (every point seen from both
    sides deleted), the second side scaled by ``factor`` about camera 0005: as consistent with
    its own points as before, wrong against the verified pairs that cross the cut."""
    cut = pycolmap.Reconstruction(rec)
    by_name = {im.name: i for i, im in cut.images.items()}
    a = {by_name[f"{k:04d}.png"] for k in range(0, 6)}
    b = {by_name[f"{k:04d}.png"] for k in range(6, 12)}
    hinge = by_name["0005.png"]
    for pid in list(cut.point3D_ids()):
        ims = {e.image_id for e in cut.points3D[pid].track.elements}
        if ims & a - {hinge} and ims & b:
            cut.delete_point3D(pid)
    m = cut.images[hinge].cam_from_world().matrix()
    ch = -m[:, :3].T @ m[:, 3]
    for i in b:
        m = cut.images[i].cam_from_world().matrix()
        c = ch + factor * (-m[:, :3].T @ m[:, 3] - ch)
        cut.frames[cut.images[i].frame_id].rig_from_world = pycolmap.Rigid3d(
            pycolmap.Rotation3d(m[:, :3]), -m[:, :3] @ c)
    for pid in cut.point3D_ids():
        ims = {e.image_id for e in cut.points3D[pid].track.elements}
        if ims & b:
            cut.points3D[pid].xyz = ch + factor * (cut.points3D[pid].xyz - ch)
    return cut


def test_a_model_scaled_at_a_hinge_is_caught_and_rebuilt(mapped) -> None:
    from damagemap.sfm.checks import check_model
    from damagemap.sfm.options import SfmOptions, no_progress
    from damagemap.sfm.pipeline import _checked

    pycolmap, db, rec, folder, work, truth = mapped
    good = _median_error(rec, truth)
    cut = _hinged(pycolmap, rec, 1.6)
    # what reprojection sees: nothing changed
    assert abs(cut.compute_mean_reprojection_error() - rec.compute_mean_reprojection_error()) < 0.05
    check = check_model(pycolmap, db, cut)
    assert len(check.pieces) == 2 and check.doubted, check.to_json()
    assert _median_error(cut, truth) > 20 * good
    # the scaled side contradicts the pairs that cross the cut, by far more than the 4 px
    assert min(px for *_, px in check.crossing()) > 4.0 and len(check.crossing()) >= 3

    # --no-rebuild keeps the wrong model and says so
    with pytest.warns(UserWarning, match="poses are likely wrong"):
        kept, report = _checked(pycolmap, pycolmap.Reconstruction(cut), db, folder, work / "off",
                                SfmOptions(rebuild=False), no_progress)
    assert kept.num_reg_images() == 12 and "rebuilt" not in report
    (work / "on").mkdir()
    with pytest.warns(UserWarning, match="rebuilt from a piece of"):
        fixed, report = _checked(pycolmap, cut, db, folder, work / "on", SfmOptions(), no_progress)
    assert report["rebuilt"]["before"]["rigid_pieces"] == [7, 6]  # 0005-0011 (the hinge and the scaled side), 0000-0005
    assert cut.num_reg_images() == 12  # the model handed in is not edited
    assert report["rigid_pieces"] == [fixed.num_reg_images()] and report["contradicted_crossing"] == []
    assert fixed.num_reg_images() == 12 and report["rebuilt"]["dropped"] == []
    assert _median_error(fixed, truth) < 3 * good + 1e-4, (good, _median_error(fixed, truth))


def test_an_unchecked_hinge_is_rebuilt_or_with_no_rebuild_reported(mapped) -> None:
    """Cut but not scaled: nothing contradicts the poses. By default the model is rebuilt from a
    piece anyway (hinged models with no evidence against them were wrong in 2 of the 3 measured,
    docs/benchmarks/sfm.md session 25); here PnP ties the rest back in. ``--no-rebuild`` keeps it
    with the "unchecked" warning."""
    from damagemap.sfm.options import SfmOptions, no_progress
    from damagemap.sfm.pipeline import _checked

    pycolmap, db, rec, folder, work, truth = mapped
    (work / "unscaled").mkdir()
    (work / "unscaled_on").mkdir()
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        kept, report = _checked(pycolmap, _hinged(pycolmap, rec, 1.0), db, folder, work / "unscaled",
                                SfmOptions(rebuild=False), no_progress)
    assert kept.num_reg_images() == 12 and len(report["rigid_pieces"]) == 2 and "rebuilt" not in report
    assert any("unchecked" in str(w.message) for w in seen)
    assert not any("likely wrong" in str(w.message) for w in seen)
    with pytest.warns(UserWarning, match="rebuilt from a piece of"):
        fixed, report = _checked(pycolmap, _hinged(pycolmap, rec, 1.0), db, folder, work / "unscaled_on",
                                 SfmOptions(), no_progress)
    assert report["rebuilt"]["before"]["rigid_pieces"] == [7, 6] and report["rebuilt"]["dropped"] == []
    assert fixed.num_reg_images() == 12
    assert _median_error(fixed, truth) < 3 * _median_error(rec, truth) + 1e-4


def test_a_diverged_bundle_adjustment_keeps_the_model_it_started_from(mapped, monkeypatch, capfd) -> None:
    """The real adjustment, then one point's error blown up as the hinged 24-view pier's was
    (3e153 px): the model comes back as it was, flagged. The adjustment prints nothing and leaves
    glog's level where the caller set it (pycolmap 4.2.1's ``bundle_adjustment``, used before,
    reset it to INFO and printed its heading and timer)."""
    import damagemap.sfm.mapping as mapping
    from damagemap.sfm.options import SfmOptions

    pycolmap, _, rec, _, _, _ = mapped
    start = pycolmap.Reconstruction(rec)
    before = start.compute_mean_reprojection_error()
    pycolmap.logging.minloglevel = 2
    capfd.readouterr()
    fixed, diverged = mapping.bundle_adjust(pycolmap, pycolmap.Reconstruction(start), SfmOptions())
    assert not diverged and fixed.compute_mean_reprojection_error() <= 2 * before + 1.0
    assert pycolmap.logging.minloglevel == 2 and capfd.readouterr().err == ""
    # the same adjustment as pycolmap's own wrapper, to the bit
    theirs, ba = pycolmap.Reconstruction(start), pycolmap.BundleAdjustmentOptions()
    ours = pycolmap.Reconstruction(start)
    pycolmap.bundle_adjustment(theirs, ba)
    mapping._adjust(pycolmap, ours, ba)
    pycolmap.logging.minloglevel = 2
    for image_id, image in theirs.images.items():
        if image.has_pose:
            assert np.array_equal(image.cam_from_world().matrix(), ours.images[image_id].cam_from_world().matrix())
    assert theirs.compute_mean_reprojection_error() == ours.compute_mean_reprojection_error()
    real = mapping._adjust

    def blown(pycolmap, model, options):
        real(pycolmap, model, options)
        point = next(iter(model.points3D.values()))
        point.error = 3e155

    monkeypatch.setattr(mapping, "_adjust", blown)
    with pytest.warns(UserWarning, match="bundle adjustment diverged"):
        kept, diverged = mapping.bundle_adjust(pycolmap, pycolmap.Reconstruction(start), SfmOptions())
    assert diverged and kept.compute_mean_reprojection_error() == pytest.approx(before)
    assert kept.num_reg_images() == start.num_reg_images() and pycolmap.logging.minloglevel == 2


def test_the_hinged_24_view_pier_is_never_returned_wrong_in_silence(tmp_path) -> None:
    """A real capture where the global mapper ties four faces at single cameras (session 25: pier
    seed 0, 24 views; its model was 3.4 deg and 23 % of the scene off, and its final adjustment
    diverged to 3e153 px). Whatever this machine's pycolmap maps, what ``sfm`` returns either
    holds its cameras within 0.5 deg and 0.5 % of the scene or says the poses are likely wrong;
    and its reprojection error is a number a model can have."""
    import PIL.Image  # noqa: F401  (before pycolmap)

    from damagemap.scene import load_scene
    from damagemap.sfm.accuracy import pose_errors
    from damagemap.sfm.pipeline import SfmOptions, sfm
    from damagemap.synth import make_scene

    truth = make_scene(tmp_path / "pier24", kind="pier", seed=0, views=24, size=(480, 360), markers=True,
                       test_views=0)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        res = sfm(tmp_path / "pier24" / "images", tmp_path / "out", options=SfmOptions(num_threads=2, seed=0))
    said = " ".join(str(w.message) for w in seen)
    assert np.isfinite(res.mean_reprojection_px) and res.mean_reprojection_px < 4.0
    est, true = load_scene(tmp_path / "out"), load_scene(truth)
    by_name = {f.name: f.camera.world_from_camera for f in true.frames}
    e = pose_errors(np.array([f.camera.world_from_camera for f in est.frames]),
                    np.array([by_name[f.name] for f in est.frames]))
    rot, pos = float(np.median(e["rotation_deg"])), float(np.median(e["position"]) / e["scene_size"] * 100)
    print(f"registered {res.registered}/24, rotation {rot:.3f} deg, position {pos:.3f} %, checks {res.checks}")
    assert (rot < 0.5 and pos < 0.5) or "likely wrong" in said, said
    if res.checks.get("rebuilt"):
        assert rot < 0.5 and pos < 0.5 and "left out" in said  # a rebuild keeps only right cameras


def test_the_summary_line_says_likely_wrong_only_on_evidence() -> None:
    from types import SimpleNamespace

    from damagemap.sfm.options import SfmResult

    four = {"rigid_pieces": [7, 7, 7, 7], "loose_images": []}

    def line(checks: dict) -> str:
        return SfmResult(SimpleNamespace(units="scene"), 24, 24, 0.257, 1076, "global", checks=checks).summary()

    assert line(four).endswith("4 rigid pieces [7, 7, 7, 7], 0 loose (scale at their hinges unchecked)")
    assert line({**four, "bundle_adjustment_diverged": True}).endswith("(poses likely wrong)")
    assert line({**four, "contradicted_strong": [["a", "b", 86, 190.3]]}).endswith("(poses likely wrong)")
    assert line({"rigid_pieces": [24], "loose_images": []}).endswith("; one rigid piece")
