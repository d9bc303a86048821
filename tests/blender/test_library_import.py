"""Motion library from Actions in the .blend file: Blender's own BVH importer makes the Action,
our extraction turns it into a core clip, and the core importer builds the library."""

import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender.library_import import (armature_actions, armature_skeleton,  # noqa: E402
                                                clip_from_action, import_actions)
from place_addon.core.bvh import read_bvh  # noqa: E402
from place_addon.core.importer import MotionImportError, import_bvh_folder  # noqa: E402
from place_addon.core.library import load_library  # noqa: E402

CMU_SCALE = 0.056444      # CMU file unit in metres (what a user types into Blender's Scale field)
FK_TOL = 1e-3             # m: extracted FK vs our BVH reader's FK, every joint and frame


def _blender_import(path):
    before = set(bpy.data.objects)
    result = bpy.ops.import_anim.bvh(filepath=path, global_scale=CMU_SCALE, axis_forward='-Z',
                                     axis_up='Y', frame_start=1, use_fps_scale=False,
                                     update_scene_fps=True, rotate_mode='NATIVE')
    assert result == {'FINISHED'}
    (obj,) = set(bpy.data.objects) - before
    return obj


@pytest.fixture
def take_131_02(cmu_dir):
    path = os.path.join(cmu_dir, "131_02.bvh")
    return path, _blender_import(path)


def test_extracted_action_has_the_bvh_readers_forward_kinematics(take_131_02):
    path, obj = take_131_02
    ref = read_bvh(path, scale=CMU_SCALE)
    (action,) = armature_actions(obj)
    clip = clip_from_action(obj, action)
    assert clip.fps == pytest.approx(ref.fps, rel=1e-4) and clip.n_frames == ref.n_frames == 1247
    assert set(clip.skeleton.names) == set(ref.skeleton.names)      # end sites named as the reader does
    pos, _ = clip.fk()
    ref_pos, _ = ref.fk()
    err = np.linalg.norm(pos[:, clip.skeleton.indices(ref.skeleton.names)] - ref_pos, axis=-1)
    assert err.max() <= FK_TOL, f"max {err.max() * 1000:.3f} mm"
    # Facing: the skeleton's forward carried by the root gives the reader's headings (rad).
    assert np.allclose(clip.floor_trajectory()[1], ref.floor_trajectory()[1], atol=1e-3)
    # The armature's animation data is as it was.
    assert obj.animation_data.action == action and bpy.context.scene.frame_current == 1


def test_library_from_the_action_matches_the_bvh_folder_import(take_131_02, tmp_path):
    path, obj = take_131_02
    folder = tmp_path / "bvh"
    folder.mkdir()
    os.symlink(path, folder / "131_02.bvh")          # the shared file is read, not copied
    from_bvh = import_bvh_folder(folder)
    out = tmp_path / "from_actions.npz"
    lines = []
    result = import_actions(obj, armature_actions(obj), out_path=out, report=lines.append)
    lib = load_library(out)
    assert lib.categories() == from_bvh.library.categories()
    assert lib.categories()["walk_cycle"] >= 2 and lib.categories()["departure"] >= 1
    # Same segments, to a frame, as the BVH path.
    seg = [(s.category, s.source_frames) for s in result.takes[0].segments]
    ref = [(s.category, s.source_frames) for s in from_bvh.takes[0].segments]
    assert len(seg) == len(ref)
    for (c, (a, b)), (rc, (ra, rb)) in zip(seg, ref):
        assert c == rc and abs(a - ra) <= 4 and abs(b - rb) <= 4       # source frames at 120 fps
    assert any("written:" in line for line in lines) and result.written == os.fspath(out)


def test_no_usable_action_writes_nothing(small_skeleton, tmp_path):
    from place_addon.blender.armature import create_armature
    obj = create_armature(bpy.context, small_skeleton(), "Still")
    skel = armature_skeleton(obj)
    assert skel.n_joints >= 6
    out = tmp_path / "lib.npz"
    with pytest.raises(MotionImportError, match="no actions"):
        import_actions(obj, armature_actions(obj), out_path=out)
    # A static pose keyed on the armature: read, rejected, nothing written.
    obj.keyframe_insert(data_path="location", frame=1)
    pb = obj.pose.bones[0]
    pb.keyframe_insert(data_path="rotation_quaternion", frame=1)
    pb.keyframe_insert(data_path="rotation_quaternion", frame=40)
    with pytest.raises(MotionImportError, match="no usable motion"):
        import_actions(obj, armature_actions(obj), out_path=out)
    assert not out.exists()


def test_operator_writes_the_library_and_reports(registered, take_131_02, tmp_path):
    _, obj = take_131_02
    bpy.context.view_layer.objects.active = obj
    out = tmp_path / "ops.npz"
    assert bpy.ops.place.import_library_from_actions(filepath=str(out), source='ACTIVE') == {'FINISHED'}
    lib = load_library(out)
    assert lib.categories()["walk_cycle"] >= 2
    # An armature without actions: one error, nothing written.
    from place_addon.blender.armature import create_armature
    from place_addon.core.skeleton import Skeleton
    other = create_armature(bpy.context, Skeleton(("Root", "Shin"), [-1, 0], [[0, 0, 1], [0, 0, -0.9]]), "Bare")
    bpy.context.view_layer.objects.active = other
    bad = tmp_path / "bad.npz"
    with pytest.raises(RuntimeError, match="no actions"):
        bpy.ops.place.import_library_from_actions(filepath=str(bad))
    assert not bad.exists()
