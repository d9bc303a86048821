"""Locomotion–action coordination (paper §7): timeline, upper-body takeover, arm swing, feet."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from place_addon.core import quat
from place_addon.core.action import BlendedAction
from place_addon.core.coordination import BLEND_RANGE_S, TRANSITION_S, _hand_velocity, coordinate
from place_addon.core.library import load_library
from place_addon.core.pipeline import BUILTIN_LIBRARY
from place_addon.core.placement import Stance

LEGS = (("LeftUpLeg", "LeftLeg", "LeftFoot"), ("RightUpLeg", "RightLeg", "RightFoot"))


@pytest.fixture(scope="module")
def lib():
    return load_library(BUILTIN_LIBRARY)


@pytest.fixture(scope="module")
def act(lib):
    return BlendedAction.from_library(lib, hand="right")


def _walk(lib, name, frames):
    clip = lib.get(name).clip[:frames]
    return SimpleNamespace(clip=clip)


def _action_at_end(act, loco, target_offset=(0.0, -1.0, 0.85)):
    xy, h = loco.clip.floor_trajectory()
    stance = Stance(xy[-1].copy(), float(h[-1]))
    fwd = np.array([math.cos(h[-1]), math.sin(h[-1])])
    left = np.array([-fwd[1], fwd[0]])
    tgt = np.r_[xy[-1] + fwd * -target_offset[1] + left * target_offset[0], target_offset[2]]
    return act.synthesize(stance, tgt), tgt


def test_timeline_and_upper_body_takeover(lib, act):
    loco = SimpleNamespace(clip=lib.get("arrival_040").clip)
    ar, _ = _action_at_end(act, loco)
    co = coordinate(loco, ar, LEGS)
    fps = co.fps
    assert co.locomotion_end == pytest.approx(loco.clip.duration, abs=1e-9)
    assert co.action_start == pytest.approx(co.locomotion_end - TRANSITION_S, abs=1e-9)
    assert co.stroke == pytest.approx(co.action_start + ar.stroke_time, abs=1e-9)
    assert co.action_end >= co.stroke > co.locomotion_end - TRANSITION_S
    assert co.clip.duration >= co.action_end - 1e-9
    assert BLEND_RANGE_S[0] <= co.blend_window_s <= BLEND_RANGE_S[1]
    t = np.arange(co.clip.n_frames) / fps
    w = co.upper_weight
    assert np.all(w[t < co.action_start - 1e-9] == 0.0)
    assert np.all(w[t >= co.locomotion_end - 1e-9] == pytest.approx(1.0))
    inside = (t >= co.action_start) & (t <= co.locomotion_end)
    assert np.all(np.diff(w[inside]) >= -1e-12) and 0.0 < w[inside][len(w[inside]) // 2] < 1.0
    e = co.locomotion_end_frame
    lower = ~co.upper_body
    # Before the stop the lower body (root and legs) is the locomotion, untouched.
    np.testing.assert_allclose(co.clip.root_translation[:e + 1], loco.clip.root_translation[:e + 1], atol=1e-12)
    d = quat.angle(co.clip.rotations[:e + 1][:, lower], loco.clip.rotations[:e + 1][:, lower])
    assert np.max(d) < 1e-6
    # Before the action starts the upper body is the locomotion too.
    a = int(math.ceil(co.action_start * fps - 1e-9))
    d = quat.angle(co.clip.rotations[:a][:, co.upper_body], loco.clip.rotations[:a][:, co.upper_body])
    assert np.max(d) < 1e-6
    # After the stop the action is in full control of the upper body.
    As = ar.clip.sample(t[e + 2:] - co.action_start)
    d = quat.angle(co.clip.rotations[e + 2:][:, co.upper_body], As.rotations[:, co.upper_body])
    assert np.max(d) < 1e-6


def test_feet_fixed_after_the_stop_while_the_hips_move(lib, act):
    loco = SimpleNamespace(clip=lib.get("arrival_000").clip)
    ar, _ = _action_at_end(act, loco, (0.2, -0.9, 0.3))
    # An action that bends down 12 cm (as for a target near the floor) and sways 4 cm.
    c = ar.clip
    # (the bend starts after the locomotion has stopped: 0.58 s into the action)
    u = np.clip((np.arange(c.n_frames) / c.fps - 0.7) / (c.duration - 0.7), 0.0, 1.0)
    s = np.sin(np.pi * u)
    root = c.root_translation + np.c_[0.04 * s, np.zeros_like(s), -0.12 * s]
    bent = SimpleNamespace(**{k: getattr(ar, k) for k in ("hand", "stroke_frame", "stroke_time",
                                                          "upper_body")}, clip=c.replace(root_translation=root))
    co = coordinate(loco, bent, LEGS)
    e = co.locomotion_end_frame
    pos, _ = co.clip.fk()
    sk = co.clip.skeleton
    ank = sk.indices(["LeftFoot", "RightFoot"])
    drift = np.linalg.norm(pos[e:, ank] - co.foot_targets[None], axis=-1)
    assert drift.max() < 2e-3, drift.max()
    hips = co.clip.root_translation[e:]
    assert hips[:, 2].min() < hips[0, 2] - 0.08        # the hips went down with the action
    knee = sk.index("LeftLeg")
    lowest = e + int(np.argmin(hips[:, 2]))
    assert quat.angle(co.clip.rotations[lowest, knee], co.clip.rotations[e, knee]) > math.radians(10)


def _v_at_end(lib, name, frames):
    clip = lib.get(name).clip[:frames]
    sk = clip.skeleton
    return _hand_velocity(sk, clip.root_translation, clip.rotations, sk.index("RightHand"), clip.fps)


def test_contradirectional_swing_is_repaired_with_the_more_consistent_fix(lib, act):
    # departure_000 is swinging the right hand backward around frame 64, the pointing
    # action swings it forward: contra-directional.
    v = _v_at_end(lib, "departure_000", 66)
    assert v[-1] < -0.3
    loco = _walk(lib, "departure_000", 66)
    ar, _ = _action_at_end(act, loco)
    co = coordinate(loco, ar, LEGS)
    s = co.swing
    assert s.action_sign == 1 and s.locomotion_sign == -1
    assert s.case in ("shortened", "previous_cycle")
    fixes = {k: v for k, v in s.costs.items() if k != "direct"}
    assert s.costs[s.case] == min(fixes.values())
    assert s.costs[s.case] < s.costs["direct"]
    assert BLEND_RANGE_S[0] <= co.adjusted_window_s <= BLEND_RANGE_S[1]
    if s.case == "shortened":
        assert co.skip_s > 0 and co.stroke == pytest.approx(co.action_start + ar.stroke_time - co.skip_s)


@pytest.mark.parametrize("frames", [40, 55, 66, 74, 82, 95])
def test_locomotion_swing_sign_is_that_of_the_whole_walk(lib, act, frames):
    # S_l is the sign of the walk's last swing run reaching into the transition window,
    # measured here on the whole walk's hand velocity (coordinate looks at the window only
    # unless a run reaches into it).  The cuts of departure_000 stop in either swing
    # direction and between swings.
    clip = lib.get("departure_000").clip[:frames]
    v = _v_at_end(lib, "departure_000", frames)
    e = clip.n_frames - 1
    a = int(math.ceil((e / clip.fps - min(TRANSITION_S, e / clip.fps)) * clip.fps - 1e-9))
    moving = np.flatnonzero(np.abs(v[a:]) >= 0.1)        # ARM_SWING_SPEED, as CoordinationOptions
    # the last frame of the window at swing speed lies in the last run that reaches into it
    expected = int(np.sign(v[a + moving[-1]])) if moving.size else 0
    loco = _walk(lib, "departure_000", frames)
    ar, _ = _action_at_end(act, loco)
    co = coordinate(loco, ar, LEGS)
    assert co.swing.action_sign == 1
    assert co.swing.locomotion_sign == expected


def test_codirectional_swing_blends_directly(lib, act):
    v = _v_at_end(lib, "departure_000", 82)
    assert v[-1] > 0.3
    loco = _walk(lib, "departure_000", 82)
    ar, _ = _action_at_end(act, loco)
    co = coordinate(loco, ar, LEGS)
    assert co.swing.case == "codirectional" and co.skip_s == 0.0


def test_action_synthesised_at_action_stance_is_not_moved_by_the_alignment(lib, act):
    # Coordination aligns the action's root at the locomotion's end onto the locomotion's
    # final root; synthesised at action_stance the alignment is (almost) the identity, so
    # the stroke addresses the target exactly where the inverse blending put it.
    from place_addon.core.coordination import action_stance
    loco = _walk(lib, "departure_000", 82)
    ar0, tgt = _action_at_end(act, loco)
    xy, h = loco.clip.floor_trajectory()
    goal = (float(xy[-1, 0]), float(xy[-1, 1]), float(h[-1]))
    drifted = coordinate(loco, ar0, LEGS).alignment
    assert math.hypot(drifted[0], drifted[1]) > 1e-3          # the examples do drift (mm)
    sol = act.solve(Stance(xy[-1].copy(), float(h[-1])), tgt)
    sx, sy, sh = action_stance(goal, act.clusters[sol.hand], sol.weights,
                               min(TRANSITION_S, loco.clip.duration))
    ar = act.synthesize(Stance(np.array([sx, sy]), sh), tgt)
    dx, dy, _, dyaw = coordinate(loco, ar, LEGS).alignment
    assert math.hypot(dx, dy) < 0.1 * math.hypot(drifted[0], drifted[1]) + 1e-4   # ≤ 0.1 mm left
    assert abs(dyaw) < 1e-4


def test_partial_fk_matches_full_fk_on_its_joints(lib):
    from place_addon.core.kinematics import fk, fk_joints
    clip = lib.get("departure_000").clip
    sk = clip.skeleton
    joints = [sk.index("RightHand"), sk.index("LeftFoot"), sk.index("Head")]
    pos, rot = fk(sk, clip.root_translation, clip.rotations)
    ppos, prot = fk_joints(sk, clip.root_translation, clip.rotations, joints)
    done = ~np.isnan(ppos[0, :, 0])
    assert done[joints].all() and done[0] and not done.all()
    np.testing.assert_allclose(ppos[:, done], pos[:, done], atol=1e-12)
    np.testing.assert_allclose(prot[:, done], rot[:, done], atol=1e-12)


@pytest.mark.parametrize("frames, case", [(66, "repaired"), (82, "codirectional")])
def test_shared_fk_is_the_fk_of_the_coordinated_clip(lib, act, frames, case):
    # Gaze and metrics read ``world`` instead of running FK again: it must be the clip's FK.
    # 66 frames: a contra-directional swing, a repaired arm; 82: none, the frames before the
    # action take the locomotion's own FK.
    loco = _walk(lib, "departure_000", frames)
    ar, _ = _action_at_end(act, loco)
    co = coordinate(loco, ar, LEGS)
    assert (co.swing.case in ("shortened", "previous_cycle")) == (case == "repaired")
    pos, rot = co.clip.fk()
    np.testing.assert_allclose(co.world[0], pos, atol=1e-12)
    assert np.max(quat.angle(co.world[1], rot)) < 1e-6
    e = co.locomotion_end_frame
    ank = co.clip.skeleton.indices(["LeftFoot", "RightFoot"])
    drift = np.linalg.norm(pos[e + 1:, ank] - co.foot_targets[None], axis=-1).max()
    assert co.foot_ik_error_m == pytest.approx(drift, abs=1e-12)
