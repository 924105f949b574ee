"""bench_field_levers.py SCENE OUT SECONDS EVAL_EVERY [k=v ...]: train ``auto`` with overrides (THREADS env, default 1)
and print the periodic held-out evaluation and the final one (PSNR, SSIM, depth errors, CPU s, load).

Used for the lever tables of docs/benchmarks/field.md (session 2 ran the same code as /tmp/s2f/diag.py).
"""
import json, sys, time, resource, os
if len(sys.argv) < 5 or {"-h", "--help"} & set(sys.argv):
    sys.exit("usage: " + __doc__)  # positional arguments: see the docstring
import torch
torch.set_num_threads(int(os.environ.get("THREADS", "1")))
from damagemap.field import train
scene, out, secs, every = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
ov = dict(a.split("=", 1) for a in sys.argv[5:])
ov.update(max_time_s=secs, eval_every=every)
t0, c0 = time.perf_counter(), time.process_time()
m = train(scene, out, preset="auto", overrides=ov)
print("overrides", ov)
print("step elapsed psnr acc depth_rel median_rel")
for r in m["periodic_eval"]:
    print(r["step"], round(r["elapsed_s"]), round(r["psnr"], 2), round(r.get("accumulation", -1), 3), round(r.get("depth_rel_err", -1), 3), round(r.get("median_depth_rel_err", -1), 3))
e = m["eval"]
print("FINAL steps", m["step"], "train_s", round(m["train_time_s"]), "rays/s", round(m["rays_per_s"]), "psnr", round(e["psnr"], 2), "ssim", round(e["ssim"], 3),
      "depth_rel", round(e.get("depth_rel_err", -1), 3), "median_rel", round(e.get("median_depth_rel_err", -1), 3), "acc", round(e.get("accumulation", -1), 3),
      "eval_s", round(e["time_s"]), "wall", round(time.perf_counter() - t0), "cpu", round(time.process_time() - c0), "load", os.getloadavg())
