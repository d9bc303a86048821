"""The built-in humanoid skeleton: structure, proportions, roles, symmetry."""

import numpy as np
from numpy.testing import assert_allclose

from place_addon.core import humanoid, quat
from place_addon.core.clip import Clip


def skel():
    return humanoid.humanoid_skeleton()


def test_structure_and_required_joints():
    s = skel()
    assert s.names[0] == "Hips"
    for j in range(1, len(s)):
        assert 0 <= s.parents[j] < j
    required = ["Spine", "Spine1", "Spine2", "Neck", "Head", "HeadTop_End", "LeftEye", "RightEye",
                "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftHandIndex1", "LeftHandIndex2",
                "LeftHandIndex3", "LeftHandIndexTip", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
                "LeftToe_End"]
    for name in required:
        assert s.has(name), name
        assert s.has(name.replace("Left", "Right")), name
    assert_allclose(s.rest_rotations, quat.identity(len(s)))
    ends = {s.names[i] for i in np.flatnonzero(s.end_sites)}
    assert ends == {"HeadTop_End", "LeftHandIndexTip", "RightHandIndexTip", "LeftToe_End", "RightToe_End"}
    # The chains the planner relies on.
    assert [s.names[j] for j in s.chain(s.index("LeftHandIndexTip"))][-5:] == [
        "LeftHand", "LeftHandIndex1", "LeftHandIndex2", "LeftHandIndex3", "LeftHandIndexTip"]
    assert humanoid.humanoid_skeleton() == s


def test_adult_proportions():
    s = skel()
    pos, _ = s.rest_world()
    z = lambda n: pos[s.index(n), 2]   # noqa: E731
    assert abs(z("HeadTop_End") - 1.75) < 0.01
    assert 1.60 < z("LeftEye") < 1.68
    assert 1.40 < z("LeftArm") < 1.48
    assert 0.88 < z("LeftUpLeg") < 0.95
    assert_allclose(z("LeftFoot"), 0.08, atol=1e-9)
    thigh, shin = humanoid.leg_lengths(s)
    assert 0.80 < thigh + shin < 0.86
    arm = np.linalg.norm(pos[s.index("LeftHand")] - pos[s.index("LeftArm")])
    assert 0.50 < arm < 0.58
    # Eyes in front of the head, 6.5 cm apart.
    assert pos[s.index("LeftEye"), 1] < pos[s.index("Head"), 1]
    assert_allclose(np.linalg.norm(pos[s.index("LeftEye")] - pos[s.index("RightEye")]), 0.065, atol=1e-9)


def test_left_right_symmetry():
    s = skel()
    m = s.mirror_map()
    pos, _ = s.rest_world()
    flip = np.array([-1.0, 1.0, 1.0])
    assert_allclose(pos[m] * flip, pos, atol=1e-12)
    assert (pos[s.index("LeftHand"), 0] > 0) and (pos[s.index("RightHand"), 0] < 0)   # left is +X
    # Mirroring a rest clip gives the rest clip.
    c = Clip(s, 30.0, np.repeat(s.offsets[:1], 3, 0), quat.identity((3, len(s))))
    assert_allclose(c.mirrored().fk()[0], c.fk()[0], atol=1e-9)


def test_roles_and_forward_axes():
    s = skel()
    r = humanoid.roles()
    assert set(r) == {"head", "left_eye", "right_eye", "left_wrist", "right_wrist", "left_index_tip",
                      "right_index_tip", "left_ankle", "right_ankle", "left_toe", "right_toe"}
    for joint in r.values():
        assert s.has(joint)
    _, rot = s.rest_world()
    for role, axis in humanoid.role_forward_axes().items():
        world = quat.rotate(rot[s.index(r[role])], np.array(axis))
        assert_allclose(world, s.forward, atol=1e-12)   # eyes and head look where the body faces


def test_body_radius_and_floor_offsets():
    s = skel()
    assert abs(humanoid.body_radius(s) - 0.25) < 0.02
    assert_allclose(humanoid.foot_floor_offsets(s), [0.08, 0.08, 0.025, 0.025], atol=1e-9)


def test_body_radius_of_any_skeleton_the_importer_understands(cmu_dir):
    """The radius comes from the shoulders find_roles finds, so a CMU capture (joints named
    LeftShoulder/LeftArm differently from the built-in body) has one; named shoulders
    still work, and a skeleton without them gets one clear error."""
    import os

    import pytest

    from place_addon.core.bvh import load_bvh
    from place_addon.core.skeleton import Skeleton

    s = skel()
    assert humanoid.body_radius(s) == humanoid.body_radius(s, shoulders=("LeftArm", "RightArm"))
    cmu = load_bvh(os.path.join(cmu_dir, "131_02.bvh")).clip.skeleton
    radius = humanoid.body_radius(cmu)
    # Half the CMU shoulder span (0.33 m at rest) plus the flesh: within 2 cm of an adult's 0.25 m.
    assert 0.21 < radius < 0.27
    assert radius == humanoid.body_radius(cmu, shoulders=("LeftShoulder", "RightShoulder"))
    with pytest.raises(ValueError, match="no joint 'LeftArm'"):
        humanoid.body_radius(cmu, shoulders=("LeftArm", "RightArm"))
    # The built-in body without its arms: legs, spine and head only.
    keep = [j for j, n in enumerate(s.names) if not any(w in n for w in ("Shoulder", "Arm", "Hand"))]
    index = {j: k for k, j in enumerate(keep)}
    legs_only = Skeleton(names=tuple(s.names[j] for j in keep),
                         parents=np.array([index.get(int(s.parents[j]), -1) for j in keep]),
                         offsets=s.offsets[keep], end_sites=s.end_sites[keep], forward=s.forward)
    with pytest.raises(ValueError, match="shoulders were not found"):
        humanoid.body_radius(legs_only)
