"""Panels, operator conventions and the headless command, through bpy (no GUI)."""

import json
import os
import shutil

import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender import cli, operators, ui  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SAMPLES = os.path.join(REPO, "sample_scenes")


class FakeLayout:
    """Records what a panel draws; every ``prop`` must name a real RNA property and every
    ``operator`` a registered operator, as Blender's own layout would insist."""

    def __init__(self, log):
        self.log = log
        self.use_property_split = self.use_property_decorate = False

    def _child(self, *args, **kwargs):
        return FakeLayout(self.log)

    row = column = box = split = _child

    def prop(self, data, name, **kwargs):
        assert name in data.bl_rna.properties, f"{type(data).__name__} has no property {name!r}"
        self.log.append(("prop", name))

    def operator(self, idname, **kwargs):
        mod, op = idname.split(".")
        assert hasattr(getattr(bpy.ops, mod), op) and getattr(getattr(bpy.ops, mod), op).poll is not None
        getattr(getattr(bpy.ops, mod), op).get_rna_type()      # raises if not registered
        self.log.append(("operator", idname))

        class Props:
            pass
        return Props()

    def label(self, **kwargs):
        self.log.append(("label", kwargs.get("text", "")))

    def prop_search(self, data, name, search_data, search_prop, **kwargs):
        assert name in data.bl_rna.properties, f"{type(data).__name__} has no property {name!r}"
        assert search_prop in search_data.bl_rna.properties, f"no collection {search_prop!r} to search"
        self.log.append(("prop", name))

    def template_list(self, list_type, list_id, data, prop, active_data, active_prop, **kwargs):
        assert getattr(bpy.types, list_type, None) is not None, f"UI list {list_type} is not registered"
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
        self.log.append(("list", prop))

    def separator(self, **kwargs):
        pass


class _Panel:
    def __init__(self, layout):
        self.layout = layout


def _draw(panel_cls, context):
    log = []
    panel_cls.draw(_Panel(FakeLayout(log)), context)
    return log


def test_panels_are_registered_in_the_place_tab_and_draw(registered):
    for cls in ui.classes:
        assert getattr(bpy.types, cls.__name__, None) is not None, cls.__name__
        assert (cls.bl_space_type, cls.bl_region_type, cls.bl_category) == ('VIEW_3D', 'UI', "PLACE")
    scene = bpy.context.scene
    log = _draw(ui.PLACE_PT_task, bpy.context)
    assert ("operator", "place.add_demonstrator") in log and ("prop", "target_point") not in log
    assert {("prop", "stroke_marker"), ("prop", "follow_animation")} <= set(log)   # searched in the markers
    assert bpy.ops.place.add_demonstrator() == {'FINISHED'}
    cube = bpy.data.objects.new("cube", bpy.data.meshes.new("cube"))
    scene.collection.objects.link(cube)
    scene.place.target = scene.place.observer = cube
    scene.place.use_target_point = scene.place.use_eye_offset = True
    log = _draw(ui.PLACE_PT_task, bpy.context)
    assert ("prop", "target_point") in log and ("prop", "eye_offset") in log
    assert ("list", "observers") in log and ("operator", "place.add_observer") in log
    assert ("prop", "observer_importance") not in log          # one observer: no weights to give
    scene.place.observers.add().use_eye_offset = True
    log = _draw(ui.PLACE_PT_task, bpy.context)
    assert ("prop", "observer_importance") in log and log.count(("prop", "eye_offset")) == 2
    for source, field in (('FILE', "library_path"), ('BVH', "bvh_folder")):
        scene.place.library_source = source
        assert ("prop", field) in _draw(ui.PLACE_PT_library, bpy.context)
    assert {("prop", "clearance"), ("prop", "urgency")} <= set(_draw(ui.PLACE_PT_ranking, bpy.context))
    bpy.context.view_layer.objects.active = cube
    cube.place.role = 'OCCLUDER'
    assert ("prop", "opacity") in _draw(ui.PLACE_PT_roles, bpy.context)
    scene.place.last_report = "a; b"
    log = _draw(ui.PLACE_PT_run, bpy.context)
    for idname in ("place.find_placement", "place.plan_and_bake", "place.clear"):
        assert ("operator", idname) in log
    assert ("label", "a") in log and ("label", "b") in log


def test_operators_are_searchable_undoable_and_documented(registered):
    for cls in operators.classes:
        assert cls.bl_idname.startswith("place."), cls.bl_idname
        assert cls.bl_label.startswith("PLACE: "), cls.bl_label
        assert cls.bl_options >= {'REGISTER', 'UNDO'}, cls.bl_idname
        assert cls.__doc__ and len(cls.__doc__) > 20, cls.bl_idname
        mod, op = cls.bl_idname.split(".")
        assert getattr(getattr(bpy.ops, mod), op).get_rna_type().name == cls.bl_label


def test_cli_command_is_registered_and_unregistered(registered):
    assert cli._handle is not None
    # A second registration of the same id is refused by Blender (prints a warning) ...
    from place_addon import blender
    blender.unregister()
    assert cli._handle is None
    blender.register()                     # ... so unregister must have released it
    assert cli._handle is not None


@pytest.fixture
def living_room_blend(registered, tmp_path):
    src = os.path.join(SAMPLES, "living_room.blend")
    path = str(tmp_path / "living_room.blend")
    shutil.copy(src, path)
    bpy.ops.wm.open_mainfile(filepath=path)
    return tmp_path


def test_cli_plans_bakes_and_saves(living_room_blend, capsys):
    out = str(living_room_blend / "out" / "baked.blend")
    sheet = str(living_room_blend / "out" / "sheet.png")
    code = cli.run(["--target", "fax", "--observer", "viewer", "--armature", "Demonstrator",
                    "--output", out, "--preview", sheet])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "placement (" in captured.out and "saved" in captured.out
    assert os.path.isfile(out)
    bpy.ops.wm.open_mainfile(filepath=out)
    arm = bpy.data.objects["Demonstrator"]
    assert [t.name for t in arm.animation_data.nla_tracks] == ["PLACE Demonstration"]
    assert any(m.name == "PLACE stroke" for m in bpy.context.scene.timeline_markers)
    assert os.path.getsize(sheet) > 10_000


def test_cli_batch_and_errors(living_room_blend, capsys):
    jobs = living_room_blend / "jobs.json"
    out1, out2 = str(living_room_blend / "one.blend"), str(living_room_blend / "two.blend")
    jobs.write_text(json.dumps([
        {"target": "fax", "observer": "viewer", "output": out1},
        {"target": "shelf", "observer": "viewer", "library": str(living_room_blend / "nope.npz")},
        {"target": "fax", "observer": "viewer", "output": out2}]))
    code = cli.run(["--jobs", str(jobs)])
    captured = capsys.readouterr()
    assert code == 1
    err = [ln for ln in captured.err.splitlines() if ln.startswith("job")]
    assert err == [f"job 2: library missing: {living_room_blend / 'nope.npz'} does not exist"]
    assert os.path.isfile(out1) and os.path.isfile(out2)
    # Bad arguments: exit 2, one line, nothing saved.
    for argv, fragment in ((["--target", "fax"], "--target and --observer are required"),
                           (["--target", "nope", "--observer", "viewer", "--output", out1 + "x"],
                            "--target 'nope': no such object"),
                           (["--frobnicate"], "unrecognized arguments"),
                           (["--jobs", str(living_room_blend / "missing.json")], "cannot read")):
        code = cli.run(argv)
        captured = capsys.readouterr()
        assert code == 2, argv
        lines = captured.err.strip().splitlines()
        assert len(lines) == 1 and fragment in lines[0], (argv, lines)
    assert not os.path.exists(out1 + "x")


def test_import_scene_json_operator(registered, tmp_path):
    from place_addon.core import scene_builders
    from place_addon.blender.scene_reader import read_scene
    data = scene_builders.arm_obstacle_scene()
    path = tmp_path / "arm.json"
    path.write_text(json.dumps(data))
    assert bpy.ops.place.import_scene_json(filepath=str(path)) == {'FINISHED'}
    got = read_scene(bpy.context, bpy.context.scene.place).data
    assert sorted(o["name"] for o in got["objects"]) == sorted(o["name"] for o in data["objects"])
    assert bpy.context.scene.place.armature.name == "Demonstrator"
    bad = tmp_path / "bad.json"
    data["objects"][0]["triangles"][0] = [0, 1, 99]
    bad.write_text(json.dumps(data))
    with pytest.raises(RuntimeError, match=r"bad.json: objects\[0\].triangles\[0\]: index 99 out of range"):
        bpy.ops.place.import_scene_json(filepath=str(bad))


def test_bvh_folder_library_is_imported_once_and_gives_its_character(registered, cmu_dir):
    from place_addon.blender import planning
    s = bpy.context.scene.place
    s.library_source, s.bvh_folder = 'BVH', cmu_dir
    path = planning.library_source(s)
    lib = planning.planner_for_settings(s).library
    assert lib.clips and os.path.dirname(path) == planning.library_cache_dir()
    assert bpy.ops.place.add_demonstrator() == {'FINISHED'}
    assert set(lib.skeleton.names) - {b.name for b in s.armature.data.bones} <= \
        {n for n, e in zip(lib.skeleton.names, lib.skeleton.end_sites) if e}
    s.bvh_folder = cmu_dir + "/missing"
    with pytest.raises(planning.PlaceError, match="library missing: BVH folder"):
        planning.library_source(s)


def test_bvh_folder_library_is_saved_once_and_reused_by_the_next_session(registered, cmu_dir,
                                                                          tmp_path, monkeypatch):
    from place_addon.blender import planning
    from place_addon.core import importer
    folder = tmp_path / "takes"
    folder.mkdir()
    for name in ("131_01.bvh", "131_02.bvh"):
        shutil.copy(os.path.join(cmu_dir, name), folder / name)
    with open(folder / "131_01.bvh", "ab") as fh:   # content no other test imported
        fh.write(b"\n")
    s = bpy.context.scene.place
    s.library_source, s.bvh_folder = 'BVH', str(folder)
    imports = []
    real = importer.import_bvh_folder
    monkeypatch.setattr(importer, "import_bvh_folder", lambda *a, **k: imports.append(a) or real(*a, **k))
    path = planning.library_source(s)
    assert len(imports) == 1 and os.path.isfile(path)
    assert os.path.basename(path).startswith("bvh-") and path.endswith(".npz")
    planning._CONTENT_KEYS.clear()               # a new session: only the saved file is left
    os.utime(folder / "131_01.bvh")              # touched, same bytes: the same library
    assert planning.library_source(s) == path and len(imports) == 1
    with open(folder / "131_02.bvh", "ab") as fh:  # other bytes: another library
        fh.write(b"\n")
    other = planning.library_source(s)
    assert other != path and len(imports) == 2 and os.path.isfile(other)
