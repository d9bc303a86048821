"""Engagement: the gaze model (paper §8, Fig. 17) and its head/neck/eye animation.

Contract
--------
``plan_gaze(timeline, repetition=0, options=None) -> GazePlan`` (events only, no motion)
    ``timeline`` is a :class:`GazeTimeline`: the demonstration's clock (s) —
    ``start``, ``action_start``, ``stroke``, ``end`` — and ``head_rotation_deg`` φ,
    the head rotation the shift from the target to the observer needs (already
    limited by the placement model).  Events, in order, non-overlapping, covering
    [start, end]:

    ``floor``    while walking: a point on the floor ahead on the coming path;
    ``target``   from the action start (the hand starts moving);
    ``observer`` from ``stroke + Δt(φ)``: eye contact is reached at the stroke;
    ``target``   a re-glance after ``observer_s(k)``;
    ``observer`` after ``target_s(k)`` until the end.

    Durations decline over repeated demonstrations ``k`` of a sequence (paper §8:
    "gaze durations decline over time"): ``d(k) = max(d_min, d_0 · decline^k)``.

    Several observers (``timeline.observers``: the order in which to address them,
    indices into the observers given to ``apply_gaze``; see ``observer_order``): the
    first gets the eye contact at the stroke as above, then each of the others in turn
    (``GazeEvent.observer`` says which), each for ``max(min_observer_s, observer_s(k)/n)``
    but at most an equal share of the time left until ``end``, so every observer is
    addressed once before the demonstration ends; then the re-glance and the first
    observer again, as with one.

``observer_order(head, target, eyes, importance)`` — the order that minimises the
head travel target → o_1 → … → o_n (sum of the angles between successive gaze
directions seen from the head), found by brute force over the permutations; on a tie
the more important observer comes first.

``delta_t(phi_deg, options)`` — the delay between the stroke and the onset of the
gaze shift towards the observer::

    Δt(φ) = −τ_s − max(0, φ − φ_fov) / ω

    τ_s    = ``saccade_s`` (0.10 s): an eye saccade's duration; the eyes lead and land
             on the observer exactly at the stroke, so eye contact coincides with it.
    φ_fov  = ``fov_deg`` (30°): the eyes' comfortable range around the head
             direction — an observer farther than that from the target direction is
             outside the (central) field of view and cannot be reached by the eyes
             alone.
    ω      = ``head_speed_deg_s`` (150°/s): a typical mean head velocity in gaze
             shifts.  The head must turn by the excess angle before the eyes can land,
             so the shift starts earlier by excess/ω.

    Why this function: the paper reports Δt correlated with φ and negative when the
    observer is outside the field of view, explained by the time needed to rotate
    the head so that eye contact is synchronised with the stroke.  The linear
    excess term is exactly that explanation with constant head speed; inside the
    field of view only the saccade lead remains (−0.1 s, effectively synchronous).
    It is never positive because eye contact *at* the stroke is required.

``apply_gaze(clip, plan, target, observer_eye(s), roles, forward, ...) -> GazeResult``
    Rewrites only the neck, head and eye joints' local rotations of ``clip``:

    * gaze point per frame: eyes shift between event points in ``saccade_s``
      (smoothstep), the head in ``max(2 τ_s, angle/ω)`` so the head lags the eyes;
    * head aim: yaw/pitch of the head towards its (lagging) point; the pitch share is
      ``head_pitch_share`` capped at ``head_pitch_limit_deg``; during the action the
      yaw measured from the placement frame's +Z axis is limited to |φ|
      (``HeadLimit``: the Appendix A maximum head rotation), the limit easing in over
      the first head shift so it never jumps;
    * the rotation from the current head direction to the aim is split between the
      neck (``neck_share``) and the head;
    * the eyes then rotate in their head so that each eye's forward axis points at the
      gaze point exactly (vergence included), clamped at ``eye_limit_deg`` in the head.

    ``GazeResult`` gives the new clip and its FK (``world``: the input clip's FK,
    given as ``world`` or computed, with the neck's subtree and the eyes redone),
    per-frame head yaw from +Z and eye-in-head angle, the events, and ``contacts``: per
    observer event, the time (plan clock) the gaze is on that observer — the stroke for
    the first, else the first frame after the saccade at which every eye reaches its
    point within its limit (the event's last frame when none does).  The forward axes of
    head and eyes come from ``roles`` (``forward`` map, local axes; −Y for the built-in
    humanoid).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import quat
from .clip import Clip
from .kinematics import fk

__all__ = [
    "GazeOptions", "GazeTimeline", "GazeEvent", "GazePlan", "HeadLimit", "GazeResult",
    "GazeError", "GazeContact", "delta_t", "gaze_durations", "plan_gaze", "observer_order", "apply_gaze",
]


class GazeError(ValueError):
    """The gaze cannot be animated on this skeleton (missing head or eye joints)."""


@dataclass(frozen=True)
class GazeOptions:
    saccade_s: float = 0.10
    fov_deg: float = 30.0
    head_speed_deg_s: float = 150.0
    observer_s: float = 1.6        # first observer gaze of a sequence
    target_s: float = 0.8          # first target re-glance
    decline: float = 0.75          # per repeated demonstration
    min_observer_s: float = 0.5
    min_target_s: float = 0.3
    floor_lookahead_s: float = 1.5
    floor_min_distance: float = 1.5
    neck_share: float = 0.4
    head_pitch_share: float = 0.6
    head_pitch_limit_deg: float = 30.0
    eye_limit_deg: float = 60.0


@dataclass(frozen=True)
class GazeTimeline:
    start: float
    action_start: float
    stroke: float
    end: float
    head_rotation_deg: float = 0.0   # from the target to the first observer addressed
    observers: tuple = (0,)          # order in which the observers are addressed


@dataclass(frozen=True)
class GazeEvent:
    kind: str       # "floor", "target" or "observer"
    start: float
    end: float
    observer: int = 0   # which observer (index into apply_gaze's observers) an "observer" event addresses


@dataclass(frozen=True)
class GazeContact:
    """When the gaze is on the observer of an observer event (plan clock, seconds)."""

    observer: int
    time: float


@dataclass(frozen=True)
class GazePlan:
    events: tuple
    delta_t: float
    head_rotation_deg: float
    repetition: int
    observer_s: float
    target_s: float
    stroke: float | None = None   # the timeline's stroke (plan clock)


@dataclass(frozen=True)
class HeadLimit:
    """Head yaw limit of the placement model: |yaw − z_heading| ≤ |phi| (radians)."""

    z_heading: float
    phi: float


@dataclass(frozen=True)
class GazeResult:
    clip: Clip
    plan: GazePlan
    head_yaw_from_z_deg: np.ndarray   # (T,) signed
    eye_in_head_deg: np.ndarray       # (T,) largest of the two eyes
    gaze_points: np.ndarray           # (T, 3) where the eyes look
    contacts: tuple = ()              # GazeContact per observer event, in order
    world: tuple = ()                 # (positions (T, J, 3), rotations (T, J, 4)): FK of ``clip``


def delta_t(phi_deg: float, options: GazeOptions | None = None) -> float:
    """Δt (s) between the stroke and the gaze shift towards the observer (see the contract)."""
    o = options if options is not None else GazeOptions()
    excess = max(0.0, abs(float(phi_deg)) - o.fov_deg)
    return -o.saccade_s - excess / o.head_speed_deg_s


def gaze_durations(repetition: int, options: GazeOptions | None = None):
    """``(observer_s, target_s)`` for the ``repetition``-th demonstration of a sequence (0 first)."""
    o = options if options is not None else GazeOptions()
    f = o.decline ** max(0, int(repetition))
    return max(o.min_observer_s, o.observer_s * f), max(o.min_target_s, o.target_s * f)


def plan_gaze(timeline: GazeTimeline, repetition: int = 0, options: GazeOptions | None = None) -> GazePlan:
    o = options if options is not None else GazeOptions()
    tl = timeline
    dt = delta_t(tl.head_rotation_deg, o)
    obs_s, tgt_s = gaze_durations(repetition, o)
    t_obs = max(tl.start, tl.stroke + dt)
    t_tgt = min(max(tl.start, tl.action_start), t_obs)
    order = tuple(int(i) for i in tl.observers) or (0,)
    n = len(order)
    each = obs_s if n == 1 else min(max(o.min_observer_s, obs_s / n), max(tl.end - t_obs, 0.0) / n)
    cuts = [("floor", tl.start, 0), ("target", t_tgt, 0)]
    cuts += [("observer", t_obs + r * each, who) for r, who in enumerate(order)]
    cuts += [("target", t_obs + n * each, 0), ("observer", t_obs + n * each + tgt_s, order[0])]
    events = []
    for i, (kind, t0, who) in enumerate(cuts):
        t1 = cuts[i + 1][1] if i + 1 < len(cuts) else tl.end
        t0, t1 = min(t0, tl.end), min(t1, tl.end)
        if t1 - t0 > 1e-9 or (i == len(cuts) - 1 and not events):
            if events and events[-1].kind == kind and events[-1].observer == who:
                events[-1] = GazeEvent(kind, events[-1].start, t1, who)
            else:
                events.append(GazeEvent(kind, t0, t1, who))
    return GazePlan(tuple(events), dt, float(tl.head_rotation_deg), int(repetition), obs_s, tgt_s, float(tl.stroke))


def observer_order(head, target, eyes, importance=None) -> tuple:
    """Indices of ``eyes`` (n, 3) in the order of least head travel from ``target``,
    seen from ``head`` (see the contract); ties go to the more important first."""
    eyes = np.asarray(eyes, float).reshape(-1, 3)
    n = len(eyes)
    if n <= 1:
        return tuple(range(n))
    head = np.asarray(head, float)
    dirs = _unit(np.vstack([np.asarray(target, float)[None], eyes]) - head)
    ang = np.degrees(np.arccos(np.clip(dirs @ dirs.T, -1.0, 1.0)))   # 0 is the target
    w = np.ones(n) if importance is None else np.asarray(importance, float)
    best = None
    for perm in itertools.permutations(range(n)):
        stops = (0,) + tuple(p + 1 for p in perm)
        travel = float(sum(ang[a, b] for a, b in zip(stops, stops[1:])))
        # round the travel so permutations equal up to float noise tie on importance
        key = (round(travel, 6), tuple(-w[p] for p in perm), perm)
        if best is None or key < best:
            best = key
    return best[2]


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _smooth01(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _sweep(origin, p0, p1, s):
    """Points from ``p0`` to ``p1`` seen from ``origin``: the direction turns at a uniform
    angular rate (slerp) and the distance changes linearly, so a gaze shift sweeps evenly."""
    d0 = np.broadcast_to(p0, origin.shape) - origin
    d1 = np.broadcast_to(p1, origin.shape) - origin
    r0, r1 = np.linalg.norm(d0, axis=-1), np.linalg.norm(d1, axis=-1)
    u0, u1 = d0 / np.maximum(r0, 1e-9)[:, None], d1 / np.maximum(r1, 1e-9)[:, None]
    om = np.arccos(np.clip(np.sum(u0 * u1, -1), -1.0, 1.0))
    so = np.sin(om)
    small = so < 1e-6
    a = np.where(small, 1.0 - s, np.sin((1.0 - s) * om) / np.where(small, 1.0, so))
    b = np.where(small, s, np.sin(s * om) / np.where(small, 1.0, so))
    u = _unit(a[:, None] * u0 + b[:, None] * u1)
    return origin + u * ((1.0 - s) * r0 + s * r1)[:, None]


def _floor_points(root_xy, yaw, times, rows, t_walk_end, floor_z, o):
    """Floor point ahead for the frames ``rows`` (a slice): the root's position ``lookahead``
    later, at least ``floor_min_distance`` ahead along the heading (``yaw``: the root's, per
    frame; unwrapped from the first frame on, as over the whole clip)."""
    heading = np.unwrap(yaw[:rows.stop])[rows]
    xy = root_xy[rows]
    ahead_t = np.minimum(times[rows] + o.floor_lookahead_s, t_walk_end)
    xa = np.interp(ahead_t, times, root_xy[:, 0])
    ya = np.interp(ahead_t, times, root_xy[:, 1])
    d = np.stack([xa, ya], -1) - xy
    dist = np.linalg.norm(d, axis=-1)
    f = np.stack([np.cos(heading), np.sin(heading)], -1)
    short = dist < o.floor_min_distance
    d[short] = f[short] * o.floor_min_distance
    p = xy + d
    return np.c_[p, np.full(len(p), floor_z)]


@lru_cache(maxsize=64)
def _gaze_joints(parents: tuple, neck: int, head: int, eyes: tuple):
    """The joints the new neck, head and eye rotations move (skeleton structure only, so
    cached): ``(changed, hanging, at_eye)`` — the joints whose local rotations are rewritten
    (neck, head, eyes), then the FK still to redo once neck and head are posed, grouped by
    tree depth (each group's parents in an earlier group or among the joints already posed)
    as ``(positions' joints, their parents, rotations' joints, their parents)``: ``hanging``
    before the eyes are aimed (the neck's subtree below the head up to the eyes: the eyes'
    positions, not their rotations), ``at_eye`` after (the eyes' rotations, and what hangs
    below them)."""
    par = np.array(parents)
    moved = np.zeros(len(par), bool)
    at_eye = np.zeros(len(par), bool)
    moved[neck] = True
    at_eye[list(eyes)] = True
    for j in range(1, len(par)):                    # parents come before children
        moved[j] |= moved[par[j]]
        at_eye[j] |= at_eye[par[j]]
    is_eye = np.zeros(len(par), bool)
    is_eye[list(eyes)] = True
    hanging = moved & (~at_eye | is_eye)
    hanging[[neck, head]] = False
    depth = np.zeros(len(par), np.int64)
    for j in range(1, len(par)):
        depth[j] = depth[par[j]] + 1

    def by_depth(positions, rotations):
        out = []
        for d in range(int(depth.max()) + 1):
            p, r = np.flatnonzero(positions & (depth == d)), np.flatnonzero(rotations & (depth == d))
            if len(p) or len(r):
                out.append((p, par[p], r, par[r]))
        return tuple(out)
    return (np.array(sorted({neck, head, *eyes})), by_depth(hanging, hanging & ~is_eye),
            by_depth(at_eye & ~is_eye, at_eye))


def _fk_levels(skel, levels, pos, wrot, local):
    """FK of the joints of ``levels`` (``_gaze_joints``' groups) from their ``local``
    rotations, written into ``pos`` (n, J, 3) and ``wrot`` (n, J, 4)."""
    for group, par, rgroup, rpar in levels:
        if len(group):
            pos[:, group] = pos[:, par] + quat.rotate(wrot[:, par], skel.offsets[group])
        if len(rgroup):
            wrot[:, rgroup] = quat.mul(wrot[:, rpar], local[:, rgroup])


def _part_of_turn(q, t: float):
    """``quat.slerp(identity, q, t)`` (the same arithmetic) for unit quaternions ``q`` (n, 4)
    with w ≥ 0 (``quat.between``'s): no sign to settle, and the identity's terms are 1 and 0."""
    wa, wb = quat._slerp_weights(np.abs(q[:, 0]), t)
    out = q * wb[:, None]
    out[:, 0] += wa
    return quat.normalize(out)


def _sweep_point(origin, p0, p1, s):
    """:func:`_sweep` for one point: where a shift that started at ``p0`` has got to."""
    d0, d1 = p0 - origin, p1 - origin
    r0, r1 = math.sqrt(float(d0 @ d0)), math.sqrt(float(d1 @ d1))
    u0, u1 = d0 / max(r0, 1e-9), d1 / max(r1, 1e-9)
    om = math.acos(min(1.0, max(-1.0, float(u0 @ u1))))
    so = math.sin(om)
    if so < 1e-6:
        a, b = 1.0 - s, s
    else:
        a, b = math.sin((1.0 - s) * om) / so, math.sin(s * om) / so
    u = a * u0 + b * u1
    return origin + u / max(math.sqrt(float(u @ u)), 1e-12) * ((1.0 - s) * r0 + s * r1)


def apply_gaze(clip: Clip, plan: GazePlan, target_xyz, observer_eyes, roles: dict, forward: dict,
               limit: HeadLimit | None = None, walk_end: float | None = None,
               floor_z: float = 0.0, time_offset: float = 0.0,
               options: GazeOptions | None = None, frames=None, world=None,
               world_in_place: bool = False) -> GazeResult:
    """Animate neck, head and eyes of ``clip`` for ``plan`` (see the module contract).

    ``observer_eyes``: one eye point (3,) or one per observer (n, 3), indexed by the
    events' ``observer``.  ``time_offset``: the clip time of the plan's clock zero
    (sequences put several demonstrations on one clip).  ``frames``: optional slice of frames to rewrite
    (default all); other frames are returned unchanged.  ``world``: the FK of ``clip``
    (positions, rotations) when the caller has it (``coordination.Coordinated.world``);
    ``world_in_place``: the caller hands those arrays over, and (without ``frames``) they are
    updated in place into the result's FK (``GazeResult.world``) instead of copied.
    """
    o = options if options is not None else GazeOptions()
    skel = clip.skeleton
    need = ("head", "left_eye", "right_eye")
    for r in need[:1]:
        if r not in roles or not skel.has(roles[r]):
            raise GazeError(f"skeleton has no {r} joint (roles map: {roles.get(r)!r})")
    head = skel.index(roles["head"])
    neck = int(skel.parents[head])
    if neck < 0:
        raise GazeError("the head joint has no parent (neck)")
    eyes = [skel.index(roles[r]) for r in need[1:] if r in roles and skel.has(roles[r])]
    f_head = np.asarray(forward.get("head", (0.0, -1.0, 0.0)), float)
    f_eye = [np.asarray(forward.get(r, f_head), float) for r in need[1:] if r in roles and skel.has(roles[r])]
    changed, hanging, at_eye = _gaze_joints(tuple(skel.parents.tolist()), neck, head, tuple(eyes))

    T = clip.n_frames
    sel = np.arange(T) if frames is None else np.arange(T)[frames]
    n = len(sel)
    times = sel / clip.fps - time_offset
    world_pos, world_rot = fk(skel, clip.root_translation, clip.rotations) if world is None else world
    pos, wrot = (world_pos, world_rot) if frames is None else (world_pos[sel], world_rot[sel])
    t_walk = plan.events[0].end if walk_end is None else walk_end
    target = np.asarray(target_xyz, float)
    observers = np.asarray(observer_eyes, float).reshape(-1, 3)

    def points_of(ev, rows):
        if ev.kind == "floor":       # only the floor events' frames need the root's heading
            return _floor_points(pos[:, 0, :2], quat.yaw_of(wrot[:rows.stop, 0], skel.forward), times, rows,
                                 t_walk, floor_z, o)
        p = target if ev.kind == "target" else observers[ev.observer if len(observers) > 1 else 0]
        return np.broadcast_to(p, (rows.stop - rows.start, 3))

    # Gaze points for the eyes and (lagging) for the head.  Each event shifts them from where
    # the previous event left them (``_sweep_point`` at its last frame) onto its own point:
    # the per-event start points, durations and goals are gathered, then swept in one go.
    # The frames are in time order, so an event's frames are one run of rows.
    head_origin = pos[:, head]
    goal = np.empty((n, 3))
    from_eye = np.empty((n, 3))
    from_head = np.empty((n, 3))
    since = np.zeros(n)                    # time into the event
    head_shift = np.ones(n)                # the head's shift duration
    first = None                           # rows of the first event: no shift
    shift_rows = []                        # rows of the events after the first
    prev_eye = prev_head = None
    event_frames = []      # (event, its rows) for the contacts
    for ev in plan.events:
        lo = int(np.searchsorted(times, ev.start - 1e-9, "left"))       # times >= start
        hi = n if ev is plan.events[-1] else int(np.searchsorted(times, ev.end - 1e-9, "left"))
        if hi <= lo:
            continue
        rows = slice(lo, hi)
        event_frames.append((ev, rows))
        to = points_of(ev, rows)
        goal[rows] = to
        if prev_eye is None:
            first = rows
            prev_eye = prev_head = to[-1]
            continue
        o0 = head_origin[lo]
        d0, d1 = prev_head - o0, to[0] - o0
        cos = float(d0 @ d1) / max(math.sqrt(float(d0 @ d0)), 1e-12) / max(math.sqrt(float(d1 @ d1)), 1e-12)
        th = max(2.0 * o.saccade_s, math.degrees(math.acos(min(1.0, max(-1.0, cos)))) / o.head_speed_deg_s)
        shift_rows.append(rows)
        from_eye[rows] = prev_eye
        from_head[rows] = prev_head
        since[rows] = times[rows] - ev.start
        head_shift[rows] = th
        u = float(since[hi - 1])
        prev_eye = _sweep_point(head_origin[hi - 1], prev_eye, to[-1], float(_smooth01(u / o.saccade_s)))
        prev_head = _sweep_point(head_origin[hi - 1], prev_head, to[-1], float(_smooth01(u / th)))
    eye_pt = np.empty((n, 3))
    head_pt = np.empty((n, 3))
    if first is not None:
        eye_pt[first] = head_pt[first] = goal[first]
    if shift_rows:
        # One run of rows from the second event to the last (events neither overlap nor leave gaps).
        sh = slice(shift_rows[0].start, shift_rows[-1].stop)
        og, g = head_origin[sh], goal[sh]
        eye_pt[sh] = _sweep(og, from_eye[sh], g, _smooth01(since[sh] / o.saccade_s))
        head_pt[sh] = _sweep(og, from_head[sh], g, _smooth01(since[sh] / head_shift[sh]))

    # Head aim: yaw and (shared, capped) pitch towards the head's gaze point.
    d = head_pt - head_origin
    yaw = np.arctan2(d[:, 1], d[:, 0])
    pitch = np.arctan2(d[:, 2], np.linalg.norm(d[:, :2], axis=-1))
    pitch = np.clip(pitch * o.head_pitch_share, -math.radians(o.head_pitch_limit_deg),
                    math.radians(o.head_pitch_limit_deg))
    action_t = next((ev.start for ev in plan.events if ev.kind != "floor"), None)
    if limit is not None and action_t is not None:
        rel = np.angle(np.exp(1j * (yaw - limit.z_heading)))
        lim = abs(float(limit.phi))
        # Ease the limit in over the first head shift so the head never jumps.
        ease = _smooth01((times - action_t) / max(2.0 * o.saccade_s, 0.4))
        L = np.where(times < action_t, math.pi, lim + (math.pi - lim) * (1.0 - ease))
        yaw = limit.z_heading + np.clip(rel, -L, L)
    aim = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], -1)

    # Rotation from the current head direction onto the aim, shared by neck and head.
    cur = quat.rotate(wrot[:, head], f_head)
    R = quat.between(cur, aim)
    Rn = _part_of_turn(R, o.neck_share)
    W_neck = quat.mul(Rn, wrot[:, neck])
    W_head = quat.mul(R, wrot[:, head])
    rots = clip.rotations.copy()
    par_neck = int(skel.parents[neck])
    W_par = wrot[:, par_neck] if par_neck >= 0 else quat.identity(n)
    sub = rots if frames is None else rots[sel]        # the rewritten frames' rotations
    sub[:, neck] = quat.mul(quat.inv(W_par), W_neck)
    sub[:, head] = quat.mul(quat.inv(W_neck), W_head)

    # The new FK of these frames: neck and head as just aimed, then what hangs below them (the
    # eyes' positions; their rotations follow below).
    pos2, wrot2 = (pos, wrot) if world_in_place and world is not None and frames is None else \
        (pos.copy(), wrot.copy())
    wrot2[:, neck], wrot2[:, head] = W_neck, W_head
    pos2[:, head] = pos[:, neck] + quat.rotate(W_neck, skel.offsets[head])
    _fk_levels(skel, hanging, pos2, wrot2, sub)

    # Eyes: exact aim at the eye gaze point from each eye's new position.
    eye_err = np.zeros(n)
    eyes_reach = np.ones(n, bool)   # every eye reaches its gaze point within its limit
    lim_e = math.radians(o.eye_limit_deg)
    if eyes:
        # Neutral eye: its rest rotation under the (new) head; then the shortest turn onto
        # the gaze point, clamped at the anatomical limit.  Both eyes at once: (n, eyes, ·).
        rest = skel.rest_rotations[eyes]
        # The turn is found in the neutral eye's own frame (the gaze direction taken into it):
        # there it starts from the eye's forward axis, and the new local rotation is the rest
        # rotation followed by it.
        W_neutral = quat.mul(wrot2[:, skel.parents[eyes]], rest)
        f0 = np.array(f_eye)
        want = quat.rotate(quat.inv(W_neutral), _unit(eye_pt[:, None] - pos2[:, eyes]))
        ang = np.arccos(np.clip(np.sum(f0 * want, -1), -1.0, 1.0))
        Re = quat.between(np.broadcast_to(f0, want.shape), want)
        beyond = ang > lim_e
        if beyond.any():           # only there is the turn cut short (slerp at 1 is the turn)
            Re[beyond] = quat.slerp(quat.identity(int(beyond.sum())), Re[beyond], lim_e / ang[beyond])
        sub[:, eyes] = quat.mul(rest, Re)
        eye_err = np.degrees(np.minimum(ang, lim_e)).max(axis=1)
        eyes_reach = np.all(ang <= lim_e, axis=1)
    if frames is not None:
        rots[sel] = sub
    # Only these joints changed (so only their FK is redone); normalised as a new Clip would be
    # (the others are the input clip's, normalised already).
    rots[:, changed] = quat.normalize(quat.make_continuous(rots[:, changed], axis=0))
    out = Clip.trusted(skel, clip.fps, clip.root_translation, rots)
    _fk_levels(skel, at_eye, pos2, wrot2, rots if frames is None else rots[sel])
    if frames is None:
        pos3, wrot3 = pos2, wrot2
    else:
        pos3, wrot3 = world_pos.copy(), world_rot.copy()
        pos3[sel], wrot3[sel] = pos2, wrot2
    hf = quat.rotate(wrot2[:, head], f_head)
    head_yaw = np.arctan2(hf[:, 1], hf[:, 0])
    ref = limit.z_heading if limit is not None else 0.0
    head_rel = np.degrees(np.angle(np.exp(1j * (head_yaw - ref))))
    contacts = []
    first_observer = True
    for ev, rows in event_frames:
        if ev.kind != "observer":
            continue
        if first_observer:
            # the first observer event is the eye contact at the stroke (Δt leads it there)
            stroke = plan.stroke if plan.stroke is not None else ev.start - plan.delta_t
            t = stroke if ev.start <= stroke <= ev.end else float(times[rows.stop - 1])
        else:
            ok = np.flatnonzero((times[rows] >= ev.start + o.saccade_s - 1e-9) & eyes_reach[rows])
            t = float(times[rows.start + ok[0]] if ok.size else times[rows.stop - 1])
        first_observer = False
        contacts.append(GazeContact(ev.observer, t))
    return GazeResult(out, plan, head_rel, eye_err, eye_pt, tuple(contacts), (pos3, wrot3))
