"""Several observers and urgency: the figures behind the README's sections.

    python bench/bench_observers.py [--repeats 15] [--skip-search]

1. Urgency trade-off curve: for urgency 0, 0.25, 0.5, 0.75, 1 the whole pipeline is run
   on the urgency sample scene, the living room and three seeded 10 x 10 m rooms, and the
   demonstration's walked path length, the neck turn to the (main) observer at the
   chosen placement (and its cost share e_neck), the head rotation of the gaze shift
   from the target to the observer (the metric ``gaze_head_rotation_deg``), the observer's
   visibility at the stroke, the placement's distance from the target and its straight
   distance from the start are printed.
2. Several observers: the placement search with one, two and three observers of the
   observers sample scene (the same room: the first one alone, then two, then all),
   median wall and CPU time over ``--repeats`` runs and the ratio to one observer in
   the same run; then the whole pipeline with two and three observers: each observer's
   visibility and the eye-contact error at its gaze event.

The load average is printed with the timings (the machine is shared).
"""
import argparse
import copy
import math
import os
import statistics
import sys
import time
from dataclasses import replace

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from place_addon.core import scene_builders  # noqa: E402
from place_addon.core.navigation import nav_grid_for_scene, reach_from  # noqa: E402
from place_addon.core.pipeline import RankingScreen, plan, planner_for, task_from_dict  # noqa: E402
from place_addon.core.placement import PlacementOptions, find_placements  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402

URGENCIES = (0.0, 0.25, 0.5, 0.75, 1.0)


def load():
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def trade_off(name, data):
    sc = scene_from_dict(data)
    task = task_from_dict(data, sc)
    print(f"{name}:")
    print("  urgency  walked m  |neck| deg  e_neck  gaze head rot deg  visibility  dist to target m  "
          "dist from start m  rank  ok")
    start = sc.demonstrator.position
    for u in URGENCIES:
        demo = plan(sc, replace(task, urgency=u))
        if not demo.steps:
            print(f"  {u:7.2f}  no demonstration: {demo.reason}")
            continue
        s = demo.steps[0]
        c, m = s.placement, s.metrics
        print(f"  {u:7.2f}  {s.path.length:8.2f}  {abs(c.neck_deg):10.1f}  {c.e_neck:6.3f}  "
              f"{m['gaze_head_rotation_deg']:17.1f}  {m['visibility']:10.2f}  {c.distance:16.2f}  "
              f"{float(np.linalg.norm(c.position - start)):17.2f}  {s.rank:4d}  {demo.ok}")


def search_times(data, repeats):
    planner = planner_for()
    sc = scene_from_dict(data)
    action = RankingScreen(planner.action_model(task_from_dict(data, sc)))
    opt = PlacementOptions(body=replace(PlacementOptions().body, radius=planner.body_radius + 0.05))
    grid = nav_grid_for_scene(sc, opt.body.radius)
    field = reach_from(grid, sc.demonstrator.position)
    find_placements(sc, action, grid, field, opt)        # warm-up (scene BVHs)
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        r = find_placements(sc, action, grid, field, opt)
        wall.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    return statistics.median(wall), statistics.median(cpu), r


def several_observers(repeats):
    full = scene_builders.observers_scene(3)
    variants = []
    one = copy.deepcopy(full)
    del one["observers"]
    one["observer"] = {"name": full["observers"][0]["name"], "eye": full["observers"][0]["eye"]}
    variants.append(("1 observer (west)", one))
    two = copy.deepcopy(full)
    two["observers"] = two["observers"][:2]
    variants.append(("2 observers (west, east)", two))
    variants.append(("3 observers (west, east, north)", full))
    print(f"placement search, observers sample scene, {repeats} runs each (load {load()}):")
    base = None
    for name, d in variants:
        w, c, r = search_times(d, repeats)
        base = base or (w, c)
        b = r.best
        vis = ", ".join(f"{t.name} {t.visibility_observer:.2f}" for t in b.observers)
        print(f"  {name:32s} wall {w:6.2f} ms ({w / base[0]:.2f}x), CPU {c:6.2f} ms ({c / base[1]:.2f}x); "
              f"{len(r.candidates)} valid, rejected {r.rejection_counts()}; best ({b.position[0]:.2f}, "
              f"{b.position[1]:.2f}) sees {vis}")
    print("whole pipeline:")
    for n in (2, 3):
        sc = scene_from_dict(scene_builders.observers_scene(n))
        t = time.perf_counter()
        demo = plan(sc)
        ms = (time.perf_counter() - t) * 1e3
        m = demo.steps[0].metrics
        vis = ", ".join(f"{o['name']} {o['visibility']:.2f}" for o in m["observers"])
        con = ", ".join(f"{g['observer']} {g['error_deg']:.2f} deg at {g['time']:.2f} s" for g in m["observer_gaze"])
        print(f"  {n} observers: ok {demo.ok}, {ms:.0f} ms; visibility {vis}; eye contact {con}; "
              f"stroke gaze error {m['gaze_error_deg']:.2f} deg, pointing {m['pointing_error_deg']:.2f} deg")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--skip-search", action="store_true", help="only the urgency trade-off curve")
    args = ap.parse_args()
    print(f"urgency trade-off (load {load()}):")
    trade_off("urgency sample scene (observer across the table, start north-east)", scene_builders.urgency_scene())
    trade_off("living room", scene_builders.living_room_scene())
    for seed in (0, 1, 2):
        trade_off(f"seeded room {seed} (10 x 10 m, 30 obstacles)", scene_builders.random_room_scene(seed))
    if not args.skip_search:
        several_observers(args.repeats)
    print(f"load average (1, 5, 15 min): {load()}")


if __name__ == "__main__":
    main()
