"""Unit properties of the procedural motion generator (motiongen)."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core import analysis, humanoid, quat
from place_addon.core.motiongen import annotate, body, feet, gesture, plans
from place_addon.core.motiongen.steps import MAX_TURN_PER_STEP, Footstep, Gait, GaitPlan


SK = humanoid.humanoid_skeleton()


def test_quintic_hermite_meets_its_end_conditions():
    rng = np.random.default_rng(1)
    p0, v0, a0, p1, v1, a1 = rng.normal(size=(6, 2))
    d = 0.4
    tau = np.linspace(0, 1, 41)
    x = feet.quintic_hermite(p0, v0, a0, p1, v1, a1, d, tau)
    for i in range(2):
        # The curve is a quintic in time: a degree-5 fit is exact, its derivatives too.
        poly = np.polynomial.Polynomial.fit(d * tau, x[:, i], 5)
        vel, acc = poly.deriv(1), poly.deriv(2)
        assert_allclose([poly(0), poly(d)], [p0[i], p1[i]], atol=1e-9)
        assert_allclose([vel(0), vel(d)], [v0[i], v1[i]], atol=1e-7)
        assert_allclose([acc(0), acc(d)], [a0[i], a1[i]], atol=1e-5)


def test_two_bone_ik_reaches_and_bends_towards_pole():
    rng = np.random.default_rng(2)
    n = 200
    root = rng.normal(size=(n, 3))
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    target = root + dirs * rng.uniform(0.1, 0.8, size=(n, 1))
    pole = rng.normal(size=(n, 3))
    l1, l2 = 0.42, 0.41
    up, low, mid = body.two_bone_ik(root, target, pole, l1, l2, np.array([0.0, 0.0, -1.0]),
                                    np.array([0.0, -1.0, 0.0]))
    knee = root + quat.rotate(up, np.array([0.0, 0.0, -l1]))
    end = knee + quat.rotate(low, np.array([0.0, 0.0, -l2]))
    assert_allclose(knee, mid, atol=1e-9)
    assert_allclose(end, target, atol=1e-9)
    # The knee sits on the pole's side of the root→target line, and it is a hinge.
    u = (target - root) / np.linalg.norm(target - root, axis=-1, keepdims=True)
    side = np.sum((knee - root) * (pole - np.sum(pole * u, -1, keepdims=True) * u), -1)
    assert np.all(side > 0)
    hinge = quat.log(quat.mul(quat.inv(up), low))
    assert_allclose(hinge[:, 1:], 0.0, atol=1e-9)        # knee rotates about local X only


def test_lipm_com_satisfies_the_pendulum_equation():
    fps, h = 30.0, 1.0
    t = np.arange(200) / fps
    zmp = np.stack([np.where(t > 3.0, 0.1, 0.0), 0.05 * np.sin(2 * np.pi * t / 1.1)], -1)
    com = body.lipm_com(zmp, fps, h)
    w2 = 9.81 / h
    acc = (com[2:] - 2 * com[1:-1] + com[:-2]) * fps * fps
    resid = com[1:-1] - acc / w2 - zmp[1:-1]
    # Discrete convolution vs. the continuous equation: a few mm at the ZMP jump, tiny elsewhere.
    assert np.abs(resid[:, 1]).max() < 2e-3
    assert np.abs(resid[:, 0]).max() < 0.02
    assert_allclose(body.lipm_com(np.full((50, 2), 0.3), fps, h), 0.3, atol=1e-12)
    # Lateral sway is a fraction of the ZMP's (the pendulum filters the alternation).
    assert 0.2 < np.ptp(com[60:, 1]) / np.ptp(zmp[60:, 1]) < 0.6


def test_plans_keep_feet_less_than_max_turn_apart():
    g = Gait(15)
    for deg in range(0, 181, 20):
        for builder in (plans.departure_plan, plans.arrival_plan):
            plan, cut, _ = builder(math.radians(deg), g, 0.64)
            yaw = [plan.start[0][2], plan.start[1][2]]
            for s in plan.steps:
                yaw[s.foot] = s.yaw
                diff = abs(math.remainder(yaw[0] - yaw[1], 2 * math.pi))
                assert diff <= MAX_TURN_PER_STEP + 1e-9
            assert 0 <= cut[0] < cut[1] < plan.n_frames


def test_plan_validation_rejects_flight_and_disorder():
    start = plans.start_pose()
    with pytest.raises(ValueError):
        GaitPlan(30.0, 40, start, (Footstep(0, 0, 0, 0, 10, 20), Footstep(1, 0, 0, 0, 15, 25))).validate()
    with pytest.raises(ValueError):
        GaitPlan(30.0, 40, start, (Footstep(0, 0, 0, 0, 20, 10),)).validate()


def test_synthesis_is_deterministic_and_plants_feet_exactly():
    g = Gait(15)
    plan, cut, _ = plans.departure_plan(math.radians(120), g, 0.64)
    a, info = body.synthesize(SK, plan)
    b, _ = body.synthesize(SK, plan)
    assert np.array_equal(a.rotations, b.rotations) and np.array_equal(a.root_translation, b.root_translation)
    pos, _ = a.fk()
    for f, name in enumerate(("LeftFoot", "RightFoot")):
        ankle = pos[:, SK.index(name)]
        target = info.foot_world["ankle"][f]
        assert np.abs(ankle - target).max() < 1e-6          # IK reaches every frame
        for s0, s1 in analysis.contact_runs(info.stance[:, f]):
            flat = slice(s0, max(s0 + 1, s1 - 8))            # before any push-off
            drift = np.linalg.norm(ankle[flat, :2] - ankle[s0, :2], axis=-1)
            assert drift.max() < 1e-9


def test_gait_phase_and_mirror_meta():
    ph = annotate.gait_phase([(10, 0), (25, 1), (40, 0)], 60)
    assert_allclose(ph[[10, 25, 40]], [0.0, 0.5, 0.0], atol=1e-12)
    assert np.all((ph >= 0) & (ph < 1))
    assert_allclose(ph[17] - ph[10], 7 / 30, atol=1e-12)
    m = annotate.mirror_meta({"direction_deg": 30.0, "lead_foot": "left", "hand": "right",
                              "arm_swing_end": {"left": 1, "right": -1}, "target": [0.5, -1.0, 1.0],
                              "speed": 1.2})
    assert m == {"direction_deg": -30.0, "lead_foot": "right", "hand": "left",
                 "arm_swing_end": {"right": 1, "left": -1}, "target": [-0.5, -1.0, 1.0], "speed": 1.2}


def test_pointing_stroke_addresses_its_target():
    for az, h in ((-90, 0.0), (45, 1.0), (90, 2.1)):
        a = plans.REST_HEADING + math.radians(az)
        target = np.array([1.6 * math.cos(a), 1.6 * math.sin(a), h])
        clip, _, meta = gesture.pointing_clip(SK, target, "right")
        pos, _ = clip.fk()
        k = meta["stroke_frame"]
        wrist, tip = pos[k, SK.index("RightHand")], pos[k, SK.index("RightHandIndexTip")]
        ray, want = tip - wrist, target - wrist
        err = math.degrees(math.acos(np.dot(ray, want) / np.linalg.norm(ray) / np.linalg.norm(want)))
        assert err < 0.5
        assert meta["gesture_start_frame"] < k < meta["stroke_end_frame"] < meta["gesture_end_frame"]
        assert abs(meta["azimuth_deg"] - az) < 1e-6
        # Feet stay where they were.
        feet_pos = pos[:, SK.indices(["LeftFoot", "RightFoot"])]
        assert np.abs(feet_pos - feet_pos[:1]).max() < 1e-6
