"""Code-health refactors change no output: each refactored module's outputs, old (the file as it was
at ``--base``, loaded from git into its own module) against new (the working tree), byte for byte.

Rows:
  * ``export/mesh.py`` ``make_mesh`` on tests/test_mesh.py's box cloud, five option sets
    (default, face budget, smoothing, 4-point transfer, all three; and estimated normals):
    sha256 of mesh.ply and the summary (timings aside);
  * ``segment/legacy.py`` ``STRNetV1`` with the weights of tests/test_segment_legacy.py: logits in
    eval, train and inference mode at three sizes, ``torch.equal``;
  * ``sfm/pipeline.py`` ``sfm`` on a 12-view 320x240 toy wall (``--sfm``, ~25 s of CPU): transforms.json
    and sparse.ply, sha256.
Each old module runs in a subprocess of its own (two pymeshlab pipelines in one process crashed
once here), so one row's failure cannot hide another's.

    nice -n 10 .venv/bin/python benchmarks/tidy_check.py [--base REV] [--sfm]

``--base`` defaults to HEAD: a refactor in the working tree against the last commit. An older base
reports rows DIFFERENT where a commit since changed the behaviour on purpose (make_mesh against
68da02c, the first base this script had).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MESH_CASES = {"default": {}, "face budget 6000": {"face_budget": 6000}, "smooth": {"smooth": True},
              "transfer_k 4": {"transfer_k": 4},
              "budget + smooth + k 4": {"face_budget": 6000, "smooth": True, "transfer_k": 4},
              "normals estimated": {"_cloud": "cloud_nonormals.ply"}}


def load_old(rev: str, path: str, name: str):
    """The module at ``path`` as it was at ``rev``, imported under ``name`` (its imports: the tree's)."""
    import importlib.util

    src = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    file = Path(tempfile.mkdtemp(prefix="tidy-old-")) / f"{name}.py"
    file.write_text(src, encoding="utf-8")
    spec = importlib.util.spec_from_file_location(name, file)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ---- one side, run in a child process: prints one JSON line ---------------------------------------

def child_mesh(side: str, rev: str, case: str, work: Path) -> dict:
    mod = load_old(rev, "damagemap/export/mesh.py", "mesh_old") if side == "old" else __import__(
        "damagemap.export.mesh", fromlist=["make_mesh"])
    kw = dict(MESH_CASES[case])
    cloud = work / kw.pop("_cloud", "cloud.ply")
    out = work / f"{side}_{sorted(MESH_CASES).index(case)}.ply"
    summary = mod.make_mesh(cloud, out, **kw).to_dict()
    summary.pop("timings_s"), summary.pop("path")
    return {"sha": sha(out), "summary": summary, "faces": summary["n_faces"]}


def child_legacy(side: str, rev: str) -> dict:
    import torch

    sys.path.insert(0, str(ROOT / "tests"))
    from test_segment_legacy import deterministic_state, logits

    mod = load_old(rev, "damagemap/segment/legacy.py", "legacy_old") if side == "old" else __import__(
        "damagemap.segment.legacy", fromlist=["STRNetV1"])
    net = mod.STRNetV1()
    net.load_state_dict(deterministic_state(net), strict=True)
    digests = {}
    for shape in [(1, 3, 40, 56), (2, 3, 72, 128), (1, 3, 240, 320)]:
        x = torch.rand(*shape, generator=torch.Generator().manual_seed(3))
        out = logits(net, x)
        with torch.inference_mode():
            out["inference"] = net.eval()(x)
        for k, v in out.items():
            digests[f"{shape}/{k}"] = hashlib.sha256(v.numpy().tobytes()).hexdigest()
    return {"sha": hashlib.sha256(json.dumps(digests, sort_keys=True).encode()).hexdigest(), "tensors": len(digests)}


def child_sfm(side: str, rev: str, work: Path) -> dict:
    mod = load_old(rev, "damagemap/sfm/pipeline.py", "pipeline_old") if side == "old" else __import__(
        "damagemap.sfm.pipeline", fromlist=["sfm"])
    out = work / f"sfm_{side}"
    res = mod.sfm(work / "wall" / "images", out, options=mod.SfmOptions(num_threads=2, marker_size_m=0.10))
    return {"sha": sha(out / "transforms.json") + sha(out / "sparse.ply"), "summary": res.summary()}


# ---- parent ------------------------------------------------------------------------------------

def run_side(args: list[str], base: str) -> tuple[dict, float]:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, __file__, "--base", base, "--child", *args], cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"error": f"exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}"}, wall
    return json.loads(proc.stdout.strip().splitlines()[-1]), wall


def row(what: str, args: list[str], base: str) -> bool:
    old, t_old = run_side(["old", *args], base)
    new, t_new = run_side(["new", *args], base)
    same = "error" not in old and "error" not in new and old == new
    detail = old.get("error") or new.get("error") or (f"{new['faces']} faces" if "faces" in new else
                                                      f"{new['tensors']} tensors" if "tensors" in new else new.get("summary", ""))
    print(f"| {what} | {old.get('sha', '-')[:12]} | {new.get('sha', '-')[:12]} | {'same' if same else 'DIFFERENT'} | "
          f"{t_old:.1f} / {t_new:.1f} | {detail} |", flush=True)
    return same


def make_inputs(work: Path, with_sfm: bool) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from test_mesh import box_cloud

    from damagemap.export.ply import write_ply

    pts, nrm, col, sc = box_cloud(12000)
    write_ply(work / "cloud.ply", pts, normals=nrm, colors=col, scalars=sc, comments=["units m"])
    write_ply(work / "cloud_nonormals.ply", pts, colors=col, scalars=sc, comments=["units m"])
    if with_sfm:
        from damagemap.synth import make_scene

        make_scene(work / "wall", kind="wall", seed=3, views=12, size=(320, 240), test_views=0, markers=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", default="HEAD",
                    help="git revision of the modules before the refactor (default: HEAD, the last commit, "
                         "against the working tree)")
    ap.add_argument("--sfm", action="store_true", help="also the sfm row (a 12-view toy wall, ~25 s of CPU)")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        side, kind, *rest = a.child
        work = Path(os.environ.get("TIDY_WORK", "."))
        out = {"mesh": lambda: child_mesh(side, a.base, rest[0], work), "legacy": lambda: child_legacy(side, a.base),
               "sfm": lambda: child_sfm(side, a.base, work)}[kind]()
        print(json.dumps(out))
        return
    c0 = time.process_time()
    ok = True
    with tempfile.TemporaryDirectory(prefix="tidy-check-") as tmp:
        os.environ["TIDY_WORK"] = tmp
        make_inputs(Path(tmp), a.sfm)
        print(f"old = {a.base}, new = working tree; load average {os.getloadavg()[0]:.1f}\n")
        print("| output | old sha256 | new sha256 | | wall s old / new | |\n|---|---|---|---|---|---|")
        for case in MESH_CASES:
            ok &= row(f"make_mesh, {case}", ["mesh", case], a.base)
        ok &= row("STRNetV1 logits (3 sizes x eval/train/inference)", ["legacy"], a.base)
        if a.sfm:
            ok &= row("sfm on a 12-view toy wall (transforms.json + sparse.ply)", ["sfm"], a.base)
    ru = __import__("resource").getrusage(__import__("resource").RUSAGE_CHILDREN)
    print(f"\n{'ALL SAME' if ok else 'DIFFERENCES FOUND'}; CPU s: parent {time.process_time() - c0:.1f}, children "
          f"{ru.ru_utime + ru.ru_stime:.1f}; load average {os.getloadavg()[0]:.1f}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
