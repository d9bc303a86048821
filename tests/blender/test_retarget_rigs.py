"""Plan and Bake onto users' rigs: Mixamo, Rigify (deform bones and FK controls), MPFB and a
CMU take imported with Blender's own BVH importer.

Everything is measured on the rig as Blender evaluates it (pose bones' heads and frames):
foot skate per contact ≤ 1 cm (median, the locomotion metric) and at most 0.5 cm worse
than the library motion at the worst contact; pointing error at the stroke ≤ 3°; gaze
error at the stroke ≤ 3°.  The baked pose must also be the retargeted core motion
(bone heads within 1 mm).
"""

import json
import math
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import rig_builders as RB  # noqa: E402
from mathutils import Matrix  # noqa: E402
from place_addon.core import metrics as M, scene_builders  # noqa: E402
from place_addon.core.pipeline import planner_for  # noqa: E402
from place_addon.core.retarget import rig_metrics  # noqa: E402
from place_addon.blender import cli, planning  # noqa: E402
from place_addon.blender.retarget import evaluated_bones, rig_from_armature  # noqa: E402
from place_addon.blender.scene_build import build_scene  # noqa: E402

SKATE_MEDIAN_CM = 1.0
SKATE_WORSE_CM = 0.5
POINT_DEG = 3.0
GAZE_DEG = 3.0
BAKE_MM = 1.0


@pytest.fixture
def living_room(registered):
    data = scene_builders.living_room_scene()
    built = build_scene(data, demonstrator=False)
    bpy.context.scene.render.fps = 30
    d = data["demonstrator"]
    yaw = math.radians(float(d.get("heading_deg", 0.0))) + math.pi / 2
    built["start"] = Matrix.Translation((d["position"][0], d["position"][1], 0.0)) @ \
        Matrix.Rotation(yaw, 4, 'Z')
    return built


def _mixamo(start):
    return RB.mixamo_armature(start)


def _cmu(start):
    return RB.cmu_armature(os.path.join(_CMU_DIR[0], "131_01.bvh"), start)


_CMU_DIR = []

RIGS = {
    "mixamo": (_mixamo, "mixamo"),
    "rigify_def": (lambda s: RB.build_armature("rigify", RB.rigify_def_bones(), s), "rigify_def"),
    "rigify_fk": (lambda s: RB.build_armature("rigify_ctrl", RB.rigify_fk_bones(), s), "rigify_fk"),
    "mpfb": (lambda s: RB.build_armature("mpfb", RB.mpfb_bones(), s), "mpfb"),
    "cmu_bvh": (_cmu, "cmu_bvh"),
}


def _bake(living_room, rig):
    s = bpy.context.scene.place
    s.armature = rig
    s.bone_mapping = 'AUTO'
    return planning.plan_and_bake(bpy.context)


def _measured(out, rig):
    res = out.retarget
    demo = out.demonstration
    step = demo.steps[0]
    names = list(res.skeleton.names)
    frames = out.strip.frame_start + np.arange(demo.clip.n_frames)
    pos, rot = evaluated_bones(rig, frames, names)
    m = rig_metrics(pos, rot, demo.clip.fps, res, step.metrics["stroke_frame"],
                    step.target.position, bpy.context.scene.place.observer.matrix_world.translation,
                    step.metrics["hand"], names=names)
    core_pos, _ = res.clip.fk()
    m["bake_error_mm"] = float(np.max(np.linalg.norm(pos - core_pos, axis=-1)) * 1000)
    return m


@pytest.fixture(scope="module")
def source_skate_max_cm():
    from place_addon.core.pipeline import plan
    from place_addon.core.scene import scene_from_dict
    d = plan(scene_from_dict(scene_builders.living_room_scene()))
    p = planner_for()
    pos, _ = d.clip.fk()
    return float(M.foot_skate(pos, d.clip.fps, p.foot_joints, p.foot_offsets).max() * 100)


@pytest.mark.parametrize("name", sorted(RIGS))
def test_plan_and_bake_on_users_rig_meets_the_bounds(living_room, name, cmu_dir, source_skate_max_cm):
    _CMU_DIR[:] = [cmu_dir]
    make, expected = RIGS[name]
    rig = make(living_room["start"])
    out = _bake(living_room, rig)
    assert out.retarget is not None and out.retarget.report.mapping == expected
    m = _measured(out, rig)
    print(name, {k: round(v, 3) if isinstance(v, float) else v for k, v in m.items()},
          out.retarget.report.lines())
    assert m["bake_error_mm"] <= BAKE_MM, m
    assert m["contacts"] >= 6, m
    assert m["foot_skate_cm_median"] <= SKATE_MEDIAN_CM, m
    assert m["foot_skate_cm_max"] <= source_skate_max_cm + SKATE_WORSE_CM, m
    assert m["pointing_error_deg"] <= POINT_DEG, m
    assert m["gaze_error_deg"] <= GAZE_DEG, m
    report = json.loads(out.action[planning.RETARGET_PROPERTY])
    assert report[0].startswith(f"mapping {expected}")
    assert "retargeted with mapping" in bpy.context.scene.place.last_report


def test_cmu_import_degrades_to_hand_axis_and_head(living_room, cmu_dir):
    _CMU_DIR[:] = [cmu_dir]
    out = _bake(living_room, _cmu(living_room["start"]))
    rep = out.retarget.report
    assert rep.pointing_axis == {"left": "hand forward axis", "right": "hand forward axis"}
    assert rep.gaze_joints == ["Head"]
    assert {"LeftEye", "RightEye", "LeftHandIndex1"} <= set(rep.skipped)


def test_edited_mapping_in_a_text_is_used(living_room):
    rig = RB.build_armature("mpfb", RB.mpfb_bones(), living_room["start"])
    s = bpy.context.scene.place
    s.armature = rig
    assert bpy.ops.place.save_bone_mapping() == {'FINISHED'}
    assert s.bone_mapping == 'TEXT'
    text = s.bone_mapping_text
    data = json.loads(text.as_string())
    assert data["preset"] == "mpfb" and data["bones"]["LeftForeArm"] == "lowerarm01.L"
    del data["bones"]["Neck"], data["bones"]["LeftEye"], data["bones"]["RightEye"]
    text.clear()
    text.write(json.dumps(data))
    out = planning.plan_and_bake(bpy.context)
    assert "Neck" in out.retarget.report.skipped
    assert out.retarget.report.gaze_joints == ["head"]
    m = _measured(out, rig)
    assert m["gaze_error_deg"] <= GAZE_DEG and m["pointing_error_deg"] <= POINT_DEG, m


def test_unusable_rig_is_one_error_and_nothing_written(living_room):
    arm_only = [b for b in RB.mixamo_bones() if "Leg" not in b.name and "Foot" not in b.name
                and "Toe" not in b.name]
    rig = RB.build_armature("legless", arm_only, living_room["start"])
    s = bpy.context.scene.place
    s.armature = rig
    actions = len(bpy.data.actions)
    with pytest.raises(planning.PlaceError) as exc:
        planning.plan_and_bake(bpy.context)
    msg = str(exc.value)
    assert msg.startswith("retarget: ") and "\n" not in msg
    assert len(bpy.data.actions) == actions and rig.animation_data is None
    squashed = RB.build_armature("squashed", RB.mixamo_bones(), living_room["start"],
                                 Matrix.Scale(0.5, 4, (0.0, 0.0, 1.0)))
    s.armature = squashed
    with pytest.raises(planning.PlaceError, match="scaled unevenly"):
        planning.plan_and_bake(bpy.context)
    s.armature = rig
    s.bone_mapping = 'TEXT'
    s.bone_mapping_text = bpy.data.texts.new("broken")
    s.bone_mapping_text.write("{not json")
    with pytest.raises(planning.PlaceError, match="not valid JSON"):
        planning.plan_and_bake(bpy.context)


def test_cli_armature_option_retargets(living_room, tmp_path):
    rig = _mixamo(living_room["start"])
    out = tmp_path / "mixamo.blend"
    code = cli.run(["--target", "fax", "--observer", "viewer", "--armature", rig.name,
                    "--output", str(out)])
    assert code == 0 and out.is_file()
    strips = [s for t in rig.animation_data.nla_tracks for s in t.strips]
    assert strips and strips[0].action.get(planning.RETARGET_PROPERTY)


def test_rig_is_read_in_world_space_with_rolls(living_room):
    rig = _mixamo(living_room["start"])
    tr = rig_from_armature(rig)
    b = rig.data.bones["mixamorig:LeftForeArm"]
    mw = rig.matrix_world
    assert np.allclose(tr.heads[tr.index(b.name)], tuple(mw @ b.head_local), atol=1e-9)
    frame = (mw.to_3x3().normalized() @ b.matrix_local.to_3x3()).to_quaternion()
    assert abs(abs(np.dot(tr.rest_rotations[tr.index(b.name)], tuple(frame))) - 1.0) < 1e-6   # float32 bone matrices
    # Hips about 1 m above the floor: metres, whatever the object's 0.01 scale.
    assert 0.9 < tr.heads[tr.index("mixamorig:Hips"), 2] < 1.2


def test_panel_offers_the_mapping_only_for_a_users_rig(living_room):
    from place_addon.blender import ui
    from place_addon.blender.scene_build import add_demonstrator

    drawn = []

    class Layout:
        use_property_split = use_property_decorate = False

        def row(self, **kw):
            return self
        column = box = row

        def prop(self, data, name, **kw):
            assert name in data.bl_rna.properties, name
            drawn.append(name)

        def operator(self, idname, **kw):
            mod, op = idname.split(".")
            getattr(getattr(bpy.ops, mod), op).get_rna_type()     # registered
            drawn.append(idname)

        def label(self, **kw):
            pass

        def separator(self, **kw):
            pass

        def template_list(self, *args, **kw):
            pass

        def prop_search(self, data, name, *args, **kw):
            assert name in data.bl_rna.properties, name
            drawn.append(name)

    class Panel:
        layout = Layout()

    s = bpy.context.scene.place
    s.armature = add_demonstrator(bpy.context)
    ui.PLACE_PT_task.draw(Panel(), bpy.context)
    assert "bone_mapping" not in drawn
    drawn.clear()
    s.armature = RB.mixamo_armature(living_room["start"])
    s.bone_mapping = 'TEXT'
    ui.PLACE_PT_task.draw(Panel(), bpy.context)
    assert {"bone_mapping", "bone_mapping_text", "place.save_bone_mapping"} <= set(drawn)
