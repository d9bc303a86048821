"""Whole-body synthesis from a footstep plan (stage 3 of the generator).

Contract
--------
``synthesize(skeleton, plan, style)`` returns a :class:`~place_addon.core.clip.Clip`
of ``plan.n_frames`` frames at ``plan.fps`` plus a :class:`BodyInfo` with the
signals it was built from (stance masks, load shares, smoothed heading).  The
skeleton must have the joint names of :mod:`place_addon.core.humanoid`.

Model (each step says why it looks like a person):

1. **Centre of mass from the linear inverted pendulum.**  The zero-moment
   point (ZMP) is under the loaded foot, rolling from heel to ball during its
   stance, and passes from one foot to the other during double support.  The
   CoM solving ``x − x''/ω² = p`` (ω² = g / CoM height) with rest at both ends
   is the ZMP convolved with ``(ω/2)·exp(−ω|t|)``.  This gives, with no tuning,
   the ±2–3 cm lateral sway of real walking, a forward speed that is smooth
   although the support jumps, and the anticipatory weight shift before the
   first step of a departure.
2. **Pelvis height from leg reach.**  The pelvis stays at its standing height
   minus a slight knee flex, lowered wherever a planted or swinging ankle would
   be out of reach, then smoothed from below; the 4–6 cm vertical bob with its
   low point at double support is the compass-gait geometry, not a sine.
3. **Pelvis and trunk.**  The pelvis faces the mean heading of the feet
   (smoothed over ±0.15 s), rotates a few degrees so the hip of the leg in
   front is forward, drops on the swing side, and the whole body leans into
   turns (``atan(v·ω/g)``) and forward when accelerating.  The thorax
   counter-rotates against the pelvis; the spine splits the difference evenly.
4. **Legs by analytic two-bone IK** to the foot trajectories of :mod:`.feet`,
   knee towards the foot's heading, so a planted foot stays exactly planted.
5. **Head stabilised**: it looks 0.25 s ahead along the walking heading, a few
   degrees down, independent of the trunk's oscillation (neck 40 %, head 60 %).
6. **Arms swing opposite to the legs**: each arm's flexion follows the forward
   offset of the *opposite* foot from the pelvis, lagged 2 frames, more forward
   than back, the elbow bending as the arm comes forward.  They stop when the
   feet come together, so the final swing of an arrival is consistent with the
   final steps (paper §7).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .. import quat
from ..clip import Clip
from .feet import foot_trajectories
from .steps import GaitPlan, heading_vectors

__all__ = ["BodyStyle", "BodyInfo", "synthesize", "two_bone_ik", "lipm_com", "mirror_local"]

GRAVITY = 9.81


@dataclass(frozen=True)
class BodyStyle:
    com_height: float = 1.0           # m: sets the pendulum's ω
    knee_flex_drop: float = 0.012     # m below standing pelvis height while walking
    reach: float = 0.996              # share of the straight leg a planted ankle may need
    pelvis_yaw_gain: float = 0.15     # rad per metre of foot separation along the heading
    pelvis_drop: float = 0.05         # rad of swing-side pelvis drop
    pelvis_tilt: float = 0.06         # rad anterior pelvic tilt
    trunk_lean: float = 0.05          # rad forward lean of the thorax at walking speed
    thorax_counter: float = 0.8       # thorax yaw against the pelvis's
    head_lead: float = 0.25           # s the head looks ahead along the heading
    head_pitch: float = 0.10          # rad the head looks down
    arm_gain: float = 0.75            # rad of shoulder flexion per metre of opposite-foot offset
    arm_bias: float = 0.06            # rad: arms hang slightly forward
    arm_abduction: float = 0.10       # rad away from the body
    elbow_flex: float = 0.25          # rad at rest
    elbow_gain: float = 0.5           # extra elbow flex per rad of forward swing
    finger_curl: float = 0.25         # rad per index joint, relaxed hand
    idle_sway: float = 0.0            # m amplitude of a slow weight shift (idle standing)
    idle_period: float = 4.5          # s
    breath: float = 0.012             # rad of thorax pitch with breathing (period 4 s)


@dataclass(frozen=True)
class BodyInfo:
    stance: np.ndarray        # (T, 2) bool, left/right foot planted (any part of it)
    load: np.ndarray          # (T, 2) share of body weight on each foot
    heading: np.ndarray       # (T,) smoothed body heading (rad, unwrapped)
    com: np.ndarray           # (T, 2) centre of mass on the floor
    foot_world: dict          # output of feet.foot_trajectories


# ----------------------------------------------------------------------------------------
# small helpers

def _pad_filter(x: np.ndarray, sigma_frames: float, pad: int) -> np.ndarray:
    xp = np.concatenate([np.repeat(x[:1], pad, 0), x, np.repeat(x[-1:], pad, 0)], 0)
    return gaussian_filter1d(xp, sigma_frames, axis=0, mode="nearest")[pad:-pad]


def _cover_from_above(need: np.ndarray, fps: float) -> np.ndarray:
    """A smooth curve ``>= need`` that hugs it (how far the pelvis must drop below nominal).

    Dilate by ±2 frames and smooth; wherever the result still falls short,
    add a smoothed, dilated bump of the shortfall.  Dips stay separate (one
    per double support) instead of merging into a lowered walk.
    """
    from scipy.ndimage import maximum_filter1d
    pad = int(fps)
    sigma = 0.04 * fps
    d = _pad_filter(maximum_filter1d(need, 5, mode="nearest"), sigma, pad)
    for _ in range(8):
        short = np.maximum(need - d, 0.0)
        if short.max() < 1e-5:
            break
        d = d + 1.3 * _pad_filter(maximum_filter1d(short, 5, mode="nearest"), sigma, pad)
    return np.maximum(d, need)


def lipm_com(zmp: np.ndarray, fps: float, com_height: float) -> np.ndarray:
    """CoM floor trajectory ``(T, 2)`` of a linear inverted pendulum tracking ``zmp`` ``(T, 2)``.

    Solves ``x − x''/ω² = zmp`` as a boundary-value problem with the motion at
    rest before and after the clip: convolution with ``(ω/2) e^{−ω|t|}``.
    """
    w = np.sqrt(GRAVITY / com_height)
    half = int(np.ceil(6.0 / w * fps))
    t = np.arange(-half, half + 1) / fps
    k = np.exp(-w * np.abs(t))
    k /= k.sum()
    pad = half + 1
    zp = np.concatenate([np.repeat(zmp[:1], pad, 0), zmp, np.repeat(zmp[-1:], pad, 0)], 0)
    out = np.stack([np.convolve(zp[:, i], k, mode="same") for i in range(zmp.shape[1])], -1)
    return out[pad:-pad]


def _frame_from_columns(a, b):
    """Rotation whose columns are ``a``, ``b``, ``a × b`` (orthonormal ``a``, ``b``)."""
    return quat.from_matrix(np.stack([a, b, np.cross(a, b)], -1))


def two_bone_ik(root, target, pole, l1, l2, axis_local, bend_local, max_reach=0.9995):
    """World rotations of the two bones of a limb so its end reaches ``target``.

    ``axis_local`` is the bones' direction in their rest frame (both bones share
    it, T-pose style); ``bend_local`` the rest-frame direction the middle joint
    points to when the limb bends (knee forward, elbow back).  ``pole`` ``(T,3)``
    chooses the bending plane.  The reach is clamped to ``max_reach`` of the
    straight limb; returns ``(upper_world, lower_world, middle_position)``.
    """
    d = target - root
    D = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.maximum(D, 1e-9)
    D = np.clip(D, abs(l1 - l2) + 1e-4, max_reach * (l1 + l2))
    cos_a = np.clip((l1 * l1 + D * D - l2 * l2) / (2 * l1 * D), -1.0, 1.0)
    n = pole - np.sum(pole * u, -1, keepdims=True) * u
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-9)
    mid = root + l1 * (cos_a * u + np.sqrt(1 - cos_a ** 2) * n)
    u1 = (mid - root) / l1
    end = root + D * u
    u2 = (end - mid) / np.maximum(np.linalg.norm(end - mid, axis=-1, keepdims=True), 1e-9)
    rest = _frame_from_columns(np.broadcast_to(axis_local, u1.shape), np.broadcast_to(bend_local, u1.shape))

    def frame(b):
        m = n - np.sum(n * b, -1, keepdims=True) * b
        # The middle joint points along the pole side of the bone.
        m /= np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-9)
        return quat.mul(_frame_from_columns(b, m), quat.inv(rest))

    return frame(u1), frame(u2), mid


def mirror_local(q: np.ndarray) -> np.ndarray:
    """Mirror local rotations across the YZ plane (left-side formula → right side)."""
    return q * np.array([1.0, 1.0, -1.0, -1.0])


def _ease(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10 - 15 * x + 6 * x * x)


def _rx(a):
    return quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), a)


def _ry(a):
    return quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), a)


def _rz(a):
    return quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), a)


def _power(q, s):
    """``q`` to the power ``s`` (same axis, angle scaled)."""
    return quat.exp(quat.log(q) * np.asarray(s, float)[..., None])


# ----------------------------------------------------------------------------------------
# supports

def _supports(plan: GaitPlan, fps: float):
    """Load share per foot ``(T, 2)`` and stance progress ``(T, 2)`` (0 at landing, 1 at lift).

    Plans start and end standing and alternate feet.  Weight moves to the
    stance foot in the 0.35 s before the first lift-off, from the trailing to
    the leading foot during each double support, and back to both feet in the
    0.45 s after the last landing.
    """
    T = plan.n_frames
    steps = sorted(plan.steps, key=lambda s: s.lift)
    on_left = lambda stance_foot: 1.0 if stance_foot == 0 else 0.0   # noqa: E731
    keys = [(0.0, 0.5)]
    for k, s in enumerate(steps):
        if k == 0:
            keys.append((max(1.0, s.lift - 0.35 * fps), 0.5))
        else:
            keys.append((float(steps[k - 1].land), on_left(s.foot)))
        keys.append((float(s.lift), on_left(1 - s.foot)))
    if steps:
        keys.append((float(steps[-1].land), on_left(1 - steps[-1].foot)))
        keys.append((float(steps[-1].land + 0.45 * fps), 0.5))
    kt = np.array([k[0] for k in keys])
    kv = np.array([k[1] for k in keys])
    load_l = np.interp(np.arange(T, dtype=float), kt, kv)
    load = np.stack([load_l, 1.0 - load_l], -1)
    progress = np.zeros((T, 2))
    for f in range(2):
        lands = [0] + [s.land for s in steps if s.foot == f]
        lifts = [s.lift for s in steps if s.foot == f] + [None]
        for a, b in zip(lands, lifts):
            if b is None:
                progress[a:, f] = 0.35      # standing: the ZMP sits mid-foot
            else:
                progress[a:b + 1, f] = np.linspace(0.0, 1.0, b - a + 1)
    return load, progress


def _planted_pose(plan: GaitPlan, T: int):
    """Floor position ``(2, T, 2)`` and heading ``(2, T)`` of each foot's last planted pose."""
    xy = np.zeros((2, T, 2))
    yaw = np.zeros((2, T))
    for f in range(2):
        xy[f, :] = plan.start[f][:2]
        yaw[f, :] = plan.start[f][2]
        for s in plan.steps:
            if s.foot == f:
                xy[f, s.land:] = s.xy
                yaw[f, s.land:] = s.yaw
    return xy, yaw


def _circular_mean(a, b):
    return np.arctan2(np.sin(a) + np.sin(b), np.cos(a) + np.cos(b))


# ----------------------------------------------------------------------------------------

def synthesize(skeleton, plan: GaitPlan, style: BodyStyle = BodyStyle()):
    """Clip and :class:`BodyInfo` for ``plan`` (see the module doc for the model)."""
    T, fps = plan.n_frames, plan.fps
    idx = skeleton.index
    feet = foot_trajectories(skeleton, plan)
    stance = feet["stance"].T.copy()
    load, progress = _supports(plan, fps)
    plant_xy, plant_yaw = _planted_pose(plan, T)

    # 1. ZMP under the loaded foot, rolling from the heel (-2 cm) to the toes (+17 cm).
    zmp = np.zeros((T, 2))
    for f in range(2):
        fwd, _ = heading_vectors(plant_yaw[f])
        zmp += load[:, f:f + 1] * (plant_xy[f] + (-0.02 + 0.19 * progress[:, f:f + 1]) * fwd)
    t = np.arange(T) / fps
    if style.idle_sway:
        _, left0 = heading_vectors(_circular_mean(plant_yaw[0], plant_yaw[1]))
        zmp += style.idle_sway * np.sin(2 * np.pi * t / style.idle_period)[:, None] * left0
    com = lipm_com(zmp, fps, style.com_height)
    # The pendulum's solution anticipates the first step and settles after the last one
    # exponentially; clips start and end standing, so finish both within the standing time.
    if plan.steps:
        first = min(s.lift for s in plan.steps)
        last = max(s.land for s in plan.steps)
        frames = np.arange(T, dtype=float)
        w0 = 1.0 - _ease((frames) / max(first, 1))
        w1 = _ease((frames - last) / max(T - 1 - last, 1))
        com = com + w0[:, None] * (zmp[:1] - com) * (frames <= first)[:, None]
        com = com + w1[:, None] * (zmp[-1:] - com) * (frames >= last)[:, None]

    # 3. Heading: mean of the feet, smoothed; the head looks ahead along it.
    feet_heading = np.unwrap(_circular_mean(feet["yaw"][0], feet["yaw"][1]))
    heading = _pad_filter(feet_heading, 0.15 * fps, int(fps))
    fwd, left = heading_vectors(heading)
    vel = np.gradient(com, axis=0) * fps
    speed = np.linalg.norm(vel, axis=-1)
    yaw_rate = np.gradient(heading) * fps
    acc_fwd = np.sum(np.gradient(vel, axis=0) * fps * fwd, -1)
    rel = feet["ankle"][:, :, :2] - com[None]
    foot_fwd = np.sum(rel * fwd[None], -1)                         # (2, T)
    osc = np.clip(-style.pelvis_yaw_gain * (foot_fwd[0] - foot_fwd[1]), -0.12, 0.12)
    lean_side = np.arctan(np.clip(speed * yaw_rate / GRAVITY, -0.3, 0.3))
    drop = -style.pelvis_drop * _pad_filter(load[:, 0] - load[:, 1], 0.06 * fps, int(fps))
    roll = lean_side + drop * np.clip(speed / 1.0, 0.0, 1.0)
    moving = np.clip(speed / 1.2, 0.0, 1.0)
    base = quat.from_yaw(heading + 0.5 * np.pi)
    q_pelvis = quat.mul(quat.mul(quat.mul(base, _rz(osc)), _ry(roll)), _rx(style.pelvis_tilt * moving))

    # 2. Pelvis height from the legs' reach.
    hips = [idx("LeftUpLeg"), idx("RightUpLeg")]
    l1 = float(np.linalg.norm(skeleton.offsets[idx("LeftLeg")]))
    l2 = float(np.linalg.norm(skeleton.offsets[idx("LeftFoot")]))
    stand = float(skeleton.offsets[0][2])
    hip_off = [quat.rotate(q_pelvis, skeleton.offsets[h]) for h in hips]
    limit = np.full(T, np.inf)
    L = style.reach * (l1 + l2)
    for f in range(2):
        hip_xy = com + hip_off[f][:, :2]
        d2 = np.sum((hip_xy - feet["ankle"][f, :, :2]) ** 2, -1)
        reach_z = feet["ankle"][f, :, 2] + np.sqrt(np.maximum(L * L - d2, 0.0)) - hip_off[f][:, 2]
        limit = np.minimum(limit, reach_z)
    nominal = stand - style.knee_flex_drop * moving
    z = nominal - _cover_from_above(np.maximum(0.0, nominal - (limit - 0.002)), fps)
    root = np.concatenate([com, z[:, None]], -1)

    J = skeleton.n_joints
    rots = quat.identity((T, J))
    rots[:, 0] = q_pelvis

    # 4. Legs.
    for f, side in enumerate(("Left", "Right")):
        hip_pos = root + hip_off[f]
        ffwd, _ = heading_vectors(feet["yaw"][f])
        # Knee over the toes, nudged towards the body's facing; never towards the back,
        # so the bending plane cannot flip when a pivoting foot points away from the pelvis.
        pole2 = ffwd + 0.6 * np.maximum(np.sum(ffwd * fwd, -1, keepdims=True), 0.0) * fwd
        pole = np.concatenate([pole2, np.zeros((T, 1))], -1)
        up_w, low_w, _ = two_bone_ik(hip_pos, feet["ankle"][f], pole, l1, l2,
                                     np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0]))
        rots[:, idx(side + "UpLeg")] = quat.mul(quat.inv(q_pelvis), up_w)
        rots[:, idx(side + "Leg")] = quat.mul(quat.inv(up_w), low_w)
        rots[:, idx(side + "Foot")] = quat.mul(quat.inv(low_w), feet["rot"][f])
        rots[:, idx(side + "ToeBase")] = _rx(feet["toe"][f])

    # 3b. Spine: thorax counter-rotates, leans forward with speed and acceleration.
    lean = style.trunk_lean * moving + 0.5 * np.arctan(np.clip(acc_fwd / GRAVITY, -0.3, 0.3))
    lean = _pad_filter(lean, 0.1 * fps, int(fps)) + style.breath * np.sin(2 * np.pi * t / 4.0)
    q_thorax = quat.mul(quat.mul(quat.mul(base, _rz(-style.thorax_counter * osc)), _ry(0.5 * lean_side)),
                        _rx(lean))
    delta = quat.mul(quat.inv(q_pelvis), q_thorax)
    third = _power(delta, 1.0 / 3.0)
    for name in ("Spine", "Spine1", "Spine2"):
        rots[:, idx(name)] = third

    # 5. Head: looks ahead along the heading, a little down.
    lead = int(round(style.head_lead * fps))
    ahead = np.concatenate([heading[lead:], np.repeat(heading[-1:], lead)]) if lead else heading
    q_head = quat.mul(quat.from_yaw(ahead + 0.5 * np.pi), _rx(style.head_pitch))
    _set_neck_head(skeleton, rots, q_head)

    # 6. Arms, left-side formulas mirrored for the right.
    lag = 2
    for f, side in enumerate(("Left", "Right")):
        opp = foot_fwd[1 - f]
        opp = np.concatenate([np.repeat(opp[:1], lag), opp[:-lag]])
        swing = np.clip(style.arm_bias * moving + style.arm_gain * opp, -0.4, 0.55)
        swing = _pad_filter(swing, 0.05 * fps, int(fps))
        arm, fore, hand, fingers = relaxed_arm(style, swing)
        m = (lambda q: q) if side == "Left" else mirror_local
        rots[:, idx(side + "Arm")] = m(arm)
        rots[:, idx(side + "ForeArm")] = m(fore)
        rots[:, idx(side + "Hand")] = m(hand)
        for k in (1, 2, 3):
            rots[:, idx(f"{side}HandIndex{k}")] = m(fingers)

    clip = Clip(skeleton, fps, root, quat.make_continuous(rots))
    info = BodyInfo(stance=stance, load=load, heading=heading, com=com, foot_world=feet)
    return clip, info


def relaxed_arm(style: BodyStyle, swing):
    """Left arm local rotations (arm, forearm, hand, index joint) for shoulder flexion ``swing`` (rad)."""
    swing = np.asarray(swing, float)
    # T-pose → hanging: about +Y; forward flexion: about −X; slight abduction keeps it off the hip.
    arm = quat.mul(_rx(-swing), _ry(np.full_like(swing, 0.5 * np.pi - style.arm_abduction)))
    fore = _rz(-(style.elbow_flex + style.elbow_gain * np.maximum(swing, 0.0)))
    hand = _ry(np.full_like(swing, 0.1))
    fingers = _ry(np.full_like(swing, style.finger_curl))
    return arm, fore, hand, fingers


def _set_neck_head(skeleton, rots, q_head_world, neck_share=0.4):
    """Neck and head local rotations giving the head world rotation ``q_head_world``."""
    idx = skeleton.index
    chain = skeleton.chain(idx("Spine2"))
    q = rots[:, chain[0]]
    for j in chain[1:]:
        q = quat.mul(q, rots[:, j])
    need = quat.mul(quat.inv(q), q_head_world)
    neck = _power(need, neck_share)
    rots[:, idx("Neck")] = neck
    rots[:, idx("Head")] = quat.mul(quat.inv(neck), need)
