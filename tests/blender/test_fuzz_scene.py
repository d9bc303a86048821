"""Blender scenes with odd content, seeded random clutter, the headless command's arguments,
and a bake interrupted half way.

Every case either plans and bakes (a track with finite keys) or fails with one PlaceError
line, and a failure leaves the animation state (tests/blender/conftest.animation_state)
byte for byte as it was.  A crash inside the key writer leaves the file as before the bake.
"""

import math
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender import bake, cli, planning  # noqa: E402
from place_addon.blender.scene_reader import read_scene  # noqa: E402
from place_addon.core import scene_builders  # noqa: E402

# Spots in the living room away from the sofa/table/plant: a clutter object here may block
# some placements but leaves the task plannable.
FREE_SPOTS = [(1.0, 1.0), (5.2, 1.2), (1.0, 5.0), (5.5, 5.5), (2.0, 1.4), (4.8, 4.8)]


def _box_mesh(name, size=0.3):
    v, f = scene_builders.box_mesh([-size / 2, -size / 2, 0.0], [size / 2, size / 2, size])
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(v.tolist(), [], f.tolist())
    return mesh


def _link(obj, collection=None):
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj


def _box(name, xy, size=0.3):
    obj = _link(bpy.data.objects.new(name, _box_mesh(name, size)))
    obj.location = (xy[0], xy[1], 0.0)
    return obj


# --- odd objects: each maker puts one into the scene and returns it --------------------------

def _curve(name, xy):
    curve = bpy.data.curves.new(name, 'CURVE')
    curve.dimensions = '3D'
    curve.bevel_depth = 0.05
    spline = curve.splines.new('POLY')
    spline.points.add(2)
    for p, co in zip(spline.points, ((0, 0, 0.3), (0.4, 0, 0.3), (0.4, 0.4, 0.3))):
        p.co = (*co, 1.0)
    obj = _link(bpy.data.objects.new(name, curve))
    obj.location = (xy[0], xy[1], 0.0)
    return obj


def _text(name, xy):
    obj = _link(bpy.data.objects.new(name, bpy.data.curves.new(name, 'FONT')))
    obj.data.body = "PLACE"
    obj.data.extrude = 0.05
    obj.location = (xy[0], xy[1], 0.2)
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0)
    return obj


def _metaball(name, xy):
    mb = bpy.data.metaballs.new(name)
    mb.elements.new().radius = 0.8     # smaller balls give no surface at all
    obj = _link(bpy.data.objects.new(name, mb))
    obj.location = (xy[0], xy[1], 0.3)
    return obj


def _camera(name, xy):
    obj = _link(bpy.data.objects.new(name, bpy.data.cameras.new(name)))
    obj.location = (xy[0], xy[1], 1.5)
    return obj


def _light(name, xy):
    obj = _link(bpy.data.objects.new(name, bpy.data.lights.new(name, 'POINT')))
    obj.location = (xy[0], xy[1], 2.0)
    return obj


def _empty(name, xy):
    obj = _link(bpy.data.objects.new(name, None))
    obj.location = (xy[0], xy[1], 0.5)
    return obj


def _zero_scale(name, xy):
    obj = _box(name, xy)
    obj.scale = (0.0, 0.0, 0.0)
    return obj


def _flat_scale(name, xy):
    obj = _box(name, xy)
    obj.scale = (1.0, 1.0, 0.0)
    return obj


def _negative_scale(name, xy):
    obj = _box(name, xy)
    obj.scale = (-1.0, 1.0, 1.0)
    return obj


def _nan_location(name, xy):
    obj = _box(name, xy)
    obj.location = (float("nan"), xy[1], 0.0)
    return obj


def _inf_scale(name, xy):
    obj = _box(name, xy)
    obj.scale = (float("inf"), 1.0, 1.0)
    return obj


def _empty_mesh(name, xy):
    obj = _link(bpy.data.objects.new(name, bpy.data.meshes.new(name)))
    obj.location = (xy[0], xy[1], 0.0)
    return obj


def _loose_edges(name, xy):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(0, 0, 0), (0, 0, 1), (0.2, 0, 1)], [(0, 1), (1, 2)], [])
    obj = _link(bpy.data.objects.new(name, mesh))
    obj.location = (xy[0], xy[1], 0.0)
    return obj


def _far_away(name, xy):
    obj = _box(name, xy)
    obj.location = (1.0e7, -1.0e7, 0.0)
    return obj


def _high_up(name, xy):
    obj = _box(name, xy)
    obj.location = (xy[0], xy[1], 1.0e6)
    return obj


def _modifiers(name, xy):
    obj = _box(name, xy, size=0.2)
    arr = obj.modifiers.new("Array", 'ARRAY')
    arr.count = 3
    obj.modifiers.new("Subdivision", 'SUBSURF').levels = 1
    return obj


def _hidden(name, xy):
    obj = _box(name, xy)
    obj.hide_set(True)
    return obj


def _viewport_disabled(name, xy):
    obj = _box(name, xy)
    obj.hide_viewport = True
    return obj


def _excluded(name, xy):
    coll = bpy.data.collections.new(name + " collection")
    bpy.context.scene.collection.children.link(coll)
    obj = _link(bpy.data.objects.new(name, _box_mesh(name)), coll)
    obj.location = (xy[0], xy[1], 0.0)
    bpy.context.view_layer.layer_collection.children[coll.name].exclude = True
    return obj


def _instancer(name, xy):
    coll = bpy.data.collections.new(name + " source")
    src = bpy.data.objects.new(name + " src", _box_mesh(name + " src", 0.2))
    coll.objects.link(src)
    inst = _link(bpy.data.objects.new(name, None))
    inst.instance_type = 'COLLECTION'
    inst.instance_collection = coll
    inst.location = (xy[0], xy[1], 0.0)
    return inst


ODD = {"curve": _curve, "text": _text, "metaball": _metaball, "camera": _camera,
       "light": _light, "empty": _empty, "zero scale": _zero_scale, "flat scale": _flat_scale,
       "negative scale": _negative_scale, "NaN location": _nan_location, "inf scale": _inf_scale,
       "empty mesh": _empty_mesh, "loose edges": _loose_edges, "far away": _far_away,
       "high up": _high_up, "modifiers": _modifiers, "hidden": _hidden,
       "viewport disabled": _viewport_disabled, "excluded collection": _excluded,
       "collection instance": _instancer}
# Not obstacles at all: never part of the planning scene.
NOT_READ = {"camera", "light", "empty", "hidden", "viewport disabled", "excluded collection"}


def _plan_or_one_error(anim_state):
    """Plan and bake; returns the outcome or the PlaceError text (state checked unchanged)."""
    before = anim_state()
    try:
        out = planning.plan_and_bake(bpy.context)
    except planning.PlaceError as exc:
        msg = str(exc)
        assert len(msg.splitlines()) == 1 and msg.strip(), msg
        assert anim_state() == before
        return msg
    track = out.track
    assert track.name == planning.TRACK_NAME and out.strip.frame_end - out.strip.frame_start > 30
    for layer in out.action.layers:
        for st in layer.strips:
            for bag in st.channelbags:
                for fc in bag.fcurves:
                    co = np.zeros(2 * len(fc.keyframe_points))
                    fc.keyframe_points.foreach_get("co", co)
                    assert np.all(np.isfinite(co)), fc.data_path
    return out


@pytest.mark.parametrize("kind", sorted(ODD))
def test_odd_object_is_read_or_skipped_and_the_room_still_plans(living_room, kind, anim_state):
    obj = ODD[kind]("odd", FREE_SPOTS[0])
    bpy.context.view_layer.update()
    read = read_scene(bpy.context, bpy.context.scene.place)
    names = {o["name"] for o in read.data["objects"]}
    skipped = dict(read.skipped)
    for o in read.data["objects"]:               # whatever is read is finite geometry
        assert np.all(np.isfinite(o["vertices"])) and len(o["triangles"]) > 0, o["name"]
    if kind in NOT_READ:
        assert not any(n.startswith("odd") for n in names), names
    if kind in ("zero scale", "NaN location"):
        assert "odd" in skipped and "odd" not in names, (skipped, names)
    if kind in ("negative scale", "modifiers", "curve", "text", "metaball"):
        assert "odd" in names, (kind, names, skipped)
    if kind == "modifiers":       # the evaluated mesh: 3 boxes, each triangle subdivided in 3 quads
        tris = next(o["triangles"] for o in read.data["objects"] if o["name"] == "odd")
        assert len(tris) == 3 * 12 * 3 * 2, len(tris)
    if kind == "collection instance":
        assert "odd/odd src" in names, names
    out = _plan_or_one_error(anim_state)
    if kind in ("far away", "inf scale"):   # beyond what the navigation grid can cover
        # (Blender stores an infinite scale as the largest float: a huge, finite object)
        assert isinstance(out, str) and "object 'odd' reaches" in out and "100 m" in out, out
    else:
        assert not isinstance(out, str), f"{kind}: {out}"
    assert obj.name in bpy.data.objects           # the user's object is left alone


def test_odd_task_objects_fail_with_one_message(living_room, anim_state):
    s = bpy.context.scene.place
    planning.plan_and_bake(bpy.context)           # an earlier bake that must survive
    target, observer = s.target, s.observer
    expect = []
    target.location.x = float("nan")
    expect.append(("target", _plan_or_one_error(anim_state)))
    target.location.x = 3.4
    target.scale = (0.0, 0.0, 0.0)
    expect.append(("target", _plan_or_one_error(anim_state)))
    target.scale = (1.0, 1.0, 1.0)
    observer.location = (float("inf"), 0.0, 1.6)
    expect.append(("observer", _plan_or_one_error(anim_state)))
    observer.location = (1.0e7, 1.0e7, 1.6)      # far outside the room: no line of sight
    far = _plan_or_one_error(anim_state)
    observer.location = (3.4, 5.8, 1.2)
    arm = s.armature
    arm.location.z = float("nan")
    expect.append(("demonstrator", _plan_or_one_error(anim_state)))
    arm.location.z = 0.0
    for role, msg in expect:
        assert isinstance(msg, str) and role in msg, (role, msg)
    assert isinstance(far, str) or far.track.name == planning.TRACK_NAME


def test_seeded_clutter_plans_or_fails_cleanly(living_room, anim_state):
    rng = np.random.default_rng(20260614)
    kinds = sorted(ODD)
    planned = 0
    for trial in range(6):
        clutter = []
        for k in range(3):
            kind = kinds[int(rng.integers(len(kinds)))]
            xy = FREE_SPOTS[int(rng.integers(len(FREE_SPOTS)))]
            clutter.append(ODD[kind](f"clutter {trial}.{k} {kind}", (xy[0] + rng.uniform(-0.2, 0.2),
                                                                    xy[1] + rng.uniform(-0.2, 0.2))))
        out = _plan_or_one_error(anim_state)
        planned += not isinstance(out, str)
        for obj in clutter:
            bpy.data.objects.remove(obj)
    assert planned >= 3, planned


def test_linked_library_object_is_an_obstacle_and_the_library_file_is_untouched(
        living_room, tmp_path, anim_state):
    lib_path = str(tmp_path / "props.blend")
    current = bpy.data.filepath
    # Write a library file holding one box, then link it into the living room.
    box = bpy.data.objects.new("linked crate", _box_mesh("linked crate", 0.4))
    bpy.data.libraries.write(lib_path, {box}, fake_user=True)
    bpy.data.objects.remove(box)
    before = open(lib_path, "rb").read()
    with bpy.data.libraries.load(lib_path, link=True) as (src, dst):
        dst.objects = ["linked crate"]
    crate = dst.objects[0]
    assert crate.library is not None and current == bpy.data.filepath
    inst = _link(bpy.data.objects.new("crate here", None))      # linked data placed by an empty
    inst.instance_type = 'COLLECTION'
    coll = bpy.data.collections.new("crate set")
    coll.objects.link(crate)
    inst.instance_collection = coll
    inst.location = (*FREE_SPOTS[1], 0.0)
    bpy.context.view_layer.update()
    names = {o["name"] for o in read_scene(bpy.context, bpy.context.scene.place).data["objects"]}
    assert "crate here/linked crate [props.blend]" in names, names
    out = _plan_or_one_error(anim_state)
    assert not isinstance(out, str), out
    saved = str(tmp_path / "room.blend")
    bpy.ops.wm.save_as_mainfile(filepath=saved, copy=True)
    assert open(lib_path, "rb").read() == before    # baking never writes into linked files
    assert os.path.isfile(saved)


# --- crash safety -----------------------------------------------------------------------------


@pytest.mark.parametrize("earlier_bake", [False, True], ids=["first bake", "re-bake"])
def test_exception_in_the_middle_of_writing_keys_leaves_the_file_as_before(
        living_room, anim_state, monkeypatch, earlier_bake):
    if earlier_bake:
        planning.plan_and_bake(bpy.context)
    before = anim_state()
    actions_before = sorted(a.name for a in bpy.data.actions)
    calls = {"n": 0}
    write = bake._write_curve

    def crashing_write(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 40:                     # about a third of the curves are written
            raise RuntimeError("disk full (injected)")
        return write(*args, **kwargs)

    monkeypatch.setattr(bake, "_write_curve", crashing_write)
    with pytest.raises(RuntimeError, match="injected"):
        planning.plan_and_bake(bpy.context)
    assert calls["n"] == 40
    assert sorted(a.name for a in bpy.data.actions) == actions_before
    assert anim_state() == before
    monkeypatch.setattr(bake, "_write_curve", write)
    assert not isinstance(_plan_or_one_error(anim_state), str)   # and the next bake works


# --- the headless command's arguments --------------------------------------------------------

def test_seeded_command_lines_exit_2_with_one_line_or_run(living_room, tmp_path, capfd,
                                                          anim_state):
    rng = np.random.default_rng(99)
    words = ["--target", "--observer", "--armature", "--library", "--bvh-folder", "--output",
             "--preview", "--jobs", "fax", "viewer", "Demonstrator", "sofa", "nobody", "",
             str(tmp_path / "missing.npz"), str(tmp_path), str(tmp_path / "x.blend"), "--bogus",
             "-c", "\x00", "é", "--target=fax"]
    jobs_bad = tmp_path / "jobs.json"
    jobs_bad.write_text('[{"target": "fax"}]')
    words += ["--jobs", str(jobs_bad)]
    before = anim_state()
    for trial in range(40):
        argv = [words[int(i)] for i in rng.integers(len(words), size=int(rng.integers(0, 6)))]
        if "--target" in argv and "--observer" in argv and "--output" not in argv:
            argv = argv + ["--output", str(tmp_path / "out.blend")]
        rc = cli.run(argv)
        out, err = capfd.readouterr()
        assert "Traceback" not in out + err, (argv, err)
        assert rc in (0, 1, 2), (argv, rc)
        if rc == 2:
            assert len(err.strip().splitlines()) == 1, (argv, err)
            assert anim_state() == before, argv
        else:
            before = anim_state()
