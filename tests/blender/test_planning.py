"""Operators end to end on the living room: preview, plan and bake, re-plan, clear, failures."""

import json
import math
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.core import scene_builders  # noqa: E402
from place_addon.blender import planning  # noqa: E402
from place_addon.blender.bake import pose_bone_world_heads  # noqa: E402
from place_addon.blender.scene_reader import read_scene  # noqa: E402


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
    assert steps == [1, 2, 3, 4, 5] == list(range(1, len(planning.PlanJob(bake=False).stages) + 1))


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


def _sample_blend(name):
    import os
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    bpy.ops.wm.open_mainfile(filepath=os.path.join(repo, "sample_scenes", name + ".blend"))
    return os.path.join(repo, "sample_scenes", name + ".json")


def test_narrow_passage_blend_plans_as_its_json(registered):
    """The panel's options are the JSON route's: same placement, margin and verdict."""
    from place_addon.core.pipeline import plan
    from place_addon.core.scene import load_scene
    json_path = _sample_blend("narrow_passage")
    out = planning.plan_and_bake(bpy.context)
    want = plan(load_scene(json_path))
    got = out.demonstration
    # The verdict is the JSON route's (whether it meets the bounds is the core's test).
    assert (got.ok, got.reason) == (want.ok, want.reason)
    np.testing.assert_allclose(got.steps[0].placement.position, want.steps[0].placement.position,
                               atol=1e-3)                # the .blend stores float32 vertices
    assert got.steps[0].nav_margin == want.steps[0].nav_margin
    # float32 vertices (≤ 2.4e-7 m off) move the locomotion's clearance repair by millimetres.
    assert got.metrics["clearance_m"] == pytest.approx(want.metrics["clearance_m"], abs=5e-3)


def test_rebake_reuses_the_scene_model_until_the_scene_changes(living_room):
    cache = planning.SCENE_MODELS
    cache.clear()

    def model():
        job = planning.PlanJob(bake=False)
        job.run(bpy.context)
        return job.model

    first = model()
    assert model() is first                                   # nothing changed: the same model
    assert planning.plan_and_bake(bpy.context).demonstration.ok
    assert model() is first                                   # baking changes no planning input
    sofa = bpy.data.objects["sofa"]
    sofa.location.x += 0.3
    moved = model()
    assert moved is not first                                 # geometry changed: a new model
    assert not any(np.array_equal(a.vertices, b.vertices) for a, b in zip(first.objects, moved.objects)
                   if a.name == b.name == "sofa")
    bpy.context.scene.place.observer.location.y += 0.2
    watched = model()                                         # only the task changed
    assert watched is not moved and watched.objects is moved.objects
    assert watched.observer.eye[1] == pytest.approx(moved.observer.eye[1] + 0.2, abs=1e-6)
    bpy.context.scene.place.weight_neck = 2.0                 # ranking weights are not in the model
    assert model() is watched


def test_cancel_before_any_stage_leaves_the_file_unchanged(living_room, anim_state):
    arm = living_room["armature"]
    assert bpy.ops.place.plan_and_bake() == {'FINISHED'}
    _user_tweak(arm)
    before = anim_state()
    n = len(planning.PlanJob(bake=True).stages)
    for k in range(n):
        job = planning.PlanJob(bake=True)
        for _ in range(k):
            job.run_stage(bpy.context)
        job.cancel()
        with pytest.raises(planning.PlanCancelled):
            job.run_stage(bpy.context)
        assert anim_state() == before, f"cancelled after {k} stages"
        asked = []                                             # the same through plan_and_bake
        with pytest.raises(planning.PlanCancelled):
            planning.plan_and_bake(bpy.context, cancel=lambda: asked.append(1) or len(asked) > k)
        assert anim_state() == before, f"plan_and_bake cancelled after {k} stages"


def test_runner_plans_in_a_worker_thread_and_can_be_cancelled(living_room, anim_state):
    import threading
    import time
    before = anim_state()
    runner = planning.JobRunner(planning.PlanJob(bake=True, verify_unchanged=True))
    seen_worker = False
    while runner.job.label != "Planning the demonstration":
        assert runner.tick(bpy.context)
        seen_worker |= runner._thread is not None and runner._thread is not threading.current_thread()
        time.sleep(0.005)
    assert seen_worker
    assert runner.tick(bpy.context)                          # the planning stage starts ...
    runner.cancel()                                          # ... and Esc comes in
    with pytest.raises(planning.PlanCancelled):
        while runner.tick(bpy.context):
            time.sleep(0.005)
    runner.wait()
    assert anim_state() == before
    # Uncancelled, the runner bakes what the synchronous call bakes.
    runner = planning.JobRunner(planning.PlanJob(bake=True, verify_unchanged=True))
    while runner.tick(bpy.context):
        time.sleep(0.005)
    out = runner.job.result
    assert out.demonstration.ok and out.strip.frame_end > out.strip.frame_start
    frames = (out.strip.frame_start, out.strip.frame_end)
    again = planning.plan_and_bake(bpy.context)
    assert (again.strip.frame_start, again.strip.frame_end) == frames


def test_a_cancel_during_planning_stops_the_worker_at_the_next_stage(living_room, anim_state, monkeypatch):
    import threading
    import time
    from place_addon.core import action as core_action
    from place_addon.core import pipeline as core_pipeline
    before = anim_state()
    walking, resume = threading.Event(), threading.Event()
    later = []
    synthesize_walk = core_pipeline.synthesize

    def slow_walk(*args, **kwargs):          # the worker is inside locomotion when Esc comes
        walking.set()
        assert resume.wait(60.0)
        return synthesize_walk(*args, **kwargs)

    def action_synthesis(*args, **kwargs):   # the stage after locomotion
        later.append("action")
        raise AssertionError("the action stage ran after the cancel")

    monkeypatch.setattr(core_pipeline, "synthesize", slow_walk)
    monkeypatch.setattr(core_action.BlendedAction, "synthesize", action_synthesis)
    runner = planning.JobRunner(planning.PlanJob(bake=True))
    while runner.job.label != "Planning the demonstration":
        assert runner.tick(bpy.context)
        time.sleep(0.005)
    assert runner.tick(bpy.context)           # the planning stage starts in the worker
    assert walking.wait(60.0)
    runner.cancel()
    resume.set()
    runner.wait(60.0)
    assert not runner._thread.is_alive()      # the worker stopped at the planner's next checkpoint ...
    assert later == []                        # ... before the next stage
    with pytest.raises(planning.PlanCancelled, match="cancelled while planning"):
        while runner.tick(bpy.context):
            time.sleep(0.005)
    assert anim_state() == before


def test_a_scene_edited_while_planning_is_not_baked(living_room, anim_state):
    import time
    before = anim_state()
    runner = planning.JobRunner(planning.PlanJob(bake=True, verify_unchanged=True))
    while runner.job.label != "Planning the demonstration":
        runner.tick(bpy.context)
        time.sleep(0.005)
    bpy.data.objects["sofa"].location.x += 0.5               # the user keeps working
    with pytest.raises(planning.PlaceError, match="changed while planning"):
        while runner.tick(bpy.context):
            time.sleep(0.005)
    bpy.data.objects["sofa"].location.x -= 0.5
    assert anim_state() == before


def test_gaze_empty_follows_the_eyes_fixation(living_room):
    scene = bpy.context.scene
    s = scene.place
    arm = living_room["armature"]
    s.gaze_empty = True
    out = planning.plan_and_bake(bpy.context)
    empty = out.gaze_empty
    assert empty is not None and empty.type == 'EMPTY' and empty[planning.GAZE_EMPTY_PROPERTY] == arm.name
    strip = empty.animation_data.nla_tracks[planning.TRACK_NAME].strips[0]
    assert (strip.frame_start, strip.frame_end) == (out.strip.frame_start, out.strip.frame_end)
    demo = out.demonstration
    tl = demo.steps[0].timeline
    start = int(out.strip.frame_start)
    assert demo.steps[0].locomotion.clip.fps == scene.render.fps == 30      # clip frame = scene frame
    stroke = start + demo.steps[0].metrics["stroke_frame"]
    eye = np.array(read_scene(bpy.context, s).data["observer"]["eye"])
    target = demo.steps[0].target.position
    gaze = {g["kind"]: g for g in tl["gaze"]}

    def empty_at(frame):
        scene.frame_set(frame)
        return np.array(empty.evaluated_get(bpy.context.evaluated_depsgraph_get()).matrix_world.translation)

    np.testing.assert_allclose(empty_at(stroke), eye, atol=1e-3)       # eye contact at the stroke
    t_target = gaze["target"]["start"] + 0.15                          # a saccade (0.1 s) later
    np.testing.assert_allclose(empty_at(start + round(t_target * 30)), target, atol=1e-3)
    # The baked eyes look at the empty (within the planner's 2 degree gaze bound).
    heads = pose_bone_world_heads(arm, [stroke], ["LeftEye", "RightEye"])[0]
    tails = pose_bone_world_heads(arm, [stroke], ["LeftEye", "RightEye"], tails=True)[0]
    p = empty_at(stroke)
    for h, t in zip(heads, tails):
        cos = np.dot(t - h, p - h) / np.linalg.norm(t - h) / np.linalg.norm(p - h)
        assert math.degrees(math.acos(min(1.0, cos))) < 2.0
    # Re-planning keeps the same empty (constraints aimed at it survive); off removes it; so does Clear.
    pointer = empty.as_pointer()
    assert planning.plan_and_bake(bpy.context).gaze_empty.as_pointer() == pointer
    assert len([a for a in bpy.data.actions if a.name.startswith("PLACE Gaze")]) == 1
    s.gaze_empty = False
    assert planning.plan_and_bake(bpy.context).gaze_empty is None
    assert not [o for o in bpy.data.objects if o.get(planning.GAZE_EMPTY_PROPERTY)]
    assert not [a for a in bpy.data.actions if a.name.startswith("PLACE Gaze")]
    s.gaze_empty = True
    planning.plan_and_bake(bpy.context)
    counts = planning.clear(bpy.context)
    assert counts["empties"] == 1 and not [o for o in bpy.data.objects if o.get(planning.GAZE_EMPTY_PROPERTY)]
    assert not bpy.data.actions


def test_invoked_without_a_window_the_operators_run_at_once(living_room):
    assert bpy.app.background                                 # bpy module: no event loop
    assert bpy.ops.place.find_placement('INVOKE_DEFAULT') == {'FINISHED'}
    assert bpy.ops.place.plan_and_bake('INVOKE_DEFAULT') == {'FINISHED'}
    assert living_room["armature"].animation_data.nla_tracks[planning.TRACK_NAME].strips


def test_preparation_cache_lives_in_the_extensions_user_folder(registered, monkeypatch):
    from place_addon.core import prepcache
    monkeypatch.delenv("PLACE_CACHE_DIR", raising=False)
    monkeypatch.setattr(prepcache, "_host_dir", None)
    planning.planner_for_settings(bpy.context.scene.place)
    folder = prepcache.cache_dir()
    assert os.path.isdir(folder) and os.path.basename(folder) == "cache"
    assert os.path.realpath(folder).startswith(os.path.realpath(bpy.utils.user_resource('EXTENSIONS')))
