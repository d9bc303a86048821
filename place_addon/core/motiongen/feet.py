"""Foot trajectories from a footstep plan (stage 2 of the generator).

Contract
--------
``foot_trajectories(skeleton, plan)`` returns, per foot, the ankle world
position ``(T, 3)``, the foot's world rotation ``(T, 4)``, the toe bend
``(T,)`` (rad, local rotation of the toe joint about the foot's lateral axis)
and a stance mask ``(T,)``.  A foot's cycle is:

* **flat stance** — ankle fixed at the planted pose;
* **push-off** (forward steps only) — the heel rises by rotating the foot
  about the ball of the foot, which stays fixed, while the toe segment stays
  flat on the floor (the toe joint bends back).  Push-off starts briskly
  (``PUSH_OFF_RATE`` rad/s within one frame, like the calf's push): a heel that
  creeps up would drag the ankle forward while it still counts as "in
  contact" under the shared contact thresholds of ``analysis``;
* **swing** — quintic Hermite curves for the ankle (horizontal and vertical)
  matching the push-off velocity at lift and landing with zero velocity and a
  firm deceleration (the heel strike), a clearance bump, a sideways bulge
  around the stance foot when a turning step would cross it, the foot's pitch
  easing to a slight toes-up attitude before landing flat, the heading turning
  during the middle of the swing.

Why it looks human: ankle clearance, push-off and heel strike follow the
shape of measured gait (foot speed peaks mid-swing near 2.5× walking speed,
toe-off pitch 40–50°), and nothing moves a planted foot, so skate is zero by
construction — measured, not assumed, by the tests.
"""

from __future__ import annotations

import numpy as np

from .. import quat
from .steps import GaitPlan, heading_vectors

__all__ = ["PUSH_OFF_RATE", "FootGeometry", "foot_geometry", "foot_rotation", "foot_trajectories",
           "quintic_hermite"]

#: Pitch rate of the foot at the start of push-off (rad/s).
PUSH_OFF_RATE = 5.0
#: Foot pitch at toe-off for a full-length step (rad).
TOE_OFF_PITCH = np.radians(45.0)
#: Deceleration of the ankle just before it lands (m/s²): a heel strike, not a tiptoe.
LANDING_DECELERATION = 14.0
#: Acceleration with which a flat foot leaves the floor (m/s²).
FLAT_LIFT_ACCELERATION = 16.0
#: Share of the swing after which the foot only comes down (no more travel or turning).
HORIZONTAL_END = 0.85


class FootGeometry:
    """Rest geometry of one foot, in the foot's own frame (identity rest rotation)."""

    def __init__(self, ankle_height, ball, heel, toe_tip):
        self.ankle_height = float(ankle_height)
        self.ball = np.asarray(ball, float)      # ball of the foot (toe joint) from the ankle
        self.heel = np.asarray(heel, float)      # heel contact point from the ankle
        self.toe_tip = np.asarray(toe_tip, float)


def foot_geometry(skeleton, side: str) -> FootGeometry:
    """Ankle height, ball, heel and toe-tip offsets of ``side`` ("Left"/"Right") at rest."""
    pos, _ = skeleton.rest_world()
    ankle = pos[skeleton.index(side + "Foot")]
    ball = pos[skeleton.index(side + "ToeBase")]
    tip_name = side + "Toe_End"
    tip = pos[skeleton.index(tip_name)] if skeleton.has(tip_name) else ball + (ball - ankle) * [1, 1, 0]
    # The heel is not a joint: 6 cm behind the ankle, on the floor.
    back = -np.asarray(skeleton.forward, float)
    heel = np.array([0.0, 0.0, -ankle[2]]) + 0.06 * back
    return FootGeometry(ankle[2], ball - ankle, heel, tip - ankle)


def foot_rotation(yaw, pitch) -> np.ndarray:
    """World rotation of a foot with heading ``yaw`` and heel-up ``pitch`` (rad, negative = toes up)."""
    yaw = np.asarray(yaw, float)
    _, left = heading_vectors(yaw)
    axis = np.concatenate([left, np.zeros(left.shape[:-1] + (1,))], -1)
    # The rest foot points along −Y (heading −π/2).
    return quat.mul(quat.from_axis_angle(axis, pitch), quat.from_yaw(yaw + 0.5 * np.pi))


def quintic_hermite(p0, v0, a0, p1, v1, a1, duration, tau):
    """Quintic with the given position, velocity and acceleration at both ends.

    ``tau`` in [0, 1] is normalised time; velocities and accelerations are per
    second and scaled by ``duration``.  Broadcasts ``p*`` shapes ``(..., D)``
    against ``tau`` ``(N,)`` to ``(N, ..., D)``.
    """
    t = np.asarray(tau, float).reshape((-1,) + (1,) * np.ndim(p0))
    d = float(duration)
    v0, v1 = np.asarray(v0) * d, np.asarray(v1) * d
    a0, a1 = np.asarray(a0) * d * d, np.asarray(a1) * d * d
    t2, t3, t4, t5 = t * t, t ** 3, t ** 4, t ** 5
    h0 = 1 - 10 * t3 + 15 * t4 - 6 * t5
    h1 = t - 6 * t3 + 8 * t4 - 3 * t5
    h2 = 0.5 * (t2 - 3 * t3 + 3 * t4 - t5)
    h3 = 0.5 * (t3 - 2 * t4 + t5)
    h4 = -4 * t3 + 7 * t4 - 3 * t5
    h5 = 10 * t3 - 15 * t4 + 6 * t5
    return h0 * p0 + h1 * v0 + h2 * a0 + h3 * a1 + h4 * v1 + h5 * p1


def _ankle_about_ball(geo: FootGeometry, ball_world, yaw, pitch):
    """Ankle world position when the foot pitches by ``pitch`` about a fixed ball."""
    q = foot_rotation(yaw, pitch)
    off = quat.rotate(q, np.broadcast_to(-geo.ball, np.shape(q)[:-1] + (3,)))
    return ball_world + off


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10 - 15 * x + 6 * x * x)


def foot_trajectories(skeleton, plan: GaitPlan):
    """Per-foot ankle positions, foot rotations, toe bends and stance masks (see module doc)."""
    plan.validate()
    T, fps = plan.n_frames, plan.fps
    out = {"ankle": np.zeros((2, T, 3)), "rot": np.zeros((2, T, 4)), "toe": np.zeros((2, T)),
           "stance": np.ones((2, T), bool), "yaw": np.zeros((2, T)), "pitch": np.zeros((2, T))}
    for foot, side in ((0, "Left"), (1, "Right")):
        geo = foot_geometry(skeleton, side)
        x, y, yaw = plan.start[foot]
        pose = (np.array([x, y], float), float(yaw))
        ankle, yaws, pitch, toe = out["ankle"][foot], out["yaw"][foot], out["pitch"][foot], out["toe"][foot]
        t0 = 0
        push_offs = []
        for s in plan.steps:
            if s.foot != foot:
                continue
            # Flat stance until lift-off; push-off overwrites its end below.
            ankle[t0:s.lift + 1, :2] = pose[0]
            ankle[t0:s.lift + 1, 2] = geo.ankle_height
            yaws[t0:s.lift + 1] = pose[1]
            prof = _push_off_profile(_toe_off_pitch(pose, s), s.lift - t0 - 1, fps)
            push_offs.append((pose, s, prof))
            other_xy = _other_foot_at(plan, s)
            _swing(geo, pose, (s.xy, s.yaw), s, prof, other_xy, fps, ankle, yaws, pitch, toe,
                   out["stance"][foot])
            pose = (s.xy, float(s.yaw))
            t0 = s.land
        ankle[t0:, :2] = pose[0]
        ankle[t0:, 2] = geo.ankle_height
        yaws[t0:] = pose[1]
        for pose_s, s, prof in push_offs:
            _push_off(geo, pose_s, s, prof, fps, ankle, pitch, toe)
        out["rot"][foot] = foot_rotation(yaws, pitch)
    return out


def _toe_off_pitch(pose, step) -> float:
    """Heel-rise angle at toe-off: full for long forward steps, none for side, back or tiny steps."""
    fwd, _ = heading_vectors(pose[1])
    advance = float(np.dot(step.xy - pose[0], fwd))
    scale = np.clip((advance - 0.25) / 0.45, 0.0, 1.0)
    p = float(TOE_OFF_PITCH * scale)
    return p if p >= np.radians(15.0) else 0.0


def _push_off_profile(p_to: float, max_frames: int, fps: float):
    """``(p_to, frames, w0, alpha)`` of ``p(t) = w0 t + alpha t²/2`` reaching ``p_to`` at lift.

    Brisk start (``PUSH_OFF_RATE``), still accelerating at toe-off; no push-off
    (``p_to = 0``) when the stance is too short to hold one.
    """
    n = int(round(p_to / (1.15 * PUSH_OFF_RATE) * fps))
    n = min(max(2, n), max_frames)
    if p_to == 0.0 or n < 2:
        return (0.0, 0, 0.0, 0.0)
    dur = n / fps
    w0 = min(PUSH_OFF_RATE, 0.9 * p_to / dur)
    alpha = 2.0 * (p_to - w0 * dur) / (dur * dur)
    return (p_to, n, w0, alpha)


def _ball_world(geo, pose):
    xy, yaw = pose
    return np.array([xy[0], xy[1], geo.ankle_height]) + quat.rotate(foot_rotation(yaw, 0.0), geo.ball)


def _push_off(geo, pose, step, prof, fps, ankle, pitch, toe):
    p_to, n, w0, alpha = prof
    if p_to == 0.0:
        return
    a = step.lift - n
    t = np.arange(n + 1) / fps
    p = w0 * t + 0.5 * alpha * t * t
    ankle[a:step.lift + 1] = _ankle_about_ball(geo, _ball_world(geo, pose), np.full(n + 1, pose[1]), p)
    pitch[a:step.lift + 1] = p
    toe[a:step.lift + 1] = -p


def _swing(geo, pose, new_pose, step, prof, stance_xy, fps, ankle, yaws, pitch, toe, stance):
    """Fill frames ``lift .. land`` of one swing."""
    a, b = step.lift, step.land
    dur = (b - a) / fps
    tau = (np.arange(a, b + 1) - a) / (b - a)
    p_to, n, w0, alpha = prof
    xy0, yaw0 = pose
    xy1, yaw1 = new_pose
    if p_to > 0.0:
        w_to = w0 + alpha * n / fps
        eps = 1e-5
        ball = _ball_world(geo, pose)
        A0, A1 = _ankle_about_ball(geo, ball, np.array([yaw0, yaw0]), np.array([p_to, p_to + eps]))
        v0 = (A1 - A0) / eps * w_to
    else:
        w_to = 0.0
        A0 = np.array([xy0[0], xy0[1], geo.ankle_height])
        v0 = np.zeros(3)
    end = np.array([xy1[0], xy1[1], geo.ankle_height])
    travel = end[:2] - A0[:2]
    dist = float(np.linalg.norm(travel))
    dirn = travel / dist if dist > 1e-6 else heading_vectors(yaw1)[0]
    # Horizontal: leave with the push-off velocity (or a firm start), land with a heel strike.
    ramp = min(1.0, dist / 0.15)
    a0_h = np.zeros(2) if p_to > 0.0 else FLAT_LIFT_ACCELERATION * dirn * ramp
    a1_h = -LANDING_DECELERATION * dirn * ramp
    # Flat feet rise a little before they travel; every foot stops travelling just
    # before it is set down, so a slow final approach does not read as a sliding contact.
    h0 = 0.0 if p_to > 0.0 else 0.1
    span = HORIZONTAL_END - h0
    tau_h = np.clip((tau - h0) / span, 0.0, 1.0)
    h = quintic_hermite(A0[:2], v0[:2], a0_h, end[:2], np.zeros(2), a1_h, span * dur, tau_h)
    # Sideways bulge around the stance foot if the straight line passes close to it.
    if stance_xy is not None and dist > 1e-6:
        rel = stance_xy - A0[:2]
        along = float(np.clip(np.dot(rel, dirn), 0.0, dist))
        closest = A0[:2] + along * dirn
        perp = np.array([-dirn[1], dirn[0]])
        off = float(np.dot(stance_xy - closest, perp))
        need = 0.15 - abs(off)
        if need > 0.0 and 0.0 < along < dist:
            sign = -1.0 if off > 0 else 1.0
            h = h + sign * need * np.sin(np.pi * tau_h)[:, None] * perp
    # Heading turns during the swing by the plan's (unwrapped) difference: a plan says
    # which way a foot turns, even for half a turn.
    dyaw = yaw1 - yaw0
    # Vertical: from the toe-off height to the ankle height, plus clearance (more for
    # long steps, and for pivoting steps whose toes sweep round).
    clearance = 0.055 + 0.03 * min(1.0, dist / 1.2) + 0.03 * min(1.0, abs(dyaw) / 1.2)
    a0_z = 0.0 if p_to > 0.0 else FLAT_LIFT_ACCELERATION
    z = quintic_hermite(np.array([A0[2]]), np.array([v0[2]]), np.array([a0_z]),
                        np.array([geo.ankle_height]), np.zeros(1), np.array([LANDING_DECELERATION * 0.6]),
                        dur, tau)[:, 0]
    z = z + clearance * 16 * tau ** 2 * (1 - tau) ** 2
    # Pitch: unwind the toe-off, then a slight toes-up attitude before a flat landing.
    pt = quintic_hermite(np.array([p_to]), np.array([w_to]), np.zeros(1), np.zeros(1), np.zeros(1),
                         np.zeros(1), 0.6 * dur, np.clip(tau / 0.6, 0, 1))[:, 0]
    pt = pt - np.radians(8.0) * np.sin(np.pi * np.clip((tau - 0.4) / (HORIZONTAL_END - 0.4), 0, 1)) ** 2
    yw = yaw0 + dyaw * _smoothstep((tau - h0 - 0.05) / (HORIZONTAL_END - 0.1 - h0))
    # Keep heel, ball and toe tip above the floor whatever the pitch.
    q = foot_rotation(yw, pt)
    low = np.min([quat.rotate(q, np.broadcast_to(p, q.shape[:-1] + (3,)))[:, 2]
                  for p in (geo.heel, geo.ball, geo.toe_tip)], axis=0)
    z = z + np.maximum(0.0, 0.004 - (z + low)) * np.sin(np.pi * tau)
    ankle[a:b + 1, :2] = h
    ankle[a:b + 1, 2] = z
    yaws[a:b + 1] = yw
    pitch[a:b + 1] = pt
    # The toe joint straightens from its push-off bend during the first third of the swing.
    toe[a:b + 1] = -p_to * (1.0 - _smoothstep(tau / 0.35))
    stance[a + 1:b] = False


def _other_foot_at(plan: GaitPlan, step):
    """Floor position of the other foot while ``step`` swings (it is planted: walking)."""
    other = 1 - step.foot
    xy = np.array(plan.start[other][:2], float)
    for s in plan.steps:
        if s.foot == other and s.land <= step.lift:
            xy = s.xy
    return xy
