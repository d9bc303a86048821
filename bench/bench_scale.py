"""Scale benchmark: scene size (obstacle triangles) and path length.

    PYTHONPATH=. .venv/py311-bpy45/bin/python bench/bench_scale.py [--sizes 1000,10000,...]
        [--lengths 2,5,10,20,50] [--repeats 3] [--skip-blender] [--skip-paths] [--skip-core]
        [--baseline REV [--baseline-max 50000]] [--baseline-tree DIR]

1. Triangles: the living room plus clutter — eight UV spheres (0.12 m) in the corners, on the
   shelf and on the armchair, subdivided until the scene has N obstacle triangles, 1k to
   500k.  For each N, in its own process (so that its peak resident memory is its own):
   ``core.scene.scene_from_dict`` (arrays as the Blender reader gives them); the one-time
   structures apart on fresh scene models — the walking footprint (slab clip), the
   navigation grid on it, the scene's triangle BVH; the whole pipeline on a fresh model
   (cold: builds all of them once) and again on the same model (warm), with the placement
   stage apart.  ``--baseline REV`` also builds the navigation grid with
   ``core/navigation.py`` of git revision REV on the same footprint (old/new ratio).  Then
   in Blender (``bpy``): the scene reader on the built scene and Plan and Bake end to end,
   cold (the scene model cache emptied first: it reads the scene and pays every one-time
   structure, as the first bake of a scene does) and warm (bake again, nothing changed);
   the motion library is loaded before timing.  Ratios are cost
   per triangle relative to the smallest scene: growth no worse than linear keeps them at
   or below 1.  Target: Plan and Bake of the 200k-triangle scene < 1 s.
2. Paths: a corridor room, start to table L m apart (2 → 50 m).  Each length runs in its
   own process (``--one-path L``) so its peak resident memory is its own: the pipeline's
   locomotion stage time, total time and peak RSS, with ratios against the shortest.

Median of ``--repeats`` where repeated; the machine is shared, so read ``uptime`` with it.
"""
import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from place_addon.core import scene_builders as sb  # noqa: E402
from place_addon.core.pipeline import PipelineOptions, planner_for, task_from_dict  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402

CLUTTER_SPOTS = [(0.25, 0.25, 0.0), (6.75, 0.25, 0.0), (6.75, 5.3, 0.0), (0.25, 5.3, 0.0),
                 (0.5, 5.75, 1.9), (1.25, 5.75, 1.9), (2.0, 5.75, 1.9), (1.4, 1.0, 0.8)]


def sphere_mesh(center, radius, n_lat, n_lon):
    """UV sphere: 2 * n_lon * (n_lat - 1) triangles."""
    lat = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    ring = np.stack(np.meshgrid(lat, lon, indexing="ij"), -1).reshape(-1, 2)
    v = np.c_[np.sin(ring[:, 0]) * np.cos(ring[:, 1]), np.sin(ring[:, 0]) * np.sin(ring[:, 1]),
              np.cos(ring[:, 0])]
    v = np.vstack([[0, 0, 1], v, [0, 0, -1]]) * radius + np.asarray(center) + [0, 0, radius]
    idx = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    tris = [(0, idx(0, j), idx(0, j + 1)) for j in range(n_lon)]
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            tris += [(a, c, b), (b, c, d)]
    bottom = len(v) - 1
    tris += [(bottom, idx(n_lat - 2, j + 1), idx(n_lat - 2, j)) for j in range(n_lon)]
    return v, np.array(tris)


def cluttered_living_room(n_triangles):
    """The living room with clutter bringing it to about ``n_triangles`` obstacle triangles."""
    data = sb.living_room_scene()
    base = sum(len(o["triangles"]) for o in data["objects"])
    per = max((n_triangles - base) // len(CLUTTER_SPOTS), 8)
    n_lon = max(int(np.sqrt(per)), 4)
    n_lat = max(per // (2 * n_lon) + 1, 3)
    for k, spot in enumerate(CLUTTER_SPOTS):
        v, t = sphere_mesh(spot, 0.12, n_lat, n_lon)
        data["objects"].append({"name": f"clutter_{k}", "vertices": v, "triangles": t})
    for o in data["objects"]:                 # arrays, as the Blender reader hands them over
        o["vertices"] = np.asarray(o["vertices"], dtype=np.float64)
        o["triangles"] = np.asarray(o["triangles"], dtype=np.int64)
    return data, sum(len(o["triangles"]) for o in data["objects"])


def _ms(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times), out


def one_size(n, repeats, baseline=None):
    """One scene size in this process (its peak RSS is its own): the one-time structures
    apart, then the pipeline on fresh scene models (cold) and again (warm)."""
    from place_addon.core.navigation import nav_grid_for_scene
    planner = planner_for()
    data, tris = cluttered_living_room(n)
    t_read, _ = _ms(lambda: scene_from_dict(data), repeats)
    radius = planner.body_radius + PipelineOptions().nav_margins[0]   # the pipeline's first grid
    parts = {"footprint": [], "grid": [], "grid_cpu": [], "scene_bvh": [], "baseline_grid": []}
    for _ in range(repeats):
        model = scene_from_dict(data)
        t = time.perf_counter()
        model.walk_obstacles_2d()
        parts["footprint"].append((time.perf_counter() - t) * 1e3)
        t, c = time.perf_counter(), time.process_time()
        nav_grid_for_scene(model, radius)
        parts["grid"].append((time.perf_counter() - t) * 1e3)
        parts["grid_cpu"].append((time.process_time() - c) * 1e3)
        t = time.perf_counter()
        model.all_bvh                                      # noqa: B018 - the one scene BVH
        parts["scene_bvh"].append((time.perf_counter() - t) * 1e3)
    colds, cold_cpu, warms, place, nav, stages = [], [], [], [], [], []
    for _ in range(repeats):
        model = scene_from_dict(data)
        task = task_from_dict(data, model)
        t, c = time.perf_counter(), time.process_time()
        d = planner.plan(model, task)
        colds.append((time.perf_counter() - t) * 1e3)
        cold_cpu.append((time.process_time() - c) * 1e3)
        stages.append(d.timings_ms)
        nav.append(d.timings_ms.get("navigation_grid", 0.0))
        t = time.perf_counter()
        d = planner.plan(model, task)
        warms.append((time.perf_counter() - t) * 1e3)
        place.append(d.timings_ms.get("placement", 0.0))
        if not d.ok:
            raise SystemExit(f"{tris} triangles: {d.reason}")
    row = {"triangles": tris, "read": t_read, "cold": statistics.median(colds),
           "cold_cpu": statistics.median(cold_cpu),
           "warm": statistics.median(warms), "placement": statistics.median(place),
           "nav": statistics.median(nav),
           "cold_stages": {k: statistics.median(s[k] for s in stages) for k in stages[0]},
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    for _ in range(repeats if baseline is not None else 0):   # after the peak RSS is read
        model = scene_from_dict(data)
        model.walk_obstacles_2d()
        t = time.perf_counter()
        baseline.nav_grid_for_scene(model, radius)
        parts["baseline_grid"].append((time.perf_counter() - t) * 1e3)
    row.update({k: statistics.median(v) for k, v in parts.items() if v})
    print(json.dumps(row))


def load_baseline(rev):
    """``core.navigation`` as of git revision ``rev``, for same-run comparisons of the grid."""
    import types
    src = subprocess.run(["git", "show", f"{rev}:place_addon/core/navigation.py"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    mod = types.ModuleType("place_addon.core._baseline_navigation")
    mod.__package__ = "place_addon.core"
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    exec(compile(src, f"{rev}:navigation.py", "exec"), mod.__dict__)
    return mod


def _one_size_run(root, n, repeats, extra=()):
    """The ``--one-size`` row of the bench script under ``root`` (this tree or a baseline)."""
    cmd = [sys.executable, os.path.join(root, "bench", "bench_scale.py"), "--one-size", str(n),
           "--repeats", str(repeats), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=root,
                          env={**os.environ, "PYTHONPATH": root})
    if proc.returncode != 0:
        raise RuntimeError((proc.stderr or proc.stdout).strip().splitlines()[-1:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def core_sizes(sizes, repeats, baseline=None, baseline_max=0, baseline_tree=None):
    print("== scene size, core (ms; median of", repeats, "; each size in its own process)")
    print("   footprint: slab clip of the blocking triangles; grid: navigation grid on it"
          " (wall, and process CPU);")
    print("   scene BVH: the one BVH over all triangles (sight, containment, clearance); placement: warm")
    print("   pipeline cold: fresh scene model (builds all of them; wall, and process CPU);"
          " warm: same model again")
    head = (f"{'triangles':>10} {'read':>7} {'footprint':>10} {'grid':>7} {'(CPU)':>6} {'scene BVH':>10} "
            f"{'placement':>10} {'cold':>7} {'(CPU)':>6} {'warm':>6} {'peak RSS MB':>12}")
    if baseline:
        head += f"  {'grid at ' + baseline:>16} {'old/new':>8}"
    print(head)
    rows = []
    old_rows = []
    for n in sizes:
        try:
            if baseline_tree:              # the baseline first, then this tree, per size
                old_rows.append(_one_size_run(baseline_tree, n, repeats))
            r = _one_size_run(ROOT, n, repeats, ("--baseline", baseline) if baseline and n <= baseline_max else ())
        except RuntimeError as exc:
            print(f"{n:>10}  failed: {exc}")
            continue
        rows.append(r)
        line = (f"{r['triangles']:>10} {r['read']:>7.1f} {r['footprint']:>10.1f} {r['grid']:>7.1f} "
                f"{r['grid_cpu']:>6.1f} "
                f"{r['scene_bvh']:>10.1f} {r['placement']:>10.1f} {r['cold']:>7.0f} {r['cold_cpu']:>6.0f} "
                f"{r['warm']:>6.0f} "
                f"{r['peak_rss_mb']:>12.0f}")
        if "baseline_grid" in r:
            line += f"  {r['baseline_grid']:>16.0f} {r['baseline_grid'] / r['grid']:>8.1f}"
        print(line)
        top = sorted(((v, k) for k, v in r["cold_stages"].items() if k != "total"), reverse=True)[:4]
        print("           cold, where the time goes: " + ", ".join(f"{k} {v:.0f}" for v, k in top))
    if rows:
        _ratios(rows, ("read", "footprint", "grid", "grid_cpu", "scene_bvh", "placement", "cold",
                       "cold_cpu", "warm"))
    if old_rows:
        keys = ("read", "footprint", "grid_cpu", "scene_bvh", "placement", "cold", "warm")
        print(f"   baseline {baseline_tree} (same sizes, run just before each row): old ms, old/new")
        for o, r in zip(old_rows, rows):
            print(f"   {r['triangles']:>8}: " + "  ".join(
                f"{k} {o[k]:.0f} x{o[k] / max(r[k], 1e-9):.2f}" for k in keys if k in o))
    return rows


def _ratios(rows, keys):
    base = rows[0]
    print("   cost per triangle relative to the smallest scene (<= 1: no worse than linear):")
    for r in rows[1:]:
        k = r["triangles"] / base["triangles"]
        parts = "  ".join(f"{key} {r[key] / max(base[key], 1e-9) / k:6.3f}" for key in keys)
        print(f"   {r['triangles']:>8}: triangles x{k:7.1f}   {parts}")


def blender_sizes(sizes, repeats):
    import bpy
    from place_addon import blender as place_blender
    from place_addon.blender import planning
    from place_addon.blender.scene_build import build_scene
    from place_addon.blender.scene_reader import read_scene
    place_blender.register()
    rows = []
    print("== scene size, Blender (ms; median of", repeats, ")")
    print("   plan+bake cold: scene model cache emptied first (the first bake of a scene);"
          " warm: baked again, nothing changed")
    print("   CPU: process time of the cold call (steadier than wall time on a shared machine)")
    print(f"{'triangles':>10} {'read_scene':>11} {'cold':>7} {'(read':>7} {'plan':>6} "
          f"{'bake)':>6} {'CPU':>6} {'warm':>6}")
    try:
        for n in sizes:
            bpy.ops.wm.read_factory_settings(use_empty=True)
            data, tris = cluttered_living_room(n)
            build_scene({**data, "objects": [{**o, "vertices": o["vertices"].tolist(),
                                              "triangles": o["triangles"].tolist()}
                                             for o in data["objects"]]})
            bpy.context.scene.render.fps = 30
            bpy.context.view_layer.update()
            planning.planner_for_settings(bpy.context.scene.place)      # library loaded once
            t_read, read = _ms(lambda: read_scene(bpy.context, bpy.context.scene.place), repeats)
            got = sum(len(o["triangles"]) for o in read.data["objects"])
            colds, warms = [], []
            for _ in range(repeats):
                planning.SCENE_MODELS.clear()
                cpu = time.process_time()
                out = planning.plan_and_bake(bpy.context)
                colds.append({**out.seconds, "cpu": time.process_time() - cpu})
                warms.append(planning.plan_and_bake(bpy.context).seconds["total"])
            sec = {k: statistics.median(o[k] for o in colds) * 1e3 for k in colds[0]}
            row = {"triangles": got, "read": t_read, "cold": sec["total"], "cold_cpu": sec["cpu"],
                   "warm": statistics.median(warms) * 1e3}
            rows.append(row)
            print(f"{got:>10} {t_read:>11.1f} {sec['total']:>7.0f} {sec['read']:>7.0f} "
                  f"{sec['plan']:>6.0f} {sec['bake']:>6.0f} {sec['cpu']:>6.0f} {row['warm']:>6.0f}"
                  + ("   (target: cold < 1000 ms at 200k)" if 150_000 <= got <= 250_000 else ""))
    finally:
        place_blender.unregister()
    _ratios(rows, ("read", "cold", "cold_cpu", "warm"))
    return rows


def corridor_scene(length):
    """Start at x = 1; the table (target on it) ``length`` m further; the observer beyond."""
    x_table = 1.0 + length
    objs = sb.walls_objects((0.0, 0.0), (x_table + 3.0, 4.0))
    objs.append(sb.table_object("table", (x_table + 0.4, 2.0), (0.8, 0.8)))
    objs.append(sb.box_object("fax", [x_table + 0.3, 1.9, 0.75], [x_table + 0.5, 2.1, 0.85],
                              walk="free"))
    return sb.scene_dict(objs, target=("fax", (x_table + 0.4, 2.0, 0.8)),
                         observer=("viewer", (x_table + 2.2, 3.0, 1.6)),
                         demonstrator=((1.0, 2.0), 0.0), action={"type": "point"})


def one_path(length, repeats):
    planner = planner_for()
    data = corridor_scene(length)
    runs = []
    for _ in range(repeats):
        model = scene_from_dict(data)
        d = planner.plan(model, task_from_dict(data, model))
        runs.append(d)
    s = runs[-1].steps[0] if runs[-1].steps else None
    out = {"length": length, "ok": runs[-1].ok, "reason": runs[-1].reason,
           "path_m": float(s.path.length) if s else None,
           "locomotion_ms": statistics.median(r.timings_ms.get("locomotion", 0.0) for r in runs),
           "total_ms": statistics.median(r.timings_ms.get("total", 0.0) for r in runs),
           "nav_ms": statistics.median(r.timings_ms.get("navigation_grid", 0.0) for r in runs),
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    print(json.dumps(out))


def paths(lengths, repeats):
    print("== path length (each in its own process; ms median of", repeats, ", peak RSS MB)")
    print(f"{'length m':>9} {'path m':>7} {'locomotion':>11} {'nav grid':>9} {'total':>7} "
          f"{'peak RSS':>9}  ok")
    rows = []
    for length in lengths:
        proc = subprocess.run([sys.executable, __file__, "--one-path", str(length), "--repeats",
                               str(repeats)], capture_output=True, text=True, cwd=ROOT)
        if proc.returncode != 0:
            print(f"{length:>9g}  failed: {proc.stderr.strip().splitlines()[-1:]}")
            continue
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(r)
        print(f"{length:>9g} {r['path_m'] or 0:>7.1f} {r['locomotion_ms']:>11.0f} "
              f"{r['nav_ms']:>9.0f} {r['total_ms']:>7.0f} {r['peak_rss_mb']:>9.0f}  {r['ok']}"
              + ("" if r["ok"] else f"  ({r['reason']})"))
    if len(rows) > 1:
        b = rows[0]
        print("   ratios to the shortest (length ratio: locomotion, total, peak RSS):")
        for r in rows[1:]:
            print(f"   {r['length']:>5g} m: x{r['length'] / b['length']:5.1f}: "
                  f"{r['locomotion_ms'] / max(b['locomotion_ms'], 1e-9):6.2f} "
                  f"{r['total_ms'] / b['total_ms']:6.2f} {r['peak_rss_mb'] / b['peak_rss_mb']:6.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1000,10000,50000,100000,200000,500000")
    ap.add_argument("--lengths", default="2,5,10,20,50")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-blender", action="store_true")
    ap.add_argument("--skip-paths", action="store_true")
    ap.add_argument("--skip-core", action="store_true")
    ap.add_argument("--baseline", metavar="REV",
                    help="also time the navigation grid of git revision REV (same scenes, same run)")
    ap.add_argument("--baseline-tree", metavar="DIR",
                    help="also run the core sizes with the bench of an exported earlier tree "
                         "(git archive REV | tar -x -C DIR; a .venv link in it), old/new ratios")
    ap.add_argument("--baseline-max", type=int, default=50000,
                    help="largest scene for the baseline grid (the old one may be slow)")
    ap.add_argument("--one-path", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--one-size", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one_path is not None:
        one_path(args.one_path, args.repeats)
        return
    if args.one_size is not None:
        one_size(args.one_size, args.repeats, load_baseline(args.baseline) if args.baseline else None)
        return
    print("load:", os.getloadavg())
    sizes = [int(s) for s in args.sizes.split(",")]
    if not args.skip_core:
        core_sizes(sizes, args.repeats, args.baseline, args.baseline_max, args.baseline_tree)
    if not args.skip_blender:
        blender_sizes(sizes, args.repeats)
    if not args.skip_paths:
        paths([float(x) for x in args.lengths.split(",")], args.repeats)
    print("load:", os.getloadavg())


if __name__ == "__main__":
    main()
