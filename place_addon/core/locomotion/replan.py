"""Locomotion re-planned during the walk: continue from a walk step onto a new path (issue 11).

Contract
--------
``begin(locoset, path, start, goal, clearance=None, body_radius=0.0) -> Walk``
    The walk :func:`.synthesis.synthesize` makes for the same inputs (its regular mode:
    departure, walk steps, transition, arrival), kept with its pieces so it can be
    continued.  Paths where synthesis would step on the spot or use short-range clips
    give a Walk that cannot be continued (``pieces`` None).

``cut_after(walk, t, min_remaining_m) -> int | None``
    Index of the first walk or transition step ending at or after time ``t`` (s) — a touchdown, where
    one step hands over to the next — with at least ``min_remaining_m`` of the walk's
    route still ahead of it; None when there is none.

``resume(locoset, walk, cut, path, goal, clearance=None, body_radius=0.0) -> Walk``
    The walk up to the end of its piece ``cut`` is kept (it has been played); from that
    touchdown, with the foot that is due and the walker's speed, new walk steps follow
    ``path`` (which starts at that touchdown's root position, ``walk.pieces[cut].end()``)
    into a new transition and arrival ending exactly on ``goal``.  No new departure: the
    gait goes on.  The whole walk is assembled again from the same pieces up to the cut and
    the new ones after it, so joins are as smooth as in any planned walk; the played
    frames stay as they were except the step in progress, whose landing foot is planted
    again for the new next step.  ``Walk.splices`` lists every re-plan's cut frame with
    how much of the played walk changed (``prefix_root_cm``, ``prefix_rotation_deg`` the
    largest joint rotation difference, ``prefix_changed_from`` the first frame changed by
    more than ``CHANGED_DEG``; ``step_first`` the first frame of the step in progress and
    ``before_step_root_cm`` the root change before it, 0: those frames are kept as played).

Quality is measured on the result like any locomotion (``quality.measure``); the cut
frames are piece boundaries of the result's ``segments``, so the join metrics (root
speed jump, angular velocity jump) include them.

Built from the synthesis stages of :mod:`.synthesis` (arrival candidates, route, walk
steps, transition, assembly) — the same functions its ``synthesize`` runs — so a
re-planned walk has the same quality rules as a planned one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .. import quat
from .path import PathCurve
from .synthesis import (MAX_ATTEMPTS, MAX_WANDER, SHORT_PATH, LocomotionError,
                        LocomotionResult, _arrival_candidates, _attempt_good, _best_attempt,
                        _Ending, _Placed, _result, _route, _stop_may_help, _walk_to_arrival, synthesize)

__all__ = ["Walk", "begin", "cut_after", "resume", "CHANGED_DEG"]

CHANGED_DEG = 0.5       # a played frame whose joints turn by more than this counts as changed
# Pieces a walk can be cut after: walk steps and the transition's (blended walk steps; the
# transition may take several of the last steps).
_STEPS = ("walk", "transition")


@dataclass
class Walk:
    result: LocomotionResult
    pieces: list | None               # placed pieces in order (synthesis' ``_Placed``), or None
    path: np.ndarray                  # the route's polyline: walked part, then the current path
    splices: list = field(default_factory=list)   # [{"frame", "root_cm", "rotation_deg"}]


def _mean_step(locoset):
    return float(np.median([p.length for p in locoset.steps]))


def begin(locoset, path, start, goal, clearance=None, body_radius: float = 0.0) -> Walk:
    path = np.asarray(path, dtype=float)
    length = float(np.sum(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1))) if len(path) > 1 else 0.0
    mean_step = _mean_step(locoset)
    best = None
    if length >= SHORT_PATH:
        curve = PathCurve(path)
        start, goal = tuple(map(float, start)), tuple(map(float, goal))
        best = _best_attempt(locoset, curve, start, goal, mean_step, clearance, body_radius)
    if best is None or not _attempt_good(best):
        # Short or awkward: synthesis' own choice (short range, bent arrival); not continued.
        return Walk(synthesize(locoset, path, start, goal, clearance, body_radius), None, path)
    _, dep, steps, trans, end, arr = best[:6]
    placed = [dep] + steps + trans + [_Placed(arr.piece, end, arr.r, kind="arrival")]
    return Walk(_result(locoset, placed, goal, "regular", curve, [], clearance, body_radius), placed, path)


def cut_after(walk: Walk, t: float, min_remaining_m: float):
    if walk.pieces is None:
        return None
    fps = walk.result.clip.fps
    curve = PathCurve(walk.path)
    for k, (kind, _, _, last) in enumerate(walk.result.segments):
        if kind not in _STEPS or last / fps < t - 1e-9:
            continue
        s, _ = curve.project(np.array(walk.pieces[k].end()[:2]))
        if curve.length - float(s) >= min_remaining_m:
            return k
        return None
    return None


def _continue(locoset, last, curve, goal, mean_step, clearance, need, rank_clearance):
    """Like synthesis' departure/arrival attempts with the walk step ``last`` in place of the
    departure: the best attempt ``(score, last, steps, trans, end, arr, miss, miss_h, wander,
    limbs)`` or None.  As there, an arrival whose walk no transition is predicted to end
    (:meth:`~.synthesis._Ending.may_land`) waits until the others are tried (on the moving
    target a re-plan's first arrival was solved, missed by 10 cm, and the second landed)."""
    arrs = _arrival_candidates(locoset, curve, goal, 6, rank_clearance, need)
    corridor = (curve, clearance, need) if clearance is not None else None
    best = None
    waiting = []
    for _, arr, s_arr in [a for a in arrs if a[2] > 0.8 * mean_step][:MAX_ATTEMPTS]:
        route = _route(curve, last, 0.0, arr, s_arr, locoset)
        # As synthesis does: the walk's ending planned for the transition's foot.
        walk = _Ending(locoset, curve, route, last, 0.0, arr, mean_step, clearance, need, corridor,
                       arr.piece.lead_in)
        if not walk.may_land():
            waiting.append((route, arr, walk))
            continue
        best, good = _arrival_attempt(locoset, curve, route, last, arr, mean_step, clearance, need, corridor,
                                      walk, best)
        if good:
            return best
    for route, arr, walk in waiting:
        best, good = _arrival_attempt(locoset, curve, route, last, arr, mean_step, clearance, need, corridor,
                                      walk, best)
        if good:
            return best
    return best


def _arrival_attempt(locoset, curve, route, last, arr, mean_step, clearance, need, corridor, walk, best):
    """The better of ``best`` (or None) and the attempt of ``walk`` (an :class:`~.synthesis._Ending`
    onto ``arr``), walked again with the legacy stop about two steps before the entry when
    that misses in a way it may fix; and whether an attempt was good.  As in synthesis'
    ``_attempt_pair``, the legacy walk continues from where the planned ending began, and is
    not walked when it never began (the legacy walk would be the same)."""
    tried = [walk.attempt()]
    if not _attempt_good(tried[0]) and _stop_may_help(tried[0]) and walk.began is not None:
        tried.append(_walk_to_arrival(locoset, curve, route, last, 0.0, arr, mean_step, clearance, need,
                                      corridor, None, {"began": walk.began}))
    for attempt in tried:
        if best is None or attempt[0] < best[0]:
            best = attempt
    return best, any(_attempt_good(a) for a in tried)


def _walked_path(walk: Walk, cut_xy) -> np.ndarray:
    """The previous route up to the point nearest the cut, ending at the cut."""
    curve = PathCurve(walk.path)
    s, _ = curve.project(np.asarray(cut_xy, float))
    pts = [p for p, si in zip(curve.points, curve.s) if si < float(s) - 1e-6]
    return np.array(pts + [np.asarray(cut_xy, float)])


def resume(locoset, walk: Walk, cut: int, path, goal, clearance=None, body_radius: float = 0.0) -> Walk:
    if walk.pieces is None or walk.result.segments[cut][0] not in _STEPS:
        raise LocomotionError("a re-plan continues from a walk or transition step of a regular walk")
    path = np.asarray(path, dtype=float)
    last = walk.pieces[cut]
    here = last.end()
    if math.hypot(path[0, 0] - here[0], path[0, 1] - here[1]) > 0.05:
        raise LocomotionError("the new path must start where the walk is cut")
    goal = tuple(float(v) for v in goal)
    curve = PathCurve(path)
    mean_step = _mean_step(locoset)
    best = _continue(locoset, last, curve, goal, mean_step, clearance, body_radius, clearance)
    if clearance is not None and (best is None or not _attempt_good(best)):
        fit = _continue(locoset, last, curve, goal, mean_step, clearance, body_radius, None)
        if fit is not None and (best is None or fit[0] < best[0]):
            best = fit
    if best is None:
        raise LocomotionError(f"no arrival fits the {curve.length:.2f} m left from the re-plan point")
    _, _, steps, trans, end, arr, miss, miss_h, wander, _ = best
    warnings = []
    if miss > 0.05 or wander > MAX_WANDER:
        warnings.append(f"re-planned transition misses the arrival by {miss * 100:.1f} cm / "
                        f"{math.degrees(miss_h):.1f}°; the arrival is bent to absorb it")
    placed = walk.pieces[:cut + 1] + steps + trans + [_Placed(arr.piece, end, arr.r, kind="arrival")]
    route = np.concatenate([_walked_path(walk, here[:2]), path[1:]])
    res = _result(locoset, placed, goal, "regular", PathCurve(route), warnings, clearance, body_radius)
    frame = walk.result.segments[cut][3]
    res = replace(res, clip=_keep_played(walk.result.clip, res.clip, walk.result.segments[cut][2], frame))
    step_first = walk.result.segments[cut][2]
    root_cm, rot_deg, first = _prefix_change(walk.result.clip, res.clip, frame)
    before_cm, _, _ = _prefix_change(walk.result.clip, res.clip, step_first - 1)
    splices = walk.splices + [{"frame": int(frame), "prefix_root_cm": root_cm, "prefix_rotation_deg": rot_deg,
                               "prefix_changed_from": first, "step_first": int(step_first),
                               "before_step_root_cm": before_cm}]
    return Walk(res, placed, route, splices)


def _keep_played(played, new, first: int, frame: int):
    """``new`` with the frames before the step in progress (``first``) as they were played.
    The body repair runs over the whole re-assembled walk and may shift those frames by a
    centimetre; across the step in progress (``first`` … ``frame``) the motion eases from the
    played one into the new one, so no frame jumps."""
    root = new.root_translation.copy()
    rots = new.rotations.copy()
    root[:first] = played.root_translation[:first]
    rots[:first] = played.rotations[:first]
    n = frame - first + 1
    w = _smooth((np.arange(n) + 1.0) / (n + 1.0))
    root[first:frame + 1] = (1.0 - w)[:, None] * played.root_translation[first:frame + 1] + \
        w[:, None] * new.root_translation[first:frame + 1]
    rots[first:frame + 1] = quat.slerp(played.rotations[first:frame + 1], new.rotations[first:frame + 1],
                                       w[:, None])
    return new.replace(root_translation=root, rotations=rots)


def _smooth(x):
    return x * x * (3.0 - 2.0 * x)


def _prefix_change(played, new, frame: int):
    """How much of the played walk the re-plan changed, up to the cut: the largest root
    distance (cm) and joint rotation difference (degrees), and the first frame that
    differs by more than ``CHANGED_DEG`` (the step in progress, whose planted foot is
    re-planted for the new next step), or ``frame + 1`` when none does."""
    a, b = played.rotations[:frame + 1], new.rotations[:frame + 1]
    w = np.abs(np.sum(a * b, axis=-1))
    angle = np.degrees(2.0 * np.arccos(np.clip(w, 0.0, 1.0))).max(axis=1)
    root = np.linalg.norm(played.root_translation[:frame + 1] - new.root_translation[:frame + 1], axis=1) * 100.0
    changed = np.flatnonzero(angle > CHANGED_DEG)
    return float(root.max()), float(angle.max()), int(changed[0]) if len(changed) else frame + 1
