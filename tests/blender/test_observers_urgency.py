"""Several observers and urgency from the panel: More Observers, importance, urgency."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.core import scene_builders  # noqa: E402
from place_addon.blender import planning  # noqa: E402
from place_addon.blender.scene_build import build_scene  # noqa: E402
from place_addon.blender.scene_reader import read_scene  # noqa: E402


@pytest.fixture
def three_observers(registered):
    data = scene_builders.observers_scene(3, importance=(1.0, 2.0, 0.5))
    built = build_scene(data)
    bpy.context.scene.render.fps = 30
    return data, built


def test_more_observers_read_back_as_the_scene_json_observers(three_observers):
    data, built = three_observers
    s = bpy.context.scene.place
    assert s.observer == built["observers"][0] and len(s.observers) == 2
    read = read_scene(bpy.context, s).data
    assert "observer" not in read
    got = read["observers"]
    assert [o["name"] for o in got] == [o["name"] for o in data["observers"]]
    assert [o["importance"] for o in got] == pytest.approx([1.0, 2.0, 0.5])
    np.testing.assert_allclose([o["eye"] for o in got], [o["eye"] for o in data["observers"]], atol=1e-6)
    # No more observers: the single form, as before.
    s.observers.clear()
    read = read_scene(bpy.context, s).data
    assert "observers" not in read and read["observer"]["name"] == "west"


def test_plan_and_bake_addresses_every_observer(three_observers):
    _, built = three_observers
    assert bpy.ops.place.plan_and_bake() == {'FINISHED'}
    act = built["armature"].animation_data.nla_tracks[0].strips[0].action
    summary = json.loads(act[planning.PLAN_PROPERTY])
    assert summary["ok"], summary["reason"]
    assert summary["metrics"]["observer_gaze_error_deg"] <= 3.0         # each observer's eye contact
    names = [m.name for m in bpy.context.scene.timeline_markers]
    # One marker per observer's gaze event, naming whom the eyes address.
    for who in ("west", "east", "north"):
        assert f"PLACE gaze observer {who}" in names, names


def test_bad_more_observers_are_one_clear_error(three_observers):
    s = bpy.context.scene.place
    s.observers.add()                                                   # an empty entry
    with pytest.raises(planning.PlaceError, match="observer 4 is empty"):
        planning.validate_task(bpy.context, s)
    s.observers[2].object = s.observers[0].object
    with pytest.raises(planning.PlaceError, match="listed twice"):
        planning.validate_task(bpy.context, s)
    s.observers[2].object = s.target
    with pytest.raises(planning.PlaceError, match="cannot be the target"):
        planning.validate_task(bpy.context, s)


def test_add_and_remove_observer_operators(three_observers):
    s = bpy.context.scene.place
    extra = bpy.data.objects.new("late guest", None)
    bpy.context.scene.collection.objects.link(extra)
    bpy.context.view_layer.objects.active = extra
    assert bpy.ops.place.add_observer() == {'FINISHED'}
    assert len(s.observers) == 3 and s.observers[2].object == extra and s.observers_index == 2
    bpy.context.view_layer.objects.active = s.observer               # already an observer: left empty
    assert bpy.ops.place.add_observer() == {'FINISHED'}
    assert s.observers[3].object is None
    assert bpy.ops.place.remove_observer() == {'FINISHED'}
    assert bpy.ops.place.remove_observer() == {'FINISHED'}
    assert [i.object.name for i in s.observers] == ["east", "north"]


def test_urgency_shortens_the_walk_to_the_chosen_placement(registered):
    build_scene(scene_builders.urgency_scene())
    s = bpy.context.scene.place
    walks = {}
    for u in (0.0, 1.0):
        s.urgency = u
        run = planning.find_placement(bpy.context)
        walks[u] = run.result.best.path_length
    assert walks[1.0] <= 0.6 * walks[0.0], walks


def test_headless_command_takes_more_observers_and_urgency(registered, tmp_path, capsys):
    from place_addon.blender import cli
    d = scene_builders.observers_scene(2)
    build_scene(d)
    bpy.context.scene.render.fps = 30
    out = str(tmp_path / "baked.blend")
    code = cli.run(["--target", "fax", "--observer", "west", "--more-observers", "east:2",
                    "--urgency", "0.25", "--output", out])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    s = bpy.context.scene.place
    assert [(i.object.name, i.importance) for i in s.observers] == [("east", 2.0)] and s.urgency == 0.25
    act = s.armature.animation_data.nla_tracks[0].strips[0].action
    assert json.loads(act[planning.PLAN_PROPERTY])["metrics"]["observer_gaze_error_deg"] <= 3.0
    for argv, fragment in ((["--more-observers", "east:abc"], "importance 'abc' is not a number"),
                           (["--more-observers", "nobody"], "--more-observers 'nobody': no such object"),
                           (["--more-observers", "east:-1"], "expected NAME or NAME:IMPORTANCE"),
                           (["--urgency", "2"], "--urgency: expected a number from 0")):
        code = cli.run(["--target", "fax", "--observer", "west", "--output", out + "x"] + argv)
        lines = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and fragment in lines[0], (argv, lines)
    jobs = tmp_path / "jobs.json"
    jobs.write_text(json.dumps([{"target": "fax", "observer": "west", "urgency": "high"}]))
    code = cli.run(["--jobs", str(jobs), "--output", out + "y"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "job 1: 'urgency': expected a number" in lines[0], lines
