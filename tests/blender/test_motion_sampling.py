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
