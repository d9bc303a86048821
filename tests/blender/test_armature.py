"""Armature and body built from a core Skeleton."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender.armature import (BODY_SUFFIX, RIG_PROPERTY, body_shapes, bone_layout,  # noqa: E402
                                         create_armature, rig_info)


def _roles(skel):
    """Bone name -> capsule (y0, y1, rx, rz, side)."""
    joints, heads, tails, _ = bone_layout(skel)
    return {skel.names[j]: shape for j, shape in zip(joints, body_shapes(skel, joints, heads, tails))}


def test_one_bone_per_joint_with_heads_at_rest_positions(cmu_131_01):
    skel = cmu_131_01.skeleton
    obj = create_armature(bpy.context, skel, "Demo")
    bones = obj.data.bones
    expected = [n for n, e in zip(skel.names, skel.end_sites) if not e]
    assert sorted(b.name for b in bones) == sorted(expected)
    pos, _ = skel.rest_world()
    for name in expected:
        j = skel.index(name)
        b = bones[name]
        np.testing.assert_allclose(b.head_local, pos[j], atol=1e-6)
        assert b.length > 1e-3
        parent = skel.parents[j]
        assert (b.parent.name if b.parent else None) == (skel.names[parent] if parent >= 0 else None)
    for pb in obj.pose.bones:
        assert pb.rotation_mode == 'QUATERNION'


def test_leaf_bones_point_at_their_end_sites_and_branches_at_the_spine(cmu_131_01):
    skel = cmu_131_01.skeleton
    obj = create_armature(bpy.context, skel, "Demo")
    pos, _ = skel.rest_world()
    bones = obj.data.bones
    for j in np.flatnonzero(skel.end_sites):
        parent = skel.names[skel.parents[j]]
        np.testing.assert_allclose(bones[parent].tail_local, pos[j], atol=1e-6)
    # Hips (three children at zero offset) points up the spine, not down a leg.
    hips = bones["Hips"]
    assert (hips.tail_local - hips.head_local).normalized().z > 0.9
    np.testing.assert_allclose(hips.tail_local, pos[skel.index("Chest")], atol=1e-6)


def test_rolls_are_mirror_symmetric(cmu_131_01):
    skel = cmu_131_01.skeleton
    obj = create_armature(bpy.context, skel, "Demo")
    bones = obj.data.bones
    for left, right in (("LeftShoulder", "RightShoulder"), ("LeftHip", "RightHip"),
                        ("LeftAnkle", "RightAnkle")):
        zl = np.array(bones[left].matrix_local.to_3x3().col[2])
        zr = np.array(bones[right].matrix_local.to_3x3().col[2])
        zr[0] = -zr[0]                      # mirror across the sagittal plane x = 0
        assert np.dot(zl, zr) > 0.95, (left, zl, zr)


def test_rig_description_is_stored_as_names_and_numbers(cmu_131_01):
    skel = cmu_131_01.skeleton
    obj = create_armature(bpy.context, skel, "Demo")
    raw = obj.data[RIG_PROPERTY]
    assert isinstance(raw, str)
    info = rig_info(obj)
    assert info == json.loads(raw)
    assert info["joints"] == list(skel.names)
    pos, rot = skel.rest_world()
    np.testing.assert_allclose(info["rest_positions"], pos, atol=1e-9)
    np.testing.assert_allclose(info["rest_rotations"], rot, atol=1e-9)


def test_body_mesh_follows_bones(cmu_131_01):
    skel = cmu_131_01.skeleton
    obj = create_armature(bpy.context, skel, "Demo")
    body = bpy.data.objects["Demo" + BODY_SUFFIX]
    assert body.parent == obj
    mods = [m for m in body.modifiers if m.type == 'ARMATURE']
    assert len(mods) == 1 and mods[0].object == obj
    assert {g.name for g in body.vertex_groups} == {b.name for b in obj.data.bones}
    # Every vertex belongs to exactly one bone, fully weighted (rigid parts).
    weights = [[(g.group, g.weight) for g in v.groups] for v in body.data.vertices]
    assert all(len(w) == 1 and w[0][1] == 1.0 for w in weights)
    # Body parts stay near their bones: no vertex more than 15 cm from its bone segment.
    names = [g.name for g in body.vertex_groups]
    co = np.array([v.co for v in body.data.vertices])
    gid = np.array([w[0][0] for w in weights])
    for i, name in enumerate(names):
        b = obj.data.bones[name]
        h, t = np.array(b.head_local), np.array(b.tail_local)
        p = co[gid == i]
        s = np.clip((p - h) @ (t - h) / np.dot(t - h, t - h), 0, 1)
        d = np.linalg.norm(p - (h + s[:, None] * (t - h)), axis=1)
        assert d.max() < 0.15, (name, d.max())
    # The head is at the top and the body spans the figure's height.
    assert co[:, 2].max() > skel.rest_world()[0][:, 2].max() - 0.05
    roles = _roles(skel)
    assert roles["Head"][0] == roles["Head"][1]                       # a ball, not a capsule
    assert roles["Chest"][2] > 2 * roles["LeftElbow"][2]              # trunk wider than forearms
    assert roles["lhand"][2] < roles["Chest"][2] / 2                  # CMU's unmarked hands are limbs
    assert roles["LeftHip"][4] == 1 and roles["RightHip"][4] == -1 and roles["Hips"][4] == 0


def test_into_a_collection_outside_the_scene(cmu_131_01):
    coll = bpy.data.collections.new("Elsewhere")
    obj = create_armature(coll, cmu_131_01.skeleton, "Demo", body=False)
    assert obj.users_collection == (coll,)
    assert len(obj.data.bones) == int((~cmu_131_01.skeleton.end_sites).sum())
    assert bpy.context.scene.collection.objects.get("Demo") is None


def test_eyes_get_short_forward_bones(small_skeleton):
    skel = small_skeleton()
    obj = create_armature(bpy.context, skel, "Small")
    for eye in ("LeftEye", "RightEye"):
        b = obj.data.bones[eye]
        d = b.tail_local - b.head_local
        assert 0.01 <= d.length <= 0.1
        assert d.normalized().dot((0.0, -1.0, 0.0)) > 0.999      # the character faces -Y
    body = bpy.data.objects["Small" + BODY_SUFFIX]
    assert {g.name for g in body.vertex_groups} == {b.name for b in obj.data.bones}
    roles = _roles(skel)
    assert roles["Head"][0] == roles["Head"][1]                       # eyes do not make it a trunk
    assert roles["LeftEye"][2] < 0.05
