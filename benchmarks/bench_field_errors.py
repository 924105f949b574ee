"""bench_field_errors.py RUN SCENE [--train N] [--out DIR]: where a field's held-out error is.

Renders every held-out view of ``SCENE/test`` (and N training views with ``--train``) at full size and splits
the squared error by region, from the true depth maps of a toy scene: sky (no depth), structure (the
pier box), ground seen by >= 2 training views ("ground_in") or fewer ("ground_out"), and a 1-pixel band
along region edges. Prints pixel share, error share and PSNR per region, the texture ceiling on the
structure (PSNR of the truth blurred by sigma against the truth, and of the render against that blur) and
median depth errors. ``--out`` writes truth | render | error x4 | regions images.
"""
import sys, json, time, os, resource
if len(sys.argv) < 3 or {"-h", "--help"} & set(sys.argv):
    sys.exit("usage: " + __doc__)  # positional arguments: see the docstring
import numpy as np
import torch
torch.set_num_threads(int(os.environ.get("THREADS", "1")))
from scipy.ndimage import gaussian_filter, binary_dilation
from damagemap.field.inference import load_run, render_camera
from damagemap.scene import load_scene, read_image, read_depth, write_image

run_dir, scene_dir = sys.argv[1], sys.argv[2]
ntrain = int(sys.argv[sys.argv.index("--train") + 1]) if "--train" in sys.argv else 0
outdir = sys.argv[sys.argv.index("--out") + 1] if "--out" in sys.argv else None
run = load_run(run_dir)
scene = load_scene(scene_dir)
test = load_scene(os.path.join(scene_dir, "test"))
tr_depth = [read_depth(scene.depth_path(f), (f.camera.height, f.camera.width)) for f in scene.frames]

def seen_count(pts):
    n = np.zeros(len(pts), int)
    for f, d in zip(scene.frames, tr_depth):
        cam = f.camera
        uv, z = cam.project(pts)
        ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        ui = np.clip(uv[:, 0].astype(int), 0, cam.width - 1); vi = np.clip(uv[:, 1].astype(int), 0, cam.height - 1)
        dz = d[vi, ui]
        ok &= np.isfinite(dz) & (np.abs(dz - z) < 0.02 * z + 0.01)
        n += ok
    return n

def regions(f, sc):
    cam = f.camera
    z = read_depth(sc.depth_path(f), (cam.height, cam.width))
    lab = np.zeros(z.shape, int)  # 0 sky
    pts, valid = cam.depth_to_points(np.nan_to_num(z, nan=1.0))
    pts = pts.reshape(cam.height, cam.width, 3)
    fin = np.isfinite(z)
    struct = fin & (pts[..., 2] > 0.003) & (np.abs(pts[..., 0]) < 0.305) & (np.abs(pts[..., 1]) < 0.305)
    ground = fin & ~struct
    lab[struct] = 1
    cnt = seen_count(pts.reshape(-1, 3)).reshape(z.shape)
    lab[ground & (cnt >= 2)] = 2
    lab[ground & (cnt < 2)] = 3
    pad = np.pad(lab, 1, mode="edge")
    edge = np.zeros(z.shape, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            edge |= pad[1 + dy:1 + dy + z.shape[0], 1 + dx:1 + dx + z.shape[1]] != lab
    edge = binary_dilation(edge, iterations=1)
    return lab, edge, z, cnt

names = ["sky", "structure", "ground_in", "ground_out"]
def analyse(frames, sc, tag):
    tot = {}
    for f in frames:
        t0 = time.perf_counter()
        r = render_camera(run, f.camera)
        true = read_image(f.image_path).astype(np.float32) / 255.0
        pred = r["rgb"]
        err = ((pred - true) ** 2).mean(-1)
        lab, edge, z, cnt = regions(f, sc)
        row = {"psnr": -10 * np.log10(err.mean())}
        for k, n in enumerate(names):
            m = (lab == k) & ~edge
            row[n] = (m.mean(), err[m].sum() / err.sum(), -10 * np.log10(err[m].mean()) if m.any() else float("nan"))
        row["edges"] = (edge.mean(), err[edge].sum() / err.sum(), -10 * np.log10(err[edge].mean()))
        # texture ceiling: PSNR of pred vs blurred truth, and of blurred truth vs truth (structure, off edges)
        m = (lab == 1) & ~edge
        for s in (0.7, 1.0, 1.5, 2.0):
            tb = gaussian_filter(true, sigma=(s, s, 0))
            row[f"blur{s}"] = (-10 * np.log10(((tb - true) ** 2).mean(-1)[m].mean()), -10 * np.log10(((pred - tb) ** 2).mean(-1)[m].mean()))
        # depth error on structure
        zr = r["depth"]
        ok = m & np.isfinite(z)
        row["struct_depth_rel"] = float(np.median(np.abs(zr[ok] - z[ok]) / z[ok]))
        row["struct_depth_signed"] = float(np.median((zr[ok] - z[ok]) / z[ok]))
        okg = (lab >= 2) & ~edge
        row["ground_depth_rel"] = float(np.median(np.abs(zr[okg] - z[okg]) / z[okg])) if okg.any() else float("nan")
        print(tag, f.name, f"PSNR {row['psnr']:.2f}", f"{time.perf_counter()-t0:.0f}s")
        for n in names + ["edges"]:
            a, b, c = row[n]
            print(f"   {n:11s} pixels {100*a:5.1f} %  err share {100*b:5.1f} %  PSNR {c:6.2f}")
        print("   structure off edges: blur sigma -> PSNR(blur(true),true) / PSNR(pred, blur(true)):",
              "  ".join(f"{s}: {row[f'blur{s}'][0]:.2f}/{row[f'blur{s}'][1]:.2f}" for s in (0.7, 1.0, 1.5, 2.0)))
        print(f"   depth rel err median: structure {row['struct_depth_rel']:.4f} (signed {row['struct_depth_signed']:+.4f}), ground {row['ground_depth_rel']:.4f}")
        if outdir:
            os.makedirs(outdir, exist_ok=True)
            e = np.clip(np.sqrt(err) * 4, 0, 1)
            vis = np.concatenate([true, pred, np.stack([e] * 3, -1), np.stack([lab / 3.0] * 3, -1)], 1)
            write_image(f"{outdir}/{tag}_{f.name}.png", np.round(vis * 255).astype(np.uint8))
        tot.setdefault("rows", []).append(row)
    rows = tot["rows"]
    print(tag, "MEAN PSNR", np.mean([r["psnr"] for r in rows]))
    for n in names + ["edges"]:
        print(f"  {tag} {n:11s} pixels {100*np.mean([r[n][0] for r in rows]):5.1f} % err share {100*np.mean([r[n][1] for r in rows]):5.1f} % PSNR {np.nanmean([r[n][2] for r in rows]):6.2f}")
    return rows

t0, c0 = time.perf_counter(), time.process_time()
analyse(test.frames, test, "test")
if ntrain:
    idx = np.linspace(0, len(scene.frames) - 1, ntrain).round().astype(int)
    analyse([scene.frames[i] for i in idx], scene, "train")
print("wall", round(time.perf_counter() - t0), "cpu", round(time.process_time() - c0), "load", os.getloadavg())
