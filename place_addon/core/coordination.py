"""Locomotion–action coordination (paper §7, Fig. 15 and 16).

Contract
--------
``coordinate(locomotion, action, legs, options=None) -> Coordinated``

Inputs
    * ``locomotion``: a ``locomotion.synthesis.LocomotionResult`` (or anything with
      ``clip`` — world space, frame 0 = departure — ending at the placement).
    * ``action``: an ``action.ActionResult``: the gesture clip in world space
      (frame 0 = gesture start, synthesised at the stance the locomotion reached),
      its ``stroke_frame``, ``hand`` and ``upper_body`` joint mask.
    * ``legs``: ``((hip, knee, ankle) left, (hip, knee, ankle) right)`` joint names.
    * ``arms``: optional ``{"left": (shoulder, hand), "right": (...)}`` joint names;
      default: the built-in names (``LeftShoulder``/``LeftHand``...).

Output: :class:`Coordinated` — one whole-body clip on the locomotion's frame rate
whose time 0 is the locomotion's first frame, plus the coordination timeline (s):

    locomotion_end  = the locomotion clip's duration
    action_start    = locomotion_end − ``transition_s`` (0.58 s, the paper's mean
                      human transition window), clamped at 0 for short locomotion
    stroke          = action_start + stroke time − skip (skip > 0 only when the
                      final arm swing was shortened, below)
    action_end      = the end of the action clip on the same clock (clip end)

and ``world``, the clip's FK (world positions and rotations of every joint), computed
once here so that the gaze and the metrics downstream share it.

Fig. 16 timeline, per frame ``t``:
    * ``t < action_start``: the locomotion, untouched.
    * ``action_start ≤ t ≤ locomotion_end``: root and legs from the locomotion; the
      action's joints (``upper_body``: spine up, arms, neck, head) blend from the
      locomotion into the action with a smoothstep weight that is 0 at
      ``action_start`` and 1 when the locomotion stops (``upper_weight``).
    * ``t > locomotion_end``: the action drives root and upper body.  The action
      clip is moved rigidly on the floor (and in height) so that its root at
      ``locomotion_end`` coincides with the locomotion's final root (``alignment``);
      the remaining root tilt difference decays over ``root_blend_s``.  Legs keep
      the locomotion's last pose and two-bone IK pins both ankles (position and
      orientation) where the locomotion left them, so the hips may move (bend,
      sway, lower for low targets) while the feet stay fixed.

Arm swing (Fig. 15), for the acting hand: ``v_l`` / ``v_a`` are the hand's forward
velocity relative to the root in its heading frame (``analysis.arm_swing``) in the
locomotion and in the action.  ``S_a`` is the sign of the action's first noticeable
swing, ``S_l^end`` that of the locomotion's last swing run intersecting the window.
    * co-directional (same sign, or either arm still): blended directly;
    * contra-directional, two repairs are built and the one whose blended hand
      velocity is more consistent is applied (``SwingAnalysis.costs``):
        - ``shortened``: the locomotion arm repeats its pose from the frame where the
          contrary final swing enters the window (it never returns to its rest
          position) and the whole action skips the same number of initial frames
          (at most ``max_skip_s``), then the blend proceeds;
        - ``previous_cycle``: the final swing is dropped and the previous swing run
          (same direction as ``S_a``) is time-stretched to cover it up to the end of
          the locomotion, then blended.
      Inconsistency of a candidate = hand travel against ``S_a`` inside the window
      (m) + 0.05 s × total variation of the hand velocity (m/s): sign reversals
      and jerky velocity both cost.
The blend window (``action_start``..``locomotion_end``) and the adjusted window (from
the first frame whose arm timing was changed to ``locomotion_end``) are kept within
1/3–4/3 s (``BLEND_RANGE_S``).

Nothing here reads the scene: coordination is pure motion algebra.  Inputs are not
modified.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .analysis import ARM_SWING_SPEED, arm_swing, contact_runs
from .clip import Clip
from .ik import solve_chains_fk
from .kinematics import fk, fk_joints

__all__ = [
    "TRANSITION_S", "BLEND_RANGE_S", "CoordinationOptions", "SwingAnalysis", "Coordinated",
    "CoordinationError", "coordinate", "smoothstep", "action_stance",
]

#: The paper's mean transition window: the action starts this long before the locomotion ends.
TRANSITION_S = 0.58
#: Blend windows stay within these bounds (paper §7, after Wang & Bodenheimer 2004).
BLEND_RANGE_S = (1.0 / 3.0, 4.0 / 3.0)

_DEFAULT_ARMS = {"left": ("LeftShoulder", "LeftHand"), "right": ("RightShoulder", "RightHand")}


class CoordinationError(ValueError):
    """Locomotion and action cannot be joined (different skeletons, missing joints)."""


@dataclass(frozen=True)
class CoordinationOptions:
    transition_s: float = TRANSITION_S
    swing_speed: float = ARM_SWING_SPEED  # m/s: slower hands count as still
    max_skip_s: float = 0.25             # most action time the shortened swing may skip
    root_blend_s: float = 0.25           # root tilt difference decays over this after the stop
    foot_ik: bool = True
    analysis_tail_s: float = 0.4         # swing consistency is judged up to this after the stop


@dataclass(frozen=True)
class SwingAnalysis:
    hand: str
    action_sign: int          # S_a: +1 forward, −1 backward, 0 still
    locomotion_sign: int      # S_l^end over the window
    case: str                 # "codirectional", "still", "shortened" or "previous_cycle"
    skip_frames: int          # action frames skipped (shortened)
    adjusted_from: int        # first frame whose arm timing changed (-1: none)
    costs: dict = field(default_factory=dict)  # candidate -> inconsistency


@dataclass(frozen=True)
class Coordinated:
    clip: Clip
    locomotion_end: float
    action_start: float
    stroke: float
    stroke_end: float
    action_end: float
    skip_s: float
    upper_weight: np.ndarray    # (T,) action's share of the upper body
    upper_body: np.ndarray      # (J,) bool joints driven by the action
    blend_window_s: float
    adjusted_window_s: float
    swing: SwingAnalysis
    alignment: tuple            # (dx, dy, dz, dyaw_rad) applied to the action clip
    foot_targets: np.ndarray    # (2, 3) ankle positions held after the stop
    foot_ik_error_m: float      # largest ankle distance from its target after the stop
    locomotion_end_frame: int
    world: tuple                # (positions (T, J, 3), rotations (T, J, 4)): FK of ``clip``,
                                # computed once here and shared by gaze and metrics (None
                                # in a pipeline Step: its gaze updated the arrays in place)

    @property
    def fps(self) -> float:
        return self.clip.fps

    def events(self) -> dict:
        return {"action_start": self.action_start, "locomotion_end": self.locomotion_end,
                "stroke": self.stroke, "stroke_end": self.stroke_end, "action_end": self.action_end}


def smoothstep(x):
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def action_stance(goal, cluster, weights, window_s: float, skip_s: float = 0.0):
    """``(x, y, heading)`` at which to synthesise the action so that ``coordinate``'s rigid
    alignment leaves it where it was synthesised.

    The alignment puts the action's root at ``window_s + skip_s`` into the gesture (the
    locomotion's end) onto the locomotion's final root ``goal`` (x, y, heading).  Example
    roots drift a little (a few mm) between the gesture's start, where the action's stance
    frame sits, and that moment; an action synthesised at ``goal`` itself would be moved by
    that drift and its stroke would miss by a fraction of a degree.  Synthesised at the
    returned stance (``goal`` minus the drift of the blend ``weights`` (K,) of ``cluster``),
    the alignment is the identity up to the drift's dependence on the weights.
    """
    w = np.asarray(weights, float)
    w = w / w.sum()
    u = min(max(window_s + skip_s, 0.0), (cluster.n_frames - 1) / cluster.fps) * cluster.fps
    i0 = int(math.floor(u))
    i1 = min(i0 + 1, cluster.n_frames - 1)
    fr = u - i0
    # Body frame; scalars as Python floats (a numpy call on a 4-vector costs more than the sum).
    root = (w @ ((1.0 - fr) * cluster.root[:, i0] + fr * cluster.root[:, i1])).tolist()
    fwd = tuple(float(c) for c in cluster.skeleton.forward)
    h0, he = (_unit_heading((w @ cluster.rotations[:, i, 0]).tolist(), fwd) for i in (0, int(round(u))))
    drift_h = math.atan2(math.sin(he - h0), math.cos(he - h0))
    heading = float(goal[2]) - drift_h
    # Body frame → world: the stance's rotation maps the frame-0 heading h0 onto ``heading``.
    sx, sy = (cluster.root[:, 0, :2].T @ w).tolist()
    start_x, start_y = root[0] - sx, root[1] - sy           # drift from the gesture's start
    c, s = math.cos(heading - h0), math.sin(heading - h0)
    return (float(goal[0]) - (c * start_x - s * start_y),
            float(goal[1]) - (s * start_x + c * start_y), heading)


def _unit_heading(q, forward):
    """``_heading_of`` of one quaternion ``q`` (w, x, y, z floats) after normalising it
    (``quat.normalize`` then ``quat.yaw_of``, the same arithmetic on floats)."""
    n = max(math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]), 1e-12)
    w, x, y, z = q[0] / n, q[1] / n, q[2] / n, q[3] / n
    vx, vy, vz = forward
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return math.atan2(vy + w * ty + (z * tx - x * tz), vx + w * tx + (y * tz - z * ty))


def _heading_of(q, forward):
    return quat.yaw_of(q, forward)


def _swing_runs(v, thr):
    """[(sign, first, last)] runs of frames where |v| ≥ thr with one sign."""
    s = np.where(np.abs(v) >= thr, np.sign(v), 0).astype(int)
    out = []
    for sign in (-1, 1):
        for a, b in contact_runs(s == sign):
            out.append((sign, a, b - 1))
    return sorted(out, key=lambda r: r[1])


def _hand_velocity(skel, root, rots, hand_idx, fps):
    """Arm swing (``analysis.arm_swing``) of one hand over frames given as arrays."""
    pos, _ = fk_joints(skel, root, rots, [hand_idx])
    return _swing_velocity(pos, rots[:, 0], hand_idx, skel.forward, fps)


def _swing_velocity(pos, root_rotations, hand_idx, forward, fps):
    """``analysis.arm_swing`` of one hand from world joint positions (T, J, 3) and the root's
    rotations (T, 4) (the root's world rotation is its local one)."""
    heading = np.unwrap(_heading_of(root_rotations, forward))
    return arm_swing(pos[:, [hand_idx]], pos[:, 0], heading, fps)[:, 0]


def _inconsistency(v, sign, fps):
    against = np.sum(np.maximum(0.0, -sign * v)) / fps
    tv = np.sum(np.abs(np.diff(v))) if len(v) > 1 else 0.0
    return float(against + 0.05 * tv)


def coordinate(locomotion, action, legs, options: CoordinationOptions | None = None,
               arms: dict | None = None) -> Coordinated:
    opt = options if options is not None else CoordinationOptions()
    L = locomotion.clip
    skel = L.skeleton
    if skel is not action.clip.skeleton and not skel.same_as(action.clip.skeleton):
        raise CoordinationError("locomotion and action use different skeletons")
    fps = L.fps
    A = action.clip
    arms = dict(_DEFAULT_ARMS if arms is None else arms)
    if action.hand not in arms:
        raise CoordinationError(f"no arm joints for the {action.hand!r} hand")
    shoulder_name, hand_name = arms[action.hand]
    for n in (shoulder_name, hand_name) + tuple(j for leg in legs for j in leg):
        if not skel.has(n):
            raise CoordinationError(f"skeleton has no joint {n!r}")
    sh_idx, hand_idx = skel.index(shoulder_name), skel.index(hand_name)
    arm_mask = np.zeros(skel.n_joints, bool)
    arm_mask[sh_idx] = True
    for j in range(sh_idx + 1, skel.n_joints):
        arm_mask[j] = arm_mask[skel.parents[j]]
    upper = np.asarray(action.upper_body, bool)

    e = L.n_frames - 1                       # last locomotion frame
    t_end_loco = e / fps
    window = min(float(opt.transition_s), t_end_loco)
    t_start = t_end_loco - window
    a = int(math.ceil(t_start * fps - 1e-9))  # first frame on which the action shows
    stroke_t_a = action.stroke_frame / A.fps
    # The end of the stroke hold when the action reports it (else the stroke itself).
    stroke_end_t_a = float(getattr(action, "stroke_end_frame", action.stroke_frame)) / A.fps

    # -- arm swing analysis (Fig. 15) ---------------------------------------------------
    # FK along the chains to the acting hand and the ankles only: the whole body's is computed
    # once, on the result (``_finish``).  The action's: S_a reads its first ``n_a`` frames;
    # the velocity there depends on positions a few frames on (a central difference, then
    # arm_swing's 0.1 s moving average), so 0.5 s more are enough.  The locomotion's from
    # 0.5 s before the window on: where the feet stop, and its arm swing in the window.
    A_native = A if abs(A.fps - fps) < 1e-9 else A.resample(fps)
    ankles = [skel.index(leg[2]) for leg in legs]
    n_a = max(1, int(round((window + 0.5) * fps)))
    head = slice(0, n_a + int(round(0.5 * fps)))
    A_rots = A_native.rotations[head]
    lo = max(0, a - int(round(0.5 * fps)))
    # Both clips' frames in one FK call (frames are independent; the call's cost is mostly fixed).
    n_l = L.n_frames - lo
    pos, rot = fk_joints(skel, np.concatenate([L.root_translation[lo:], A_native.root_translation[head]]),
                         np.concatenate([L.rotations[lo:], A_rots]), ankles + [hand_idx])
    loco_pos, pos_a = pos[:n_l], pos[n_l:]
    v_a = _swing_velocity(pos_a, A_rots[:, 0], hand_idx, skel.forward, fps)[:n_a]
    feet = (loco_pos[-1, ankles], rot[n_l - 1, ankles])   # ankle positions and rotations to hold
    s_a_runs = _swing_runs(v_a, opt.swing_speed)
    S_a = s_a_runs[0][0] if s_a_runs else 0
    # S_l matters only when the action's arm swings.  Whether a locomotion swing run reaches
    # into the window depends on the velocity there alone (arm_swing's central difference and
    # 0.1 s average see a few frames around: 0.5 s before the window is plenty); only then are
    # the whole locomotion's runs needed (the repairs look back at earlier ones).
    v_l, runs_l = None, []
    if S_a != 0:
        near = _swing_velocity(loco_pos, L.rotations[lo:, 0], hand_idx, skel.forward, fps)
        if np.any(np.abs(near[a - lo:]) >= opt.swing_speed):
            v_l = _hand_velocity(skel, L.root_translation, L.rotations, hand_idx, fps)
            runs_l = [r for r in _swing_runs(v_l, opt.swing_speed) if r[2] >= a and r[1] <= e]
    S_l = runs_l[-1][0] if runs_l else 0

    def build(skip_frames, loco_time_map):
        """Compose the whole clip for one swing repair (see the module contract)."""
        return _compose(L, A, skel, fps, e, t_start, window, skip_frames / fps,
                        loco_time_map, arm_mask, upper, legs, ankles, feet, opt)

    identity_map = None
    candidates = {}
    if S_a == 0 or S_l == 0:
        case, skip, tmap, adj_from = "still", 0, identity_map, -1
    elif S_a == S_l:
        case, skip, tmap, adj_from = "codirectional", 0, identity_map, -1
    else:
        sign, s0, s1 = runs_l[-1]
        # (3) shortened: hold the arm where the contrary swing enters the window, skip as
        # many action frames as the locomotion arm repeats.
        h = max(s0, a)
        max_skip = int(round(opt.max_skip_s * fps))
        skip_sh = min(e - h, max_skip)
        map_sh = np.arange(L.n_frames, dtype=float)
        map_sh[h:] = h
        candidates["shortened"] = (skip_sh, map_sh, h)
        # (4) previous cycle: stretch the previous swing (direction S_a) over the final one.
        prev = [r for r in _swing_runs(v_l, opt.swing_speed) if r[0] == S_a and r[2] < s0]
        if prev:
            p0 = prev[-1][1]
            p0 = max(p0, e - int(math.floor(BLEND_RANGE_S[1] * fps)))
            p_end = max(prev[-1][2], p0 + 1)
            if p_end < e:
                map_pc = np.arange(L.n_frames, dtype=float)
                map_pc[p0:] = p0 + (np.arange(p0, L.n_frames) - p0) * (p_end - p0) / max(e - p0, 1)
                candidates["previous_cycle"] = (0, map_pc, p0)
        tail = min(int(round(opt.analysis_tail_s * fps)), 10 ** 6)
        costs = {}
        built = {}
        for name, (sk, mp, first) in candidates.items():
            out = build(sk, mp)
            lo = max(0, min(first, a) - 1)
            hi = min(out[0].n_frames, e + tail + 1)
            c = out[0][lo:hi]
            v = _hand_velocity(skel, c.root_translation, c.rotations, hand_idx, fps)
            costs[name] = _inconsistency(v, S_a, fps)
            built[name] = out
        out = build(0, identity_map)
        c = out[0][max(0, a - 1):min(out[0].n_frames, e + tail + 1)]
        costs["direct"] = _inconsistency(_hand_velocity(skel, c.root_translation, c.rotations,
                                                        hand_idx, fps), S_a, fps)
        case = min(candidates, key=lambda k: costs[k])
        skip, tmap, adj_from = candidates[case][0], candidates[case][1], candidates[case][2]
        swing = SwingAnalysis(action.hand, int(S_a), int(S_l), case, int(skip), int(adj_from), costs)
        return _finish(built[case], swing, action, fps, e, t_start, window, skip, adj_from,
                       stroke_t_a, stroke_end_t_a, A, ankles, feet, opt.foot_ik)
    swing = SwingAnalysis(action.hand, int(S_a), int(S_l), case, 0, -1, {})
    return _finish(build(skip, tmap), swing, action, fps, e, t_start, window, skip, adj_from,
                   stroke_t_a, stroke_end_t_a, A, ankles, feet, opt.foot_ik)


def _finish(built, swing, action, fps, e, t_start, window, skip, adj_from, stroke_t_a,
            stroke_end_t_a, A, ankles, feet, foot_ik):
    """The :class:`Coordinated` of one ``_compose`` result, with its whole-body FK (one pass
    over every frame: cheaper than the locomotion's and the rest's apart and joined)."""
    clip, weight, alignment = built
    world = fk(clip.skeleton, clip.root_translation, clip.rotations)
    targets = feet[0].copy()
    ik_err = 0.0
    if foot_ik and clip.n_frames > e + 1:
        ik_err = float(np.max(np.linalg.norm(world[0][e + 1:, ankles] - targets[None], axis=-1)))
    skip_s = skip / fps
    t_end_loco = e / fps
    # Reported as built (not clamped): the previous-cycle repair starts at most 4/3 s before
    # the stop and the transition window is 0.58 s, so both stay in BLEND_RANGE_S unless the
    # locomotion itself is shorter than 1/3 s.
    adjusted = window if adj_from < 0 else max(window, t_end_loco - adj_from / fps)
    return Coordinated(
        clip=clip, locomotion_end=t_end_loco, action_start=t_start,
        stroke=t_start + stroke_t_a - skip_s, stroke_end=t_start + stroke_end_t_a - skip_s,
        action_end=t_start + A.duration - skip_s, skip_s=skip_s, upper_weight=weight,
        upper_body=np.asarray(action.upper_body, bool).copy(), blend_window_s=window,
        adjusted_window_s=adjusted, swing=swing, alignment=alignment, foot_targets=targets,
        foot_ik_error_m=ik_err, locomotion_end_frame=e, world=world)


def _sample_joints(clip, times, joints):
    """``clip.sample(times)`` for the root translation and the rotations of ``joints`` only:
    ``(root (n, 3), rotations (n, len(joints), 4))``."""
    t = np.clip(np.asarray(times, dtype=float) * clip.fps, 0.0, clip.n_frames - 1)
    i0 = np.floor(t).astype(np.int64)
    i1 = np.minimum(i0 + 1, clip.n_frames - 1)
    a = t - i0
    root = (1.0 - a)[:, None] * clip.root_translation[i0] + a[:, None] * clip.root_translation[i1]
    rq = clip.rotations[:, joints]
    return root, quat.slerp(rq[i0], rq[i1], a[:, None])


def _compose(L, A, skel, fps, e, t_start, window, skip_s, loco_map, arm_mask, upper, legs, ankles,
             feet, opt):
    """Whole-body clip for one choice of action skip and locomotion arm time map:
    ``(clip, upper-body weight (T,), alignment)``."""
    t_action_end = t_start + A.duration - skip_s
    T = max(e + 1, int(math.ceil(t_action_end * fps - 1e-9)) + 1)
    times = np.arange(T) / fps
    fwd = skel.forward
    # The action on the global clock (clamped at its ends), from its first frame k0 on: before
    # it the upper-body weight is 0.  Only the joints the action drives (and the root) are
    # sampled; its legs are never used.
    k0 = min(e, max(0, int(math.ceil(t_start * fps - 1e-9))))
    ub = upper
    sel = np.flatnonzero(ub | (np.arange(skel.n_joints) == 0))
    A_root, A_sel = _sample_joints(A, np.clip(times[k0:] - t_start + skip_s, 0.0, A.duration), sel)
    sel_ub = ub[sel]                                      # upper-body columns of A_sel
    ek = e - k0                                           # the stop on the sampled rows

    # Rigid floor alignment: the action's root at the stop lands on the locomotion's root.
    hL = float(_heading_of(L.rotations[e, 0], fwd))
    hA = float(_heading_of(A_sel[ek, 0], fwd))
    dyaw = math.atan2(math.sin(hL - hA), math.cos(hL - hA))
    pA = A_root[ek].copy()
    pL = L.root_translation[e]
    R = quat.from_yaw(dyaw)
    shift = pL - quat.rotate(R, pA)
    alignment = (float(pL[0] - pA[0]), float(pL[1] - pA[1]), float(pL[2] - pA[2]), float(dyaw))

    # Locomotion part (held at its last frame beyond the stop).
    rots = np.empty((T, skel.n_joints, 4))
    root = np.empty((T, 3))
    rots[:e + 1] = L.rotations[:e + 1]
    rots[e + 1:] = L.rotations[e]
    root[:e + 1] = L.root_translation[:e + 1]
    root[e + 1:] = L.root_translation[e]
    # Arm repair: the acting arm's locomotion source follows the time map.
    if loco_map is not None:
        m = np.clip(np.asarray(loco_map, float), 0.0, e)
        mm = np.concatenate([m, np.full(T - len(m), float(e))]) if T > len(m) else m[:T]
        i0 = np.floor(mm).astype(int)
        i1 = np.minimum(i0 + 1, e)
        fr = (mm - i0)[:, None]
        src = quat.slerp(L.rotations[i0][:, arm_mask], L.rotations[i1][:, arm_mask], fr)
        rots[:, arm_mask] = src
    # Upper-body weight: 0 at action start, 1 at the stop (Fig. 16).
    if window > 0:
        w = smoothstep((times - t_start) / window)
    else:
        w = np.ones(T)
    w[times < t_start - 1e-9] = 0.0
    # The weight is 1 after the stop: only the window up to it is interpolated (slerp at 1 is the
    # action's rotation up to its sign, which the continuity pass below settles either way).
    n_ub, nw = int(ub.sum()), ek + 1
    rots[k0:e + 1, ub] = quat.slerp(rots[k0:e + 1, ub], A_sel[:nw, sel_ub],
                                    np.broadcast_to(w[k0:e + 1, None], (nw, n_ub)))
    rots[e + 1:, ub] = A_sel[nw:, sel_ub]
    # After the stop: root from the aligned action, tilt difference decaying.
    n = T - e - 1
    if n > 0:
        A_root_rot = quat.mul(R, A_sel[ek:, 0])
        off = quat.mul(L.rotations[e, 0], quat.inv(A_root_rot[0]))
        k = np.arange(1, n + 1) / fps
        decay = 1.0 - smoothstep(k / max(opt.root_blend_s, 1e-6))
        offs = quat.slerp(quat.identity(n), np.broadcast_to(off, (n, 4)), decay)
        rots[e + 1:, 0] = quat.mul(offs, A_root_rot[1:])
        root[e + 1:] = quat.rotate(R, A_root[ek + 1:]) + shift
    # Continuous from the last locomotion frame before the action on (the locomotion's own
    # frames stay as they are).
    s0 = max(k0 - 1, 0)
    rots[s0:] = quat.make_continuous(rots[s0:], axis=0)

    # Feet fixed after the stop (two-bone IK onto where the locomotion left the ankles); the
    # hips move with the action.
    if opt.foot_ik and n > 0:
        after = slice(e + 1, T)
        pos, wrot = fk_joints(skel, root[after], rots[after], ankles)    # the legs are all IK needs
        rots[after] = solve_chains_fk(skel, rots[after], pos, wrot, legs,
                                      np.broadcast_to(feet[0], (n,) + feet[0].shape),
                                      end_rotations=np.broadcast_to(feet[1], (n,) + feet[1].shape))
    # Every quaternion written above is unit up to rounding; normalised like a new Clip's.
    rots[k0:] = quat.normalize(rots[k0:])
    return Clip.trusted(skel, fps, root, rots), w, alignment
