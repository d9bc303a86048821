"""Blender scene -> SCENE.json dict -> SceneModel: evaluated geometry, roles, task, faults."""

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.core import scene_builders  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402
from place_addon.blender.scene_build import build_scene  # noqa: E402
from place_addon.blender.scene_reader import SceneReadError, read_scene  # noqa: E402

TOL = 1e-5   # metres: Blender stores vertices as float32


def _box(name, size=(1.0, 1.0, 1.0), location=(0.0, 0.0, 0.0), collection=None):
    v, f = scene_builders.box_mesh([-size[0] / 2, -size[1] / 2, 0.0], [size[0] / 2, size[1] / 2, size[2]])
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(v.tolist(), [], f.tolist())
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    (collection or bpy.context.scene.collection).objects.link(obj)
    return obj


def _by_name(data):
    return {o["name"]: o for o in data["objects"]}


def test_evaluated_world_geometry_with_modifiers_and_instances(registered):
    scene = bpy.context.scene
    table = _box("table", (1.0, 0.5, 0.75), (2.0, 0.0, 0.0))
    table.rotation_euler = (0.0, 0.0, math.pi / 2)
    arr = _box("bench", (0.4, 0.4, 0.4), (0.0, 3.0, 0.0))
    mod = arr.modifiers.new("Array", 'ARRAY')
    mod.count, mod.relative_offset_displace = 3, (1.5, 0.0, 0.0)
    # A collection excluded from the view layer, instanced twice.
    src = bpy.data.collections.new("chairs")
    scene.collection.children.link(src)
    _box("chair", (0.5, 0.5, 0.9), collection=src)
    bpy.context.view_layer.layer_collection.children["chairs"].exclude = True
    for i, x in enumerate((-2.0, -3.0)):
        inst = bpy.data.objects.new(f"chair_inst{i}", None)
        inst.instance_type, inst.instance_collection = 'COLLECTION', src
        inst.location = (x, 0.0, 0.0)
        scene.collection.objects.link(inst)
    hidden = _box("hidden", location=(9.0, 9.0, 0.0))
    hidden.hide_set(True)
    off = _box("disabled", location=(8.0, 9.0, 0.0))
    off.hide_viewport = True
    _box("floor", (20.0, 20.0, 0.0))      # flat at floor height: ignored
    bpy.context.view_layer.update()

    read = read_scene(bpy.context)
    objs = _by_name(read.data)
    assert set(objs) == {"table", "bench", "chair_inst0/chair", "chair_inst1/chair"}
    assert ("floor", "floor-level object ignored") in read.skipped
    t = objs["table"]["vertices"]
    # Rotated a quarter turn: the 1.0 m side now lies along Y.
    np.testing.assert_allclose(t.min(axis=0), [1.75, -0.5, 0.0], atol=TOL)
    np.testing.assert_allclose(t.max(axis=0), [2.25, 0.5, 0.75], atol=TOL)
    b = objs["bench"]
    assert len(b["triangles"]) == 3 * 12                     # the array modifier is applied
    np.testing.assert_allclose(b["vertices"][:, 0].max(), -0.2 + 2 * 0.6 + 0.4, atol=TOL)
    for i, x in enumerate((-2.0, -3.0)):
        c = objs[f"chair_inst{i}/chair"]["vertices"]
        np.testing.assert_allclose(c[:, 0].min(), x - 0.25, atol=TOL)
    for o in objs.values():
        assert (o["walk"], o["sight"], o["support"]) == ("block", 1.0, False)
    read.model()                                             # valid for the core


def test_roles_from_objects_collections_and_instancer(registered):
    scene = bpy.context.scene
    furniture = bpy.data.collections.new("furniture")
    scene.collection.children.link(furniture)
    inner = bpy.data.collections.new("plants")
    furniture.children.link(inner)
    furniture.place.role = 'OBSTACLE'
    inner.place.role, inner.place.opacity = 'OCCLUDER', 0.4
    _box("sofa", collection=furniture)
    _box("plant", collection=inner)
    lamp = _box("lamp", collection=inner)
    lamp.place.role = 'IGNORE'                                # the object's own role wins
    rug = _box("rug", (2.0, 2.0, 0.005), (5.0, 0.0, 0.0))
    rug.place.role, rug.place.opacity = 'OCCLUDER', 0.0       # explicit: kept although floor-level
    shelf = _box("shelf", location=(0.0, 5.0, 0.0))
    shelf.place.role, shelf.place.opacity = 'SUPPORT', 0.8
    bpy.context.view_layer.update()

    read = read_scene(bpy.context)
    objs = _by_name(read.data)
    assert set(objs) == {"sofa", "plant", "rug", "shelf"}
    assert (objs["sofa"]["walk"], objs["sofa"]["sight"]) == ("block", 1.0)
    assert (objs["plant"]["walk"], objs["plant"]["sight"]) == ("free", pytest.approx(0.4))
    assert (objs["rug"]["walk"], objs["rug"]["sight"]) == ("free", 0.0)
    assert (objs["shelf"]["walk"], objs["shelf"]["sight"], objs["shelf"]["support"]) == \
        ("block", pytest.approx(0.8), True)
    assert read.roles == {"sofa": 'OBSTACLE', "plant": 'OCCLUDER', "rug": 'OCCLUDER',
                          "shelf": 'SUPPORT'}
    assert ("lamp", "role: ignored") in read.skipped


def test_living_room_matches_the_json_route(registered):
    data = scene_builders.living_room_scene()
    build_scene(data)
    read = read_scene(bpy.context, bpy.context.scene.place)
    got, want = _by_name(read.data), _by_name(data)
    assert set(got) == set(want)                   # the demonstrator and its body are ignored
    for name, w in want.items():
        g = got[name]
        np.testing.assert_allclose(g["vertices"], w["vertices"], atol=TOL, err_msg=name)
        np.testing.assert_array_equal(g["triangles"], w["triangles"], err_msg=name)
        assert (g["walk"], g["support"]) == (w["walk"], w["support"]), name
        assert g["sight"] == pytest.approx(w["sight"]), name
    np.testing.assert_allclose(read.data["target"]["position"], data["target"]["position"], atol=TOL)
    np.testing.assert_allclose(read.data["observer"]["eye"], data["observer"]["eye"], atol=TOL)
    np.testing.assert_allclose(read.data["demonstrator"]["position"], data["demonstrator"]["position"],
                               atol=TOL)
    assert read.data["demonstrator"]["heading_deg"] == pytest.approx(0.0, abs=1e-3)
    assert read.data["action"] == data["action"]
    # The two models answer the planner's questions alike.
    a, b = read.model(), scene_from_dict(data)
    eyes = np.array([[1.0, 3.0, 1.6], [2.5, 1.0, 1.6], [4.5, 2.0, 1.6]])
    obs = np.repeat(b.observer.eye[None], 3, axis=0)
    np.testing.assert_allclose(a.visibility(eyes, obs, target_radius=0.1, exclude=("viewer",)),
                               b.visibility(eyes, obs, target_radius=0.1, exclude=("viewer",)), atol=1e-6)
    ea, eb = a.support_edge(a.target.position), b.support_edge(b.target.position)
    assert ea.object_name == eb.object_name == "table"
    np.testing.assert_allclose(ea.inward_normal, eb.inward_normal, atol=1e-6)


def _blender_loop_triangles(mesh):
    mesh.calc_loop_triangles()
    t = np.empty(3 * len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("vertices", t)
    return t.reshape(-1, 3)


def test_loop_triangles_are_blenders_own_for_triangles_quads_and_ngons(monkeypatch):
    from place_addon.blender import scene_reader
    from place_addon.blender.scene_reader import loop_triangles
    rng = np.random.default_rng(0)
    verts, faces = [], []
    for i in range(1200):     # quads: convex, concave at one corner, non-planar
        ang = np.sort(rng.uniform(0.0, 2.0 * np.pi, 4))
        r = rng.uniform(0.3, 1.0, 4)
        if i % 3 == 1:
            r[rng.integers(4)] *= 0.1
        z = rng.normal(scale=0.3, size=4) if i % 3 == 2 else np.zeros(4)
        faces.append(tuple(range(len(verts), len(verts) + 4)))
        verts += (np.c_[r * np.cos(ang), r * np.sin(ang), z] + [3.0 * (i % 40), 3.0 * (i // 40), 0.0]).tolist()
    for _ in range(30):
        faces.append(tuple(range(len(verts), len(verts) + 3)))
        verts += rng.normal(size=(3, 3)).tolist()
    mesh = bpy.data.meshes.new("quads")
    mesh.from_pydata(verts, [], faces)
    want = _blender_loop_triangles(mesh)
    assert len(want) >= scene_reader._ITEMWISE_TRIANGLES          # the computed path
    pos = np.array(verts, np.float32)
    got = loop_triangles(mesh, pos)
    np.testing.assert_array_equal(got, want)
    quad = want[:2400].reshape(-1, 2, 3)
    assert 100 < np.sum(quad[:, 0, 2] == quad[:, 1, 2]) < 1100    # both cuts occur (1-3: shared corner 3)
    # a mesh with an n-gon: Blender's own triangles, read item by item
    ngon = bpy.data.meshes.new("ngon")
    ang = np.linspace(0.0, 2.0 * np.pi, 7, endpoint=False)
    ring = np.c_[np.cos(ang), np.sin(ang) * (1.0 + 0.5 * (np.arange(7) % 2)), np.zeros(7)]
    ring = np.vstack([ring, [0.0, 0.0, 2.0]])
    ngon.from_pydata(ring.tolist(), [], [tuple(range(7)), (0, 1, 7)])
    want = _blender_loop_triangles(ngon)
    for limit in (0, scene_reader._ITEMWISE_TRIANGLES):       # an n-gon mesh of any size, small meshes
        monkeypatch.setattr(scene_reader, "_ITEMWISE_TRIANGLES", limit)
        np.testing.assert_array_equal(loop_triangles(ngon, ring.astype(np.float32)), want)


def test_automatic_support_target_centre_and_observer_eye(registered):
    s = bpy.context.scene.place
    table = _box("table", (1.2, 0.8, 0.75), (0.0, 0.0, 0.0))
    cup = _box("cup", (0.1, 0.1, 0.1), (0.2, 0.1, 0.75))
    person = _box("person", (0.4, 0.4, 1.2), (0.0, 3.0, 0.0))
    s.target, s.observer = cup, person
    bpy.context.view_layer.update()
    read = read_scene(bpy.context, s)
    objs = _by_name(read.data)
    assert objs["table"]["support"] and not objs["cup"]["support"] and not objs["person"]["support"]
    np.testing.assert_allclose(read.data["target"]["position"], [0.2, 0.1, 0.8], atol=TOL)
    np.testing.assert_allclose(read.data["observer"]["eye"], [0.0, 3.0, 1.1], atol=TOL)
    assert read.data["target"]["name"] == "cup" and read.data["observer"]["name"] == "person"
    s.use_target_point, s.target_point = True, (0.0, 0.0, 0.1)
    s.use_eye_offset, s.eye_offset = True, (0.0, -0.1, 1.0)
    read = read_scene(bpy.context, s)
    np.testing.assert_allclose(read.data["target"]["position"], [0.2, 0.1, 0.85], atol=TOL)
    np.testing.assert_allclose(read.data["observer"]["eye"], [0.0, 2.9, 1.0], atol=TOL)
    assert read.model().support_edge(read.model().target.position).object_name == "table"
    table.place.role = 'OBSTACLE'          # an explicit role switches the automatic support off
    assert not _by_name(read_scene(bpy.context, s).data)["table"]["support"]


def test_bad_transforms_are_skipped_with_a_reason_or_refused_for_the_task(registered):
    s = bpy.context.scene.place
    good = _box("good")
    flat = _box("flat", location=(3.0, 0.0, 0.0))
    flat.scale = (1.0, 0.0, 1.0)
    nan = _box("nan", location=(6.0, 0.0, 0.0))
    nan.location = (float("nan"), 0.0, 0.0)
    bpy.context.view_layer.update()
    read = read_scene(bpy.context)
    assert set(_by_name(read.data)) == {"good"}
    reasons = dict(read.skipped)
    assert reasons["flat"] == "transform has zero scale"
    assert "not finite" in reasons["nan"]
    s.target = nan
    with pytest.raises(SceneReadError, match="target 'nan': transform is not finite"):
        read_scene(bpy.context, s)
    s.target = good


def test_demonstrator_and_its_body_are_not_obstacles(registered):
    from place_addon.blender.scene_build import add_demonstrator
    s = bpy.context.scene.place
    arm = add_demonstrator(bpy.context, "Demo", (1.0, 2.0), math.radians(30.0))
    s.armature = arm
    _box("wall", location=(5.0, 0.0, 0.0))
    bpy.context.view_layer.update()
    read = read_scene(bpy.context, s)
    assert set(_by_name(read.data)) == {"wall"}
    np.testing.assert_allclose(read.data["demonstrator"]["position"], [1.0, 2.0], atol=TOL)
    assert read.data["demonstrator"]["heading_deg"] == pytest.approx(30.0, abs=1e-3)


@pytest.mark.parametrize("name", ["living_room", "table_objects", "arm_obstacle", "narrow_passage",
                                  "short_range"])
def test_sample_blend_reads_back_as_its_json(registered, name):
    import json
    import os
    folder = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                          "sample_scenes")
    blend = os.path.join(folder, name + ".blend")
    assert os.path.getsize(blend) < 1_000_000
    with open(os.path.join(folder, name + ".json"), encoding="utf-8") as fh:
        want = json.load(fh)
    bpy.ops.wm.open_mainfile(filepath=blend)
    got = read_scene(bpy.context, bpy.context.scene.place).data
    assert set(_by_name(got)) == set(_by_name(want))
    for n, w in _by_name(want).items():
        g = _by_name(got)[n]
        np.testing.assert_allclose(g["vertices"], w["vertices"], atol=TOL, err_msg=n)
        assert (g["walk"], g["support"], round(g["sight"], 6)) == (w["walk"], w["support"], w["sight"]), n
    for key, field in (("target", "position"), ("observer", "eye"), ("demonstrator", "position")):
        np.testing.assert_allclose(got[key][field], want[key][field], atol=TOL)
    assert got["demonstrator"]["heading_deg"] == pytest.approx(want["demonstrator"]["heading_deg"], abs=1e-3)
