"""Forward kinematics and coordination microbenchmark.

    python bench/bench_fk.py [--repeats 20]
    python bench/bench_fk.py --baseline DIR [--rounds 3] [--repeats 20]

CPU time (``time.process_time``, medians, ms) of ``kinematics.fk`` and ``fk_joints`` (a hand
and both ankles) on the built-in skeleton and a CMU take (``../shared/mocap/cmu/131_01.bvh``)
at a few frame counts, and of ``coordination.coordinate`` on the inputs the planner hands it
for every sample scene's first leg (captured from a plan).  ``--baseline DIR`` runs the same
worker in the baseline checkout and this tree in fresh processes, alternating ``--rounds``
times, and prints the ratio new / old.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CMU = os.path.join(os.path.dirname(ROOT), "shared", "mocap", "cmu", "131_01.bvh")

_WORKER = r"""
import json, os, sys, time, statistics
import numpy as np
root, cmu, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.path.insert(0, root)
from place_addon.core import kinematics, pipeline
from place_addon.core.bvh import read_bvh
from place_addon.core.pipeline import plan, planner_for, task_from_dict
from place_addon.core.scene import load_scene

def cpu_ms(f):
    runs = []
    for _ in range(repeats):
        t = time.process_time(); f(); runs.append((time.process_time() - t) * 1e3)
    return statistics.median(runs)

out = {}
captured = []
real = pipeline.coordinate
def capture(*a, **k):
    captured.append((a, k))
    return real(*a, **k)
pipeline.coordinate = capture
for name in ("living_room.json", "table_objects.json", "arm_obstacle.json", "narrow_passage.json",
             "short_range.json"):
    path = os.path.join(root, "sample_scenes", name)
    sc = load_scene(path)
    with open(path, encoding="utf-8") as fh:
        task = task_from_dict(json.load(fh), sc)
    n0 = len(captured)
    plan(sc, task)
    a, k = captured[n0]
    out["coordinate " + name.replace(".json", "")] = cpu_ms(lambda: real(*a, **k))
pipeline.coordinate = real
skel_b = planner_for(None).skeleton
cmu_clip = read_bvh(cmu)
rng = np.random.default_rng(0)
for label, skel, clip in (("builtin", skel_b, None), ("cmu", cmu_clip.skeleton, cmu_clip)):
    names = [n for n in ("RightHand", "LeftFoot", "RightFoot", "rhand", "LeftAnkle", "RightAnkle") if skel.has(n)]
    joints = [skel.index(n) for n in names]
    for T in (1, 30, 120, 1247):
        if clip is not None and T <= clip.n_frames:
            root_t, rots = clip.root_translation[:T], clip.rotations[:T]
        else:
            q = rng.normal(size=(T, skel.n_joints, 4))
            rots = q / np.linalg.norm(q, axis=-1, keepdims=True)
            root_t = rng.normal(size=(T, 3))
        out[f"fk {label} T={T}"] = cpu_ms(lambda: kinematics.fk(skel, root_t, rots))
        out[f"fk_joints {label} T={T}"] = cpu_ms(lambda: kinematics.fk_joints(skel, root_t, rots, joints))
print(json.dumps(out))
"""


def run(root, repeats):
    p = subprocess.run([sys.executable, "-c", _WORKER, root, CMU, str(repeats)], cwd=root,
                       capture_output=True, text=True, env={**os.environ, "PYTHONPATH": root})
    if p.returncode:
        raise SystemExit(f"{root}: {p.stderr.strip().splitlines()[-1]}")
    return json.loads(p.stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    trees = {"new": ROOT} if not args.baseline else {"old": os.path.abspath(args.baseline), "new": ROOT}
    got = {k: [] for k in trees}
    loads = []
    for _ in range(args.rounds if args.baseline else 1):
        for label, root in trees.items():
            loads.append(os.getloadavg()[0])
            got[label].append(run(root, args.repeats))
    med = {label: {k: statistics.median(r[k] for r in runs) for k in runs[0]} for label, runs in got.items()}
    print(f"== CPU ms, median of {args.repeats} calls (and of {len(got['new'])} rounds); trees {trees}; "
          f"load average {min(loads):.1f}..{max(loads):.1f}")
    print(f"{'':34s}" + "".join(f"{k:>9s}" for k in trees) + ("  new/old" if args.baseline else ""))
    for k in med["new"]:
        row = "".join(f"{med[t][k]:9.3f}" for t in trees)
        if args.baseline:
            row += f"{med['new'][k] / med['old'][k]:9.2f}"
        print(f"{k:34s}{row}")


if __name__ == "__main__":
    main()
