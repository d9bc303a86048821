"""Placement benchmark: the whole search (72 orientations, validity, ranking).

    python bench/bench_placement.py [--repeats 30]

Scenes: sample_scenes/living_room.json, sample_scenes/narrow_passage.json and the
seeded 10 m x 10 m room with 30 obstacles. One-time structures (scene BVHs, floor
footprint, clearance grid, navigation field from the start) are built and timed
separately; the search is then repeated and the median time of each part printed,
wall clock and CPU time (the machine is shared), with the load average.

The action is the built-in library's pointing action as the pipeline uses it while
ranking (``pipeline.RankingScreen``): its cheap batched ``screen`` judges every
candidate; the exact synthesis is the pipeline's later, per candidate in rank order.
"""
import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from place_addon.core import placement, scene_builders  # noqa: E402
from place_addon.core.navigation import nav_grid_for_scene, reach_from  # noqa: E402
from place_addon.core.pipeline import RankingScreen, planner_for, task_from_dict  # noqa: E402
from place_addon.core.scene import load_scene, scene_from_dict  # noqa: E402


class _CpuClock:
    """Stands in for ``time`` inside the placement module: its per-part laps in CPU time."""

    perf_counter = staticmethod(time.process_time)


def cpu_parts(scene, action, grid, field, repeats):
    real = placement.time
    placement.time = _CpuClock
    try:
        parts = {}
        for _ in range(repeats):
            for k, v in placement.find_placements(scene, action, grid, field).timings_ms.items():
                parts.setdefault(k, []).append(v)
    finally:
        placement.time = real
    return {k: statistics.median(v) for k, v in parts.items()}


def bench(name, scene, data, planner, repeats):
    action = RankingScreen(planner.action_model(task_from_dict(data, scene)))
    t = time.perf_counter()
    scene.all_bvh  # noqa: B018 - build the cached structure now
    t_bvh = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    grid = nav_grid_for_scene(scene)
    t_grid = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    field = reach_from(grid, scene.demonstrator.position)
    t_field = (time.perf_counter() - t) * 1e3
    placement.find_placements(scene, action, grid, field)  # warm-up
    totals, cpu, parts = [], [], {}
    result = None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        result = placement.find_placements(scene, action, grid, field)
        totals.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
        for k, v in result.timings_ms.items():
            parts.setdefault(k, []).append(v)
    best = result.best
    print(f"{name}: {len(scene.objects)} objects; one-time: scene BVHs {t_bvh:.1f} ms, "
          f"clearance grid {t_grid:.1f} ms, navigation field {t_field:.1f} ms")
    print(f"  search median {statistics.median(totals):.2f} ms (min {min(totals):.2f}, max {max(totals):.2f}) over {repeats} runs; "
          f"CPU median {statistics.median(cpu):.2f} ms; {len(result.candidates)} valid, rejected {result.rejection_counts()}")
    print("  parts (median wall ms): " + ", ".join(
        f"{k} {statistics.median(v):.2f}" for k, v in parts.items() if k != "search"))
    cpu_p = cpu_parts(scene, action, grid, field, repeats)
    print("  parts (median CPU ms):  " + ", ".join(f"{k} {v:.2f}" for k, v in cpu_p.items() if k != "search")
          + f"; search {cpu_p['search']:.2f}")
    if best is not None:
        print(f"  best: position ({best.position[0]:.2f}, {best.position[1]:.2f}), heading {np.degrees(best.heading):.1f} deg, "
              f"neck {best.neck_deg:.1f} deg, visibility {best.visibility_observer:.2f}/{best.visibility_target:.2f}, cost {best.cost:.3f}")
    return statistics.median(totals), statistics.median(cpu)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    planner = planner_for()
    med = []
    for fname in ("living_room.json", "narrow_passage.json"):
        path = os.path.join(ROOT, "sample_scenes", fname)
        with open(path) as f:
            data = json.load(f)
        med.append(bench(fname, load_scene(path), data, planner, args.repeats))
    data = scene_builders.random_room_scene(0)
    med.append(bench("random room (seed 0, 30 obstacles)", scene_from_dict(data), data, planner, args.repeats))
    wall, cpu = zip(*med)
    print(f"median of scene medians: {statistics.median(wall):.2f} ms wall (target <= 20), "
          f"{statistics.median(cpu):.2f} ms CPU")
    print(f"load average (1, 5, 15 min): {', '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
