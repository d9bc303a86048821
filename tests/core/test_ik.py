"""Two-bone IK: reaches targets, keeps bone lengths, knee direction and the foot's orientation."""

import os

import numpy as np
from numpy.testing import assert_allclose

from place_addon.core import quat
from place_addon.core.bvh import read_bvh
from place_addon.core.ik import solve_chains_fk, solve_two_bone, solve_two_bone_fk


def test_leg_ik_on_real_capture(cmu_dir):
    clip = read_bvh(os.path.join(cmu_dir, "131_01.bvh"))[200:500:3]
    skel = clip.skeleton
    chain = ("LeftHip", "LeftKnee", "LeftAnkle")
    hip, knee, ankle = skel.indices(chain)
    pos, rot = clip.fk()
    rng = np.random.default_rng(3)
    # Targets a few centimetres away from the captured ankle: what deformation needs.
    targets = pos[:, ankle] + rng.normal(scale=0.03, size=(clip.n_frames, 3))
    solved = solve_two_bone(clip, chain, targets)
    spos, srot = solved.fk()
    leg = np.linalg.norm(skel.offsets[knee]) + np.linalg.norm(skel.offsets[ankle])
    reachable = np.linalg.norm(targets - pos[:, hip], axis=-1) < 0.998 * leg
    assert reachable.mean() > 0.8
    assert_allclose(spos[reachable, ankle], targets[reachable], atol=1e-6)
    # The hip does not move, nor does anything outside the chain's subtree.
    others = [j for j in range(skel.n_joints) if j not in skel.indices(
        ["LeftKnee", "LeftAnkle", "LeftToe", "LeftToe_End"])]
    assert_allclose(spos[:, others], pos[:, others], atol=1e-9)
    # The foot keeps its world orientation.
    assert_allclose(np.abs(np.sum(srot[:, ankle] * rot[:, ankle], -1)), 1.0, atol=1e-9)
    # Knee direction preserved: the knee stays on the same side of the hip-ankle line.
    def knee_offset(p):
        u = p[:, ankle] - p[:, hip]
        k = p[:, knee] - p[:, hip]
        return k - u * (np.sum(k * u, -1) / np.sum(u * u, -1))[:, None]
    before, after = knee_offset(pos), knee_offset(spos)
    bent = np.linalg.norm(before, axis=-1) > 0.03      # a straight knee has no direction to keep
    cos = np.sum(before * after, -1) / (np.linalg.norm(before, axis=-1) * np.linalg.norm(after, axis=-1))
    assert bent.sum() > 20 and np.all(cos[bent] > 0.9), cos[bent].min()


def test_unreachable_targets_are_approached_and_weights_blend(cmu_dir):
    clip = read_bvh(os.path.join(cmu_dir, "131_02.bvh"))[::40]
    chain = ("RightHip", "RightKnee", "RightAnkle")
    hip, knee, ankle = clip.skeleton.indices(chain)
    pos, _ = clip.fk()
    far = pos[:, hip] + np.array([0.0, 0.0, -5.0])
    solved = solve_two_bone(clip, chain, far)
    spos, _ = solved.fk()
    leg = np.linalg.norm(clip.skeleton.offsets[knee]) + np.linalg.norm(clip.skeleton.offsets[ankle])
    reach = np.linalg.norm(spos[:, ankle] - spos[:, hip], axis=-1)
    assert np.all(reach <= leg + 1e-9) and np.all(reach > 0.99 * leg)
    assert np.all(np.isfinite(solved.rotations))
    # Weight 0 leaves the pose alone; weight 0.5 goes half way in target space.
    near = pos[:, ankle] + np.array([0.04, 0.0, 0.0])
    w = np.zeros(clip.n_frames)
    w[1::2] = 0.5
    half = solve_two_bone(clip, chain, near, weights=w)
    hpos, _ = half.fk()
    assert_allclose(hpos[::2, ankle], pos[::2, ankle], atol=1e-6)
    assert_allclose(hpos[1::2, ankle], pos[1::2, ankle] + [0.02, 0, 0], atol=1e-6)


def test_straight_leg_bends_forward():
    from place_addon.core.clip import Clip
    from place_addon.core.skeleton import Skeleton
    skel = Skeleton(names=("Hips", "UpLeg", "Leg", "Foot"), parents=[-1, 0, 1, 2],
                    offsets=[[0, 0, 0.9], [0.1, 0, -0.05], [0, 0, -0.42], [0, 0, -0.41]])
    clip = Clip(skel, 30, np.array([[0, 0, 0.9]]), quat.identity((1, 4)))
    # Pull the ankle up 10 cm: the straight leg has no pole, the knee must go forward (-Y).
    target = clip.fk()[0][:, 3] + [0, 0, 0.1]
    pos, _ = solve_two_bone(clip, (1, 2, 3), target).fk()
    assert_allclose(pos[:, 3], target, atol=1e-6)
    assert pos[0, 2, 1] < -0.05


def test_chains_solved_together_match_solving_them_in_turn(cmu_dir):
    """Both legs in one vectorised pass (foot planting) give exactly the rotations of one
    solve after the other, for disjoint legs and for chains sharing a joint (a rig whose
    legs start at the hips: the later chain's rotation of the shared joint is kept)."""
    clip = read_bvh(os.path.join(cmu_dir, "131_01.bvh"))[200:400:2]
    skel = clip.skeleton
    pos, rot = clip.fk()
    rng = np.random.default_rng(5)
    for chains in ((("LeftHip", "LeftKnee", "LeftAnkle"), ("RightHip", "RightKnee", "RightAnkle")),
                   (("Hips", "LeftHip", "LeftKnee"), ("Hips", "RightHip", "RightKnee"))):
        ends = skel.indices([c[2] for c in chains])
        targets = pos[:, ends] + rng.normal(scale=0.03, size=(clip.n_frames, 2, 3))
        weights = rng.uniform(0.0, 1.0, size=(clip.n_frames, 2))
        end_rot = quat.normalize(rot[:, ends] + rng.normal(scale=0.05, size=(clip.n_frames, 2, 4)))
        together = solve_chains_fk(skel, clip.rotations, pos, rot, chains, targets, weights, end_rot)
        in_turn = clip.rotations
        for k, chain in enumerate(chains):
            in_turn = solve_two_bone_fk(skel, in_turn, pos, rot, chain, targets[:, k], weights[:, k],
                                        end_rot[:, k])
        assert np.array_equal(together, in_turn), chains
