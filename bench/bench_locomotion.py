"""Locomotion quality and speed (issue 6): seeded start/placement pairs in open and cluttered rooms.

Prints distributions (median, 95th percentile, max) of arrival error, foot skate,
body clearance, join continuity and path deviation, the synthesis time for 6–8 m
paths, and how the cost grows with path length.  Run from the repository root:

    python bench/bench_locomotion.py [--pairs 120] [--library FILE] [--cmu]
    python bench/bench_locomotion.py --baseline DIR [--rounds 30] [--repeats 3]

``--baseline DIR``: only the path-length timing, for DIR's ``place_addon`` and this tree's,
in one persistent worker per tree taking turns every round (``--repeats`` runs of every
case per turn), so the machine's speed changes hit both alike: CPU medians and the ratio
new / old.  (The same code measures 1.6x apart minutes apart on the shared machine.)
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

# --timing-worker TREE: time TREE's place_addon (the bench's own code drives both trees alike).
_TREE = sys.argv[sys.argv.index("--timing-worker") + 1] if "--timing-worker" in sys.argv else \
    os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _TREE)

from place_addon.core import humanoid  # noqa: E402
from place_addon.core.library import load_library  # noqa: E402
from place_addon.core.locomotion.path import GridClearance  # noqa: E402
from place_addon.core.locomotion.pieces import LocomotionSet  # noqa: E402
from place_addon.core.locomotion.quality import measure  # noqa: E402
from place_addon.core.locomotion.synthesis import synthesize  # noqa: E402
from place_addon.core.navigation import nav_grid_for_scene, plan_path  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402
from place_addon.core.scene_builders import random_room_scene, scene_dict, walls_objects  # noqa: E402

DEFAULT_LIBRARY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                               "place_addon", "data", "builtin_library.npz")
TRACKING_MARGIN = 0.03


def legs_for(skeleton):
    from place_addon.core.importer import find_roles
    from place_addon.core.locomotion.pieces import leg_chains
    roles = find_roles(skeleton)
    return leg_chains(skeleton, (roles.left_ankle, roles.right_ankle))


def open_room(size=10.0):
    return scene_from_dict(scene_dict(walls_objects((0.0, 0.0), (size, size)),
                                      target=("t", (size / 2, size / 2, 1.0)),
                                      observer=("o", (1.0, 1.0, 1.6)),
                                      demonstrator=((1.0, 2.0), 0.0)))


def rooms():
    yield "open", open_room()
    for seed in range(4):
        yield f"cluttered{seed}", scene_from_dict(random_room_scene(seed=seed, n_obstacles=30))


def sample_pairs(scene, grid, rng, n, min_dist=1.0):
    lo, hi = scene.bounds_xy()
    pairs = []
    tries = 0
    while len(pairs) < n and tries < 50 * n:
        tries += 1
        a = rng.uniform(lo + 0.5, hi - 0.5)
        b = rng.uniform(lo + 0.5, hi - 0.5)
        if np.linalg.norm(a - b) < min_dist or not grid.points_clear(np.array([a, b])).all():
            continue
        path = plan_path(grid, a, b)
        if not path.ok:
            continue
        pairs.append(((float(a[0]), float(a[1]), float(rng.uniform(-math.pi, math.pi))),
                      (float(b[0]), float(b[1]), float(rng.uniform(-math.pi, math.pi))), path))
    return pairs


def stats(values):
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)])
    if not len(v):
        return "n/a"
    return f"median {np.median(v):7.2f}  p95 {np.percentile(v, 95):7.2f}  max {v.max():7.2f}"


def feet_on_floor(library, locoset):
    """Foot joints and their standing heights for contact detection: the importer's
    measured standing heights when the library records them (a capture's rest pose need
    not stand on the floor), else the ankles at their rest-pose heights."""
    recorded = library.provenance.get("foot_floor_offsets") if library.provenance else None
    if recorded:
        names = [n for n in recorded if locoset.skeleton.has(n)]
        return names, np.array([recorded[n] for n in names], dtype=float)
    names = [leg[2] for leg in locoset.legs]
    rest, _ = locoset.skeleton.rest_world()
    return names, rest[locoset.skeleton.indices(names), 2]


def quality(locoset, n_pairs, seed=0, feet=None):
    rng = np.random.default_rng(seed)
    radius = humanoid.body_radius(locoset.skeleton)
    foot_joints, floor_offsets = feet if feet is not None else (None, None)
    rows = []
    room_list = list(rooms())
    per_room = int(math.ceil(n_pairs / len(room_list)))
    for name, scene in room_list:
        grid = nav_grid_for_scene(scene, body_radius=radius + TRACKING_MARGIN)
        clearance = GridClearance(grid)
        for start, goal, path in sample_pairs(scene, grid, rng, per_room):
            t, c = time.perf_counter(), time.process_time()
            res = synthesize(locoset, path.points, start, goal, clearance, radius + TRACKING_MARGIN)
            dt, dc = (time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3
            m = measure(res, locoset, goal, scene=scene, path=path.points, clearance=clearance,
                        body_radius=radius, foot_joints=foot_joints, floor_offsets=floor_offsets)
            m.update(room=name, ms=dt, cpu_ms=dc, length=path.length, warnings=len(res.warnings),
                     warning_text="; ".join(res.warnings), pair=len(rows))
            rows.append(m)
    return rows


def report(rows, label):
    print(f"\n== {label}: {len(rows)} start/placement pairs "
          f"({sum(r['mode'] == 'regular' for r in rows)} regular, "
          f"{sum(r['mode'] == 'short_range' for r in rows)} short range)")
    for key, unit in (("arrival_cm", "cm"), ("arrival_deg", "deg"), ("skate_cm", "cm / contact"),
                      ("skate_max_cm", "cm worst contact"), ("lowest_foot_cm", "cm (feet vs floor)"),
                      ("clearance_m", "m (min body clearance)"), ("path_deviation_cm", "cm (walk steps)"),
                      ("corridor_excess_cm", "cm (walk-step deviation minus the path's free margin; ≤ 0 ok)"),
                      ("corridor_disk_excess_cm", "cm (outside every path point's certified disk; ≤ 0 ok)"),
                      ("corridor_free_excess_cm", "cm (root closer than the body radius or outside every "
                                                  "path point's free disk; ≤ 0 ok)"),
                      ("arm_corridor_excess_cm", "cm (arm capsules outside the certified disks; ≤ 0 ok)"),
                      ("root_speed_jump", "m/s at joins"), ("root_speed_jump_inside", "m/s inside clips"),
                      ("angular_velocity_jump", "rad/s at joins"),
                      ("angular_velocity_jump_inside", "rad/s inside clips"), ("ms", "ms wall"),
                      ("cpu_ms", "ms CPU")):
        print(f"  {key:30s} {stats([r.get(key) for r in rows])}  {unit}")
    low = [r["clearance_m"] for r in rows if "clearance_m" in r]
    print(f"  penetrating pairs: {sum(c < 0 for c in low)} of {len(low)}"
          + "".join(f"\n    pair {r['pair']} ({r['room']}, {r['mode']}, {r['length']:.2f} m): "
                    f"{r['clearance_m'] * 100:.1f} cm ({r['clearance_joint']})"
                    for r in rows if r.get("clearance_m", 0.0) < 0))
    out = [r["corridor_excess_cm"] for r in rows if "corridor_excess_cm" in r]
    print(f"  pairs leaving the corridor: {sum(e > 0 for e in out)} of {len(out)}"
          + "".join(f"\n    pair {r['pair']} ({r['room']}): {r['corridor_excess_cm']:.1f} cm beyond a "
                    f"{r['corridor_margin_cm']:.1f} cm margin"
                    for r in rows if r.get("corridor_excess_cm", 0.0) > 0))
    disk = [r["corridor_disk_excess_cm"] for r in rows if "corridor_disk_excess_cm" in r]
    print(f"  pairs outside the certified disks: {sum(e > 0 for e in disk)} of {len(disk)}")
    free = [r for r in rows if "corridor_free_excess_cm" in r]
    print(f"  pairs leaving the free corridor: {sum(r['corridor_free_excess_cm'] > 0 for r in free)} of {len(free)}"
          + "".join(f"\n    pair {r['pair']} ({r['room']}): {r['corridor_free_excess_cm']:.1f} cm"
                    for r in free if r["corridor_free_excess_cm"] > 0))
    arms = [r["arm_corridor_excess_cm"] for r in rows if "arm_corridor_excess_cm" in r]
    print(f"  pairs whose arms leave the certified disks: {sum(e > 0 for e in arms)} of {len(arms)}"
          + "".join(f"\n    pair {r['pair']} ({r['room']}): {r['arm_corridor_joint']} "
                    f"{r['arm_corridor_excess_cm']:.1f} cm outside"
                    for r in rows if r.get("arm_corridor_excess_cm", 0.0) > 0))
    print(f"  pairs with warnings: {sum(r['warnings'] > 0 for r in rows)}")
    worst = max(rows, key=lambda r: r["arrival_cm"])
    print(f"  largest arrival error: pair {worst['pair']} ({worst['room']}, {worst['mode']}, "
          f"{worst['length']:.2f} m path): {worst['arrival_cm']:.1f} cm; {worst['warning_text'] or 'no warning'}"
          f"  (tools/render_trail.py --bench-pair {worst['pair']} --pairs N draws it)")


LENGTHS = (2.0, 5.0, 7.0, 10.0, 20.0)
ARRIVALS = (("turned 90°", math.pi / 2), ("straight", 0.0))


def timing(locoset, repeats=15, goal_heading=math.pi / 2):
    """Synthesis time on straight corridors of 2–20 m, arriving turned by ``goal_heading``.
    The lengths are timed in turns (round robin, ``repeats`` rounds after a warm-up) so
    load changes on a shared machine touch every length alike; medians of wall and CPU
    time, and a least-squares line through the CPU medians (linear growth: a flat cost per
    metre).  A turned arrival may take a second walk (or more departure/arrival pairs)
    at some lengths, which shows as a bump: the straight arrival isolates the growth."""
    lengths = LENGTHS
    cases = []
    for length in lengths:
        path = np.array([[0.0, 0.0], [length, 0.0]])
        cases.append((path, (0.0, 0.0, 0.0), (length, 0.0, goal_heading)))
        synthesize(locoset, *cases[-1])
    wall = {L: [] for L in lengths}
    cpu = {L: [] for L in lengths}
    for _ in range(repeats):
        for length, case in zip(lengths, cases):
            t, c = time.perf_counter(), time.process_time()
            synthesize(locoset, *case)
            wall[length].append(time.perf_counter() - t)
            cpu[length].append(time.process_time() - c)
    print(f"\n== synthesis time against path length (straight corridor, arriving turned by "
          f"{math.degrees(goal_heading):.0f}°, median of {repeats} round-robin runs, one warm-up)")
    med = np.array([np.median(cpu[L]) * 1e3 for L in lengths])
    slope, intercept = np.polyfit(lengths, med, 1)
    fit = slope * np.array(lengths) + intercept
    r2 = 1.0 - np.sum((med - fit) ** 2) / max(np.sum((med - med.mean()) ** 2), 1e-12)
    for k, length in enumerate(lengths):
        w = np.median(wall[length]) * 1e3
        extra = "" if k == 0 else \
            f", {(med[k] - med[k - 1]) / (length - lengths[k - 1]):5.2f} ms per further metre"
        print(f"  {length:5.1f} m: {w:7.2f} ms wall, {med[k]:7.2f} ms CPU "
              f"(p95 {np.percentile(cpu[length], 95) * 1e3:6.2f}){extra}")
    print(f"  linear fit of the CPU medians: {intercept:5.2f} ms + {slope:5.2f} ms/m  (R² {r2:.3f})")


def _timing_cases():
    return {(length, label): (np.array([[0.0, 0.0], [length, 0.0]]), (0.0, 0.0, 0.0), (length, 0.0, heading))
            for length in LENGTHS for label, heading in ARRIVALS}


def timing_worker():
    """Serve ``--baseline`` (see the module doc): after one warm-up of every case, each stdin
    line N runs every case N times and prints their CPU ms as one JSON line."""
    import json
    lib = load_library(DEFAULT_LIBRARY)
    locoset = LocomotionSet.from_library(lib, legs_for(lib.skeleton))
    cases = _timing_cases()
    for case in cases.values():
        synthesize(locoset, *case)
    print("ready", flush=True)
    for line in sys.stdin:
        out = {f"{length:g}|{label}": [] for length, label in cases}
        for _ in range(int(line)):
            for (length, label), case in cases.items():
                c = time.process_time()
                synthesize(locoset, *case)
                out[f"{length:g}|{label}"].append((time.process_time() - c) * 1e3)
        print(json.dumps(out), flush=True)


def timing_against(baseline, rounds, repeats):
    """The path-length timing of ``baseline``'s tree and this one, alternating (module doc)."""
    import json
    import statistics
    import subprocess
    trees = {"old": os.path.abspath(baseline), "new": _TREE}
    workers = {}
    for label, root in trees.items():
        workers[label] = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "--timing-worker", root], cwd=root, text=True,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env={**os.environ, "PYTHONPATH": root})
        if workers[label].stdout.readline().strip() != "ready":
            raise SystemExit(f"{label} ({root}): the timing worker did not start")
    times = {label: {} for label in trees}
    loads = []
    for r in range(rounds):
        for label in ("old", "new") if r % 2 == 0 else ("new", "old"):
            loads.append(os.getloadavg()[0])
            w = workers[label]
            w.stdin.write(f"{repeats}\n")
            w.stdin.flush()
            for key, values in json.loads(w.stdout.readline()).items():
                times[label].setdefault(key, []).extend(values)
    for w in workers.values():
        w.stdin.close()
        w.wait()
    print(f"== synthesis CPU ms against {trees['old']}: {rounds} alternating rounds x {repeats} runs "
          f"per case and tree, medians (load {min(loads):.2f}-{max(loads):.2f})")
    for label, _ in ARRIVALS:
        print(f"  arriving {label}:")
        for length in LENGTHS:
            key = f"{length:g}|{label}"
            old, new = statistics.median(times["old"][key]), statistics.median(times["new"][key])
            print(f"    {length:5.1f} m: base {old:7.2f}  new {new:7.2f}  ratio {new / old:.3f}")


def tuck_cost(locoset, repeats=30):
    """CPU time of one arm-tuck pass (:func:`~place_addon.core.locomotion.armswing.tuck_arms`,
    run before the clearance repair and after each push) on the synthesised walk of an open
    room (no arm needs tucking) and of the narrow-passage sample scene (0.6 m gap), beside
    the whole synthesis' time; median of ``repeats``."""
    from place_addon.core.locomotion import armswing, synthesis
    from place_addon.core.navigation import straighten_narrow_passages
    from place_addon.core.scene_builders import narrow_passage_scene
    radius = humanoid.body_radius(locoset.skeleton)
    print(f"\n== arm tuck cost (median of {repeats}, CPU)")
    cases = (("open room, 7 m", open_room(), (1.0, 1.0, 0.0), (8.0, 1.5, 0.0)),
             ("narrow passage, 0.6 m gap", scene_from_dict(narrow_passage_scene(gap=0.6)),
              (2.0, 1.0, math.pi / 2), (4.5, 4.6, math.pi / 2)))
    for label, scene, start, goal in cases:
        grid = nav_grid_for_scene(scene, body_radius=radius + TRACKING_MARGIN)
        clearance = GridClearance(grid)
        path = straighten_narrow_passages(grid, plan_path(grid, start[:2], goal[:2])).points
        calls = []
        real = synthesis.tuck_arms

        def counted(clip, ls, field, slack):
            t = time.process_time()
            out = real(clip, ls, field, slack)
            calls.append((time.process_time() - t, out is not clip))
            return out
        synthesis.tuck_arms = counted
        try:
            synth = []
            for _ in range(max(3, repeats // 10)):
                calls.clear()
                t = time.process_time()
                res = synthesize(locoset, path, start, goal, clearance, radius + TRACKING_MARGIN)
                synth.append(time.process_time() - t)
            per_synthesis = list(calls)
        finally:
            synthesis.tuck_arms = real
        one = []
        for _ in range(repeats):
            t = time.process_time()
            armswing.tuck_arms(res.clip, locoset, clearance, synthesis.CAPSULE_SLACK)
            one.append(time.process_time() - t)
        print(f"  {label:26s}: {np.median(one) * 1e3:5.2f} ms per pass on the final motion, "
              f"{len(per_synthesis)} passes ({sum(c for _, c in per_synthesis)} tucking) costing "
              f"{sum(t for t, _ in per_synthesis) * 1e3:5.2f} ms of a {np.median(synth) * 1e3:6.1f} ms synthesis")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=120)
    ap.add_argument("--library", default=DEFAULT_LIBRARY)
    ap.add_argument("--cmu", action="store_true", help="also build a library from ../shared/mocap/cmu")
    ap.add_argument("--baseline", help="another checkout: time both trees' paths in turns (only that)")
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--timing-worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.timing_worker:
        return timing_worker()
    if args.baseline:
        return timing_against(args.baseline, args.rounds, args.repeats)
    print("load average at start: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    t = time.perf_counter()
    lib = load_library(args.library)
    locoset = LocomotionSet.from_library(lib, legs_for(lib.skeleton))
    print(f"library {os.path.basename(args.library)}: prepared in {(time.perf_counter() - t) * 1e3:.0f} ms "
          f"({len(locoset.departures)} departures, {len(locoset.arrivals)} arrivals, "
          f"{len(locoset.steps)} walk steps, {len(locoset.short_range)} short-range clips)")
    report(quality(locoset, args.pairs, feet=feet_on_floor(lib, locoset)),
           "built-in library" if args.library == DEFAULT_LIBRARY else args.library)
    timing(locoset)
    timing(locoset, goal_heading=0.0)
    tuck_cost(locoset)
    if args.cmu:
        from place_addon.core.importer import import_bvh_folder
        folder = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                              "shared", "mocap", "cmu")
        cmu = import_bvh_folder(folder).library
        cset = LocomotionSet.from_library(cmu, legs_for(cmu.skeleton))
        feet = feet_on_floor(cmu, cset)
        print(f"CMU contacts: {', '.join(feet[0])} standing at "
              f"{', '.join(f'{h * 100:.1f}' for h in feet[1])} cm (the importer's measurement)")
        report(quality(cset, max(20, args.pairs // 4), seed=1, feet=feet),
               "library imported from CMU 131_01/131_02")
    print("\nload average at the end: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))


if __name__ == "__main__":
    main()
