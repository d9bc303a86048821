"""Navigation benchmark: accessibility of all placement candidates from one field.

    python bench/bench_navigation.py [--seeds 0 1 2] [--repeats 30]

Scene: a 10 m x 10 m room with 30 seeded obstacles (scene_builders.random_room_scene).
Candidates: the 72 placement-model positions around the target (5 degree steps,
d_pref = 1 m). Printed, per seed, as medians over repeats in milliseconds:
one-time structures (footprint, clearance grid), the accessibility of all 72
candidates (one Dijkstra field from the start + one batched query), one full path
(field + extraction + string pulling; also from the field already built) and, in the same run, planning one separate
path per candidate, with the ratio.
"""
import argparse
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from place_addon.core import scene_builders  # noqa: E402
from place_addon.core.navigation import nav_grid_for_scene, plan_path, reach_from  # noqa: E402
from place_addon.core.placement import apply_model, placement_frame  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402


CPU = {}


def timed(fn, repeats, key=None):
    """Median wall-clock ms; the median process CPU ms goes to CPU[key] (the machine
    may be shared, CPU time is less disturbed by other processes)."""
    out, times, cpu = None, [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        times.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    if key:
        CPU[key] = statistics.median(cpu)
    return out, statistics.median(times)


def run(seed, repeats):
    data = scene_builders.random_room_scene(seed=seed, n_obstacles=30)
    t = time.perf_counter()
    scene = scene_from_dict(data)
    fp = scene.walk_obstacles_2d()
    t_fp = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    grid = nav_grid_for_scene(scene)
    t_grid = (time.perf_counter() - t) * 1e3
    start = scene.demonstrator.position
    frame = placement_frame(scene)
    z = frame.z_heading + np.radians(np.arange(72) * 5.0)
    cands = apply_model(frame.origin, z, scene.observer.eye[:2], np.full(72, 1.0)).position

    field, t_field = timed(lambda: reach_from(grid, start), repeats, 'field')
    reach, t_query = timed(lambda: field.query(cands), repeats, 'query')
    _, t_access = timed(lambda: reach_from(grid, start).query(cands), repeats, 'access')
    ok = np.nonzero(reach.reachable)[0]
    goal = cands[ok[np.argmax(reach.length[ok])]] if ok.size else cands[0]
    path, t_path = timed(lambda: plan_path(grid, start, goal), repeats, 'path')
    _, t_path_field = timed(lambda: field.path_to(goal), repeats, 'path_to')
    per_cand_reps = max(3, repeats // 10)
    _, t_each = timed(lambda: [plan_path(grid, start, c) for c in cands], per_cand_reps, 'each')

    print(f"seed {seed}: {len(scene.objects)} objects, footprint {len(fp)} triangles, grid {grid.shape[1]}x{grid.shape[0]} "
          f"cells of {grid.cell * 100:.0f} cm, {int(grid.free.sum())} free")
    print(f"  one-time: footprint {t_fp:.1f} ms, clearance grid + graph {t_grid:.1f} ms")
    print(f"  accessibility of {len(cands)} candidates: {t_access:.2f} ms "
          f"(Dijkstra field {t_field:.2f} ms + batched query {t_query:.2f} ms); {ok.size} reachable")
    print(f"  one full path (field + extraction + smoothing): {t_path:.2f} ms, "
          f"{path.length:.2f} m, {len(path.points)} vertices, min clearance {path.min_clearance:.3f} m; "
          f"from the accessibility field already built: {t_path_field:.2f} ms")
    print(f"  one path per candidate ({len(cands)} paths): {t_each:.1f} ms "
          f"-> {t_each / t_access:.0f}x slower than the single-field accessibility query")
    print(f"  CPU time (median ms): accessibility {CPU['access']:.2f} (field {CPU['field']:.2f}, query {CPU['query']:.2f}), "
          f"one path {CPU['path']:.2f} (from the field {CPU['path_to']:.2f}), one path per candidate {CPU['each']:.1f}")
    return t_access, t_path, t_each, CPU['access'], CPU['path'], CPU['each']


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    rows = [run(s, args.repeats) for s in args.seeds]
    acc, path, each, c_acc, c_path, c_each = (statistics.median(c) for c in zip(*rows))
    print(f"median over seeds, wall clock: accessibility {acc:.2f} ms (target <= 5), one path {path:.2f} ms (target <= 10), "
          f"per-candidate planning {each:.1f} ms (ratio {each / acc:.0f}x)")
    print(f"median over seeds, CPU time:   accessibility {c_acc:.2f} ms, one path {c_path:.2f} ms, "
          f"per-candidate planning {c_each:.1f} ms (ratio {c_each / c_acc:.0f}x)")
    print(f"load average (1, 5, 15 min): {', '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
