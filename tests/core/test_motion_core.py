"""Skeleton, Clip and forward kinematics: the data model every module builds on."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from place_addon.core import quat
from place_addon.core.bvh import read_bvh
from place_addon.core.clip import Clip, ClipError
from place_addon.core.kinematics import fk, local_from_world
from place_addon.core.skeleton import Skeleton, SkeletonError, mirror_name

RNG = np.random.default_rng(5)


def small_skeleton(rest_rotations=None):
    # Hips with a spine and two symmetric legs; -Y forward, left is +X.
    return Skeleton(
        names=("Hips", "Spine", "Head", "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg"),
        parents=[-1, 0, 1, 0, 3, 0, 5],
        offsets=[[0, 0, 1.0], [0, 0, 0.2], [0, 0, 0.5], [0.1, 0, -0.05], [0, 0, -0.45],
                 [-0.1, 0, -0.05], [0, 0, -0.45]],
        rest_rotations=rest_rotations)


def random_clip(skel, frames=40, fps=30.0):
    rots = quat.from_scipy(Rotation.random(frames * skel.n_joints, random_state=3)).reshape(
        frames, skel.n_joints, 4)
    root = RNG.normal(size=(frames, 3))
    return Clip(skel, fps, root, rots)


def reference_fk(skel, root, rots):
    """Per-joint loop with rotation matrices: an independent formulation."""
    T, J = rots.shape[:2]
    R = np.zeros((T, J, 3, 3))
    P = np.zeros((T, J, 3))
    local = Rotation.from_quat(np.roll(rots.reshape(-1, 4), -1, axis=1)).as_matrix().reshape(T, J, 3, 3)
    for j in range(J):
        p = skel.parents[j]
        if p < 0:
            R[:, j], P[:, j] = local[:, j], root
        else:
            R[:, j] = R[:, p] @ local[:, j]
            P[:, j] = P[:, p] + np.einsum("tij,j->ti", R[:, p], skel.offsets[j])
    return P, R


def test_skeleton_rejects_inconsistent_definitions():
    with pytest.raises(SkeletonError, match="topologically sorted"):
        Skeleton(names=("a", "b"), parents=[-1, 1], offsets=np.zeros((2, 3)))
    with pytest.raises(SkeletonError, match="duplicate"):
        Skeleton(names=("a", "a"), parents=[-1, 0], offsets=np.zeros((2, 3)))
    with pytest.raises(SkeletonError, match="shape"):
        Skeleton(names=("a", "b"), parents=[-1, 0], offsets=np.zeros((3, 3)))
    with pytest.raises(SkeletonError, match="NaN"):
        Skeleton(names=("a",), parents=[-1], offsets=[[np.nan, 0, 0]])


@pytest.mark.parametrize("name, expected", [
    ("LeftArm", "RightArm"), ("RightHandIndex1", "LeftHandIndex1"), ("LHipJoint", "RHipJoint"),
    ("RThumb", "LThumb"), ("upper_arm.L", "upper_arm.R"), ("thigh_r", "thigh_l"),
    ("mixamorig:LeftFoot", "mixamorig:RightFoot"), ("LowerBack", "LowerBack"), ("Spine", "Spine"),
])
def test_mirror_names(name, expected):
    assert mirror_name(name) == expected


def test_lookups_and_mirror_map():
    skel = small_skeleton()
    assert skel.index("LeftLeg") == 4
    assert list(skel.chain(4)) == [0, 3, 4]
    assert list(skel.mirror_map()) == [0, 1, 2, 5, 6, 3, 4]
    assert_allclose(skel.lateral_axis(), [1.0, 0.0, 0.0], atol=1e-12)   # left of a -Y facer is +X
    with pytest.raises(KeyError, match="Nope"):
        skel.index("Nope")


def test_fk_matches_independent_matrix_formulation():
    skel = small_skeleton()
    clip = random_clip(skel)
    pos, rot = clip.fk()
    P, R = reference_fk(skel, clip.root_translation, clip.rotations)
    assert_allclose(pos, P, atol=1e-12)
    assert_allclose(quat.to_matrix(rot), R, atol=1e-12)


def test_fk_on_real_capture_matches_reference(cmu_dir):
    clip = read_bvh(f"{cmu_dir}/131_01.bvh")[::10]
    pos, _ = clip.fk()
    P, _ = reference_fk(clip.skeleton, clip.root_translation, clip.rotations)
    assert_allclose(pos, P, atol=1e-10)


def test_local_from_world_inverts_fk():
    skel = small_skeleton()
    clip = random_clip(skel)
    _, world = clip.fk()
    local = local_from_world(skel, world)
    assert_allclose(np.abs(np.sum(local * clip.rotations, -1)), 1.0, atol=1e-12)


def test_clip_validation():
    skel = small_skeleton()
    with pytest.raises(ClipError, match="shape"):
        Clip(skel, 30, np.zeros((5, 3)), quat.identity((5, 3)))
    with pytest.raises(ClipError, match="fps"):
        Clip(skel, 0, np.zeros((5, 3)), quat.identity((5, 7)))
    with pytest.raises(ClipError, match="NaN"):
        Clip(skel, 30, np.full((5, 3), np.nan), quat.identity((5, 7)))


def test_slicing_and_concatenation():
    clip = random_clip(small_skeleton(), frames=30)
    a, b = clip[:12], clip[12:]
    joined = Clip.concatenate([a, b])
    assert_allclose(joined.rotations, clip.rotations)
    assert_allclose(joined.root_translation, clip.root_translation)
    assert clip[5].n_frames == 1 and clip[-1].n_frames == 1
    with pytest.raises(ClipError, match="fps"):
        Clip.concatenate([a, b.replace(fps=60)])


def test_resample_keeps_exact_frames_and_interpolates_between():
    skel = small_skeleton()
    clip = random_clip(skel, frames=61, fps=60.0)
    half = clip.resample(30.0)
    assert half.n_frames == 31 and half.fps == 30.0
    assert_allclose(half.rotations, clip.rotations[::2], atol=1e-9)
    assert_allclose(half.root_translation, clip.root_translation[::2], atol=1e-12)
    # Between frames: slerp halfway, equal angles to both neighbours.
    double = clip.resample(120.0)
    mid = double.rotations[1]
    assert_allclose(quat.angle(clip.rotations[0], mid), quat.angle(mid, clip.rotations[1]), atol=1e-9)
    assert_allclose(double.duration, clip.duration, atol=1e-12)


@pytest.mark.parametrize("with_rest", [False, True])
def test_mirror_reflects_world_positions_and_is_an_involution(with_rest):
    rest = None
    if with_rest:
        # Oriented joints, mirror-symmetric: a rig exported with bone rolls.
        r = quat.from_scipy(Rotation.random(7, random_state=11))
        mirror = [0, 1, 2, 5, 6, 3, 4]
        r[[5, 6]] = r[[3, 4]] * np.array([1, 1, -1, -1])   # reflection across x = 0
        r[[0, 1, 2]] = quat.from_axis_angle([1, 0, 0], RNG.uniform(-1, 1, 3))
        rest = r
    skel = small_skeleton(rest)
    clip = random_clip(skel)
    mirrored = clip.mirrored()
    pos, _ = clip.fk()
    mpos, _ = mirrored.fk()
    reflected = pos[:, skel.mirror_map()] * np.array([-1.0, 1.0, 1.0])
    assert_allclose(mpos, reflected, atol=1e-9)
    twice = mirrored.mirrored()
    assert_allclose(np.abs(np.sum(twice.rotations * clip.rotations, -1)), 1.0, atol=1e-9)


def test_floor_trajectory_heading_convention():
    skel = small_skeleton()
    yaw = np.linspace(0, 3 * np.pi, 50)   # more than a full turn: heading must unwrap
    rots = quat.identity((50, 7))
    rots[:, 0] = quat.from_yaw(yaw)
    clip = Clip(skel, 30, np.zeros((50, 3)), rots)
    xy, heading = clip.floor_trajectory()
    # Rest faces -Y, i.e. heading -90°; turning CCW adds.
    assert_allclose(heading, yaw - np.pi / 2, atol=1e-9)


def test_transformed_moves_rigidly():
    clip = random_clip(small_skeleton())
    moved = clip.transformed(0.7, [2.0, -1.0])
    pos, _ = clip.fk()
    mpos, _ = moved.fk()
    expected = quat.rotate(quat.from_yaw(0.7), pos) + np.array([2.0, -1.0, 0.0])
    assert_allclose(mpos, expected, atol=1e-12)
