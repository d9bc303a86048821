"""Action synthesis benchmark (paper §6, issue 4).

    python bench/bench_action.py [--repeats 50]

1. Inverse blending for one target (``BlendedAction.solve``: the stroke weights of the
   built-in pointing cluster, no scene): median over repeats, for a fixed target and
   for a seeded set of 50 targets around the body (one solve each).
2. Synthesis with collision avoidance in the Fig. 20-style lamp scene
   (``sample_scenes/fig20_lamp.py``): median over repeats of the whole
   ``synthesize`` (inverse blending, exact mesh checks, avoidance, the output clip),
   with the count of mesh checks.  The scene's obstacle model (BVH, surface spheres)
   is built once per scene and timed separately, as the placement search reuses it.
3. For reference: the same synthesis with the lamp moved away (the common case of a
   feasibility query: one batched mesh check, no avoidance).

Wall-clock medians (``time.perf_counter``) on this machine in this run; the load
average is printed because the machine may be shared.
"""
import argparse
import math
import os
import statistics
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from place_addon.core.action import BlendedAction  # noqa: E402
from place_addon.core.builtin_library import load_builtin_library  # noqa: E402
from place_addon.core.placement import Stance  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402
from sample_scenes import fig20_lamp  # noqa: E402


def median_ms(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")

    t = time.perf_counter()
    lib = load_builtin_library()
    pointing = BlendedAction.from_library(lib)
    right = BlendedAction.from_library(lib, hand="right")
    print(f"library load + cluster alignment: {1e3 * (time.perf_counter() - t):.0f} ms "
          f"({pointing.clusters['right'].n_examples} examples per hand, "
          f"{pointing.clusters['right'].n_frames} frames)")

    # 1. inverse blending
    stance = Stance(np.array([0.0, 0.0]), -0.5 * math.pi)
    target = np.array([-0.6, -1.4, 1.1])
    ms_one = median_ms(lambda: pointing.solve(stance, target), args.repeats)
    sol = pointing.solve(stance, target)
    rng = np.random.default_rng(5)
    targets = []
    for _ in range(50):
        a = stance.heading + math.radians(rng.uniform(-90, 90))
        d = rng.uniform(0.5, 3.0)
        targets.append(np.array([d * math.cos(a), d * math.sin(a), rng.uniform(0.0, 2.0)]))
    times, errs = [], []
    for tg in targets:
        t = time.perf_counter()
        s = pointing.solve(stance, tg)
        times.append(time.perf_counter() - t)
        if s.covered:
            errs.append(s.residual_deg)
    ms_set = 1e3 * statistics.median(times)
    print(f"inverse blending, one target: median {ms_one:.2f} ms (target ≤ 5 ms) "
          f"[{'OK' if ms_one <= 5.0 else 'SLOW'}], error {sol.residual_deg:.4f}°, "
          f"{sol.nfev} model evaluations")
    print(f"inverse blending, 50 targets: median {ms_set:.2f} ms, max {1e3 * max(times):.1f} ms "
          f"(targets the cluster cannot address try both hands and a convex fallback); "
          f"max error over the {len(errs)} covered ones {max(errs):.3f}°")

    # 2. collision avoidance in the Fig. 20-style scene
    scene = scene_from_dict(fig20_lamp.scene_dict())
    st20, tg20 = fig20_lamp.stance(), np.array(fig20_lamp.TARGET)
    t = time.perf_counter()
    right.synthesize(st20, tg20, scene)      # samples the surface spheres where the arm comes
    print(f"first synthesis (samples the obstacle spheres near the arm, cached per scene): "
          f"{1e3 * (time.perf_counter() - t):.1f} ms")
    ms_avoid = median_ms(lambda: right.synthesize(st20, tg20, scene), args.repeats)
    r = right.synthesize(st20, tg20, scene)
    print(f"synthesis with collision avoidance (Fig. 20 lamp): median {ms_avoid:.1f} ms "
          f"(target ≤ 30 ms) [{'OK' if ms_avoid <= 30.0 else 'SLOW'}]")
    print(f"    mesh checks {r.mesh_checks} arm poses in {r.mesh_queries} BVH queries, "
          f"{r.adjusted_frames} adjustments; clearance {r.clearance_before * 100:.1f} cm → "
          f"{r.min_clearance * 100:.1f} cm, stroke error {r.residual_deg:.3f}°, "
          f"deformation {r.deformation * 100:.1f} cm, feasible {r.feasible}")
    raw = right.synthesize(st20, tg20, scene, avoid=False)
    ms_raw = median_ms(lambda: right.synthesize(st20, tg20, scene, avoid=False), args.repeats)
    print(f"same without avoidance: median {ms_raw:.1f} ms, {raw.mesh_checks} mesh checks")

    # 3. a clear scene: the usual feasibility query
    far = fig20_lamp.scene_dict()
    for o in far["objects"]:
        o["vertices"] = (np.asarray(o["vertices"]) + np.array([5.0, 0.0, 0.0])).tolist()
    far_scene = scene_from_dict(far)
    right.feasible(st20, tg20, far_scene)                          # BVH built once per scene
    ms_far = median_ms(lambda: right.feasible(st20, tg20, far_scene), args.repeats)
    print(f"feasibility query with the lamp out of the way: median {ms_far:.1f} ms")


if __name__ == "__main__":
    main()
