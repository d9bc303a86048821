"""Animated objects and stroke markers read from Blender into the core's SCENE.json fields."""
import json
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender.motion_sampling import marker_stroke_time, sample_motion  # noqa: E402
from place_addon.core.pipeline import plan, task_from_dict  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _origin(m):
    return m[:3, 3]


def _sliding_empty(scene, start=(-1.6, 0.0, 0.95), end=(0.8, 0.0, 0.95), frames=(1, 91)):
    obj = bpy.data.objects.new("parcel", None)
    scene.collection.objects.link(obj)
    for f, p in zip(frames, (start, end)):
        obj.location = p
        obj.keyframe_insert("location", frame=f)
    return obj


def test_an_animated_object_is_sampled_on_the_scene_clock(factory_scene):
    scene = factory_scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    scene.frame_start, scene.frame_end = 1, 241
    scene.frame_set(17)
    obj = _sliding_empty(scene)
    samples = sample_motion(scene, obj, _origin)
    assert scene.frame_current == 17                         # the current frame is restored
    t = np.array([s["t"] for s in samples])
    p = np.array([s["position"] for s in samples])
    assert t[0] == 0.0 and t[-1] == pytest.approx(8.0) and np.all(np.diff(t) > 0)
    assert np.allclose(np.diff(t)[:-1], 0.1)                 # a tenth of a second apart
    assert np.allclose(p[0], (-1.6, 0.0, 0.95), atol=1e-6)
    assert np.allclose(p[t >= 3.0], (0.8, 0.0, 0.95), atol=1e-6)   # held after the last key
    assert 0.0 < np.interp(1.5, t, p[:, 0]) + 1.6 < 2.4      # moving in between


def test_a_still_object_gives_no_motion(factory_scene):
    obj = bpy.data.objects.new("viewer", None)
    factory_scene.collection.objects.link(obj)
    assert sample_motion(factory_scene, obj, _origin) is None


def test_samples_plan_as_a_moving_target(factory_scene):
    scene = factory_scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    scene.frame_start, scene.frame_end = 1, 241
    obj = _sliding_empty(scene)
    with open(os.path.join(ROOT, "sample_scenes", "moving_target.json")) as fh:
        data = json.load(fh)
    data["target"]["motion"] = sample_motion(scene, obj, _origin)
    sc = scene_from_dict(data)
    task = task_from_dict(data, sc)
    d = plan(sc, task)
    assert d.ok, d.reason
    mv = d.metrics["moving"]
    assert any(c["replanned"] for c in mv["replans"]) and mv["pointing_error_deg"] <= 2.0


def test_marker_stroke_time(factory_scene):
    scene = factory_scene
    scene.render.fps, scene.render.fps_base = 24, 1.001
    scene.frame_start = 10
    scene.timeline_markers.new("hello", frame=106)
    assert marker_stroke_time(scene, "hello") == pytest.approx(96 / (24 / 1.001))
    with pytest.raises(ValueError, match="'nope': no timeline marker"):
        marker_stroke_time(scene, "nope")
    scene.timeline_markers.new("early", frame=3)
    with pytest.raises(ValueError, match="before the demonstration's first frame 10"):
        marker_stroke_time(scene, "early")


def test_plan_and_bake_lands_the_stroke_on_a_timeline_marker(registered):
    from place_addon.blender.scene_build import build_scene
    from place_addon.core import scene_builders
    build_scene(scene_builders.living_room_scene())
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    scene.frame_start = 1
    scene.timeline_markers.new("word", frame=1 + 120)           # 4.0 s after the first frame
    scene.place.stroke_marker = "word"
    assert bpy.ops.place.plan_and_bake() == {'FINISHED'}
    markers = {m.name: m.frame for m in scene.timeline_markers}
    assert markers["PLACE stroke"] == markers["word"]
    scene.place.stroke_marker = "missing"
    with pytest.raises(RuntimeError, match="stroke marker 'missing'"):
        bpy.ops.place.plan_and_bake()


def test_plan_and_bake_follows_an_animated_target(registered):
    from place_addon.blender.scene_build import build_scene
    with open(os.path.join(ROOT, "sample_scenes", "moving_target.json")) as fh:
        data = json.load(fh)
    final = data["target"]["motion"][-1]["position"]
    del data["target"]["motion"]
    built = build_scene(data)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    scene.frame_start, scene.frame_end = 1, 300
    target = built["target"]
    for f, p in ((1, data["target"]["position"]), (91, final)):
        target.location = p
        target.keyframe_insert("location", frame=f)
    scene.place.follow_animation = True
    read = __import__("place_addon.blender.scene_reader", fromlist=["read_scene"]).read_scene(
        bpy.context, scene.place)
    motion = read.data["target"]["motion"]
    assert np.allclose(motion[0]["position"], data["target"]["position"], atol=1e-5)
    assert np.allclose(motion[-1]["position"], final, atol=1e-5)
    assert bpy.ops.place.plan_and_bake() == {'FINISHED'}
    arm = built["armature"]
    strip = arm.animation_data.nla_tracks[0].strips[0]
    from place_addon.blender import planning
    summary = json.loads(strip.action[planning.PLAN_PROPERTY])
    here = np.array(summary["placement"]["position"])
    # The placement is by the target's resting place, not by where it started.
    assert np.linalg.norm(here - np.array(final[:2])) < np.linalg.norm(here - np.array(data["target"]["position"][:2]))


def test_place_command_stroke_marker(registered, tmp_path, capsys):
    import shutil
    from place_addon.blender import cli
    path = str(tmp_path / "living_room.blend")
    shutil.copy(os.path.join(ROOT, "sample_scenes", "living_room.blend"), path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    scene.timeline_markers.new("word", frame=scene.frame_start + round(4.0 * scene.render.fps / scene.render.fps_base))
    bpy.ops.wm.save_mainfile()
    out = str(tmp_path / "baked.blend")
    code = cli.run(["--target", "fax", "--observer", "viewer", "--stroke-marker", "word", "--output", out])
    assert code == 0, capsys.readouterr().err
    bpy.ops.wm.open_mainfile(filepath=out)
    markers = {m.name: m.frame for m in bpy.context.scene.timeline_markers}
    assert markers["PLACE stroke"] == markers["word"]
    bpy.ops.wm.open_mainfile(filepath=path)
    code = cli.run(["--target", "fax", "--observer", "viewer", "--stroke-marker", "nope",
                    "--output", str(tmp_path / "x.blend")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--stroke-marker 'nope': no timeline marker" in err[0]
    assert not os.path.exists(tmp_path / "x.blend")
