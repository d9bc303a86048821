"""Arm-swing reduction (issue 6: the body stays inside the corridor the planner verified).

A walking hand swings wider than the body radius the planner verified; where it would
come near an obstacle the arms are tucked in (``locomotion.armswing``).  The corridor
figure for the arms is :func:`~place_addon.core.locomotion.quality.measure`'s
``arm_corridor_excess_cm`` (arm capsules outside every path point's certified disk).
"""

import math
import os

import numpy as np
import pytest

from place_addon.core import humanoid, quat
from place_addon.core.library import load_library
from place_addon.core.locomotion import armswing, synthesis
from place_addon.core.locomotion.path import GridClearance
from place_addon.core.locomotion.pieces import LocomotionSet, leg_chains
from place_addon.core.locomotion.quality import measure
from place_addon.core.navigation import nav_grid_for_scene, plan_path, straighten_narrow_passages
from place_addon.core.scene import scene_from_dict
from place_addon.core.scene_builders import box_object, narrow_passage_scene, scene_dict, walls_objects

LIB_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "place_addon", "data", "builtin_library.npz")
TRACKING_MARGIN = 0.03


@pytest.fixture(scope="module")
def locoset():
    lib = load_library(LIB_PATH)
    return LocomotionSet.from_library(lib, leg_chains(lib.skeleton, ("LeftFoot", "RightFoot")))


SLACK = synthesis.CAPSULE_SLACK


def _no_tuck(clip, locoset, clearance, slack):
    return clip


def _walk(locoset, scene, start, goal, tuck=True, monkeypatch=None):
    body = humanoid.body_radius(locoset.skeleton)
    grid = nav_grid_for_scene(scene, body_radius=body + TRACKING_MARGIN)
    field = GridClearance(grid)
    path = straighten_narrow_passages(grid, plan_path(grid, start[:2], goal[:2]))
    assert path.ok, path.reason
    if not tuck:
        monkeypatch.setattr(synthesis, "tuck_arms", _no_tuck)
    res = synthesis.synthesize(locoset, path.points, start, goal, field, body + TRACKING_MARGIN)
    m = measure(res, locoset, goal, scene=scene, path=path.points, clearance=field, body_radius=body)
    return res, m, field


GAP_START, GAP_GOAL = (2.0, 1.0, math.pi / 2), (4.5, 4.6, math.pi / 2)


def test_hands_stay_in_the_corridor_of_a_narrow_gap_only_when_tucked(locoset, monkeypatch):
    # A 0.65 m gap approached obliquely: the swinging hands leave the disks the path
    # certifies as free by several centimetres unless the arms are tucked in.
    scene = scene_from_dict(narrow_passage_scene(gap=0.65))
    _, plain, _ = _walk(locoset, scene, GAP_START, GAP_GOAL, tuck=False, monkeypatch=monkeypatch)
    assert plain["arm_corridor_excess_cm"] > 2.0, plain       # the case is a real one
    monkeypatch.undo()
    res, tucked, _ = _walk(locoset, scene, GAP_START, GAP_GOAL)
    assert tucked["arm_corridor_excess_cm"] <= 0.0, tucked
    # The rest of the motion keeps its quality.
    assert tucked["clearance_m"] >= 0.0 and tucked["corridor_excess_cm"] <= 0.0, tucked
    assert tucked["arrival_cm"] <= 2.0 and tucked["skate_cm"] <= 1.0, tucked


def test_tuck_moves_only_the_arms_and_eases_in_and_out(locoset, monkeypatch):
    # The sample scene's 0.6 m gap: tucking the untucked motion changes the shoulder and
    # elbow rotations only (everything else within 1e-12, float noise of renormalising),
    # each arm's tuck angle rises from 5 % to 95 % of its largest value over at least
    # 0.3 s, and the arm joints' frame-to-frame angular velocity change grows by at most
    # 1.5 rad/s (1.6 rad/s untucked; the bench prints the whole body's ~35 rad/s).
    scene = scene_from_dict(narrow_passage_scene(gap=0.6))
    res, _, field = _walk(locoset, scene, GAP_START, GAP_GOAL, tuck=False, monkeypatch=monkeypatch)
    clip = res.clip
    tucked = armswing.tuck_arms(clip, locoset, field, SLACK)
    assert tucked is not clip
    arms = armswing.arm_chains(clip.skeleton)
    moved = sorted(j for arm in arms for j in (arm.shoulder, arm.elbow))
    still = [j for j in range(clip.skeleton.n_joints) if j not in moved]
    np.testing.assert_allclose(tucked.rotations[:, still], clip.rotations[:, still], atol=1e-12)
    np.testing.assert_array_equal(tucked.root_translation, clip.root_translation)

    for arm in arms:
        angle = quat.angle(clip.rotations[:, arm.shoulder], tucked.rotations[:, arm.shoulder])
        if angle.max() < math.radians(2.0):
            continue
        first = np.flatnonzero(angle >= 0.05 * angle.max())[0]
        full = np.flatnonzero(angle >= 0.95 * angle.max())[0]
        assert (full - first) / clip.fps >= 0.3, (clip.skeleton.names[arm.shoulder], first, full)
        last_full = np.flatnonzero(angle >= 0.95 * angle.max())[-1]
        gone = np.flatnonzero(angle >= 0.05 * angle.max())[-1]
        assert (gone - last_full) / clip.fps >= 0.3

    def omega_jump(c):
        q = quat.make_continuous(c.rotations[:, moved], axis=0)
        w = quat.log(quat.mul(quat.inv(q[:-1]), q[1:])) * c.fps
        return float(np.linalg.norm(np.diff(w, axis=0), axis=-1).max())
    assert omega_jump(tucked) <= omega_jump(clip) + 1.5, (omega_jump(clip), omega_jump(tucked))


def test_open_walk_keeps_its_arm_swing(locoset, monkeypatch):
    # Far from every wall nothing is tucked: the motion is the one without the reduction
    # (identical arrays, tolerance 0) and the pass returns the clip itself.
    scene = scene_from_dict(scene_dict(walls_objects((0.0, 0.0), (10.0, 10.0)),
                                       target=("t", (5.0, 5.0, 1.0)), observer=("o", (1.0, 1.0, 1.6)),
                                       demonstrator=((2.0, 3.0), 0.0)))
    start, goal = (2.0, 3.0, 0.0), (8.0, 6.0, math.pi / 2)
    res, m, field = _walk(locoset, scene, start, goal)
    assert armswing.tuck_arms(res.clip, locoset, field, SLACK) is res.clip
    plain, _, _ = _walk(locoset, scene, start, goal, tuck=False, monkeypatch=monkeypatch)
    np.testing.assert_array_equal(res.clip.rotations, plain.clip.rotations)
    np.testing.assert_array_equal(res.clip.root_translation, plain.clip.root_translation)


def test_arms_of_a_real_capture_are_found_and_tucked_beside_a_wall(cmu_dir):
    # The CMU skeleton names its joints differently (LeftShoulder is the upper arm): the
    # arms come from the importer's roles.  Walking 0.36 m from a wall on its left, the
    # left arm is tucked (its room grows) and the right arm, far from anything, is not.
    from place_addon.core.importer import find_roles, import_bvh_folder
    lib = import_bvh_folder(cmu_dir).library
    skel = lib.skeleton
    arms = armswing.arm_chains(skel)
    names = [(skel.names[a.shoulder], skel.names[a.elbow], skel.names[a.wrist]) for a in arms]
    assert names == [("LeftShoulder", "LeftElbow", "LeftWrist"), ("RightShoulder", "RightElbow", "RightWrist")]
    roles = find_roles(skel)
    cmu = LocomotionSet.from_library(lib, leg_chains(skel, (roles.left_ankle, roles.right_ankle)))
    objs = walls_objects((0.0, -3.0), (8.0, 3.0)) + [box_object("wall", [0.0, 0.36, 0.0], [8.0, 0.56, 2.0])]
    scene = scene_from_dict(scene_dict(objs, target=("t", (4.0, -2.0, 1.0)), observer=("o", (1.0, -2.0, 1.6)),
                                       demonstrator=((1.0, 0.0), 0.0)))
    grid = nav_grid_for_scene(scene, body_radius=0.28)
    field = GridClearance(grid)
    path = np.array([[1.0, 0.0], [5.0, 0.0]])
    res = synthesis.synthesize(cmu, path, (1.0, 0.0, 0.0), (5.0, 0.0, 0.0))   # no clearance: untucked
    tucked = armswing.tuck_arms(res.clip, cmu, field, SLACK)
    before, _, _ = armswing._arm_fk(skel, res.clip.root_translation, res.clip.rotations, arms)
    after, _, _ = armswing._arm_fk(skel, tucked.root_translation, tucked.rotations, arms)
    # Away from the first and last second (the tuck fades out where the motion joins others).
    second = int(res.clip.fps)
    inside = slice(second, res.clip.n_frames - second)
    left_room = [armswing._rooms(p, arms, field, SLACK)[0, inside] for p in (before, after)]
    assert left_room[0].min() < armswing.TUCK_ROOM
    assert left_room[1].min() >= left_room[0].min() + 0.01, (left_room[0].min(), left_room[1].min())
    np.testing.assert_allclose(tucked.rotations[:, arms[1].shoulder], res.clip.rotations[:, arms[1].shoulder],
                               atol=1e-12)
