"""Pointing gestures on a standing body (the action cluster of paper §6).

Contract
--------
``pointing_clip(skeleton, target, hand="right", ...)`` returns ``(clip, meta)``:
the character stands at the origin facing −Y (feet planted, the legs come from
:func:`.body.synthesize` on a standing plan), and points at ``target``
(world metres).  Phases, in the vocabulary of gesture studies:

* rest (0.4 s) → **preparation**: the arm lifts towards the extended pose with
  a minimum-jerk ease-in/out whose duration grows with the angle the hand has
  to travel (Fitts-like: 0.55–0.85 s), the index finger straightens, the
  thorax turns a share of the azimuth and bends for low targets, the head
  turns to the target slightly ahead of the hand (gaze leads the hand);
* **stroke hold** (0.45 s): the wrist→index-tip ray points at the target;
* **retraction** (0.75 s) back to rest, then rest (0.4 s).

The stroke pose is solved, not keyed: the shoulder position comes from FK of
the turned thorax, the wrist is placed on the shoulder→target line with the
elbow bent 10° (two-bone IK, elbow out and down so the palm faces the floor),
and the hand is aimed so the wrist→tip ray passes through the target.
``meta`` carries the stroke frame (first frame of the hold), the phase frames,
the hand, the target, its azimuth/elevation, the measured pointing error at
the stroke and the arm-swing direction the gesture starts with (+1 forward,
−1 back, measured from the wrist's motion), as paper §7 needs.
"""

from __future__ import annotations

import numpy as np

from .. import quat
from ..kinematics import fk
from .body import BodyStyle, _rx, _set_neck_head, synthesize, two_bone_ik
from .plans import REST_HEADING, idle_plan
from .steps import heading_vectors

__all__ = ["pointing_clip", "idle_clip", "minimum_jerk"]

REST_S, HOLD_S, RETRACT_S, END_S = 0.4, 0.45, 0.75, 0.4
ELBOW_BEND = np.radians(10.0)


def minimum_jerk(x):
    """Minimum-jerk ease 0 → 1 on ``x`` in [0, 1] (clamped)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10 - 15 * x + 6 * x * x)


def idle_clip(skeleton, duration: float, fps: float, sway: float = 0.03, period: float = 4.5,
              style: BodyStyle = BodyStyle()):
    """Standing with a slow lateral weight shift of ``sway`` m every ``period`` s (and breathing)."""
    st = BodyStyle(**{**style.__dict__, "idle_sway": sway, "idle_period": period})
    clip, info = synthesize(skeleton, idle_plan(duration, fps), st)
    return clip, info


def _look_rotation(direction, pitch_share=0.85):
    """World rotation of a head/thorax facing ``direction`` (3,) (yaw, then pitch up/down)."""
    d = np.asarray(direction, float)
    yaw = np.arctan2(d[1], d[0])
    elev = np.arctan2(d[2], np.linalg.norm(d[:2]))
    return quat.mul(quat.from_yaw(yaw + 0.5 * np.pi), _rx(-pitch_share * elev))


def _arm_names(side):
    return (side + "Shoulder", side + "Arm", side + "ForeArm", side + "Hand",
            side + "HandIndex1", side + "HandIndex2", side + "HandIndex3")


def pointing_clip(skeleton, target, hand: str = "right", fps: float = 30.0,
                  style: BodyStyle = BodyStyle()):
    """A pointing gesture at ``target`` (3,) with ``hand`` ("left"/"right"); see the module doc."""
    target = np.asarray(target, float)
    side = "Right" if hand == "right" else "Left"
    s = -1.0 if hand == "right" else 1.0           # +X is the character's left
    idx = skeleton.index
    # Target direction in the body frame: azimuth CCW from forward, elevation from the shoulders.
    fwd0, left0 = heading_vectors(REST_HEADING)
    rel = target[:2]
    azimuth = float(np.arctan2(np.dot(rel, left0), np.dot(rel, fwd0)))
    rest_pos, _ = skeleton.rest_world()
    shoulder_h = rest_pos[idx(side + "Arm"), 2]
    elevation = float(np.arctan2(target[2] - shoulder_h, np.linalg.norm(rel)))
    # Preparation takes longer the further the hand travels from hanging at the side.
    hang = np.array([0.0, 0.0, -1.0])
    aim = target - rest_pos[idx(side + "Arm")]
    travel = float(np.arccos(np.clip(np.dot(hang, aim / np.linalg.norm(aim)), -1, 1)))
    prep_s = 0.55 + 0.3 * travel / np.pi
    t_prep, t_hold = REST_S, REST_S + prep_s
    t_ret = t_hold + HOLD_S
    t_end = t_ret + RETRACT_S
    duration = t_end + END_S
    base, info = idle_clip(skeleton, duration, fps, sway=0.01, period=6.0, style=style)
    T = base.n_frames
    t = np.arange(T) / fps
    w = np.where(t < t_hold, minimum_jerk((t - t_prep) / prep_s),
                 np.where(t < t_ret, 1.0, 1.0 - minimum_jerk((t - t_ret) / RETRACT_S)))
    # Gaze leads the hand by 0.12 s on the way out.
    w_head = np.where(t < t_hold, minimum_jerk((t - t_prep + 0.12) / prep_s),
                      np.where(t < t_ret, 1.0, 1.0 - minimum_jerk((t - t_ret) / RETRACT_S)))
    rots = base.rotations.copy()
    root = base.root_translation

    # Thorax: turn towards the target (more when reaching across the body), bend for low targets.
    across = azimuth * s < 0.0            # right hand pointing to the left, or vice versa
    twist = (0.4 if across else 0.25) * azimuth
    bend = 0.35 * max(0.0, -elevation)
    spine_stroke = quat.mul(quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), twist / 3.0),
                            _rx(bend / 3.0))
    for name in ("Spine", "Spine1", "Spine2"):
        j = idx(name)
        rots[:, j] = quat.slerp(rots[:, j], quat.mul(rots[:, j], spine_stroke[None]), w)

    # Stroke pose for one frame: FK of the turned torso, then the arm.
    k = int(np.argmax(t >= t_hold))
    pos_k, rot_k = fk(skeleton, root[k:k + 1], rots[k:k + 1])
    pos_k, rot_k = pos_k[0], rot_k[0]
    S = pos_k[idx(side + "Arm")]
    d = (target - S) / np.linalg.norm(target - S)
    l1 = float(np.linalg.norm(skeleton.offsets[idx(side + "ForeArm")]))
    l2 = float(np.linalg.norm(skeleton.offsets[idx(side + "Hand")]))
    reach = np.sqrt(l1 * l1 + l2 * l2 + 2 * l1 * l2 * np.cos(ELBOW_BEND))
    W = S + reach * d
    q_thorax = rot_k[idx("Spine2")]
    outward = quat.rotate(q_thorax, np.array([s, 0.0, 0.0]))
    pole = 0.8 * outward + 0.6 * np.array([0.0, 0.0, -1.0])
    up_w, low_w, _ = two_bone_ik(S[None], W[None], pole[None], l1, l2,
                                 np.array([s, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), max_reach=1.0)
    up_w, low_w = up_w[0], low_w[0]
    # Hand: the wrist→tip ray (not the bone axis: the index sits on the thumb side) at the target.
    tip_local = sum(skeleton.offsets[idx(f"{side}HandIndex{i}")] for i in (1, 2, 3))
    tip_local = tip_local + skeleton.offsets[idx(side + "HandIndexTip")]
    to_target = (target - W) / np.linalg.norm(target - W)
    cur = quat.rotate(low_w, tip_local / np.linalg.norm(tip_local))
    hand_w = quat.mul(quat.between(cur, to_target), low_w)
    q_clav = rot_k[idx(side + "Shoulder")]
    stroke_local = {
        side + "Arm": quat.mul(quat.inv(q_clav), up_w),
        side + "ForeArm": quat.mul(quat.inv(up_w), low_w),
        side + "Hand": quat.mul(quat.inv(low_w), hand_w),
    }
    for name, q in stroke_local.items():
        j = idx(name)
        rots[:, j] = quat.slerp(rots[:, j], np.broadcast_to(q, rots[:, j].shape), w)
    # Index finger straightens (it was relaxed-curled).
    for i in (1, 2, 3):
        j = idx(f"{side}HandIndex{i}")
        rots[:, j] = quat.slerp(rots[:, j], quat.identity(T), w)

    # Head turns to the target, gaze slightly ahead of the hand.
    head_pos = pos_k[idx("Head")]
    q_look = _look_rotation(target - head_pos)
    _, rot_all = fk(skeleton, root, rots)
    q_head_now = rot_all[:, idx("Head")]
    q_head = quat.slerp(q_head_now, np.broadcast_to(q_look, q_head_now.shape), 0.8 * w_head)
    _set_neck_head(skeleton, rots, q_head)

    clip = base.replace(rotations=quat.make_continuous(rots))
    pos, _ = clip.fk()
    wrist = pos[:, idx(side + "Hand")]
    tip = pos[:, idx(side + "HandIndexTip")]
    ray = tip[k] - wrist[k]
    want = target - wrist[k]
    err = float(np.degrees(np.arccos(np.clip(np.dot(ray, want) / np.linalg.norm(ray) / np.linalg.norm(want),
                                             -1, 1))))
    # Arm-swing direction at the gesture's start: forward (+1) or back (−1) along the facing.
    f3 = np.array([fwd0[0], fwd0[1], 0.0])
    a0 = int(np.argmax(t >= t_prep))
    a1 = a0 + max(2, int(round(prep_s * fps / 3)))
    swing = 1 if float(np.dot(wrist[a1] - wrist[a0], f3)) >= 0.0 else -1
    meta = {
        "hand": hand, "target": target.tolist(), "azimuth_deg": float(np.degrees(azimuth)),
        "elevation_deg": float(np.degrees(elevation)), "target_height": float(target[2]),
        "gesture_start_frame": a0, "stroke_frame": k,
        "stroke_end_frame": int(np.argmax(t >= t_ret)), "gesture_end_frame": int(np.argmax(t >= t_end)),
        "stroke_hold_s": HOLD_S, "pointing_error_deg": err,
        "arm_swing": {hand: swing},
    }
    return clip, info, meta

