"""CPU cost of finishing a locomotion result (``synthesis._result``: join, landing, foot
planting, clearance repair, arm tuck) on the inputs the sample scenes give it.

    python bench/bench_postprocess.py [--repeats 7] [--pairs N]
    python bench/bench_postprocess.py --baseline DIR [--rounds 3] [--repeats 7] [--pairs N]

Each sample scene is planned once (warm), every ``_result`` call of that plan recorded with
its inputs; then those calls alone are timed ``--repeats`` times (``time.process_time``,
median per plan: the sum of its calls).  ``--pairs N`` adds, as one more row, the first N
seeded start/placement pairs of ``bench/bench_locomotion.py`` (open and cluttered rooms),
each synthesised once and its ``_result`` calls timed the same way (sum over the pairs).
A digest of every row's results (each clip's root and rotations, contacts and segments) is
printed, so two trees' results can be compared bit for bit.
``--baseline DIR`` runs this script in fresh processes of the baseline checkout and of this
tree, alternating ``--rounds`` times, and prints both medians, the ratio new / old and
whether the digests agree.  Load average is printed with the figures.
"""
import argparse
import hashlib
import json
import os
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

from _alternate import alternate  # noqa: E402  (bench/, beside this script)

SAMPLES = ("living_room.json", "table_objects.json", "arm_obstacle.json", "narrow_passage.json",
           "short_range.json")


def _digest(res) -> str:
    h = hashlib.sha1()
    for a in (res.clip.root_translation, res.clip.rotations, res.contacts):
        h.update(a.tobytes())
    h.update(repr(res.segments).encode())
    return h.hexdigest()[:12]


def _fresh(args):
    """``args`` with its lists copied: ``_result`` appends to its warnings list."""
    return tuple(list(a) if isinstance(a, list) else a for a in args)


def _timed(original, recorded, repeats):
    """The recorded ``_result`` calls replayed: result digests and per-repeat CPU ms."""
    digests = [_digest(original(*_fresh(a), **k)) for a, k in recorded]
    times = []
    for _ in range(repeats):
        inputs = [(_fresh(a), k) for a, k in recorded]
        t = time.process_time()
        for a, k in inputs:
            original(*a, **k)
        times.append((time.process_time() - t) * 1e3)
    return {"ms": times, "calls": len(recorded),
            "digest": hashlib.sha1(",".join(digests).encode()).hexdigest()[:12]}


def measure(root, repeats, pairs=0):
    """{scene: {"ms": [per-repeat CPU ms of the plan's _result calls], "digest": …}}."""
    sys.path.insert(0, root)
    from place_addon.core.locomotion import synthesis
    from place_addon.core.pipeline import plan, task_from_dict
    from place_addon.core.scene import load_scene

    original = synthesis._result
    calls = []

    def recording(*args, **kwargs):
        calls.append((args, kwargs))
        return original(*_fresh(args), **kwargs)

    out = {}
    for name in SAMPLES:
        path = os.path.join(root, "sample_scenes", name)
        sc = load_scene(path)
        with open(path, encoding="utf-8") as fh:
            task = task_from_dict(json.load(fh), sc)
        plan(sc, task)                              # cold: scene structures, caches
        calls.clear()
        synthesis._result = recording
        try:
            plan(sc, task)
        finally:
            synthesis._result = original
        out[name] = _timed(original, list(calls), repeats)
    if pairs:
        out["bench_locomotion pairs"] = _pairs(root, pairs, synthesis, recording, calls, original, repeats)
    return out


def _pairs(root, n_pairs, synthesis, recording, calls, original, repeats):
    """bench_locomotion's seeded pairs (its rooms, sampling and seed), the first ``n_pairs``."""
    sys.path.insert(0, os.path.join(root, "bench"))
    import math

    import numpy as np

    import bench_locomotion as bl
    from place_addon.core import humanoid
    from place_addon.core.library import load_library
    from place_addon.core.locomotion.path import GridClearance
    from place_addon.core.locomotion.pieces import LocomotionSet
    from place_addon.core.navigation import nav_grid_for_scene

    lib = load_library(bl.DEFAULT_LIBRARY)
    locoset = LocomotionSet.from_library(lib, bl.legs_for(lib.skeleton))
    rng = np.random.default_rng(0)
    radius = humanoid.body_radius(locoset.skeleton) + bl.TRACKING_MARGIN
    room_list = list(bl.rooms())
    per_room = int(math.ceil(n_pairs / len(room_list)))
    calls.clear()
    synthesis._result = recording
    try:
        done = 0
        for _, scene in room_list:
            grid = nav_grid_for_scene(scene, body_radius=radius)
            clearance = GridClearance(grid)
            for start, goal, path in bl.sample_pairs(scene, grid, rng, per_room):
                if done < n_pairs:
                    synthesis.synthesize(locoset, path.points, start, goal, clearance, radius)
                done += 1
    finally:
        synthesis._result = original
    return _timed(original, list(calls), repeats)


def compare(baseline, rounds, repeats, pairs):
    trees, got, loads = alternate(baseline, ROOT, rounds, lambda root: [
        sys.executable, os.path.abspath(__file__), "--worker", root, "--repeats", str(repeats),
        "--pairs", str(pairs)])
    print(f"== _result CPU ms per plan (median of {rounds} rounds x {repeats} repeats), "
          f"old = {trees['old']}, new = {trees['new']}; load average {min(loads):.1f}..{max(loads):.1f}")
    print(f"{'scene':24s}{'calls':>6s}{'old':>9s}{'new':>9s}{'new/old':>9s}  results")
    for n in got["new"][0]:
        o = statistics.median(t for r in got["old"] for t in r[n]["ms"])
        w = statistics.median(t for r in got["new"] for t in r[n]["ms"])
        same = got["old"][0][n]["digest"] == got["new"][0][n]["digest"]
        print(f"{n.replace('.json', ''):24s}{got['new'][0][n]['calls']:6d}{o:9.1f}{w:9.1f}{w / o:9.2f}  "
              f"{'bit-identical' if same else 'DIFFERENT'}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--pairs", type=int, default=0, help="also bench_locomotion's first N seeded pairs")
    ap.add_argument("--baseline", help="another checkout to compare with")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(measure(args.worker, args.repeats, args.pairs)))
    elif args.baseline:
        compare(args.baseline, args.rounds, args.repeats, args.pairs)
    else:
        res = measure(ROOT, args.repeats, args.pairs)
        print(f"== _result CPU ms per plan (median of {args.repeats}); load {os.getloadavg()[0]:.2f}")
        for n, r in res.items():
            print(f"{n.replace('.json', ''):24s}{r['calls']:4d} calls {statistics.median(r['ms']):8.1f} ms  "
                  f"{r['digest']}")


if __name__ == "__main__":
    main()
