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
4. The pipeline's action stage on every sample scene: the ``solve`` and ``synthesize``
   calls one warm ``plan()`` makes (recorded here, in this tree's pipeline), replayed
   ``--repeats`` times in a fresh process; CPU median per scene (``time.process_time``),
   with the synthesis's adjustments and mesh checks.  ``--baseline DIR``: the same calls
   replayed on another checkout too, alternating ``--rounds`` times, and the ratio new / old.
5. The placement's action screen (``BlendedAction.screen``) on every sample scene: the calls
   one warm ``plan()`` makes (every candidate stance, then the perturbations of colliding
   ones), replayed the same way; CPU median per scene and, with ``--baseline``, whether both
   trees give the same verdicts (accepted, colliding, reasons) on every stance.
   ``--screen-only`` runs only this.

Wall-clock medians (``time.perf_counter``) on this machine in this run for 1–3, CPU time
for 4; the load average is printed because the machine may be shared.
"""
import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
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


SAMPLES = ("living_room", "table_objects", "arm_obstacle", "narrow_passage", "short_range")


def record_stage_calls():
    """``{scene: [call, ...]}``: the action calls of one warm ``plan()`` per sample scene, as
    ``["solve", x, y, heading, target, floor_z]`` or ``["synthesize", x, y, heading, target]``."""
    from place_addon.core import pipeline
    from place_addon.core.scene import load_scene
    calls = {}
    solve, synthesize = BlendedAction.solve, BlendedAction.synthesize

    def rec_solve(self, stance, target_xyz, hand=None, floor_z=0.0, **kwargs):
        calls[current].append(["solve", *map(float, stance.position), float(stance.heading),
                               list(map(float, target_xyz)), float(floor_z)])
        return solve(self, stance, target_xyz, hand, floor_z, **kwargs)

    def rec_synthesize(self, stance, target_xyz, scene=None, *args, **kwargs):
        calls[current].append(["synthesize", *map(float, stance.position), float(stance.heading),
                               list(map(float, target_xyz))])
        return synthesize(self, stance, target_xyz, scene, *args, **kwargs)

    for name in SAMPLES:
        path = os.path.join(ROOT, "sample_scenes", f"{name}.json")
        sc = load_scene(path)
        with open(path, encoding="utf-8") as fh:
            task = pipeline.task_from_dict(json.load(fh), sc)
        pipeline.plan(sc, task)                       # cold: scene structures cached
        current = name
        calls[name] = []
        BlendedAction.solve, BlendedAction.synthesize = rec_solve, rec_synthesize
        try:
            pipeline.plan(sc, task)
        finally:
            BlendedAction.solve, BlendedAction.synthesize = solve, synthesize
    return calls


# The replays' common start: the tree, the recorded calls, the action model and, per scene, its model.
_REPLAY_HEAD = """
import json, os, statistics, sys, time
import numpy as np
root, calls_file, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.path.insert(0, root)
from place_addon.core.action import BlendedAction
from place_addon.core.builtin_library import load_builtin_library
from place_addon.core.placement import Stance
from place_addon.core.scene import load_scene
act = BlendedAction.from_library(load_builtin_library())
calls = json.load(open(calls_file))
out = {}
for name, cs in calls.items():
    sc = load_scene(os.path.join(root, "sample_scenes", name + ".json"))
"""

# One process on one tree: the recorded calls replayed (once cold, then ``repeats`` times).
_REPLAY = _REPLAY_HEAD + """
    def run():
        info = []
        for c in cs:
            st = Stance(np.array(c[1:3]), c[3])
            if c[0] == "solve":
                act.solve(st, np.array(c[4]), floor_z=c[5])
            else:
                r = act.synthesize(st, np.array(c[4]), sc)
                info.append((r.hand, r.feasible, r.adjusted_frames, r.mesh_checks))
        return info
    run()
    times = []
    for _ in range(repeats):
        t = time.process_time()
        info = run()
        times.append((time.process_time() - t) * 1e3)
    out[name] = {"ms": statistics.median(times), "synth": info}
print(json.dumps(out))
"""


def _replayed(script, calls, trees, repeats, rounds):
    """``script`` run on the recorded ``calls`` in a fresh process per tree, the trees taking
    turns ``rounds`` times: every run's output per tree label, and the load before each run."""
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as fh:
        json.dump(calls, fh)
    got = {label: [] for label in trees}
    loads = []
    try:
        for _ in range(rounds):
            for label, root in trees.items():
                loads.append(os.getloadavg()[0])
                p = subprocess.run([sys.executable, "-c", script, root, fh.name, str(repeats)], cwd=root,
                                   capture_output=True, text=True, env={**os.environ, "PYTHONPATH": root})
                if p.returncode:
                    raise SystemExit(f"{label} ({root}): {p.stderr.strip().splitlines()[-1]}")
                got[label].append(json.loads(p.stdout))
    finally:
        os.unlink(fh.name)
    return got, loads


def stage_replay(trees, repeats, rounds):
    calls = record_stage_calls()
    got, loads = _replayed(_REPLAY, calls, trees, repeats, rounds)
    print(f"== the pipeline's action stage, replayed: CPU ms per warm plan (median of {rounds} rounds x "
          f"{repeats}); load average during the runs {min(loads):.1f}..{max(loads):.1f}")
    labels = list(trees)
    print(f"{'scene':16s}{'calls':>7s}" + "".join(f"{k:>9s}" for k in labels)
          + ("     new/old" if len(labels) == 2 else "") + "   synthesis (hand, feasible, adjustments, mesh checks)")
    for name in SAMPLES:
        med = {k: statistics.median(r[name]["ms"] for r in got[k]) for k in labels}
        ratio = f"{med['new'] / med['old']:12.2f}" if len(labels) == 2 else ""
        synth = "; ".join(f"{k}: " + ", ".join(f"{h[0]} {'ok' if f else 'no'} {a} {m}" for h, f, a, m in got[k][0][name]["synth"])
                          for k in labels)
        print(f"{name:16s}{len(calls[name]):7d}" + "".join(f"{med[k]:9.1f}" for k in labels) + ratio + "   " + synth)


def record_screen_calls():
    """``{scene: [[positions, headings, target], ...]}``: the ``screen`` calls of one warm ``plan()``."""
    from place_addon.core import pipeline
    from place_addon.core.scene import load_scene
    calls = {}
    screen = BlendedAction.screen

    def rec_screen(self, positions, headings, target_xyz, scene=None):
        calls[current].append([np.asarray(positions, float).tolist(), np.asarray(headings, float).tolist(),
                               list(map(float, target_xyz))])
        return screen(self, positions, headings, target_xyz, scene)

    for name in SAMPLES:
        path = os.path.join(ROOT, "sample_scenes", f"{name}.json")
        sc = load_scene(path)
        with open(path, encoding="utf-8") as fh:
            task = pipeline.task_from_dict(json.load(fh), sc)
        pipeline.plan(sc, task)
        current = name
        calls[name] = []
        BlendedAction.screen = rec_screen
        try:
            pipeline.plan(sc, task)
        finally:
            BlendedAction.screen = screen
    return calls


_SCREEN_REPLAY = _REPLAY_HEAD + """
    args = [(np.array(p), np.array(h), np.array(t), sc) for p, h, t in cs]
    verdicts = [[r.ok.tolist(), r.collides.tolist(), list(r.reason)] for r in (act.screen(*a) for a in args)]
    times = []
    for _ in range(repeats):
        t = time.process_time()
        for a in args:
            act.screen(*a)
        times.append((time.process_time() - t) * 1e3)
    out[name] = {"ms": statistics.median(times), "verdicts": verdicts}
print(json.dumps(out))
"""


def screen_replay(trees, repeats, rounds):
    calls = record_screen_calls()
    got, loads = _replayed(_SCREEN_REPLAY, calls, trees, repeats, rounds)
    print(f"== the placement's action screen, replayed: CPU ms per warm plan (median of {rounds} rounds x "
          f"{repeats}); load average during the runs {min(loads):.1f}..{max(loads):.1f}")
    labels = list(trees)
    print(f"{'scene':16s}{'stances':>14s}" + "".join(f"{k:>9s}" for k in labels)
          + ("     new/old   same verdicts" if len(labels) == 2 else ""))
    for name in SAMPLES:
        med = {k: statistics.median(r[name]["ms"] for r in got[k]) for k in labels}
        extra = ""
        if len(labels) == 2:
            same = got["new"][0][name]["verdicts"] == got["old"][0][name]["verdicts"]
            extra = f"{med['new'] / med['old']:12.2f}   {'yes' if same else 'NO'}"
        sizes = "+".join(str(len(c[0])) for c in calls[name])
        print(f"{name:16s}{sizes:>14s}" + "".join(f"{med[k]:9.2f}" for k in labels) + extra)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--baseline", help="another checkout: replay the pipeline's action calls on it too (4)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating replay rounds with --baseline")
    ap.add_argument("--stage-only", action="store_true", help="only the action stage replay (4)")
    ap.add_argument("--screen-only", action="store_true", help="only the placement screen replay (5)")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    trees = {"old": os.path.abspath(args.baseline), "new": ROOT} if args.baseline else {"new": ROOT}
    rounds = args.rounds if args.baseline else 1
    if args.stage_only:
        stage_replay(trees, min(args.repeats, 10), rounds)
        return
    if args.screen_only:
        screen_replay(trees, args.repeats, rounds)
        return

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

    # 4. the pipeline's action stage on the sample scenes; 5. the placement's screen
    stage_replay(trees, min(args.repeats, 10), rounds)
    screen_replay(trees, args.repeats, rounds)


if __name__ == "__main__":
    main()
