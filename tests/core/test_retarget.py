"""Retargeting the living-room demonstration onto rigs of other tools' conventions.

Bounds (issue 9): foot skate ≤ 1 cm per contact (median, the locomotion metric) and not
more than 0.5 cm worse at the worst contact than the library motion itself; pointing
error at the stroke ≤ 3°; gaze error at the stroke ≤ 3°.  Measured on the rig's bones.
"""

import os

import numpy as np
import pytest

import rig_builders as RB
from place_addon.core import metrics as M, quat
from place_addon.core.pipeline import planner_for, plan
from place_addon.core.retarget import (PRESETS, BoneMap, RetargetError, guess_mapping, preset,
                                       retarget_clip, rig_metrics)
from place_addon.core.scene import load_scene

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SKATE_MEDIAN_CM = 1.0
SKATE_WORSE_CM = 0.5
POINT_DEG = 3.0
GAZE_DEG = 3.0


@pytest.fixture(scope="module")
def demo():
    scene = load_scene(os.path.join(ROOT, "sample_scenes", "living_room.json"))
    d = plan(scene)
    assert d.ok, d.reason
    step = d.steps[0]
    planner = planner_for()
    pos, _ = d.clip.fk()
    src_skate = M.foot_skate(pos, d.clip.fps, planner.foot_joints, planner.foot_offsets)
    return dict(clip=d.clip, roles=planner.roles, forward=planner.forward,
                stroke=step.metrics["stroke_frame"], hand=step.metrics["hand"],
                target=step.target.position, observer=scene.observer.eye,
                anchor=int(round(step.timeline["locomotion_end"] * d.clip.fps)),
                source_skate_max_cm=float(src_skate.max() * 100))


def _retarget(demo, rig, mapping=None, clean=True):
    mapping = mapping or guess_mapping(rig)
    kw = dict(target=demo["target"], look_points=[demo["observer"], demo["target"]],
              hand=demo["hand"]) if clean else {"plant": False}
    return retarget_clip(demo["clip"], rig, mapping, demo["roles"], demo["forward"],
                         anchor_frame=demo["anchor"], **kw)


def _measure(demo, res):
    pos, rot = res.clip.fk()
    return rig_metrics(pos, rot, demo["clip"].fps, res, demo["stroke"], demo["target"],
                       demo["observer"], demo["hand"])


RIGS = {
    "mixamo": lambda: RB.target_rig(RB.mixamo_bones(), "mixamo"),
    "rigify_def": lambda: RB.target_rig(RB.rigify_def_bones(), "rigify_def"),
    "rigify_fk": lambda: RB.target_rig(RB.rigify_fk_bones(), "rigify_fk"),
    "mpfb": lambda: RB.target_rig(RB.mpfb_bones(), "mpfb"),
}


@pytest.mark.parametrize("name", sorted(RIGS))
def test_preset_is_recognised_and_bounds_hold_on_the_rig(demo, name):
    rig = RIGS[name]()
    mapping = guess_mapping(rig)
    assert mapping.name == name
    m = _measure(demo, _retarget(demo, rig, mapping))
    assert m["contacts"] >= 6
    assert m["foot_skate_cm_median"] <= SKATE_MEDIAN_CM, m
    assert m["foot_skate_cm_max"] <= demo["source_skate_max_cm"] + SKATE_WORSE_CM, m
    assert m["pointing_error_deg"] <= POINT_DEG, m
    assert m["gaze_error_deg"] <= GAZE_DEG, m


@pytest.mark.parametrize("arm_down, yaw", [(0.0, 0.0), (45.0, 0.0), (30.0, 180.0)])
def test_world_directions_follow_the_library_whatever_the_rest_pose(demo, arm_down, yaw):
    """Without clean-up, every mapped bone points (towards the next mapped joint) where the
    library joint points, even when the rig rests in an A-pose, faces +Y and has random rolls."""
    bones = RB.mixamo_bones(scale=1.0, leg_scale=1.0, arm_down_deg=arm_down, yaw_deg=yaw)
    rig = RB.target_rig(bones, "turned")
    res = _retarget(demo, rig, preset("mixamo"), clean=False)
    src = demo["clip"]
    s_pos, _ = src.fk()
    t_pos, _ = res.clip.fk()
    worst = 0.0
    for a, b in (("LeftArm", "LeftForeArm"), ("RightForeArm", "RightHand"), ("Spine", "Spine1"),
                 ("LeftLeg", "LeftFoot"), ("Neck", "Head"), ("LeftFoot", "LeftToeBase"),
                 # Off the bones' axes: wrong twist about a bone would turn these.
                 ("Head", "LeftEye"), ("Spine2", "RightShoulder"), ("Hips", "LeftUpLeg"),
                 ("LeftHand", "LeftHandIndex1")):
        ia, ib = src.skeleton.indices([a, b])
        ja, jb = res.skeleton.indices(["mixamorig:" + a, "mixamorig:" + b])
        u = s_pos[:, ib] - s_pos[:, ia]
        v = t_pos[:, jb] - t_pos[:, ja]
        worst = max(worst, float(np.max(np.degrees(np.arccos(np.clip(
            np.sum(u * v, -1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1), -1, 1))))))
    assert worst < 0.05, f"bone directions differ by up to {worst:.3f}°"
    # The planned placement is kept: same proportions, so the hips follow the library's exactly.
    hips = res.skeleton.index("mixamorig:Hips")
    assert np.max(np.linalg.norm(t_pos[:, hips] - s_pos[:, 0], axis=-1)) < 1e-6


def test_root_motion_scaled_by_leg_length_and_hips_height(demo):
    bones = RB.mixamo_bones(scale=1.1, leg_scale=1.1)
    res = _retarget(demo, RB.target_rig(bones, "tall"), preset("mixamo"), clean=False)
    src = demo["clip"]
    s_pos, _ = src.fk()
    t_pos, _ = res.clip.fk()
    s = res.report.leg_scale
    assert s == pytest.approx(1.21, abs=0.01)
    hips = res.skeleton.index("mixamorig:Hips")
    a = demo["anchor"]
    # Horizontal: the hips' displacement from the arrival, times the leg ratio.
    d_src = s_pos[:, 0, :2] - s_pos[a, 0, :2]
    d_rig = t_pos[:, hips, :2] - t_pos[a, hips, :2]
    assert np.allclose(d_rig, s * d_src, atol=1e-9)
    assert np.allclose(t_pos[a, hips, :2], s_pos[a, 0, :2], atol=1e-9)
    # Vertical: hips height above the floor, times the ratio of the rest hips heights.
    k = res.report.height_scale
    assert np.allclose(t_pos[:, hips, 2], k * s_pos[:, 0, 2], atol=1e-9)
    assert res.report.start_offset_m == pytest.approx((s - 1) * np.linalg.norm(d_src[0]), rel=1e-6)


def test_missing_fingers_eyes_and_neck_degrade_with_a_report(demo):
    rig = RB.target_rig(RB.mixamo_bones(drop=RB.NO_FINGERS_EYES_NECK), "bare")
    res = _retarget(demo, rig)
    rep = res.report
    assert {"Neck", "LeftEye", "RightEye", "RightHandIndex1"} <= set(rep.skipped)
    assert rep.pointing_axis == {"left": "hand forward axis", "right": "hand forward axis"}
    assert rep.gaze_joints == ["mixamorig:Head"]
    text = "\n".join(rep.lines())
    assert "no eye bones" in text and "no neck bone" in text and "skipped (no bone): Neck" in text
    m = _measure(demo, res)
    assert m["pointing_error_deg"] <= POINT_DEG and m["gaze_error_deg"] <= GAZE_DEG, m
    assert m["foot_skate_cm_median"] <= SKATE_MEDIAN_CM, m


def test_topology_guess_without_meaningful_names(demo):
    """MPFB's skeleton with every bone renamed ``boneNNN``: the body is found from the tree
    and the rest geometry, twist segments and clavicles included."""
    bones = RB.mpfb_bones()
    rename = {b.name: f"bone{i:03d}" for i, b in enumerate(bones)}
    for b in bones:
        b.name, b.parent = rename[b.name], rename.get(b.parent)
    mapping = guess_mapping(RB.target_rig(bones, "anonymous"))
    expected = {j: rename[b] for j, b in PRESETS["mpfb"].items()
                if "Eye" not in j and "Index" not in j}
    assert mapping.name == "guessed"
    assert {j: mapping.pairs.get(j) for j in expected} == expected
    res = _retarget(demo, RB.target_rig(bones, "anonymous"), mapping)
    m = _measure(demo, res)
    assert m["pointing_error_deg"] <= POINT_DEG and m["gaze_error_deg"] <= GAZE_DEG
    assert m["foot_skate_cm_median"] <= SKATE_MEDIAN_CM


def test_namespaced_mixamo_names_are_guessed():
    bones = RB.mixamo_bones()
    for b in bones:
        b.name = b.name.replace("mixamorig:", "Armature|mixamorig1:")
        if b.parent:
            b.parent = b.parent.replace("mixamorig:", "Armature|mixamorig1:")
    mapping = guess_mapping(RB.target_rig(bones))
    assert mapping.pairs["LeftForeArm"] == "Armature|mixamorig1:LeftForeArm"
    assert mapping.pairs["Hips"] == "Armature|mixamorig1:Hips"
    for b in bones:
        b.name = b.name.replace("Armature|mixamorig1:", "Character1_")
        if b.parent:
            b.parent = b.parent.replace("Armature|mixamorig1:", "Character1_")
    mapping = guess_mapping(RB.target_rig(bones))
    assert mapping.pairs["RightHandIndex2"] == "Character1_RightHandIndex2"
    assert mapping.pairs["Spine1"] == "Character1_Spine1"


def test_mapping_json_round_trip_and_errors(demo):
    m = preset("rigify_def")
    back = BoneMap.from_json(m.to_json())
    assert back == m
    with pytest.raises(RetargetError, match="not valid JSON"):
        BoneMap.from_json("{bones:")
    with pytest.raises(RetargetError, match="expected"):
        BoneMap.from_json('{"bones": ["DEF-spine"]}')
    with pytest.raises(RetargetError, match="unknown"):
        preset("daz")
    rig = RB.target_rig(RB.rigify_def_bones(), "rigify")
    broken = BoneMap({k: v for k, v in m.pairs.items() if k != "LeftLeg"}, "edited")
    with pytest.raises(RetargetError, match="no bone for LeftLeg"):
        _retarget(demo, rig, broken)
    twice = BoneMap({**m.pairs, "RightLeg": m.pairs["LeftLeg"]}, "edited")
    with pytest.raises(RetargetError, match="given to both"):
        _retarget(demo, rig, twice)
