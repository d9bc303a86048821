"""Placement benchmark: the whole search (72 orientations, validity, ranking).

    python bench/bench_placement.py [--repeats 30]

Scenes: sample_scenes/living_room.json, sample_scenes/narrow_passage.json and the
seeded 10 m x 10 m room with 30 obstacles. One-time structures (scene BVHs, floor
footprint, clearance grid, navigation field from the start) are built and timed
separately; the search is then repeated and the median time of each part printed.

The action module (issue 4) is not part of this benchmark: a reach-limited
pointing stand-in defined below answers feasibility, so the figures measure the
placement search itself.
"""
import argparse
import os
import statistics
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from place_addon.core import scene_builders  # noqa: E402
from place_addon.core.navigation import nav_grid_for_scene, reach_from  # noqa: E402
from place_addon.core.placement import Feasibility, find_placements  # noqa: E402
from place_addon.core.scene import load_scene, scene_from_dict  # noqa: E402


class ReachLimitedPointing:
    """Benchmark stand-in for the action module: feasible within arm's reach."""

    def __init__(self, preferred=1.0, max_reach=1.6):
        self.preferred, self.max_reach = preferred, max_reach

    def preferred_distance(self, target_xyz):
        return self.preferred

    def feasible(self, stance, target_xyz, scene):
        d = float(np.linalg.norm(np.asarray(target_xyz)[:2] - stance.position))
        ok = d <= self.max_reach
        return Feasibility(ok, 0.0, False, "" if ok else f"target {d:.2f} m away, beyond reach")


def bench(name, scene, repeats):
    action = ReachLimitedPointing()
    t = time.perf_counter()
    scene.sight_bvh, scene.all_bvh  # noqa: B018 - build the cached structures now
    t_bvh = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    grid = nav_grid_for_scene(scene)
    t_grid = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    field = reach_from(grid, scene.demonstrator.position)
    t_field = (time.perf_counter() - t) * 1e3
    find_placements(scene, action, grid, field)  # warm-up
    totals, cpu, parts = [], [], {}
    result = None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        result = find_placements(scene, action, grid, field)
        totals.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
        for k, v in result.timings_ms.items():
            parts.setdefault(k, []).append(v)
    best = result.best
    print(f"{name}: {len(scene.objects)} objects; one-time: scene BVHs {t_bvh:.1f} ms, "
          f"clearance grid {t_grid:.1f} ms, navigation field {t_field:.1f} ms")
    print(f"  search median {statistics.median(totals):.2f} ms (min {min(totals):.2f}, max {max(totals):.2f}) over {repeats} runs; "
          f"CPU median {statistics.median(cpu):.2f} ms; {len(result.candidates)} valid, rejected {result.rejection_counts()}")
    print("  parts (median ms): " + ", ".join(
        f"{k} {statistics.median(v):.2f}" for k, v in parts.items() if k != "search"))
    if best is not None:
        print(f"  best: position ({best.position[0]:.2f}, {best.position[1]:.2f}), heading {np.degrees(best.heading):.1f} deg, "
              f"neck {best.neck_deg:.1f} deg, visibility {best.visibility_observer:.2f}/{best.visibility_target:.2f}, cost {best.cost:.3f}")
    return statistics.median(totals)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    med = []
    for fname in ("living_room.json", "narrow_passage.json"):
        med.append(bench(fname, load_scene(os.path.join(ROOT, "sample_scenes", fname)), args.repeats))
    med.append(bench("random room (seed 0, 30 obstacles)", scene_from_dict(scene_builders.random_room_scene(0)), args.repeats))
    print(f"median of scene medians: {statistics.median(med):.2f} ms (target <= 20)")


if __name__ == "__main__":
    main()
