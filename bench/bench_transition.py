"""CPU time of the locomotion's transition alone (inverse blending onto the arrival, issue 6).

The transition's solve (``synthesis._solve_transition``, one call per step count the walk's
ending tries) is called with the same arguments in every tree that is compared: a capture
run records every call the synthesis makes on the sample scenes' plans and on seeded
locomotion pairs (``bench_locomotion``'s rooms), and replays run those calls alone, timed,
in this tree or in another checkout:

    python bench/bench_transition.py --capture /tmp/calls.pkl [--pairs 40]
    python bench/bench_transition.py --replay /tmp/calls.pkl [--rounds 5]
    python bench/bench_transition.py --baseline DIR [--pairs 40] [--rounds 5] [--processes 3]

``--baseline`` captures in DIR (so both trees replay the baseline's calls), then replays in
fresh processes alternating between DIR and this tree ``--processes`` times; it prints the
median CPU time (``time.process_time``) per call set, the ratio new / old, and whether the
solves' results (cost, landing miss, feet and every step's turn, stride and bend) are
bit-identical, with the landing misses of both when they are not.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _locoset():
    from place_addon.core.pipeline import planner_for
    return planner_for().locoset


def capture(out, n_pairs):
    """Record every ``_solve_transition`` call (the locomotion set and its step families left
    out: replays take their own, so each tree solves with its own tables)."""
    import json
    import numpy as np
    from place_addon.core import humanoid
    from place_addon.core.locomotion import synthesis
    from place_addon.core.locomotion.path import GridClearance
    from place_addon.core.navigation import nav_grid_for_scene
    from place_addon.core.pipeline import plan, task_from_dict
    from place_addon.core.scene import load_scene
    sys.path.insert(0, os.path.join(ROOT, "bench"))
    import bench_locomotion as bl

    locoset = _locoset()
    calls = []
    real = synthesis._solve_transition

    def recording(ls, fams, *args, **kwargs):
        calls.append((label, sorted(fams), args, kwargs))
        return real(ls, fams, *args, **kwargs)
    synthesis._solve_transition = recording
    try:
        for name in ("living_room", "table_objects", "arm_obstacle", "narrow_passage", "short_range",
                     "observers", "moving_target", "urgency"):
            label = name
            path = os.path.join(ROOT, "sample_scenes", f"{name}.json")
            with open(path) as fh:
                data = json.load(fh)
            scene = load_scene(path)
            plan(scene, task_from_dict(data, scene))
        rng = np.random.default_rng(0)
        radius = humanoid.body_radius(locoset.skeleton)
        room_list = list(bl.rooms())
        per_room = int(math.ceil(n_pairs / len(room_list)))
        for name, scene in room_list:
            label = name
            grid = nav_grid_for_scene(scene, body_radius=radius + bl.TRACKING_MARGIN)
            clearance = GridClearance(grid)
            for start, goal, p in bl.sample_pairs(scene, grid, rng, per_room):
                synthesis.synthesize(locoset, p.points, start, goal, clearance, radius + bl.TRACKING_MARGIN)
    finally:
        synthesis._solve_transition = real
    with open(out, "wb") as fh:
        pickle.dump(calls, fh)
    print(f"captured {len(calls)} transition solves")


def replay(path, rounds):
    """Run the recorded calls ``rounds`` times; print a JSON line: CPU ms per round (all
    calls), per label, the results' digest and each call's landing miss."""
    import json
    from place_addon.core.locomotion import synthesis
    with open(path, "rb") as fh:
        calls = pickle.load(fh)
    locoset = _locoset()
    calls = [(label, {f: synthesis._family(locoset, f) for f in feet}, args, kwargs)
             for label, feet, args, kwargs in calls]
    for _, fams, args, kwargs in calls:        # warm-up: the chains' tables, numpy's caches
        synthesis._solve_transition(locoset, fams, *args, **kwargs)
    totals, per_label = [], {}
    for _ in range(rounds):
        t_round = 0.0
        for label, fams, args, kwargs in calls:
            t = time.process_time()
            synthesis._solve_transition(locoset, fams, *args, **kwargs)
            dt = time.process_time() - t
            t_round += dt
            per_label[label] = per_label.get(label, 0.0) + dt / rounds
        totals.append(t_round)
    digest = hashlib.sha256()
    misses = []
    for _, fams, args, kwargs in calls:
        cost, miss, heading_miss, feet, params = synthesis._solve_transition(locoset, fams, *args, **kwargs)
        digest.update(repr((cost, miss, heading_miss, feet, params.tolist())).encode())
        misses.append((miss, heading_miss))
    print(json.dumps({"cpu_ms": [t * 1e3 for t in totals],
                      "per_label_ms": {k: v * 1e3 for k, v in per_label.items()},
                      "digest": digest.hexdigest(), "misses": misses, "calls": len(calls)}))


def _run(tree, *args):
    env = dict(os.environ, PYTHONPATH=tree)
    out = subprocess.run([sys.executable, os.path.abspath(__file__), *args], env=env, cwd=tree,
                         capture_output=True, text=True, check=True).stdout
    return out.strip().splitlines()[-1]


def compare(baseline, n_pairs, rounds, processes):
    import json
    import numpy as np
    calls = os.path.join(tempfile.mkdtemp(prefix="bench-transition-"), "calls.pkl")
    print("load average at start: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    print(_run(baseline, "--capture", calls, "--pairs", str(n_pairs)))
    runs = {"old": [], "new": []}
    for _ in range(processes):
        for key, tree in (("old", baseline), ("new", ROOT)):
            runs[key].append(json.loads(_run(tree, "--replay", calls, "--rounds", str(rounds))))
    med = {k: statistics.median(t for r in v for t in r["cpu_ms"]) for k, v in runs.items()}
    n = runs["old"][0]["calls"]
    print(f"{n} transition solves (sample scenes' plans and {n_pairs} seeded pairs), "
          f"{processes} processes × {rounds} rounds each, CPU ms for all calls (median):")
    print(f"  baseline {med['old']:8.1f}   this tree {med['new']:8.1f}   ratio new/old {med['new'] / med['old']:.3f}")
    labels = runs["old"][0]["per_label_ms"]
    for label in labels:
        o = statistics.median(r["per_label_ms"][label] for r in runs["old"])
        w = statistics.median(r["per_label_ms"][label] for r in runs["new"])
        print(f"    {label:16s} {o:8.1f} → {w:8.1f} ms  ({w / o:.3f})")
    same = runs["old"][0]["digest"] == runs["new"][0]["digest"]
    print(f"  results bit-identical: {'yes' if same else 'NO'}")
    for key in ("old", "new"):
        m = np.array(runs[key][0]["misses"])
        print(f"  {key}: landing miss cm median {np.median(m[:, 0]) * 100:.3f} p95 "
              f"{np.percentile(m[:, 0], 95) * 100:.2f} max {m[:, 0].max() * 100:.2f}; deg median "
              f"{math.degrees(np.median(m[:, 1])):.3f} p95 {math.degrees(np.percentile(m[:, 1], 95)):.2f}; "
              f"over 2 cm / 3°: {int(np.sum((m[:, 0] > 0.02) | (m[:, 1] > math.radians(3))))}; "
              f"over 5 cm / 8°: {int(np.sum((m[:, 0] > 0.05) | (m[:, 1] > math.radians(8))))}")
    if not same:
        a, b = np.array(runs["old"][0]["misses"]), np.array(runs["new"][0]["misses"])
        worse = np.flatnonzero((b[:, 0] > a[:, 0] + 0.005) | (b[:, 1] > a[:, 1] + math.radians(0.5)))
        better = np.flatnonzero((b[:, 0] < a[:, 0] - 0.005) | (b[:, 1] < a[:, 1] - math.radians(0.5)))
        print(f"  calls landing better by over 5 mm / 0.5°: {len(better)}; worse: {len(worse)}"
              + "".join(f"\n    call {i}: {a[i, 0] * 100:.2f} cm {math.degrees(a[i, 1]):.2f}° → "
                        f"{b[i, 0] * 100:.2f} cm {math.degrees(b[i, 1]):.2f}°" for i in worse[:20]))
    print("load average at the end: " + " ".join(f"{v:.2f}" for v in os.getloadavg()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture")
    ap.add_argument("--replay")
    ap.add_argument("--baseline")
    ap.add_argument("--pairs", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--processes", type=int, default=3)
    args = ap.parse_args(argv)
    if args.capture:
        capture(args.capture, args.pairs)
    elif args.replay:
        replay(args.replay, args.rounds)
    elif args.baseline:
        compare(os.path.abspath(args.baseline), args.pairs, args.rounds, args.processes)
    else:
        ap.error("give --capture, --replay or --baseline")


if __name__ == "__main__":
    main()
