"""Benchmark: reading 131_02.bvh with our reader vs Blender's importer; FK of 131_02.

    python bench/bench_bvh.py [--repeats 7]

Needs the bpy module for the importer comparison (without it only our figures are
printed).  All figures are medians of repeated runs in this one process.
Targets (issue 2): our reader at least 5x faster than bpy.ops.import_anim.bvh;
FK of 131_02 (1247 frames x 31 joints) at most 5 ms.
"""

import argparse
import os
import statistics
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from place_addon.core.bvh import read_bvh  # noqa: E402

BVH = os.path.join(os.path.dirname(REPO), "shared", "mocap", "cmu", "131_02.bvh")


def median_time(fn, repeats, setup=None):
    times = []
    for _ in range(repeats):
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    if not os.path.isfile(BVH):
        sys.exit(f"motion capture not found: {BVH}")
    try:
        import bpy
    except ImportError:
        bpy = None

    t_ours = median_time(lambda: read_bvh(BVH), args.repeats)
    clip = read_bvh(BVH)
    t_fk = median_time(clip.fk, max(args.repeats, 21))
    print(f"Python {sys.version.split()[0]}" + (f", bpy {bpy.app.version_string}" if bpy else ", no bpy"))
    print(f"131_02: {clip.n_frames} frames x {clip.skeleton.n_joints} joints "
          f"({int((~clip.skeleton.end_sites).sum())} animated)")
    print(f"core read_bvh:             {t_ours * 1000:8.1f} ms (median of {args.repeats})")
    print(f"core FK (clip.fk):         {t_fk * 1000:8.2f} ms (median of {max(args.repeats, 21)}; target <= 5 ms)")
    if bpy is None:
        return

    def reset():
        bpy.ops.wm.read_factory_settings(use_empty=True)

    def blender_import():
        bpy.ops.import_anim.bvh(filepath=BVH, global_scale=0.056444)

    t_blender = median_time(blender_import, max(3, args.repeats // 2), setup=reset)

    from place_addon.blender.armature import create_armature
    from place_addon.blender.bake import bake_clip

    def ours_into_blender():
        c = read_bvh(BVH)
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = 120, 1.0     # same keys as the importer: no resampling
        bake_clip(create_armature(bpy.context, c.skeleton, "131_02", body=False), c, "131_02", scene=scene)

    t_full = median_time(ours_into_blender, max(3, args.repeats // 2), setup=reset)
    print(f"bpy.ops.import_anim.bvh:   {t_blender * 1000:8.1f} ms (median of {max(3, args.repeats // 2)}; "
          f"parse + armature + per-key writes)")
    print(f"ratio importer / read_bvh: {t_blender / t_ours:8.1f}x  (target >= 5x)")
    print(f"ours end to end in Blender (read_bvh + create_armature + bake_clip at 120 fps): "
          f"{t_full * 1000:.1f} ms, {t_blender / t_full:.1f}x faster than the importer")


if __name__ == "__main__":
    main()
