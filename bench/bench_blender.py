"""Benchmark of the Blender glue on the sample scenes (bpy module, no GUI).

    .venv/py311-bpy45/bin/python bench/bench_blender.py [--repeats 7] [--scenes living_room,...]

1. Reading the living room from Blender (evaluated meshes -> SCENE dict -> SceneModel).
2. Baking a 10 s demonstration (a planned one, time-stretched to 10 s at 30 fps) with
   the bulk writer, against writing the same keys with one ``keyframe_insert`` each
   (``bench_bake.one_at_a_time``) in the same run.
3. Plan and bake end to end (``planning.plan_and_bake``) on every sample .blend, with
   the split into scene reading, planning (core pipeline) and baking, cold (the scene
   model cache emptied before each run: what the first bake of a scene costs) and warm
   (baking again with nothing changed: the cached scene model, its navigation grid and
   obstacle spheres are reused).  The planner is prepared (library loaded) once before
   timing; its start-up cost is printed apart.

Medians over ``--repeats`` runs; targets from issue 8: read <= 20 ms, bake <= 100 ms,
plan and bake <= 200 ms.
"""

import argparse
import os
import statistics
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "bench"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from bench_bake import one_at_a_time  # noqa: E402
from place_addon import blender as place_blender  # noqa: E402
from place_addon.blender import planning  # noqa: E402
from place_addon.blender.armature import create_armature  # noqa: E402
from place_addon.blender.bake import bake_clip  # noqa: E402
from place_addon.blender.scene_reader import read_scene  # noqa: E402
from place_addon.core.clip import Clip  # noqa: E402
from place_addon.core.pipeline import plan  # noqa: E402
from place_addon.core.scene import load_scene  # noqa: E402

SAMPLES = os.path.join(REPO, "sample_scenes")
SCENES = ("living_room", "table_objects", "arm_obstacle", "narrow_passage", "short_range")


def _median_ms(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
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


def bench_startup():
    _open("living_room")
    t = time.perf_counter()
    planning.planner_for_settings(bpy.context.scene.place)
    print(f"planner start-up (library load, preparation), once per session: "
          f"{(time.perf_counter() - t) * 1e3:.0f} ms")


def bench_plan_and_bake(repeats, scenes=SCENES):
    rows = []
    for name in scenes:
        _open(name)
        runs = {}
        for kind in ("cold", "warm"):
            splits = []
            for _ in range(repeats):
                if kind == "cold":          # a scene not planned before: new SceneModel, grids, spheres
                    planning.SCENE_MODELS.clear()
                cpu = time.process_time()
                out = planning.plan_and_bake(bpy.context)
                splits.append({**out.seconds, "cpu": time.process_time() - cpu})
            runs[kind] = {k: statistics.median(s[k] for s in splits) * 1e3 for k in splits[0]}
        ok = "ok" if out.demonstration.ok else f"bounds not met ({out.demonstration.reason})"
        # Baseline in the same run: the core alone planning the scene's JSON, warm.
        model = load_scene(os.path.join(SAMPLES, name + ".json"))
        plan(model)
        cpu = time.process_time()
        runs["core"] = {"total": _median_ms(lambda: plan(model), repeats),
                        "cpu": (time.process_time() - cpu) / repeats * 1e3}
        rows.append((name, runs, ok))
    print(f"plan and bake (median of {repeats}; target <= 200 ms); cold: first bake of the scene "
          f"(model cache emptied), warm: bake again with nothing changed:")
    print("  (CPU: process time of the whole call, steadier than wall time on a shared machine)")
    print(f"  {'scene':16s} {'':5s} {'total':>8s} {'read':>7s} {'plan':>8s} {'bake':>7s} {'CPU':>7s}")
    for name, runs, ok in rows:
        for kind in ("cold", "warm"):
            med = runs[kind]
            print(f"  {name if kind == 'cold' else '':16s} {kind:5s} {med['total']:8.1f} "
                  f"{med['read']:7.2f} {med['plan']:8.1f} {med['bake']:7.2f} {med['cpu']:7.1f}  "
                  f"{ok if kind == 'cold' else ''}")
        core = runs["core"]["total"]
        print(f"  {'':16s} core  {core:8.1f} {'':34s} {runs['core']['cpu']:7.1f}  core plan() of the "
              f"JSON, warm (mean CPU); Blender warm / core = x{runs['warm']['total'] / core:.2f} "
              f"(CPU x{runs['warm']['cpu'] / runs['core']['cpu']:.2f})")
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--scenes", default=",".join(SCENES), help="sample scenes for plan and bake")
    args = ap.parse_args()
    place_blender.register()
    try:
        print(f"bpy {bpy.app.version_string}, Python {sys.version.split()[0]}")
        bench_startup()
        bench_read(args.repeats)
        bench_bake(args.repeats)
        bench_plan_and_bake(max(1, args.repeats // 2), args.scenes.split(","))
    finally:
        place_blender.unregister()


if __name__ == "__main__":
    main()
