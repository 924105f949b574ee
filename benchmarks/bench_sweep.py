"""bench_sweep.py SCENE DEPTH OUT SWEEP_REL: extract with true masks and the given z-depth maps (e.g. a field's, saved), measurement plane sweep SWEEP_REL (0 = off); prints crack errors against SCENE/gt.json."""
import sys, time, os
if len(sys.argv) < 5 or {"-h", "--help"} & set(sys.argv):
    sys.exit("usage: " + __doc__)  # positional arguments: see the docstring
from damagemap.extract import extract, ExtractParams
from damagemap.measure import MeasureParams
from damagemap.evaluate import evaluate_files, format_table
scene, depth, out, rel = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
t0, c0 = time.perf_counter(), time.process_time()
r = extract(scene, out, masks_dir=f"{scene}/masks", depth_dir=depth, measure_params=MeasureParams(sweep_rel=rel))
ev = evaluate_files(f"{out}/cracks.json", f"{scene}/gt.json")
print(format_table(ev))
print("timings", r.timings_s, "wall", round(time.perf_counter() - t0), "cpu", round(time.process_time() - c0), "load", os.getloadavg())
