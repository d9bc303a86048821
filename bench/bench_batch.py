"""Batch benchmark: 100 jobs through the headless command in one session.

    PYTHONPATH=. .venv/py311-bpy45/bin/python bench/bench_batch.py [--jobs 100] [--scene FILE.blend]
        [--many-pairs]

Opens the living-room sample scene, registers the extension and runs
``place --jobs JOBS.json`` (``place_addon/blender/cli.py``, what ``blender -b FILE -c place
--jobs ...`` runs) with jobs that alternate targets and observers of the scene; only the last
job saves the file.  The resident memory after every job is sampled (``/proc/self/status``
VmRSS, read from a wrapper around the command's plan-and-bake call — the jobs themselves run
unchanged).  Prints throughput (jobs/s), peak RSS, and RSS after jobs 10 and 100: no leak
means the latter is within 10 % of the former.  Also how many jobs reused a cached scene
model (``planning.SCENE_MODELS``): the four target/observer pairs repeat, so all but the
first four should; with ``--many-pairs`` twelve pairs cycle and none does.
"""
import argparse
import json
import os
import resource
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import bpy  # noqa: E402

from place_addon import blender as place_blender  # noqa: E402
from place_addon.blender import cli, planning  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--jobs", type=int, default=100)
    ap.add_argument("--scene", default=os.path.join(ROOT, "sample_scenes", "living_room.blend"))
    ap.add_argument("--many-pairs", action="store_true",
                    help="cycle through 12 target/observer pairs, more than the scene-model cache "
                         "holds: every job builds its model (the worst case for memory)")
    args = ap.parse_args()
    print("load:", os.getloadavg())
    bpy.ops.wm.open_mainfile(filepath=args.scene)
    place_blender.register()
    # Targets and observers that exist in the living room; the fax/viewer pair is the scene's own.
    pairs = [("fax", "viewer"), ("fax", "Camera"), ("table", "viewer"), ("shelf", "viewer")]
    if args.many_pairs:
        pairs = [(t, o) for t in ("fax", "table", "shelf", "plant", "armchair", "sofa")
                 for o in ("viewer", "Camera")]
    tmp = tempfile.mkdtemp(prefix="place_batch_")
    jobs = [{"target": pairs[i % len(pairs)][0], "observer": pairs[i % len(pairs)][1]}
            for i in range(args.jobs)]
    jobs[-1]["output"] = os.path.join(tmp, "batch.blend")
    jobs_path = os.path.join(tmp, "jobs.json")
    with open(jobs_path, "w") as fh:
        json.dump(jobs, fh)

    samples, times = [], []
    real = planning.plan_and_bake

    def measured(context, progress=None):
        try:
            return real(context, progress)
        finally:
            samples.append(rss_mb())
            times.append(time.perf_counter())

    planning.plan_and_bake = measured
    rss0 = rss_mb()
    t0 = time.perf_counter()
    try:
        status = cli.run(["--jobs", jobs_path])
    finally:
        planning.plan_and_bake = real
    wall = time.perf_counter() - t0
    n = len(samples)
    print(f"jobs {n}, exit status {status}, wall {wall:.1f} s, throughput {n / wall:.2f} jobs/s, "
          f"median job {1e3 * sorted(b - a for a, b in zip([t0] + times, times))[n // 2]:.0f} ms")
    print(f"RSS before {rss0:.0f} MB; after job 1 {samples[0]:.0f} MB, job 10 {samples[9]:.0f} MB, "
          f"job {n} {samples[-1]:.0f} MB: job {n} / job 10 = {samples[-1] / samples[9]:.3f} "
          f"(no leak: <= 1.10); peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    print("RSS every 10 jobs:", " ".join(f"{samples[i]:.0f}" for i in range(9, n, 10)))
    cache = planning.SCENE_MODELS
    print(f"scene models: {cache.hits} jobs reused one, {cache.misses} built "
          f"(cache of {cache.size}, {len(cache)} held at the end)")
    print("load:", os.getloadavg())
    place_blender.unregister()


if __name__ == "__main__":
    main()
