"""Arm-swing reduction in narrow places: the hands are tucked in where they would swing
into an obstacle (issue 6: the body stays inside the corridor the planner verified).

Contract
--------
``tuck_arms(clip, locoset, clearance, slack) -> Clip``

The planner verifies a corridor for a body of ``body_radius`` (the shoulders); a
walking hand swings wider than that, and where it would come close to an obstacle the
final clearance repair has to push the whole body sideways, out of the corridor.
People tuck their arms in such places instead.  Per arm and frame:

1. **Room** — the arm's capsules (upper arm to the finger tips, from
   :func:`~place_addon.core.metrics.body_capsules`), sampled at their ends and
   middles, are read in the clearance field; the arm's room is the least clearance
   minus the capsule's radius and ``slack`` (the margin the clearance repair keeps,
   synthesis' ``CAPSULE_SLACK``).
2. **Tucked pose** — analytical two-bone IK moves the wrist to a point fixed in the
   body's heading frame below, ahead of and inside the shoulder (``TUCK_TARGET``, in
   arm lengths), the elbow bending backwards (the elbow's pole is the body's back), the
   hand keeping its pose relative to the forearm.  Only the shoulder's and the elbow's
   local rotations change: legs, feet, root and torso are untouched.
3. **Weight** — where the room is below ``TUCK_ROOM`` and the tucked pose has more,
   the share of the tuck that brings it to ``TUCK_ROOM`` (room changes nearly
   linearly along the blend); nothing elsewhere, so open walks are returned unchanged
   (the same object).  The weight is spread to ``2 σ`` around each frame, smoothed
   with a Gaussian (σ = ``TUCK_EASE_S / 4``: the tuck eases in and out over about
   ``TUCK_EASE_S``), and faded to zero over ``TUCK_EASE_S`` at the first and last
   frames, which join other motion.  Where the blend would leave the arm tight and
   tighter than its swing (an obstacle ahead, or a blend passing nearer than both
   poses), the weight is eased out the same way: the tuck never takes an arm towards
   an obstacle.
4. **Blend** — the shoulder and elbow rotations are slerped from the input towards the
   tucked pose by the weight.

Synthesis calls it on a walk before its clearance repair and again after each further
push of it (elsewhere after each push).  Arms are found by
:func:`~place_addon.core.importer.find_roles` (wrists and shoulders, by names or
topology), so the built-in skeleton and imported captures (CMU) both work; a skeleton
without recognisable arms is returned unchanged.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from .. import metrics, quat
from ..clip import Clip
from ..importer import find_roles
from ..kinematics import fk_levels_componentwise
from ..skeleton import UP

__all__ = ["tuck_arms", "arm_chains", "arm_reach", "TUCK_ROOM", "TUCK_EASE_S"]

TUCK_ROOM = 0.08         # m: an arm with less room than this beyond its slack is tucked in
TUCK_EASE_S = 0.5        # s over which a tuck eases in and out (5 % to 95 %: about 0.4 s)
#: Wrist target of the tucked arm relative to the shoulder, in arm lengths (upper arm plus
#: forearm) along the body's forward, inward and downward directions: the hand held in
#: front of the thigh, the elbow bent about 80° (for equal upper arm and forearm).
TUCK_TARGET = (0.30, 0.15, 0.70)
_MIN_GAIN = 0.005        # m: a tuck that wins less room than this is not worth the motion
_REACH_EVERY = 3         # frames between the library poses sampled for the arms' reach
_REACH_MARGIN = 0.05     # m added to the arms' sampled reach (between samples, blends)


class ArmChain:
    """One arm: ``shoulder``, ``elbow``, ``wrist`` joint indices, ``side`` (+1 left, −1
    right), the capsules hanging from the shoulder (``parents``, ``children``, ``radii``)
    and the upper arm and forearm lengths."""

    def __init__(self, skeleton, shoulder, elbow, wrist, side, capsules):
        self.shoulder, self.elbow, self.wrist, self.side = shoulder, elbow, wrist, side
        rest, _ = skeleton.rest_world()
        self.upper = float(np.linalg.norm(rest[elbow] - rest[shoulder]))
        self.lower = float(np.linalg.norm(rest[wrist] - rest[elbow]))
        self.parents, self.children, self.radii = capsules
        # The joints below the shoulder that lead to a capsule end: those that turn rigidly
        # with the upper arm (about the shoulder) and with the forearm (about the elbow: the
        # elbow and the joints below it) when only the shoulder's and the elbow's local
        # rotations change.
        below = sorted({j for c in self.children for j in skeleton.chain(int(c))
                        if shoulder in skeleton.chain(j)})
        self.with_upper = np.array([j for j in below if j != shoulder and elbow not in skeleton.chain(j)],
                                   np.int64)
        self.with_forearm = np.array([j for j in below if elbow in skeleton.chain(j)], np.int64)


def _elbow_of(skeleton, wrist, shoulder):
    """The lowest joint at the elbow: the first ancestor of the wrist away from it (a rig's
    twist joints share a position with the joint they twist)."""
    rest, _ = skeleton.rest_world()
    chain = skeleton.chain(wrist)
    between = chain[chain.index(shoulder) + 1:-1]
    for j in reversed(between):
        if np.linalg.norm(rest[j] - rest[wrist]) > 1e-3:
            return j
    return -1


def arm_chains(skeleton) -> tuple:
    """The skeleton's two arms as :class:`ArmChain` (left first), or () when find_roles
    finds no arms (or an arm without a joint between the shoulder and the wrist)."""
    cache = skeleton.__dict__.get("_arm_chains")
    if cache is not None:
        return cache
    out = ()
    try:
        roles = find_roles(skeleton)
    except ValueError:
        roles = None
    if roles is not None and min(roles.left_wrist, roles.right_wrist,
                                 roles.left_shoulder, roles.right_shoulder) >= 0:
        par, chi, rad = metrics.body_capsules(skeleton)
        arms = []
        for side, shoulder, wrist in ((1.0, roles.left_shoulder, roles.left_wrist),
                                      (-1.0, roles.right_shoulder, roles.right_wrist)):
            elbow = _elbow_of(skeleton, wrist, shoulder)
            if elbow < 0:
                return ()
            below = np.array([shoulder in skeleton.chain(int(p)) for p in par], bool)
            arms.append(ArmChain(skeleton, shoulder, elbow, wrist, side,
                                 (par[below], chi[below], rad[below])))
        out = tuple(arms)
    object.__setattr__(skeleton, "_arm_chains", out)    # the skeleton's arrays are read-only
    return out


def arm_reach(locoset, arms) -> float:
    """How far (m, on the floor) any arm joint gets from the root in the library's pieces
    (every ``_REACH_EVERY``-th frame), plus ``_REACH_MARGIN``.  Blends, bends and tucks of
    these poses reach no farther, so a frame whose root has more clearance than this plus
    the arm's need and ``TUCK_ROOM`` has no arm to tuck: open walks are passed without
    forward kinematics.  Computed once per locomotion set."""
    cache = locoset.__dict__.setdefault("_arm_reach", {})
    if "v" not in cache:
        clips = [p.clip for p in locoset._pieces()]
        root = np.concatenate([c.root_translation[::_REACH_EVERY] for c in clips])
        rotations = np.concatenate([c.rotations[::_REACH_EVERY] for c in clips])
        P, _, _ = _arm_fk(locoset.skeleton, root, rotations, arms)
        pos = P.transpose(2, 1, 0)
        joints = np.unique(np.concatenate([np.concatenate([arm.parents, arm.children]) for arm in arms]))
        cache["v"] = float(np.max(np.linalg.norm(pos[:, joints, :2] - root[:, None, :2], axis=-1))) \
            + _REACH_MARGIN
    return cache["v"]


# Forward kinematics here is component-major (kinematics.fk_levels_componentwise): world
# positions P (3, J, T), world rotations Q (4, J, T) and local rotations R (4, J, T).
def _arm_fk(skel, root_translation, rotations, arms):
    """World positions P (3, J, T) and rotations Q (4, J, T) of the joints from the root down
    to the arms' capsule ends (others zero), and the local ``rotations`` as R (4, J, T)."""
    levels = skel.__dict__.get("_arm_fk_levels")
    if levels is None:
        joints = sorted({j for arm in arms for c in arm.children for j in skel.chain(int(c))})
        depth = {j: len(skel.chain(j)) for j in joints}
        levels = [np.array([j for j in joints if depth[j] == d]) for d in range(2, max(depth.values()) + 1)]
        object.__setattr__(skel, "_arm_fk_levels", levels)
    T, J = rotations.shape[:2]
    R = np.ascontiguousarray(rotations.transpose(2, 1, 0))
    P, Q = np.zeros((3, J, T)), np.zeros((4, J, T))
    P[:, 0], Q[:, 0] = root_translation.T, R[:, 0]
    fk_levels_componentwise(skel, P, Q, R, levels)
    return P, Q, R


def _arm_rooms(skel, P, Q, arms, clearance, slack, turned):
    """The ``arms``' rooms (see :func:`_rooms`) with their shoulder and elbow local rotations
    set to ``turned`` (per arm two (T, 4)), from the FK ``P``/``Q`` of the same frames
    (the arms turned by :func:`_turned`)."""
    return _rooms(_turned(skel, P, Q, arms, turned), arms, clearance, slack)


def _turned(skel, P, Q, arms, turned):
    """The joints' positions (3, J, T) of the FK ``P``/``Q`` with the ``arms``' shoulder and
    elbow local rotations set to ``turned`` (per arm two (T, 4); other arms as in ``P``).
    Only those two rotations change, so the joints between the shoulder and the elbow turn
    rigidly with the upper arm about the shoulder and the others below the shoulder with the
    forearm about the elbow: two rotations per arm instead of forward kinematics of the arm
    level by level (the same positions to rounding)."""
    P = P.copy()
    for arm, (upper, lower) in zip(arms, turned):
        s, e = arm.shoulder, arm.elbow
        # The upper arm's turn: the shoulder's new world rotation times its old one's inverse.
        turn_upper = _qmul(_qmul(Q[:, skel.parents[s]], upper.T), _qconj(Q[:, s]))
        S, E = P[:, s], P[:, e]
        elbow_at = S + _qrotate(turn_upper, E - S)
        turn_forearm = _qmul(_qmul(_qmul(turn_upper, Q[:, skel.parents[e]]), lower.T), _qconj(Q[:, e]))
        if len(arm.with_upper):
            P[:, arm.with_upper] = S[:, None] + _qrotate(turn_upper[:, None], P[:, arm.with_upper] - S[:, None])
        P[:, arm.with_forearm] = elbow_at[:, None] + _qrotate(turn_forearm[:, None],
                                                              P[:, arm.with_forearm] - E[:, None])
    return P


# Quaternions and vectors component-major here: (4, …) and (3, …), the components first
# (written into one array: np.stack costs more than the arithmetic at these sizes).
def _qmul(a, b):
    """Hamilton product ``a * b`` (:func:`quat.mul`'s terms)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    w = aw * bw - ax * bx - ay * by - az * bz
    out = np.empty((4,) + w.shape)
    out[0] = w
    out[1] = aw * bx + ax * bw + ay * bz - az * by
    out[2] = aw * by - ax * bz + ay * bw + az * bx
    out[3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def _qconj(q):
    out = -q
    out[0] = q[0]
    return out


def _qrotate(q, v):
    """Vectors ``v`` rotated by unit quaternions ``q`` (:func:`quat.rotate`'s terms)."""
    w, x, y, z = q
    vx, vy, vz = v
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    x_out = vx + w * tx + (y * tz - z * ty)
    out = np.empty((3,) + x_out.shape)
    out[0] = x_out
    out[1] = vy + w * ty + (z * tx - x * tz)
    out[2] = vz + w * tz + (x * ty - y * tx)
    return out


@lru_cache(maxsize=64)
def _arms_capsules(arms, slack):
    """The ``arms``' capsule parents and children, each sample's need (heads, tails, middles:
    radius plus ``slack``) and where each arm's capsules start."""
    parents = np.concatenate([arm.parents for arm in arms])
    children = np.concatenate([arm.children for arm in arms])
    need = np.tile(np.concatenate([arm.radii for arm in arms]) + slack, 3)
    starts = np.cumsum([0] + [len(arm.parents) for arm in arms[:-1]])
    return parents, children, need, starts


def _rooms(P, arms, clearance, slack):
    """Per arm and frame (A, T): the arm's least clearance beyond its capsules' radii and
    ``slack``, every arm's capsules read in one call."""
    parents, children, need, starts = _arms_capsules(tuple(arms), float(slack))
    a, b = P[:2, parents], P[:2, children]                                         # (2, B, T)
    pts = np.concatenate([a, b, 0.5 * (a + b)], axis=1)                            # (2, 3B, T)
    room = clearance(np.moveaxis(pts, 0, -1)) - need[:, None]                      # (3B, T)
    room = np.min(room.reshape(3, len(parents), -1), axis=0)                       # (B, T)
    return np.minimum.reduceat(room, starts, axis=0)


def _tucked_rotations(skel, P, Q, arms, heading):
    """Per arm, the local rotations (T, 4) of its shoulder and elbow solved so the wrist
    reaches the tucked target (two-bone IK, elbow bent backwards); the arms are solved
    together (arrays (A, T, ·)), each with its own lengths."""
    def joints(name):
        return P[:, [getattr(arm, name) for arm in arms]].transpose(1, 2, 0)        # (A, T, 3)

    def per_arm(value):
        return np.array([value(arm) for arm in arms])[:, None]                      # (A, 1)

    S, E, W = joints("shoulder"), joints("elbow"), joints("wrist")
    T = len(heading)
    forward = np.stack([np.cos(heading), np.sin(heading), np.zeros(T)], -1)
    left = np.stack([-np.sin(heading), np.cos(heading), np.zeros(T)], -1)
    f, i, d = TUCK_TARGET
    inward = per_arm(lambda arm: i * arm.side)[..., None]
    length = per_arm(lambda arm: arm.upper + arm.lower)
    goal = S + length[..., None] * (f * forward - inward * left - d * UP[None])
    to_goal = goal - S
    dist = np.clip(np.linalg.norm(to_goal, axis=-1), per_arm(lambda arm: abs(arm.upper - arm.lower) + 1e-6),
                   per_arm(lambda arm: 0.999 * (arm.upper + arm.lower)))
    u = to_goal / np.linalg.norm(to_goal, axis=-1, keepdims=True)
    pole = -forward - u * np.sum(-forward * u, axis=-1, keepdims=True)
    pole /= np.maximum(np.linalg.norm(pole, axis=-1, keepdims=True), 1e-9)
    cos_h = np.clip((per_arm(lambda arm: arm.upper ** 2) + dist ** 2 - per_arm(lambda arm: arm.lower ** 2))
                    / (per_arm(lambda arm: 2.0 * arm.upper) * dist), -1.0, 1.0)
    sin_h = np.sqrt(1.0 - cos_h ** 2)
    E_new = S + per_arm(lambda arm: arm.upper)[..., None] * (cos_h[..., None] * u + sin_h[..., None] * pole)
    W_new = S + dist[..., None] * u
    d_upper = quat.between(E - S, E_new - S)
    d_lower = quat.between(quat.rotate(d_upper, W - E), W_new - E_new)

    def world(js):
        return Q[:, list(js)].transpose(1, 2, 0)                                   # (A, T, 4)

    a, b = [arm.shoulder for arm in arms], [arm.elbow for arm in arms]
    parent_a, parent_b = skel.parents[a], skel.parents[b]
    # Joints between shoulder and elbow (twist segments) turn rigidly with the upper arm.
    upper = quat.mul(quat.inv(world(parent_a)), quat.mul(d_upper, world(a)))
    lower = quat.mul(quat.inv(quat.mul(d_upper, world(parent_b))),
                     quat.mul(d_lower, quat.mul(d_upper, world(b))))
    upper, lower = quat.make_continuous(upper, axis=1), quat.make_continuous(lower, axis=1)
    return [(upper[k], lower[k]) for k in range(len(arms))]


def _ease_frames(fps) -> int:
    """How far (frames) :func:`_ease` carries a raw weight: its spread plus the Gaussian's reach."""
    sigma = TUCK_EASE_S / 4.0 * fps
    return int(round(2.0 * sigma)) + int(4.0 * sigma + 0.5)


def _ease(raw, fps):
    """Raw per-frame weights (T,) spread over 2 σ and Gaussian-smoothed, at most 1."""
    sigma = TUCK_EASE_S / 4.0 * fps
    spread = maximum_filter1d(raw, 2 * int(round(2.0 * sigma)) + 1, mode="nearest")
    return np.minimum(gaussian_filter1d(spread, sigma, mode="nearest", truncate=4.0) / 0.95, 1.0)


def _end_fade(n_frames, fps):
    """Weights (T,) rising from 0 at the first and last frames to 1 over ``TUCK_EASE_S``."""
    t = np.arange(n_frames) / fps
    u = np.clip(np.minimum(t, t[-1] - t) / TUCK_EASE_S, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _blend(rotations, tucked, w, arm):
    """The arm's shoulder and elbow local rotations (two (T, 4)) slerped from ``rotations``
    (T, J, 4) towards ``tucked`` (two (T, 4)) by ``w``."""
    return tuple(quat.slerp(rotations[:, j], to, w) for j, to in zip((arm.shoulder, arm.elbow), tucked))


def tuck_arms(clip, locoset, clearance, slack: float):
    """See the module contract; ``clip`` itself when no arm needs tucking."""
    skel = clip.skeleton
    arms = arm_chains(skel)
    if not arms or clip.n_frames < 3 or clearance is None:
        return clip
    T = clip.n_frames
    need = max(float(np.max(arm.radii)) for arm in arms) + slack
    root_clearance = clearance(clip.root_translation[:, :2])
    near = root_clearance - arm_reach(locoset, arms) - need < TUCK_ROOM
    if not near.any():
        return clip
    # Every step below is per frame: forward kinematics and IK only where they can matter.
    # A tight frame is near, and its eased weight reaches ``_ease_frames`` around it: one FK
    # pass over the near frames and that reach serves the rooms and the tucked pose (FK is
    # per frame, so the subset changes no number; one call costs about what two do).
    ease = 2 * _ease_frames(clip.fps) + 1
    reach = maximum_filter1d(near, ease)
    fk_frames = np.flatnonzero(reach)
    P_all, Q_all, _ = _arm_fk(skel, clip.root_translation[fk_frames], clip.rotations[fk_frames], arms)
    slot = np.full(T, -1)
    slot[fk_frames] = np.arange(len(fk_frames))
    frames = np.flatnonzero(near)
    room = np.full((len(arms), T), np.inf)
    room[:, frames] = _rooms(P_all[..., slot[frames]], arms, clearance, slack)
    tight = room < TUCK_ROOM
    if not tight.any():
        return clip
    # The frames a tight frame's weight reaches once eased, where the tucked pose is solved.
    support = np.flatnonzero(maximum_filter1d(tight.any(axis=0), ease))
    P, Q = P_all[..., slot[support]], Q_all[..., slot[support]]
    local = clip.rotations[support]
    heading = quat.yaw_of(local[:, 0], skel.forward)
    # Every step below is done for the tight arms together.
    rows = [k for k in range(len(arms)) if tight[k].any()]
    tight_arms = [arms[k] for k in rows]
    tucked = _tucked_rotations(skel, P, Q, tight_arms, heading)
    # The tucked pose's room is what a tight frame gains by it: read on those frames only.
    judged = tight[rows][:, support].any(axis=0)
    tucked_room = np.full((len(rows), len(support)), np.inf)
    tucked_room[:, judged] = _arm_rooms(skel, P[..., judged], Q[..., judged], tight_arms,
                                        clearance, slack, [(u[judged], l[judged]) for u, l in tucked])
    fade = _end_fade(T, clip.fps)
    weights = {}
    for n, k in enumerate(rows):
        at = tight[k, support]
        untucked, gain = room[k], np.zeros(T)
        gain[support[at]] = tucked_room[n, at] - untucked[support[at]]
        raw = np.where(tight[k] & (gain > _MIN_GAIN),
                       np.clip((TUCK_ROOM - untucked) / np.maximum(gain, _MIN_GAIN), 0.0, 1.0), 0.0)
        if raw.any():
            weights[n] = _ease(raw, clip.fps) * fade
    if not weights:
        return clip
    moving = list(weights)
    blended = [_blend(local, tucked[n], weights[n][support], tight_arms[n]) for n in moving]
    blended_room = _arm_rooms(skel, P, Q, [tight_arms[n] for n in moving], clearance, slack,
                                          blended)
    rots = clip.rotations.copy()
    for m, n in enumerate(moving):
        arm, w, untucked = tight_arms[n], weights[n], room[rows[n]]
        # Never towards an obstacle: where the blend would leave the arm tight and tighter
        # than its swing (an obstacle ahead, or a blend passing nearer than both poses),
        # the tuck is eased out again around those frames.
        worse = np.zeros(T)
        worse[support] = (blended_room[m] < TUCK_ROOM) & (blended_room[m] < untucked[support] - 1e-3)
        if worse.any():
            eased = w * (1.0 - _ease(worse, clip.fps))
            w = eased
            blended[m] = _blend(local, tucked[n], w[support], arm)
        rots[support, arm.shoulder], rots[support, arm.elbow] = blended[m]
    # Only shoulders and elbows changed, to slerps (normalised): the rest is the clip's.
    out = Clip.trusted(skel, clip.fps, clip.root_translation, rots)
    return out
