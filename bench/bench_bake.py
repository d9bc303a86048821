"""Benchmark: baking 131_02 onto an armature, bulk writes vs one keyframe_insert per key.

    python bench/bench_bake.py [--repeats 5] [--fps 120]

Both runs write the same keys (every non-end-site bone's quaternion, the root's
location) for every frame of the clip at the scene rate; the script checks that
the two armatures end up in the same pose.  Prints per-1000-key times and the ratio.
"""

import argparse
import os
import statistics
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from place_addon.blender.armature import create_armature  # noqa: E402
from place_addon.blender.bake import (_joint_mapping, _rest_orientations, bake_clip,  # noqa: E402
                                      bone_local_rotations, pose_bone_world_heads)
from place_addon.core.bvh import read_bvh  # noqa: E402

BVH = os.path.join(os.path.dirname(REPO), "shared", "mocap", "cmu", "131_02.bvh")


def one_at_a_time(obj, clip, frame_start):
    """The naive way: set the pose per frame and call keyframe_insert for each channel."""
    joints, names, joint_rest, parents = _joint_mapping(obj, clip.skeleton)
    bone_rest, heads = _rest_orientations(obj, names)
    _, world = clip.fk()
    local = bone_local_rotations(world[:, joints], joint_rest, bone_rest, parents)
    from place_addon.core import quat
    root_loc = quat.rotate(quat.inv(bone_rest[0])[None], clip.root_translation - heads[0][None])
    pbs = [obj.pose.bones[n] for n in names]
    for pb in pbs:
        pb.rotation_mode = 'QUATERNION'
    t0 = time.perf_counter()
    for t in range(clip.n_frames):
        f = frame_start + t
        root = pbs[0]
        root.location = root_loc[t]
        root.keyframe_insert("location", frame=f)
        for b, pb in enumerate(pbs):
            pb.rotation_quaternion = local[t, b]
            pb.keyframe_insert("rotation_quaternion", frame=f)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fps", type=float, default=120.0, help="scene frame rate (120 = no resampling)")
    args = ap.parse_args()
    if not os.path.isfile(BVH):
        sys.exit(f"motion capture not found: {BVH}")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = int(round(args.fps)), 1.0
    clip = read_bvh(BVH)
    obj = create_armature(bpy.context, clip.skeleton, "Bulk", body=False)
    n_bones = len(obj.data.bones)

    bulk = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        action, track, strip = bake_clip(obj, clip, "bench", scene=scene)
        bulk.append(time.perf_counter() - t0)
    frames = int(strip.frame_end - strip.frame_start) + 1
    keys = frames * (4 * n_bones + 3)
    t_bulk = statistics.median(bulk)

    naive = create_armature(bpy.context, clip.skeleton, "Naive", body=False)
    resampled = clip.resample(scene.render.fps / scene.render.fps_base)
    t_naive = one_at_a_time(naive, resampled, scene.frame_start)
    check = [scene.frame_start, scene.frame_start + frames // 2, scene.frame_start + frames - 1]
    names = [b.name for b in obj.data.bones]
    diff = np.abs(pose_bone_world_heads(obj, check, names) - pose_bone_world_heads(naive, check, names)).max()

    print(f"bpy {bpy.app.version_string}, Python {sys.version.split()[0]}")
    print(f"131_02: {clip.n_frames} frames at {clip.fps:g} fps -> {frames} frames at {args.fps:g} fps, "
          f"{n_bones} bones, {keys} keys")
    print(f"bake_clip (bulk foreach_set, whole bake incl. FK and conversion), median of {args.repeats}: "
          f"{t_bulk * 1000:.1f} ms = {t_bulk / keys * 1e6:.2f} ms per 1000 keys")
    print(f"keyframe_insert one channel at a time (writes only):            "
          f"{t_naive * 1000:.1f} ms = {t_naive / keys * 1e6:.2f} ms per 1000 keys")
    print(f"ratio keyframe_insert / bulk: {t_naive / t_bulk:.1f}x   "
          f"(pose difference between the two armatures: {diff * 1000:.4f} mm)")


if __name__ == "__main__":
    main()
