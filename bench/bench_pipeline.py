"""Whole-pipeline benchmark and quality run.

    python bench/bench_pipeline.py [--repeats 5] [--rooms 50] [--skip-quality]
    python bench/bench_pipeline.py --quality-only [--rooms 50] [--fixed-layout] [--plant]
    python bench/bench_pipeline.py --baseline DIR [--rounds 3] [--repeats 5]

``--baseline DIR`` (another checkout, e.g. ``git worktree add /tmp/base main``) only
compares per-stage CPU time (``time.process_time``: the machine is shared) of the
baseline and this tree on every sample scene: fresh processes for each, alternating
``--rounds`` times so load changes hit both alike; medians, and the ratio new / old.

1. Timing: each sample scene is planned once cold (scene structures — navigation grid,
   the action's obstacle spheres, triangle boxes — are built then and cached on the scene)
   and then ``--repeats`` times warm; a table of the median per stage of the warm runs,
   one column per scene, with the cold total.  Target (issue 7): the median over the sample
   scenes of the time per demonstration (placement, path, locomotion, action, coordination,
   gaze; a tour counts each target) ≤ 60 ms; the maximum and the scenes above 60 ms are
   printed beside it.  A moving target's demonstration includes its re-plans (each one a
   placement search and a walk), counted in the table.  Metrics (measuring the result) are
   listed apart.  A two-target tour prints the foot skate at its junction.
2. One ``python -m place_addon plan`` command per sample scene in a subprocess: its peak
   resident memory (target ≤ 250 MB) and its start-up cost (imports, library load,
   preparation and its parts) as reported in RESULT.json, apart from planning.  The
   action clusters and the locomotion pieces come from the disk cache (``core.prepcache``)
   once a first run wrote it; ``PLACE_CACHE_DIR=off`` measures them built.  In this
   process, the locomotion pieces built and read from the cache, with the ratio.
3. Quality: ``--rooms`` seeded random rooms (``scene_builders.random_room_scene`` with
   ``vary_task``: target holder and height, observer and start seeded as well as the
   obstacles; ``--fixed-layout`` for the obstacles alone); distributions (min/p50/p90/p99/max)
   of every metric with its bound, how many rooms give a demonstration and how many of those
   meet every bound, and for each failure the planner's reason and its candidates' attempts.
   ``--plant``: each room also has a seeded house plant (sight 0.5) beside the observer's line
   of sight (``random_room_scene(..., plant=True)``; the rooms are otherwise the same), so
   visibility matters; the placement's visibility terms are listed with the metrics.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from place_addon.core import scene_builders  # noqa: E402
from place_addon.core.pipeline import plan, planner_for, task_from_dict  # noqa: E402
from place_addon.core.scene import load_scene, scene_from_dict  # noqa: E402
from _alternate import alternate  # noqa: E402  (bench/, beside this script)

STAGES = ("navigation_grid", "navigation_field", "placement", "path", "locomotion", "action",
          "coordination", "gaze", "join")
# Every sample scene (a new one is timed without editing this list), the paper's five first.
_PAPER = ("living_room.json", "table_objects.json", "arm_obstacle.json", "narrow_passage.json",
          "short_range.json")
SAMPLES = _PAPER + tuple(sorted(n for n in os.listdir(os.path.join(ROOT, "sample_scenes"))
                                if n.endswith(".json") and n not in _PAPER))
TARGET_MS = 60.0            # issue 7: the median over the sample scenes of the pipeline per demonstration


def summary(per_demo, label):
    """The median over the sample scenes of the per-demonstration pipeline time against the
    target, with the maximum and the scenes above the target's figure."""
    above = [f"{n} {v:.1f}" for n, v in per_demo.items() if v > TARGET_MS]
    values = list(per_demo.values())
    median = statistics.median(values)
    print(f"  {label}: pipeline per demonstration over the {len(values)} sample scenes: median "
          f"{median:.1f} ms ({'within' if median <= TARGET_MS else 'above'} the {TARGET_MS:.0f} ms target), "
          f"max {max(values):.1f} ms; scenes above {TARGET_MS:.0f} ms: " + (", ".join(above) if above else "none"))


def _replans(demo):
    """How many times a moving target's walk was re-planned (0 for a still target)."""
    return sum(bool(c.get("replanned")) for c in demo.metrics.get("moving", {}).get("replans", ()))


def timing(repeats):
    """Per-stage table (warm medians, ms) of every sample scene, metrics apart."""
    print(f"== timing (ms): warm = median of {repeats} runs after a cold one (scene structures built "
          f"and cached); load: {os.getloadavg()[0]:.2f}")
    cols = []
    for name in SAMPLES:
        # The scene's own task, as the `plan` command reads it (a `targets` list is a tour).
        path = os.path.join(ROOT, "sample_scenes", name)
        sc = load_scene(path)
        with open(path, encoding="utf-8") as fh:
            task = task_from_dict(json.load(fh), sc)
        t = time.perf_counter()
        d = plan(sc, task)
        cold = (time.perf_counter() - t) * 1e3
        runs = [plan(sc, task).timings_ms for _ in range(repeats)]
        med = {k: statistics.median(r.get(k, 0.0) for r in runs) for k in STAGES + ("metrics", "total")}
        tried = sum(len(st.attempts) for st in d.steps)
        cols.append((name.replace(".json", ""), med, cold, d, tried, len(task.targets)))
    w = max(16, max(len(c[0]) for c in cols) + 2)
    print(f"{'stage':24s}" + "".join(f"{c[0]:>{w}s}" for c in cols))
    for k in STAGES:
        print(f"{k:24s}" + "".join(f"{c[1][k]:{w}.1f}" for c in cols))
    rows = (("pipeline (sum of stages)", lambda c: sum(c[1][k] for k in STAGES)),
            ("metrics (measuring)", lambda c: c[1]["metrics"]),
            ("total of plan()", lambda c: c[1]["total"]),
            ("cold plan() (first run)", lambda c: c[2]))
    for label, f in rows:
        print(f"{label:24s}" + "".join(f"{f(c):{w}.1f}" for c in cols))
    print(f"{'demonstrations (targets)':24s}" + "".join(f"{c[5]:{w}d}" for c in cols))
    print(f"{'candidates tried':24s}" + "".join(f"{c[4]:{w}d}" for c in cols))
    print(f"{'re-plans (moving)':24s}" + "".join(f"{_replans(c[3]):{w}d}" for c in cols))
    print(f"{'ok':24s}" + "".join(f"{str(c[3].ok):>{w}s}" for c in cols))
    per_demo = {}
    for name, med, _, d, _, n in cols:
        synth = per_demo[name] = sum(med[k] for k in STAGES) / n
        replans = _replans(d)
        walks = f" (the first plan and {replans} re-plans)" if replans else ""
        print(f"  {name}: pipeline {synth:.1f} ms per demonstration{walks}"
              + ("" if d.ok else f"; not ok: {d.reason}"))
    summary(per_demo, "wall")


def tour():
    """A two-target tour of the living room: feet across the junction."""
    import numpy as np
    from place_addon.core.pipeline import Task
    from place_addon.core.scene import Target
    sc = load_scene(os.path.join(ROOT, "sample_scenes", "living_room.json"))
    d = plan(sc, Task((sc.target, Target("shelf_book", np.array([1.2, 5.5, 1.2])))))
    m = d.metrics
    print(f"== tour (living room, fax then shelf book): ok={d.ok}, junction skate "
          f"{', '.join(f'{v:.2f}' for v in m.get('junction_skate_cm', []))} cm over "
          f"{m.get('junction_contacts')} contacts (bound 1 cm); whole-motion skate per contact mean "
          f"{m['foot_skate_cm_mean']:.2f} cm, max {m['foot_skate_cm_max']:.2f} cm")


_LAUNCH = ("import resource, runpy, sys\n"
           "sys.argv = ['place_addon'] + sys.argv[1:]\n"
           "code = 0\n"
           "try:\n    runpy.run_module('place_addon', run_name='__main__')\n"
           "except SystemExit as e:\n    code = e.code\n"
           "print('MAXRSS_KB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
           "sys.exit(code)\n")


def command(name):
    """One fresh `plan` process; it reports its own peak RSS (a forked child would inherit ours)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "r.json")
        t = time.perf_counter()
        p = subprocess.run([sys.executable, "-c", _LAUNCH, "plan", os.path.join(ROOT, "sample_scenes", name),
                            "--out", out], cwd=ROOT, env={**os.environ, "PYTHONPATH": ROOT},
                           capture_output=True, text=True)
        wall = (time.perf_counter() - t) * 1e3
        peak = next((int(ln.split()[1]) for ln in p.stderr.splitlines() if ln.startswith("MAXRSS_KB")), -1)
        r = json.load(open(out)) if os.path.exists(out) else {}
    st = r.get("timings_ms", {}).get("startup", {})
    pl = r.get("timings_ms", {}).get("planning", {})
    print(f"{name:22s} exit {p.returncode}  wall {wall:6.0f} ms  peak RSS {peak / 1024:6.1f} MB"
          f"{'' if peak / 1024 <= 250 else ' (above the 250 MB target)'}  start-up: imports "
          f"{st.get('imports', float('nan')):.0f} ms, library load {st.get('library_load', float('nan')):.0f} ms, "
          f"preparation {st.get('preparation', float('nan')):.0f} ms ("
          + ", ".join(f"{k} {v:.0f}" for k, v in st.get("preparation_parts", {}).items()) + ")  | planning "
          f"{pl.get('total', float('nan')):.0f} ms (cold scene)")


# Quality bounds (metric, bound, "max" or "min") of the placement, locomotion and action issues
# and the gaze bound (issue 7), as the pipeline checks them (``pipeline.Bounds``), plus the
# locomotion issue's skate bound (per contact), which the pipeline does not check.
QUALITY_BOUNDS = (("arrival_error_cm", 2.0, "max"), ("arrival_heading_error_deg", 3.0, "max"),
                  ("pointing_error_deg", 2.0, "max"), ("gaze_error_deg", 2.0, "max"),
                  ("head_beyond_limit_deg", 0.5, "max"), ("clearance_m", 0.0, "min"),
                  ("foot_skate_cm_mean", 1.0, "max"))
QUALITY_MEASURED = ("head_yaw_from_z_deg", "head_limit_deg", "foot_skate_cm_max", "visibility")


def _distribution(label, a, bound="", beyond=""):
    a = np.asarray(a, float)
    if a.size:
        print(f"{label:28s} " + " ".join(f"{v:8.3f}" for v in (a.min(), *np.percentile(a, [50, 90, 99]), a.max()))
              + f" {bound:>8s} {beyond:>7s}")


def locomotion_preparation(planner, rounds=3):
    """LocomotionSet.from_library built (cache off) and read from the disk cache, alternating."""
    from place_addon.core.locomotion.pieces import LocomotionSet
    times = {"built": [], "cached": []}
    saved = os.environ.get("PLACE_CACHE_DIR")
    try:
        for _ in range(rounds):
            for kind in times:
                if kind == "built":
                    os.environ["PLACE_CACHE_DIR"] = "off"
                elif saved is None:
                    os.environ.pop("PLACE_CACHE_DIR", None)
                else:
                    os.environ["PLACE_CACHE_DIR"] = saved
                t = time.perf_counter()
                LocomotionSet.from_library(planner.library, planner.legs)
                times[kind].append((time.perf_counter() - t) * 1e3)
    finally:
        if saved is None:
            os.environ.pop("PLACE_CACHE_DIR", None)
        else:
            os.environ["PLACE_CACHE_DIR"] = saved
    built, cached = (statistics.median(v) for v in times.values())
    print(f"locomotion preparation in this process (median of {rounds}): built {built:.0f} ms, from the "
          f"disk cache {cached:.0f} ms (cached/built {cached / built:.2f}); load: {os.getloadavg()[0]:.2f}")


def quality(n_rooms, vary_task=True, plant=False):
    """Every room planned cold; a demonstration that is produced is checked against every
    bound; rooms without one are counted apart with the planner's reason."""
    layout = "seeded task layout (scene_builders.random_room_layout)" if vary_task else \
        "fixed task layout (table in the middle, start at a corner)"
    print(f"== quality over {n_rooms} seeded random rooms (10 x 10 m, 30 obstacles, {layout}"
          f"{', a seeded house plant beside the line of sight' if plant else ''}); load: {os.getloadavg()[0]:.2f}")
    vals = {k: [] for k, _, _ in QUALITY_BOUNDS}
    vals.update({k: [] for k in QUALITY_MEASURED})
    lay = {"target height (m)": [], "observer distance (m)": [], "observer eye height (m)": [],
           "start to target (m)": []}
    holders = {}
    no_demo, outside, later_rank, attempts, totals = [], [], [], [], []
    pointing_by_hand = {}
    placement_vis = {"chosen placement v_o": [], "valid placements 0<v_o<1": [], "rejected for visibility": []}
    for seed in range(n_rooms):
        data = scene_builders.random_room_scene(seed=seed, vary_task=vary_task, plant=plant)
        t, o = np.array(data["target"]["position"]), np.array(data["observer"]["eye"])
        st = np.array(data["demonstrator"]["position"])
        lay["target height (m)"].append(t[2])
        lay["observer distance (m)"].append(np.linalg.norm(o[:2] - t[:2]))
        lay["observer eye height (m)"].append(o[2])
        lay["start to target (m)"].append(np.linalg.norm(st[:2] - t[:2]))
        holder = next(o["name"] for o in data["objects"] if o["name"] in ("table", "plinth"))
        holders[holder] = holders.get(holder, 0) + 1
        sc = scene_from_dict(data)
        t0 = time.perf_counter()
        d = plan(sc)
        totals.append((time.perf_counter() - t0) * 1e3)
        if not d.steps:
            no_demo.append((seed, d.reason))
            continue
        step = d.steps[0]
        placement_vis["chosen placement v_o"].append(step.placement.visibility_observer)
        placement_vis["valid placements 0<v_o<1"].append(sum(0.0 < c.visibility_observer < 1.0 for c in step.candidates))
        placement_vis["rejected for visibility"].append(step.rejected_counts.get("visibility", 0))
        m = dict(step.metrics)
        m["clearance_m"] = d.metrics["clearance_m"]
        m["head_beyond_limit_deg"] = abs(m["head_yaw_from_z_deg"]) - m["head_limit_deg"]
        m["head_yaw_from_z_deg"] = abs(m["head_yaw_from_z_deg"])
        for k in vals:
            vals[k].append(m[k])
        attempts.append(len(step.attempts))
        pointing_by_hand.setdefault(m["hand"], []).append(m["pointing_error_deg"])
        broken = [f"{k} {m[k]:.3f} (bound {'≤' if side == 'max' else '≥'} {b:g})" for k, b, side in QUALITY_BOUNDS
                  if (m[k] > b if side == "max" else m[k] < b)]
        if broken or not d.ok:
            outside.append((seed, broken, d.reason, step.attempts))
        elif step.rank > 0:
            later_rank.append((seed, step.rank, step.attempts))
    produced = n_rooms - len(no_demo)
    print("layout: " + ", ".join(f"{k} {min(v):.2f}..{max(v):.2f}" for k, v in lay.items())
          + "; target on " + ", ".join(f"{n} {c}" for n, c in sorted(holders.items())))
    print(f"rooms with a demonstration {produced}/{n_rooms}, without one (no placement or no candidate "
          f"synthesised) {len(no_demo)}; demonstrations meeting every bound {produced - len(outside)}/{produced}; "
          f"candidates tried per demonstration: median {statistics.median(attempts) if attempts else 0}, "
          f"max {max(attempts) if attempts else 0}")
    print(f"{'metric':28s} {'min':>8s} {'p50':>8s} {'p90':>8s} {'p99':>8s} {'max':>8s} {'bound':>8s} {'beyond':>7s}")
    for k, b, side in QUALITY_BOUNDS:
        a = np.array(vals[k], float)
        n_out = int(np.sum(a > b if side == "max" else a < b))
        _distribution(k, a, f"{'≤' if side == 'max' else '≥'}{b:g}", str(n_out))
    for k in QUALITY_MEASURED:
        _distribution(k, vals[k])
    for k, a in placement_vis.items():
        _distribution(k, a)
    for hand, a in sorted(pointing_by_hand.items()):
        _distribution(f"pointing_error_deg, {hand} ({len(a)})", a)
    print("  (head_beyond_limit_deg = |head yaw from +Z| - |φ| at the stroke; the pipeline allows 0.5°; "
          "clearance_m reads 0.100 when nothing comes within metrics.CLEARANCE_CAP)")
    print(f"plan time per room (cold scene, ms): median {statistics.median(totals):.0f}, max {max(totals):.0f}")
    for seed, why in no_demo:
        print(f"  seed {seed}: no demonstration: {why}")
    for seed, broken, why, tried in outside:
        print(f"  seed {seed}: outside the bounds: {', '.join(broken) or why}")
        for a in tried:
            print(f"      rank {a.rank} {a.stage}: {a.reason or 'ok'}")
    for seed, rank, tried in later_rank:
        print(f"  seed {seed}: within the bounds on candidate rank {rank}, after")
        for a in tried[:-1]:
            print(f"      rank {a.rank} {a.stage}: {a.reason}")


# One process: every sample scene planned once cold, then ``repeats`` times; per-stage CPU ms
# (the pipeline's stage clock switched to process time) and wall ms of plan(), as JSON.
_STAGE_WORKER = """
import json, os, statistics, sys, time
root, names, repeats = sys.argv[1], sys.argv[2].split(","), int(sys.argv[3])
sys.path.insert(0, root)
from place_addon.core import pipeline
from place_addon.core.scene import load_scene
pipeline.planner_for(None)
out = {}
for name in names:
    path = os.path.join(root, "sample_scenes", name)
    sc = load_scene(path)
    with open(path, encoding="utf-8") as fh:
        task = pipeline.task_from_dict(json.load(fh), sc)
    pipeline.plan(sc, task)
    runs = []
    for _ in range(repeats):
        pipeline.time.perf_counter = time.process_time
        r = dict(pipeline.plan(sc, task).timings_ms)
        pipeline.time.perf_counter = time.perf_counter
        t = time.perf_counter()
        d = pipeline.plan(sc, task)
        r["wall_total"] = (time.perf_counter() - t) * 1e3
        r["targets"] = len(task.targets)
        r["tried"] = sum(len(st.attempts) for st in d.steps)
        runs.append(r)
    out[name] = {k: statistics.median(r.get(k, 0.0) for r in runs) for k in set().union(*runs)}
print(json.dumps(out))
"""


def compare(baseline, rounds, repeats):
    """Per-stage CPU ms, baseline vs this tree, same run (see the module doc)."""
    trees, got, loads = alternate(baseline, ROOT, rounds, lambda root: [
        sys.executable, "-c", _STAGE_WORKER, root, ",".join(SAMPLES), str(repeats)])
    med = {label: {n: {k: statistics.median(r[n].get(k, 0.0) for r in runs) for k in runs[0][n]}
                   for n in SAMPLES} for label, runs in got.items()}
    print(f"== per-stage CPU ms (median of {rounds} rounds x {repeats} warm plans), old = {trees['old']}, "
          f"new = {trees['new']}; load average during the runs {min(loads):.1f}..{max(loads):.1f}")
    rows = STAGES + ("pipeline", "metrics", "total", "wall_total")
    per_demo = {"old": {}, "new": {}}
    for n in SAMPLES:
        o, w = med["old"][n], med["new"][n]
        for label, m in (("old", o), ("new", w)):
            m["pipeline"] = sum(m.get(k, 0.0) for k in STAGES)
            per_demo[label][n.replace(".json", "")] = m["pipeline"] / m["targets"]
        print(f"-- {n.replace('.json', '')}: {int(w['targets'])} target(s), candidates tried old "
              f"{o['tried']:.0f} / new {w['tried']:.0f}")
        print(f"{'stage':26s}{'old':>9s}{'new':>9s}{'new/old':>9s}")
        for k in rows:
            label = {"pipeline": "pipeline (sum of stages)", "metrics": "metrics (measuring)",
                     "total": "total of plan() CPU", "wall_total": "total of plan() wall"}.get(k, k)
            a, b = o.get(k, 0.0), w.get(k, 0.0)
            print(f"{label:26s}{a:9.1f}{b:9.1f}{(b / a if a > 0.05 else float('nan')):9.2f}")
        for label, m in (("old", o), ("new", w)):
            # The planner is single-threaded: CPU well above wall means a library's thread pool
            # (OpenBLAS woken by a large matmul or LAPACK call) spins beside it.
            if m.get("total", 0.0) > 1.25 * m.get("wall_total", float("inf")):
                print(f"   {label}: CPU {m['total'] / m['wall_total']:.2f}x wall: threads spin beside the planner")
    print("== CPU ms per demonstration")
    for label in ("old", "new"):
        summary(per_demo[label], label)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rooms", type=int, default=50)
    ap.add_argument("--skip-quality", action="store_true")
    ap.add_argument("--quality-only", action="store_true", help="only the random-room quality run")
    ap.add_argument("--fixed-layout", action="store_true",
                    help="quality rooms with the fixed task layout (only the obstacles vary)")
    ap.add_argument("--plant", action="store_true",
                    help="quality rooms with a seeded house plant beside the observer's line of sight")
    ap.add_argument("--baseline", help="another checkout to compare per-stage CPU time with")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    if args.baseline:
        compare(args.baseline, args.rounds, args.repeats)
        return
    if args.quality_only:
        quality(args.rooms, not args.fixed_layout, args.plant)
        return
    print("== one `plan` command per sample scene (fresh process)")
    for name in SAMPLES:
        command(name)
    t = time.perf_counter()
    planner_for(None)
    print(f"library load + preparation in this process: {(time.perf_counter() - t) * 1e3:.0f} ms")
    locomotion_preparation(planner_for(None))
    timing(args.repeats)
    tour()
    if not args.skip_quality:
        quality(args.rooms, not args.fixed_layout, args.plant)


if __name__ == "__main__":
    main()
