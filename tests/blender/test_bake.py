"""Baking a core Clip onto an armature: Blender's evaluation must reproduce core FK."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender.armature import create_armature  # noqa: E402
from place_addon.blender.bake import BAKED_PROPERTY, bake_clip, pose_bone_world_heads  # noqa: E402

TOL = 1e-3   # metres


def _bone_joints(obj, skel):
    names = [b.name for b in obj.data.bones]
    return names, skel.indices(names)


@pytest.fixture
def baked(cmu_131_01):
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0       # 120 fps capture -> 30 fps keys
    scene.frame_start = 5
    obj = create_armature(bpy.context, cmu_131_01.skeleton, "Demo")
    action, track, strip = bake_clip(obj, cmu_131_01, "131_01")
    return obj, action, track, strip, cmu_131_01.resample(30.0)


def test_evaluated_pose_matches_core_fk(baked):
    obj, _, _, strip, clip = baked
    skel = clip.skeleton
    pos, _ = clip.fk()
    names, joints = _bone_joints(obj, skel)
    sample = np.unique(np.r_[np.arange(0, clip.n_frames, 9), clip.n_frames - 1])
    frames = strip.frame_start + sample
    heads = pose_bone_world_heads(obj, frames, names)
    err = np.linalg.norm(heads - pos[sample][:, joints], axis=-1)
    assert err.max() < TOL, f"max head error {err.max() * 1000:.3f} mm"
    # Tails of bones ending at an end site check the leaf bones' rotations too.
    ends = np.flatnonzero(skel.end_sites)
    leaf_names = [skel.names[skel.parents[j]] for j in ends]
    tails = pose_bone_world_heads(obj, frames, leaf_names, tails=True)
    err = np.linalg.norm(tails - pos[sample][:, ends], axis=-1)
    assert err.max() < TOL, f"max end-site error {err.max() * 1000:.3f} mm"


def test_resampled_to_scene_fps_and_placed_at_frame_start(baked):
    obj, action, _, strip, clip = baked
    assert clip.n_frames == 249          # 994 frames at 120 fps = 8.275 s -> 249 frames at 30 fps
    assert strip.frame_start == 5.0
    assert strip.frame_end == 5.0 + clip.n_frames - 1
    assert tuple(action.frame_range) == (5.0, 5.0 + clip.n_frames - 1)


def test_action_is_slotted_and_on_its_own_track(baked):
    obj, action, track, strip, clip = baked
    adt = obj.animation_data
    assert track.name == "PLACE"
    assert [t.name for t in adt.nla_tracks] == ["PLACE"]
    assert list(track.strips) == [strip] and strip.action == action
    assert adt.action is None                      # the active action slot stays free
    assert action.get(BAKED_PROPERTY)
    assert len(action.slots) == 1 and len(action.layers) == 1
    assert len(action.layers[0].strips) == 1
    slot = action.slots[0]
    assert strip.action_slot == slot
    cb = action.layers[0].strips[0].channelbag(slot)
    n_bones = len(obj.data.bones)
    assert len(cb.fcurves) == 4 * n_bones + 3      # quaternions for all, location for the root
    for fc in cb.fcurves:
        assert len(fc.keyframe_points) == clip.n_frames
        assert fc.group is not None
        assert all(k.interpolation == 'LINEAR' for k in fc.keyframe_points)
    paths = {fc.data_path for fc in cb.fcurves}
    assert 'pose.bones["Hips"].location' in paths
    assert 'pose.bones["LeftKnee"].rotation_quaternion' in paths


def test_quaternion_keys_are_sign_continuous(baked):
    obj, action, _, _, _ = baked
    cb = action.layers[0].strips[0].channelbag(action.slots[0])
    for bone in obj.data.bones:
        path = f'pose.bones["{bone.name}"].rotation_quaternion'
        q = np.array([[k.co[1] for k in cb.fcurves.find(path, index=i).keyframe_points]
                      for i in range(4)]).T
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
        assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0.0), bone.name


def _user_animation(obj):
    """An animator's own NLA track and active action on the armature (both slotted)."""
    adt = obj.animation_data_create()
    strip_action = bpy.data.actions.new("user_wave")
    slot = strip_action.slots.new('OBJECT', obj.name)
    cb = strip_action.layers.new("L").strips.new(type='KEYFRAME').channelbag(slot, ensure=True)
    fc = cb.fcurves.new('pose.bones["LeftElbow"].scale', index=0)
    fc.keyframe_points.add(2)
    fc.keyframe_points.foreach_set("co", [1.0, 1.0, 40.0, 1.5])
    fc.update()
    track = adt.nla_tracks.new()
    track.name = "Mine"
    track.strips.new("user_wave", 1, strip_action)

    active = bpy.data.actions.new("user_active")
    aslot = active.slots.new('OBJECT', obj.name)
    acb = active.layers.new("L").strips.new(type='KEYFRAME').channelbag(aslot, ensure=True)
    afc = acb.fcurves.new('pose.bones["Head"].scale', index=2)
    afc.keyframe_points.add(1)
    afc.keyframe_points.foreach_set("co", [1.0, 1.2])
    afc.update()
    adt.action = active
    if adt.action_slot != aslot:        # assigning the same slot again crashed bpy 4.5.15
        adt.action_slot = aslot


def _snapshot(obj):
    adt = obj.animation_data
    out = {"active": (adt.action.name, adt.action_slot.identifier)}
    for t in adt.nla_tracks:
        if t.name.startswith("PLACE"):
            continue
        out[t.name] = []
        for s in t.strips:
            a = s.action
            keys = []
            for layer in a.layers:
                for st in layer.strips:
                    for fc in st.channelbag(a.slots[0]).fcurves:
                        keys.append((fc.data_path, fc.array_index, [tuple(k.co) for k in fc.keyframe_points]))
            out[t.name].append((s.name, a.name, s.frame_start, s.frame_end, s.action_slot.identifier, keys))
    for name in ("user_wave", "user_active"):
        a = bpy.data.actions[name]
        for layer in a.layers:
            for st in layer.strips:
                for fc in st.channelbag(a.slots[0]).fcurves:
                    out[(name, fc.data_path)] = [tuple(k.co) for k in fc.keyframe_points]
    return out


def test_user_animation_survives_bake_and_rebake(cmu_131_01):
    obj = create_armature(bpy.context, cmu_131_01.skeleton, "Demo")
    _user_animation(obj)
    before = _snapshot(obj)
    bake_clip(obj, cmu_131_01[:200], "first")
    assert _snapshot(obj) == before
    first = bpy.data.actions["first"]
    action, track, strip = bake_clip(obj, cmu_131_01[200:400], "second")
    assert _snapshot(obj) == before
    names = [t.name for t in obj.animation_data.nla_tracks]
    assert sorted(names) == ["Mine", "PLACE"]
    assert list(track.strips) == [strip] and strip.action == action
    assert "first" not in bpy.data.actions                       # our previous bake was replaced
    del first


def test_a_users_track_with_our_name_is_not_replaced(cmu_131_01):
    obj = create_armature(bpy.context, cmu_131_01.skeleton, "Demo")
    adt = obj.animation_data_create()
    user = bpy.data.actions.new("user")
    user.slots.new('OBJECT', obj.name)
    theirs = adt.nla_tracks.new()
    theirs.name = "PLACE"
    theirs.strips.new("user", 1, user)
    _, track, _ = bake_clip(obj, cmu_131_01[:50], "ours")
    assert track.name == "PLACE.001"
    assert [s.action.name for s in theirs.strips] == ["user"]


def test_skeleton_mismatch_is_refused(cmu_131_01):
    from place_addon.core.skeleton import Skeleton
    skel = cmu_131_01.skeleton
    obj = create_armature(bpy.context, skel, "Demo", body=False)
    longer = Skeleton(skel.names, skel.parents, skel.offsets * 1.1, skel.rest_rotations,
                      skel.end_sites, skel.forward)
    with pytest.raises(ValueError, match="does not match the rest pose"):
        bake_clip(obj, cmu_131_01.replace(skeleton=longer), "bad")


def test_general_formula_with_oriented_rest_joints(small_skeleton):
    """Joints with non-identity rest rotations (rigs, not BVH): heads and tips still match FK."""
    from place_addon.core import quat
    from place_addon.core.clip import Clip
    rng = np.random.default_rng(7)
    rest = quat.normalize(rng.normal(size=(12, 4)))
    skel = small_skeleton(rest)
    T = 40
    wiggle = quat.exp(rng.normal(scale=0.5, size=(T, 12, 3)))
    rotations = quat.mul(rest[None], wiggle)
    root = np.cumsum(rng.normal(scale=0.02, size=(T, 3)), axis=0) + [0.0, 0.0, 1.0]
    clip = Clip(skel, 30.0, root, rotations)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    obj = create_armature(bpy.context, skel, "Oriented")
    _, _, strip = bake_clip(obj, clip, "wiggle")
    pos, _ = clip.fk()
    frames = strip.frame_start + np.arange(T)
    names, joints = _bone_joints(obj, skel)
    err = np.linalg.norm(pose_bone_world_heads(obj, frames, names) - pos[:, joints], axis=-1)
    assert err.max() < 1e-4
    ends = np.flatnonzero(skel.end_sites)
    tails = pose_bone_world_heads(obj, frames, [skel.names[skel.parents[j]] for j in ends], tails=True)
    assert np.linalg.norm(tails - pos[:, ends], axis=-1).max() < 1e-4
