"""Forward kinematics against the plain per-joint definition, on random poses.

``fk`` and ``fk_joints`` reorder joints by depth and take a different route above
``_LARGE_T`` frames; every route must give the contract's world positions (≤ 1e-9 m) and
the very quaternions (sign included: ≤ 1e-12) of the per-joint product, on the built-in
skeleton and on a CMU one (whose joint order is not depth order)."""

import numpy as np
import pytest

from place_addon.core import humanoid, kinematics, quat
from place_addon.core.bvh import read_bvh
from place_addon.core.kinematics import fk, fk_joints

POS_TOL_M = 1e-9
ROT_TOL = 1e-12


def reference_fk(skel, root, rots):
    """The contract, one joint after another."""
    T, J = rots.shape[:2]
    pos, rot = np.empty((T, J, 3)), np.empty((T, J, 4))
    pos[:, 0], rot[:, 0] = root, rots[:, 0]
    for j in range(1, J):
        p = skel.parents[j]
        rot[:, j] = quat.mul(rot[:, p], rots[:, j])
        pos[:, j] = pos[:, p] + quat.rotate(rot[:, p], skel.offsets[j])
    return pos, rot


def random_pose(skel, frames, seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(frames, skel.n_joints, 4))
    return rng.normal(size=(frames, 3)), q / np.linalg.norm(q, axis=-1, keepdims=True)


@pytest.fixture(scope="module", params=["builtin", "cmu"])
def skeleton(request):
    if request.param == "builtin":
        return humanoid.humanoid_skeleton()
    return read_bvh(request.getfixturevalue("cmu_dir") + "/131_01.bvh")[:2].skeleton


@pytest.mark.parametrize("frames", [1, 5, 200, kinematics._LARGE_T])
def test_fk_matches_the_per_joint_definition(skeleton, frames):
    root, rots = random_pose(skeleton, frames, seed=frames)
    pos, rot = fk(skeleton, root, rots)
    ref_pos, ref_rot = reference_fk(skeleton, root, rots)
    assert pos.shape == (frames, skeleton.n_joints, 3) and rot.shape == (frames, skeleton.n_joints, 4)
    assert np.max(np.abs(pos - ref_pos)) <= POS_TOL_M
    assert np.max(np.abs(rot - ref_rot)) <= ROT_TOL


@pytest.mark.parametrize("frames", [1, 30, kinematics._LARGE_T])
def test_fk_joints_gives_the_chains_and_nothing_else(skeleton, frames):
    names = [n for n in ("RightHand", "rhand", "LeftFoot", "LeftAnkle", "RightFoot", "RightAnkle")
             if skeleton.has(n)]
    joints = [skeleton.index(n) for n in names]
    chains = sorted({j for e in joints for j in skeleton.chain(e)})
    root, rots = random_pose(skeleton, frames, seed=7)
    pos, rot = fk_joints(skeleton, root, rots, joints)
    ref_pos, ref_rot = reference_fk(skeleton, root, rots)
    assert np.max(np.abs(pos[:, chains] - ref_pos[:, chains])) <= POS_TOL_M
    assert np.max(np.abs(rot[:, chains] - ref_rot[:, chains])) <= ROT_TOL
    others = np.setdiff1d(np.arange(skeleton.n_joints), chains)
    assert len(others) and np.isnan(pos[:, others]).all() and np.isnan(rot[:, others]).all()


@pytest.mark.parametrize("frames", [1, 30, kinematics._LARGE_T + 7])
def test_componentwise_levels_are_the_per_joint_products_to_the_bit(skeleton, frames):
    """The arm tuck and the foot planting switched to ``fk_levels_componentwise`` on the
    promise of identical numbers: every world position and quaternion must be bit for bit
    the per-joint ``quat.mul``/``quat.rotate`` definition (no tolerance), on part of the
    tree (a chain of the deepest joint) and on all of it."""
    root, rots = random_pose(skeleton, frames, seed=11)
    ref_pos, ref_rot = reference_fk(skeleton, root, rots)
    deepest = max(range(skeleton.n_joints), key=lambda j: len(skeleton.chain(j)))
    for joints in (skeleton.chain(deepest), range(skeleton.n_joints)):
        levels = kinematics.depth_groups(skeleton, sorted(joints))
        J = skeleton.n_joints
        P, Q = np.zeros((3, J, frames)), np.zeros((4, J, frames))
        P[:, 0], Q[:, 0] = root.T, rots[:, 0].T
        kinematics.fk_levels_componentwise(skeleton, P, Q, np.ascontiguousarray(rots.transpose(2, 1, 0)),
                                           levels)
        done = np.array(sorted(joints))
        assert np.array_equal(P.transpose(2, 1, 0)[:, done], ref_pos[:, done])
        assert np.array_equal(Q.transpose(2, 1, 0)[:, done], ref_rot[:, done])


def test_fk_of_a_root_only_skeleton_and_of_no_frames():
    skel = humanoid.humanoid_skeleton()
    root, rots = random_pose(skel, 3, seed=1)
    pos, rot = fk_joints(skel, root, rots, [0])
    assert np.array_equal(pos[:, 0], root) and np.array_equal(rot[:, 0], rots[:, 0])
    pos, rot = fk(skel, np.zeros((0, 3)), np.zeros((0, skel.n_joints, 4)))
    assert pos.shape == (0, skel.n_joints, 3) and rot.shape == (0, skel.n_joints, 4)
