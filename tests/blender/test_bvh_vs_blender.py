"""Cross-check our BVH reader and FK against something we did not write: Blender's BVH importer."""

import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender.bake import pose_bone_world_heads  # noqa: E402
from place_addon.core.bvh import read_bvh  # noqa: E402

CMU_SCALE = 0.056444     # what a user types into the importer's Scale field for CMU files
TOL = 1e-3               # metres


def _blender_import(path):
    before = set(bpy.data.objects)
    # Defaults spelled out: -Z forward, Y up, first BVH frame on frame 1, native Euler orders.
    result = bpy.ops.import_anim.bvh(filepath=path, global_scale=CMU_SCALE, axis_forward='-Z',
                                     axis_up='Y', frame_start=1, use_fps_scale=False,
                                     rotate_mode='NATIVE')
    assert result == {'FINISHED'}
    (obj,) = set(bpy.data.objects) - before
    assert obj.type == 'ARMATURE'
    return obj


def test_every_frame_of_131_01_matches_blenders_importer(cmu_dir):
    path = os.path.join(cmu_dir, "131_01.bvh")
    clip = read_bvh(path, scale=CMU_SCALE)
    skel = clip.skeleton
    obj = _blender_import(path)
    pos, _ = clip.fk()
    T = clip.n_frames
    assert T == 994
    bones = [n for n, e in zip(skel.names, skel.end_sites) if not e]
    assert {b.name for b in obj.data.bones} == set(bones)
    frames = np.arange(1, T + 1)            # Blender keys BVH frame i on scene frame 1 + i
    heads = pose_bone_world_heads(obj, frames, bones)
    err = np.linalg.norm(heads - pos[:, skel.indices(bones)], axis=-1)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() < TOL, (f"max {err.max() * 1000:.3f} mm at BVH frame {worst[0]}, "
                             f"joint {bones[worst[1]]}")
    # Blender puts each End Site at the tail of its parent's bone: compare those too.
    ends = np.flatnonzero(skel.end_sites)
    tails = pose_bone_world_heads(obj, frames, [skel.names[skel.parents[j]] for j in ends], tails=True)
    err = np.linalg.norm(tails - pos[:, ends], axis=-1)
    assert err.max() < TOL, f"max end-site error {err.max() * 1000:.3f} mm"


def test_axis_conversion_matches_blenders(cmu_dir):
    """BVH (x, y, z) -> Blender (x, -z, y): the subject stands up along +Z and walks along -Y."""
    clip = read_bvh(os.path.join(cmu_dir, "131_01.bvh"), scale=CMU_SCALE)
    pos, _ = clip.fk()
    head, toe = clip.skeleton.index("Head"), clip.skeleton.index("LeftToe")
    assert np.median(pos[:, head, 2]) > 1.0 and np.median(pos[:, toe, 2]) < 0.2
    travel = pos[-1, 0] - pos[0, 0]
    assert travel[1] < -2.0 and abs(travel[0]) < 0.5
