"""Benchmark of the Blender glue on the sample scenes (bpy module, no GUI).

    .venv/py311-bpy45/bin/python bench/bench_blender.py [--repeats 7] [--scenes living_room,...]
    .venv/py311-bpy45/bin/python bench/bench_blender.py --baseline DIR [--rounds 3] [--repeats 3]

1. Reading the living room from Blender (evaluated meshes -> SCENE dict -> SceneModel).
2. Baking a 10 s demonstration (a planned one, time-stretched to 10 s at 30 fps) with
   the bulk writer, against writing the same keys with one ``keyframe_insert`` each
   (``bench_bake.one_at_a_time``) in the same run.
3. Plan and Bake end to end: the operator (``bpy.ops.place.plan_and_bake()``, as a
   click or F3 runs it) on every sample .blend, split into phases, wall and CPU time:
   ``read`` (checking the task, reading the scene, the scene model), ``plan`` (the core
   planner's ``Planner.plan``), ``convert`` (the result into the armature's space and
   frame rate, markers, gaze points), ``bake`` (keys, NLA track, markers), ``other``
   (the operator around the job: progress, reports).  Runs:
   ``first``  the first Plan and Bake of the scene in this session (the planner started
              apart; the session's first one only for the first scene, or with
              ``--baseline``), the scene planned in an earlier session (its grid on disk);
   ``built``  the scene's caches emptied and the navigation grid built (an edited scene);
   ``cold``   the in-memory caches emptied, the grid read from disk (a reopened file);
   ``warm``   baking again with nothing changed.
   The planner's start-up (library load, preparation) is printed apart.
4. The navigation grid read from disk, as the ``cold`` run reads it (``prepcache`` and
   ``grid_cache.grid_from_arrays``), against ``np.load`` of the same arrays saved as one
   ``.npz``, in the same run: the narrow passage's grid for the pipeline's first margin.
5. ``--baseline DIR``: section 3 only, for DIR's ``place_addon`` and this tree's, in
   fresh processes (one per tree and scene, alternating ``--rounds`` times after an
   unmeasured round that fills the disk caches), medians and the ratio new / old;
   then the navigation grids themselves: ``nav_grid_for_scene`` for the pipeline's
   first two tracking margins in turn (the narrow passage needs both) on a new scene
   model of every sample scene (an edited scene: nothing of it cached), CPU ms, one
   process per tree alternating ``--rounds`` times.

Medians over ``--repeats`` runs; targets from issue 8: read <= 20 ms, bake <= 100 ms,
plan and bake <= 200 ms.  The machine is shared: CPU time (``time.process_time``) is
steadier than wall time; the load average is printed with the figures.
"""

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH = os.path.join(REPO, "bench")
# --worker TREE: plan with TREE's place_addon (the bench's own code measures both trees alike).
_TREE = sys.argv[sys.argv.index("--worker") + 1] if "--worker" in sys.argv else REPO
sys.path.insert(0, _TREE)
sys.path.insert(0, BENCH)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import place_addon  # noqa: E402  (before bench_bake, which puts this tree first on sys.path)
from place_addon import blender as place_blender  # noqa: E402
from place_addon.blender import planning  # noqa: E402
from place_addon.blender.armature import create_armature  # noqa: E402
from place_addon.blender.bake import bake_clip  # noqa: E402
from place_addon.blender.scene_reader import read_scene  # noqa: E402
from place_addon.core.clip import Clip  # noqa: E402

from bench_bake import one_at_a_time  # noqa: E402

SAMPLES = os.path.join(REPO, "sample_scenes")   # this tree's scenes, for both trees
SCENES = ("living_room", "table_objects", "arm_obstacle", "narrow_passage", "short_range")


def _median_ms(fn, repeats, clock=time.perf_counter):
    times = []
    for _ in range(repeats):
        t = clock()
        fn()
        times.append((clock() - t) * 1e3)
    return statistics.median(times)


def _open(name):
    bpy.ops.wm.open_mainfile(filepath=os.path.join(SAMPLES, name + ".blend"))
    return bpy.context.scene


def bench_read(repeats):
    scene = _open("living_room")
    read_scene(bpy.context, scene.place)                      # first evaluation of the depsgraph
    geom = _median_ms(lambda: read_scene(bpy.context, scene.place), repeats)
    full = _median_ms(lambda: read_scene(bpy.context, scene.place).model(), repeats)
    n = sum(len(o["triangles"]) for o in read_scene(bpy.context, scene.place).data["objects"])
    print(f"read living room: {geom:.2f} ms to the SCENE dict, {full:.2f} ms with the SceneModel "
          f"({n} triangles; target <= 20 ms)")
    return full


def bench_bake(repeats):
    scene = _open("living_room")
    out = planning.plan_and_bake(bpy.context)
    clip = out.demonstration.clip
    stretched = clip.sample(np.linspace(0.0, clip.duration, 301))   # 301 frames ...
    long = Clip(stretched.skeleton, 30.0, stretched.root_translation, stretched.rotations)  # ... = 10 s
    assert abs(long.duration - 10.0) < 1e-9
    scene.render.fps, scene.render.fps_base = 30, 1.0
    arm = scene.place.armature

    def bulk():
        bake_clip(arm, long, "bench", track_name="bench", scene=scene, frame_start=1)

    bulk()
    bulk_ms = _median_ms(bulk, repeats)
    n_keys = long.n_frames * (4 * sum(1 for e in long.skeleton.end_sites if not e) + 3)
    naive_obj = create_armature(bpy.context, long.skeleton, "naive", body=False)
    naive_ms = one_at_a_time(naive_obj, long, 1) * 1e3
    print(f"bake 10 s ({long.n_frames} frames, {n_keys} keys): bulk {bulk_ms:.1f} ms, one "
          f"keyframe_insert per key {naive_ms:.0f} ms (x{naive_ms / bulk_ms:.0f}; target <= 100 ms)")
    return bulk_ms


def bench_grid_read(repeats):
    """Section 4: ms to read one saved grid back, this tree's format against one .npz."""
    import tempfile
    from place_addon.blender import grid_cache
    from place_addon.core import prepcache
    from place_addon.core.navigation import nav_grid_for_scene
    from place_addon.core.pipeline import PipelineOptions
    scene = _open("narrow_passage")
    planner = planning.planner_for_settings(scene.place)
    opt = PipelineOptions()
    grid = nav_grid_for_scene(read_scene(bpy.context, scene.place).model(),
                              planner.body_radius + opt.nav_margins[0], opt.nav_cell)
    arrays = grid_cache.grid_to_arrays(grid)
    with tempfile.TemporaryDirectory(prefix="place-bench-") as folder:
        saved_env = os.environ.get("PLACE_CACHE_DIR")
        os.environ["PLACE_CACHE_DIR"] = folder
        try:
            prepcache.save("nav-grid", "bench", arrays)
            npz = os.path.join(folder, "grid.npz")
            np.savez(npz, **arrays)

            def from_npz():
                with np.load(npz, allow_pickle=False) as z:
                    return grid_cache.grid_from_arrays({k: z[k] for k in z.files})

            def from_cache():
                return grid_cache.grid_from_arrays(prepcache.load("nav-grid", "bench"))

            assert from_cache() is not None and from_npz() is not None
            ours = _median_ms(from_cache, repeats, time.process_time)
            zipped = _median_ms(from_npz, repeats, time.process_time)
        finally:
            if saved_env is None:
                del os.environ["PLACE_CACHE_DIR"]
            else:
                os.environ["PLACE_CACHE_DIR"] = saved_env
    mb = sum(a.nbytes for a in arrays.values()) / 2**20
    print(f"navigation grid from disk ({len(arrays)} arrays, {mb:.1f} MB), CPU: {ours:.2f} ms, "
          f"as one .npz {zipped:.2f} ms (x{ours / zipped:.2f}; load {os.getloadavg()[0]:.2f})")
    return ours


def bench_startup():
    _open("living_room")
    t = time.perf_counter()
    planning.planner_for_settings(bpy.context.scene.place)
    print(f"planner start-up (library load, preparation), once per session: "
          f"{(time.perf_counter() - t) * 1e3:.0f} ms")


PHASES = ("read", "plan", "convert", "bake", "other", "total")
KINDS = ("first", "built", "cold", "warm")
_READ_STAGES = ("Checking the task", "Loading the motion library", "Reading the scene",
                "Preparing the scene model")


@contextlib.contextmanager
def _quiet_stdout():
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


class _PhaseClock:
    """Wall and CPU time of the operator's phases (see the module docstring), measured by
    wrapping ``PlanJob.run_stage`` and ``Planner.plan``: works on any tree with those."""

    def __init__(self):
        from place_addon.core import pipeline
        self.stages, self.plan = {}, [0.0, 0.0]
        job_cls, planner_cls = planning.PlanJob, pipeline.Planner
        run_stage, plan_fn = job_cls.run_stage, planner_cls.plan
        clock = self

        def timed_stage(job, context):
            label = job.stages[job.index][0]
            t, c = time.perf_counter(), time.process_time()
            try:
                return run_stage(job, context)
            finally:
                acc = clock.stages.setdefault(label, [0.0, 0.0])
                acc[0] += time.perf_counter() - t
                acc[1] += time.process_time() - c

        def timed_plan(planner, *args, **kwargs):
            t, c = time.perf_counter(), time.process_time()
            try:
                return plan_fn(planner, *args, **kwargs)
            finally:
                clock.plan[0] += time.perf_counter() - t
                clock.plan[1] += time.process_time() - c

        job_cls.run_stage, planner_cls.plan = timed_stage, timed_plan

    def bake(self):
        """One Plan and Bake through the operator; {phase: (wall ms, cpu ms)}."""
        self.stages, self.plan = {}, [0.0, 0.0]
        with _quiet_stdout():                    # the operator prints its report in background mode
            t, c = time.perf_counter(), time.process_time()
            done = bpy.ops.place.plan_and_bake()
            total = (time.perf_counter() - t, time.process_time() - c)
        if done != {'FINISHED'}:
            raise RuntimeError(f"Plan and Bake failed: {bpy.context.scene.place.last_report}")
        st = {k: tuple(v) for k, v in self.stages.items()}
        out = {}
        for i in (0, 1):
            read = sum(st[k][i] for k in _READ_STAGES)
            stage_plan = st["Planning the demonstration"][i]
            bake = st["Baking"][i]
            out.setdefault("read", []).append(read)
            out.setdefault("plan", []).append(self.plan[i])
            out.setdefault("convert", []).append(stage_plan - self.plan[i])
            out.setdefault("bake", []).append(bake)
            out.setdefault("other", []).append(total[i] - sum(v[i] for v in st.values()))
            out.setdefault("total", []).append(total[i])
        return {k: (v[0] * 1e3, v[1] * 1e3) for k, v in out.items()}


def _empty_caches(disk):
    """The in-memory scene caches emptied; ``disk`` False: grids built, not read (this tree)."""
    planning.SCENE_MODELS.clear()
    grids = getattr(planning, "GRIDS", None)      # a tree without the grid cache has none
    if grids is not None:
        grids.clear()
        grids.use_disk = disk


def measure_scene(name, repeats, clock):
    """{kind: {phase: (wall, cpu) medians}} of one sample scene, and the start-up ms."""
    _open(name)
    t, c = time.perf_counter(), time.process_time()
    planning.planner_for_settings(bpy.context.scene.place)
    startup = ((time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3)
    runs = {"first": [clock.bake()]}
    for kind in ("built", "cold", "warm"):
        for _ in range(repeats):
            if kind != "warm":
                _empty_caches(disk=(kind == "cold"))
            runs.setdefault(kind, []).append(clock.bake())
        _empty_caches(disk=True)
        clock.bake()                                  # leaves the caches as a user has them
    med = {kind: {ph: tuple(statistics.median(r[ph][i] for r in rs) for i in (0, 1))
                  for ph in PHASES} for kind, rs in runs.items()}
    return med, startup


def _print_rows(rows, title):
    print(title)
    print(f"  {'scene':15s} {'run':5s} " + " ".join(f"{p:>13s}" for p in PHASES) + "   (wall/CPU ms)")
    for name, med in rows:
        for kind in KINDS:
            cells = " ".join(f"{med[kind][p][0]:6.1f}/{med[kind][p][1]:<6.1f}" for p in PHASES)
            print(f"  {name if kind == 'first' else '':15s} {kind:5s} {cells}")


def bench_plan_and_bake(repeats, scenes=SCENES):
    clock = _PhaseClock()
    rows, startups = [], []
    for name in scenes:
        med, startup = measure_scene(name, repeats, clock)
        rows.append((name, med))
        startups.append(startup)
    print(f"planner start-up on opening each scene (cached after the first): "
          + ", ".join(f"{w:.0f}/{c:.0f}" for w, c in startups) + " ms wall/CPU")
    _print_rows(rows, f"plan and bake through the operator (median of {repeats}; target total <= 200 ms; "
                      f"load {os.getloadavg()[0]:.2f}):")
    return rows


def _worker(args):
    """One scene in this process for ``--baseline``: JSON on the last line of stdout."""
    place_blender.register()
    try:
        med, startup = measure_scene(args.scenes, args.repeats, _PhaseClock())
    finally:
        place_blender.unregister()
    tree = os.path.dirname(os.path.dirname(os.path.abspath(place_addon.__file__)))
    if tree != os.path.abspath(args.worker):
        raise SystemExit(f"worker for {args.worker} imported place_addon from {tree}")
    print("RESULT " + json.dumps({"med": med, "startup": startup, "load": os.getloadavg()[0]}))


def bench_baseline(base, rounds, repeats, scenes):
    trees = (("old", os.path.abspath(base)), ("new", REPO))
    results = {}
    for r in range(rounds + 1):                 # round 0 fills the disk caches, unmeasured
        for name in scenes:
            for label, tree in (trees if r % 2 else trees[::-1]):
                env = dict(os.environ, PYTHONPATH=tree)
                cmd = [sys.executable, os.path.abspath(__file__), "--worker", tree, "--scenes", name,
                       "--repeats", str(repeats)]
                out = subprocess.run(cmd, env=env, capture_output=True, text=True)
                line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")]
                if out.returncode != 0 or not line:
                    raise SystemExit(f"{label} {name}: worker failed\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
                if r > 0:
                    results.setdefault((label, name), []).append(json.loads(line[-1][7:]))
    loads = [x["load"] for v in results.values() for x in v]
    print(f"plan and bake through the operator, {base} (old) against this tree (new): medians over "
          f"{rounds} rounds of fresh processes, each the median of {repeats} runs; load "
          f"{min(loads):.2f}-{max(loads):.2f}")
    print(f"  {'scene':15s} {'run':5s} " + " ".join(f"{p:>21s}" for p in PHASES) + "   CPU ms old -> new (new/old)")
    for name in scenes:
        for kind in KINDS:
            cells = []
            for p in PHASES:
                old, new = (statistics.median(x["med"][kind][p][1] for x in results[(lb, name)])
                            for lb in ("old", "new"))
                ratio = f"x{new / old:.2f}" if old > 0.5 else "  -  "
                cells.append(f"{old:6.1f}->{new:6.1f} {ratio:>6s}")
            print(f"  {name if kind == 'first' else '':15s} {kind:5s} " + " ".join(cells))
        walls = {lb: statistics.median(x["med"]["warm"]["total"][0] for x in results[(lb, name)])
                 for lb in ("old", "new")}
        start = {lb: statistics.median(x["startup"][1] for x in results[(lb, name)]) for lb in ("old", "new")}
        print(f"  {'':15s} warm total wall {walls['old']:.0f} -> {walls['new']:.0f} ms; planner start-up "
              f"CPU {start['old']:.0f} -> {start['new']:.0f} ms")


# One process: every sample scene's grids for the first two tracking margins, built on a new
# model each time (nothing of the scene cached), CPU ms medians as JSON.
_GRID_WORKER = """
import json, os, statistics, sys, time
root, samples, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.path.insert(0, root)
from place_addon.core import pipeline
from place_addon.core.navigation import nav_grid_for_scene
from place_addon.core.scene import load_scene
opt = pipeline.PipelineOptions()
body = pipeline.planner_for(None).body_radius
out = {}
for name in sys.argv[4].split(","):
    runs = []
    for _ in range(repeats + 1):
        sc = load_scene(os.path.join(samples, name + ".json"))
        sc.walk_obstacles_2d()
        ms = []
        for margin in opt.nav_margins[:2]:
            t = time.process_time()
            nav_grid_for_scene(sc, body + margin, opt.nav_cell)
            ms.append((time.process_time() - t) * 1e3)
        runs.append(ms)
    out[name] = [statistics.median(r[i] for r in runs[1:]) for i in (0, 1)]
print(json.dumps(out))
"""


def bench_grid_build(base, rounds, repeats, scenes):
    """Section 5's grid builds: CPU ms of both trees, alternating fresh processes."""
    trees = (("old", os.path.abspath(base)), ("new", REPO))
    results = {}
    for r in range(rounds):
        for label, tree in (trees if r % 2 else trees[::-1]):
            out = subprocess.run([sys.executable, "-c", _GRID_WORKER, tree, SAMPLES, str(repeats), ",".join(scenes)],
                                 capture_output=True, text=True)
            if out.returncode != 0:
                raise SystemExit(f"{label}: grid worker failed\n{out.stderr[-2000:]}")
            results.setdefault(label, []).append(json.loads(out.stdout.splitlines()[-1]))
    print(f"navigation grids of a new scene model, first and second tracking margin, CPU ms old -> new "
          f"(medians of {rounds} processes x {repeats} builds; load {os.getloadavg()[0]:.2f}):")
    for name in scenes:
        old, new = ([statistics.median(x[name][i] for x in results[lb]) for i in (0, 1)] for lb in ("old", "new"))
        print(f"  {name:15s} first {old[0]:5.1f} -> {new[0]:5.1f}  second {old[1]:5.1f} -> {new[1]:5.1f}  "
              f"both {sum(old):5.1f} -> {sum(new):5.1f}  x{sum(new) / sum(old):.2f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--scenes", default=",".join(SCENES), help="sample scenes for plan and bake")
    ap.add_argument("--baseline", help="another checkout to compare Plan and Bake with")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return _worker(args)
    if args.baseline:
        bench_baseline(args.baseline, args.rounds, args.repeats, args.scenes.split(","))
        return bench_grid_build(args.baseline, max(args.rounds, 2), max(args.repeats, 5), args.scenes.split(","))
    place_blender.register()
    try:
        print(f"bpy {bpy.app.version_string}, Python {sys.version.split()[0]}")
        bench_startup()
        bench_read(args.repeats)
        bench_bake(args.repeats)
        bench_plan_and_bake(max(1, args.repeats // 2), args.scenes.split(","))
        bench_grid_read(args.repeats)
    finally:
        place_blender.unregister()


if __name__ == "__main__":
    main()
