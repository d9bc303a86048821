"""Operators end to end on the living room: preview, plan and bake, re-plan, clear, failures."""

import json
import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.core import scene_builders  # noqa: E402
from place_addon.blender import planning  # noqa: E402
from place_addon.blender.bake import pose_bone_world_heads  # noqa: E402
from place_addon.blender.scene_build import build_scene  # noqa: E402
from place_addon.blender.scene_reader import read_scene  # noqa: E402


@pytest.fixture
def living_room(registered):
    built = build_scene(scene_builders.living_room_scene())
    bpy.context.scene.render.fps = 30
    return built


def _box(name, lo, hi):
    v, f = scene_builders.box_mesh(lo, hi)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(v.tolist(), [], f.tolist())
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _one_error(excinfo, fragment):
    lines = [ln for ln in str(excinfo.value).strip().splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert fragment in lines[0], lines[0]


def _user_tweak(arm):
    """An animator's additive layer: a slotted action with one Head key on its own NLA track."""
    act = bpy.data.actions.new("Animator tweak")
    slot = act.slots.new('OBJECT', arm.name)
    bag = act.layers.new("Layer").strips.new(type='KEYFRAME').channelbag(slot, ensure=True)
    fc = bag.fcurves.new('pose.bones["Head"].rotation_quaternion', index=1)
    fc.keyframe_points.insert(10.0, 0.2)
    fc.keyframe_points.insert(30.0, -0.1)
    track = arm.animation_data.nla_tracks.new()
    track.name = "Animator"
    strip = track.strips.new("tweak", 1, act)
    if strip.action_slot != slot:
        strip.action_slot = slot
    strip.blend_type = 'ADD'
    return act, track


def _curve_keys(act):
    out = []
    for layer in act.layers:
        for st in layer.strips:
            for bag in st.channelbags:
                for fc in bag.fcurves:
                    co = [0.0] * (2 * len(fc.keyframe_points))
                    fc.keyframe_points.foreach_get("co", co)
                    out.append((fc.data_path, fc.array_index, co))
    return out


def test_find_placement_previews_candidates_without_touching_animation(living_room, anim_state):
    arm = living_room["armature"]
    assert bpy.ops.place.find_placement() == {'FINISHED'}
    coll = bpy.data.collections[planning.PREVIEW_COLLECTION]
    objs = list(coll.objects)
    best = bpy.data.objects["PLACE best"]
    assert best.users_collection[0] == coll and best["place_rank"] == 1
    assert best.active_material.name == "PLACE_preview_best"
    valid = [o for o in objs if "place_rank" in o]
    rejected = [o for o in objs if "place_reason" in o]
    assert len(valid) > 10 and rejected, (len(valid), len(rejected))
    costs = [o["place_cost"] for o in sorted(valid, key=lambda o: o["place_rank"])]
    assert costs == sorted(costs)
    assert {o["place_reason"] for o in rejected} <= {"collision", "action", "unreachable", "visibility"}
    assert all(o["place_detail"] and o.active_material.name == "PLACE_preview_rejected" for o in rejected)
    # The best marker stands where it says and faces its heading.
    assert math.degrees(best.rotation_euler.z) == pytest.approx(best["place_heading_deg"], abs=1e-3)
    # No animation anywhere, and the markers are not scene geometry.
    assert arm.animation_data is None and not bpy.data.actions
    assert not bpy.context.scene.timeline_markers
    names = {o["name"] for o in read_scene(bpy.context, bpy.context.scene.place).data["objects"]}
    assert not any(n.startswith("PLACE") for n in names)
    # Running again replaces the preview instead of adding to it.
    before = sorted(o.name for o in objs)
    assert bpy.ops.place.find_placement() == {'FINISHED'}
    assert sorted(o.name for o in bpy.data.collections[planning.PREVIEW_COLLECTION].objects) == before
    assert len([c for c in bpy.data.collections if c.get("place_preview")]) == 1
    steps = []                                   # the stages report progress in order
    planning.find_placement(bpy.context, steps.append)
    assert steps == [1, 2, 3, 4]


def test_progress_wraps_the_work_in_begin_update_end():
    from place_addon.blender.operators import _Progress
    calls = []

    class WM:
        def progress_begin(self, a, b):
            calls.append(("begin", a, b))

        def progress_update(self, i):
            calls.append(("update", i))

        def progress_end(self):
            calls.append(("end",))

    class Ctx:
        window_manager = WM()

    with pytest.raises(ValueError):
        with _Progress(Ctx(), 3) as p:
            p(1)
            raise ValueError("stage failed")
    assert calls == [("begin", 0, 3), ("update", 1), ("end",)]     # ended even on failure


def test_plan_and_bake_then_replan_keeps_the_animators_layers(living_room):
    scene = bpy.context.scene
    arm = living_room["armature"]
    assert bpy.ops.place.plan_and_bake() == {'FINISHED'}
    adt = arm.animation_data
    assert [t.name for t in adt.nla_tracks] == [planning.TRACK_NAME]
    strip = adt.nla_tracks[0].strips[0]
    act = strip.action
    assert act.name == strip.name == f"PLACE {arm.name}"
    summary = json.loads(act[planning.PLAN_PROPERTY])
    paths = {p for p, _, _ in _curve_keys(act)}
    for bone in ("Head", "LeftEye", "RightEye", "RightHand"):
        assert f'pose.bones["{bone}"].rotation_quaternion' in paths
    eye = [co[1::2] for p, i, co in _curve_keys(act)
           if p == 'pose.bones["LeftEye"].rotation_quaternion' and i == 3][0]
    assert np.ptp(eye) > 0.05                                    # the eyes move: gaze is baked
    # Evaluated in Blender, the character starts at its start and ends at the placement.
    first, last = int(strip.frame_start), int(strip.frame_end)
    root = pose_bone_world_heads(arm, [first, last], ["Hips"])[:, 0]
    np.testing.assert_allclose(root[0, :2], [0.8, 3.0], atol=0.05)
    np.testing.assert_allclose(root[1, :2], summary["placement"]["position"], atol=0.05)
    markers = {m.name: m.frame for m in scene.timeline_markers}
    for name in ("departure", "arrival", "action start", "stroke", "gaze target", "gaze observer"):
        assert "PLACE " + name in markers
    assert markers["PLACE departure"] == first
    assert markers["PLACE stroke"] == first + round(summary["timeline"]["stroke"] * 30)

    tweak, user_track = _user_tweak(arm)
    user_keys = _curve_keys(tweak)
    scene.timeline_markers.new("PLACE departure", frame=200)     # the animator's, same name
    scene.timeline_markers.new("cue", frame=5)
    assert bpy.ops.place.plan_and_bake() == {'FINISHED'}
    assert [t.name for t in adt.nla_tracks] == [planning.TRACK_NAME, "Animator"]
    assert adt.nla_tracks["Animator"].strips[0].action == tweak
    assert adt.nla_tracks["Animator"].strips[0].blend_type == 'ADD'
    assert _curve_keys(tweak) == user_keys
    new = adt.nla_tracks[planning.TRACK_NAME].strips[0].action
    assert new.name == f"PLACE {arm.name}" and bpy.data.actions.get(f"PLACE {arm.name}.001") is None
    assert sorted(a.name for a in bpy.data.actions) == ["Animator tweak", f"PLACE {arm.name}"]
    markers = sorted((m.name, m.frame) for m in scene.timeline_markers)
    assert ("PLACE departure", 200) in markers and ("cue", 5) in markers
    assert len(markers) == len(json.loads(scene.place.baked_markers)) + 2


def test_failed_bake_leaves_animation_byte_identical(living_room, anim_state):
    scene = bpy.context.scene
    s = scene.place
    arm, target, observer = s.armature, s.target, s.observer
    assert bpy.ops.place.plan_and_bake() == {'FINISHED'}
    _user_tweak(arm)
    before = anim_state()

    def fails(fragment):
        with pytest.raises(RuntimeError) as excinfo:
            bpy.ops.place.plan_and_bake()
        _one_error(excinfo, fragment)
        assert anim_state() == before

    s.armature = None
    fails("no demonstrator")
    s.armature = arm
    s.target = None
    fails("no target")
    s.target = target
    s.observer = None
    fails("no observer")
    s.observer = observer
    s.library_source, s.library_path = 'FILE', "//no_such_library.npz"
    fails("library missing")
    s.library_source = 'BUILTIN'
    # A fence around the table: every placement is out of reach.
    for i, (lo, hi) in enumerate((([2.4, 2.2, 0], [4.6, 2.3, 1.2]), ([2.4, 3.7, 0], [4.6, 3.8, 1.2]),
                                  ([2.4, 2.2, 0], [2.5, 3.8, 1.2]), ([4.5, 2.2, 0], [4.6, 3.8, 1.2]))):
        _box(f"fence{i}", lo, hi)
    before = anim_state()
    fails("no valid placement")
    # Find Placement says the same, shows the rejected ones and still touches no animation.
    assert bpy.ops.place.find_placement() == {'FINISHED'}
    assert s.last_report.startswith("no valid placement among 72 orientations")
    assert all("place_reason" in o for o in bpy.data.collections[planning.PREVIEW_COLLECTION].objects)


def test_clear_removes_only_what_place_made(living_room):
    scene = bpy.context.scene
    arm = living_room["armature"]
    assert bpy.ops.place.find_placement() == {'FINISHED'}
    assert bpy.ops.place.plan_and_bake() == {'FINISHED'}
    tweak, _ = _user_tweak(arm)
    scene.timeline_markers.new("cue", frame=5)
    n_objects = len(bpy.data.objects) - len(bpy.data.collections[planning.PREVIEW_COLLECTION].objects)
    assert bpy.ops.place.clear() == {'FINISHED'}
    assert [t.name for t in arm.animation_data.nla_tracks] == ["Animator"]
    assert [a.name for a in bpy.data.actions] == ["Animator tweak"]
    assert [(m.name, m.frame) for m in scene.timeline_markers] == [("cue", 5)]
    assert planning.PREVIEW_COLLECTION not in bpy.data.collections
    assert len(bpy.data.objects) == n_objects
    assert not [m for m in bpy.data.materials if m.name.startswith("PLACE_preview")]
    assert bpy.ops.place.clear() == {'FINISHED'}                # nothing left: a no-op
    assert [a.name for a in bpy.data.actions] == ["Animator tweak"]


def test_add_demonstrator_and_set_roles(registered):
    scene = bpy.context.scene
    scene.cursor.location = (1.0, -2.0, 0.5)
    scene.place.floor_z = 0.1
    assert bpy.ops.place.add_demonstrator() == {'FINISHED'}
    arm = scene.place.armature
    assert arm.type == 'ARMATURE' and tuple(arm.location) == pytest.approx((1.0, -2.0, 0.1))
    assert bpy.data.objects[arm.name + "_body"].parent == arm
    assert "LeftEye" in arm.data.bones and "RightHandIndex3" in arm.data.bones
    a = _box("a", [0, 0, 0], [1, 1, 1])
    b = _box("b", [2, 0, 0], [3, 1, 1])
    for o in bpy.context.view_layer.objects:
        o.select_set(o in (a, b))
    assert bpy.ops.place.set_role(role='OCCLUDER', opacity=0.3) == {'FINISHED'}
    assert (a.place.role, b.place.role) == ('OCCLUDER', 'OCCLUDER')
    assert a.place.opacity == pytest.approx(0.3)
    coll = bpy.data.collections.new("props")
    scene.collection.children.link(coll)
    bpy.context.view_layer.active_layer_collection = bpy.context.view_layer.layer_collection.children["props"]
    assert bpy.ops.place.set_role(role='IGNORE', target='COLLECTION') == {'FINISHED'}
    assert coll.place.role == 'IGNORE'
