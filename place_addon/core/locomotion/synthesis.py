"""Locomotion synthesis along a planned path (paper §5).

Contract
--------
``synthesize(locoset, path, start, goal, clearance=None, body_radius=0) -> LocomotionResult``

Inputs: a :class:`~.pieces.LocomotionSet` (prepared library), the path as a
floor polyline from the start position to the goal position (navigation's
any-angle path), the start pose and the goal pose as ``(x, y, heading)``
(heading in radians, counter-clockwise from +X, the root's facing), and
optionally a clearance field (floor points → distance to walking obstacles,
e.g. :class:`~.path.GridClearance`) with the root's required clearance.

Stages, each written below as one function:

1. **Short range first on short paths** — below ``SHORT_PATH`` metres the
   short-range stepping clips sharing a step pattern are blended by inverse
   blending and deformed onto the goal (stage 4); used when they land within
   ``SHORT_CORRECTION``.  When stepping straight to the goal would cut an
   obstacle's corner, moves are chained through the path's corners instead
   (each clear, each ending standing on a corner facing along the path).
2. **Departure and arrival** — every departure clip, bent by a grid of
   deformations, is placed at the exact start pose; every arrival clip is
   placed so its last frame is the exact goal pose and its deformation moves
   its first frame.  Pairs whose exit and entry lie near the path, facing
   along it, clear of obstacles, with room between them, are ranked.
3. **Walk steps** — from the departure's exit, walk-cycle steps (each cycle
   split at the other foot's touchdown), at full or slightly shortened stride
   (``WALK_STRIDES``, for tight corners), are chosen one at a time along a
   route that follows the path through its corners and turns into the
   arrival's entry: each touchdown aims at the path plus the gait's sway and
   yaw at that foot, keeps the speed steady, keeps the root clear and the
   touchdown and the step's middle inside the corridor (no farther from the
   planned path than its clearance minus ``body_radius``); the best few are
   screened for the swinging limbs (hands, knees, feet, toes) against
   obstacles and scored again with the step that could follow.  Only the path
   just ahead is searched, so a step costs the same on any path length.  The
   last few steps may be planned for the transition: stopped where its step
   count, even or odd to land on the arrival's foot, covers the rest with
   strides near full length (:func:`_ending_cost`).
4. **Transition** — one or more steps whose shape is found by inverse
   blending: each step its own turn (a blend of the two walk steps of its foot
   bracketing it), stride scale and bend, solved by damped Gauss-Newton from
   a few first guesses at once so the last step lands on the arrival's entry
   pose with the right foot; curvature and speed change smoothly from step to
   step (never more than ``TURN_CHANGE`` of curvature), and touchdowns and
   step middles are kept clear and inside the corridor by one-sided
   residuals in the same solve.  The step count covers the rest of the route
   at near full strides; when no count lands, the last one or two walk steps
   are handed to the transition (``HANDED_STEPS``).  Reach tables, sampled
   once per library (:class:`_ReachTable`), predict without solving which of
   these can land: those are solved first, and a departure/arrival pair whose
   walk no transition is predicted to end waits until the other pairs are walked.
5. **Assembly** — pieces are joined at touchdowns (the next piece's root on
   the previous one's; the pose difference decays over ``JOIN_BLEND_S``, the
   root's floor velocity is blended over ``JOIN_SPEED_S`` either side so the
   speed does not jump); a small remaining arrival error is spread over the
   arrival; :func:`~.footfix.plant_feet` restores every contact by leg IK;
   then, up to ``REPAIR_ROUNDS`` times, the body is pushed sideways, smoothly,
   where the root or a limb capsule comes closer to an obstacle than allowed
   or a walk/transition frame's root lies outside the corridor (pushed toward
   the path, but never so far that a limb loses its clearance: obstacles win
   over the corridor), and the feet are planted again where the push moved the
   body.  Arms swinging towards an obstacle are tucked in (:mod:`.armswing`):
   on a walk before the first push, otherwise after it.

The corridor is the planner's: the path was verified with clearance, so a
root within ``clearance(q) − body_radius`` of the nearest path point ``q``
keeps ``body_radius`` from every obstacle (clearance is 1-Lipschitz).  Given
the radius the path was planned with (the body's plus a tracking margin), the
corridor is nearly zero wide where the path hugs an obstacle; the body's own
corridor there is the tracking margin.

Short range is used only when its stepping (straight to the goal, or from
corner to corner of the path) keeps the root clear; short-range motions get
the same clearance repair.  A walk that is not good and wanders more than
``MAX_WANDER`` from the path, or lands worse, loses to clear stepping (which
may then also stop halfway along a long segment).  Attempts
(departure/arrival pairs) whose touchdowns wander more than ``MAX_WANDER``
from the path are voided.  Pairs are ranked twice, with the
departures' and arrivals' clearance and by their fit to the path alone (near
obstacles the clearance-ranked ones may face away from the path); the two
rankings take turns, best first, up to ``MAX_ATTEMPTS`` pairs each, until an
attempt is good (on a short path, or until clear stepping that lands beats the
walks so far).  A pair whose walk no transition is predicted to end waits until
the others are walked; when every pair waits, the next ``RESERVE_ATTEMPTS`` of
each ranking are walked and taken if a transition is predicted to end them,
before the waiting pairs are solved.  Each pair is walked once with the planned
ending, and again with the plain one when that leaves a limb against an obstacle.

Errors: :class:`LocomotionError` with one message saying what is wrong
(no path, a path not joining start and goal, non-finite poses); a library
without a category fails when the :class:`~.pieces.LocomotionSet` is built.
"""

from __future__ import annotations

import cmath
import functools
import math
import sys
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import nnls

from .. import kinematics, metrics, prepcache, quat
from ..analysis import contact_runs
from ..clip import Clip
from ..kinematics import fk_joints, fk_positions
from .armswing import arm_chains, arm_reach, tuck_arms
from .deform import MAX_BEND, MAX_SLIP, MAX_TURN, progress
from .footfix import plant_feet, replant_feet
from .path import PathCurve
from .pieces import BEND_TABLE, LocomotionSet, Piece, canonical, pose_compose, wrap

__all__ = ["LocomotionError", "LocomotionResult", "synthesize", "JOIN_BLEND_S", "SIGMA_RANGE"]

JOIN_BLEND_S = 0.2              # pose differences at a junction decay over this time
JOIN_SPEED_S = 0.2              # the root's floor velocity is blended this long either side of a join
SIGMA_RANGE = (0.8, 1.2)        # stride scale allowed in the transition and short range
SHORT_PATH = 2.0                 # paths shorter than this (m) try short-range stepping first
SHORT_CORRECTION = (0.12, 15.0)  # short-range residuals (m, deg) spread over the steps
CHAIN_MOVES = 4                 # most short-range moves chained along a short path
CHAIN_SPLIT = 0.8               # m: a chain may also stop halfway along a path segment this long
STEPPING_SLACK = 0.06           # m a stepping clip's root may sway closer than need (the repair pushes it)
PAIR_GAP = 0.8                  # a departure/arrival pair needs more than this many mean steps of path between them
MAX_ATTEMPTS = 3                # departure/arrival pairs tried per ranking before settling for the best
RESERVE_ATTEMPTS = 3            # pairs ranked after those, per ranking, walked when every pair was put off
LOOKAHEAD = 3                   # best steps re-scored with the step that could follow them
_FIRST_BATCH = 4                # a walk step's first batch of terms scores this many times the best needed
_BATCH_GROWTH = 8               # and each further batch this many times the candidates of the last
MAX_WANDER = 0.6                # touchdowns farther than this from the path void an attempt (m)
_FOLLOW_STRIDE = 5              # walk steps are searched on every 5th bend of the table
WALK_STRIDES = (0.85, 1.0)      # stride scales of walk steps: shorter steps round tight corners
_STEP_REACH = 2.0               # m of path ahead searched for a step's touchdown
_SEARCH_AHEAD = 1.2             # m of path ahead of the walkers searched for their touchdowns' nearest points (a step reaches 0.7 m)
CORRIDOR_SCALE = 0.03          # m: cost unit of a touchdown or entry beyond the path's free margin
CAPSULE_SLACK = 0.03            # m kept beyond a limb capsule's radius in the final repair (grid error)
CORRIDOR_PUSH = 0.15            # m: largest push per repair round of a root outside the corridor
CORRIDOR_INSET = 0.01           # m: a pushed root lands this far inside the corridor
_REACH_MARGIN = 0.05            # m added to the limbs' reach in the library (planting, tucks)
REPAIR_ROUNDS = 5               # final clearance repair / foot planting rounds
BODY_POINT_CLEARANCE = 0.08     # hands, elbows, knees and feet keep this from obstacles (m)
TRANSITION_STEPS = 3            # most transition steps the walk's ending plans for
BEND_WEIGHT = 1.0               # transition residual of a 10° bend (a blend turns more naturally)
TURN_CHANGE = math.radians(25.0)  # most change of curvature between consecutive transition steps
TRANSITION_GOOD = (0.02, math.radians(3.0))  # a transition this close is not tried another way
HANDED_STEPS = 2                # walk steps a missing transition may take over
LIMB_SCALE = 0.002              # m of the last walk step's limb shortfall (_stop_limbs) costing like 1 cm of miss
ENDING_STEPS = 4.6              # mean steps before the arrival's entry where the walk plans its end
ENDING_WEIGHT = 4.0             # weight of the ending cost in the choice of the last walk steps
REACH_MAX_STEPS = 6             # transitions of up to this many steps have a reach table (_ReachTable)
_REACH_SAMPLES = 10000          # step shapes sampled per reach table
_REACH_SPLIT = math.radians(2.0)  # curvature spread of the unit steps a sampled step picks from
REACH_SLACK = 0.03              # m: a step count the reach table misses by no more than this may land
REACH_DEFER = 0.08              # m: a pair whose walk every transition is predicted to miss by more waits
REACH_TURN_SLACK = math.radians(6.0)  # per step after the first: its curvature change beyond TURN_CHANGE the reach table allows
SR_BLEND_TURN = 100



_BEND_GRID = np.linspace(-MAX_BEND, MAX_BEND, 21)
# The columns of a walk step's search (_follow_table): every _FOLLOW_STRIDE-th bend × every
# stride, stride-major; and their cost: straight, full-length steps unless the path asks otherwise.
_FOLLOW_GRID = np.tile(BEND_TABLE[::_FOLLOW_STRIDE], len(WALK_STRIDES))
_FOLLOW_STRIDES = np.repeat(WALK_STRIDES, len(BEND_TABLE[::_FOLLOW_STRIDE]))
_FOLLOW_PENALTY = 0.3 * (_FOLLOW_GRID / MAX_BEND) ** 2 + ((_FOLLOW_STRIDES - 1.0) / 0.05) ** 2


class LocomotionError(ValueError):
    """Locomotion cannot be synthesised; the message says which input is at fault."""


@dataclass
class _Placed:
    piece: Piece
    start: tuple                 # world root pose of the first frame
    r: float = 0.0
    h: float = None
    sigma: float = 1.0
    kind: str = ""

    def end(self, unscaled=None):
        """World root pose ``(x, y, heading)`` of the last frame (floats); ``unscaled``: the
        piece's ``end_point(r)`` when the caller has it (stride 1).  Kept once found: a placed
        piece is never changed, and a walk's ends are read again to score it."""
        known = self.__dict__.get("_end")
        if known is not None:
            return known
        x, y, hd = self.piece.end_point(self.r, self.sigma) if unscaled is None else \
            (unscaled[0] * self.sigma, unscaled[1] * self.sigma, unscaled[2])
        h = self.r if self.h is None else self.h
        hd = hd - self.r + h
        bx, by, bh = (float(v) for v in self.start)
        c, s = math.cos(bh), math.sin(bh)
        self.__dict__["_end"] = end = (bx + c * x - s * y, by + s * x + c * y, bh + hd)
        return end

    def world_root(self):
        """World root translation (T, 3) and root rotation (T, 4); see :meth:`Piece.placed_root`."""
        return self.piece.placed_root(self.start, self.r, self.h, self.sigma)


@dataclass
class LocomotionResult:
    clip: Clip
    contacts: np.ndarray             # (T, 2)
    segments: list                   # [(kind, clip name, first frame, last frame)]
    mode: str                        # "regular", "short_range" or "none"
    arrival_error_m: float
    arrival_heading_error_deg: float
    max_path_deviation_m: float
    goal_reached: tuple              # (x, y, heading) actually reached
    events: dict = field(default_factory=dict)      # name -> time (s)
    warnings: list = field(default_factory=list)


# -- 1. departure and arrival -------------------------------------------------
def _clearance_penalty(clearance, points_xy, need):
    """Large cost for trajectory points closer than ``need`` to an obstacle (…, n, 2) → (…)."""
    if clearance is None:
        return 0.0
    return _shortfall_cost(clearance(points_xy), need)


def _shortfall_cost(c, need):
    """:func:`_clearance_penalty` of points whose clearances are ``c`` (…, n)."""
    return 1e3 * np.max(np.maximum(need - c, 0.0), axis=-1) / 0.02


class _EndTable:
    """Departure or arrival pieces evaluated once on the bend grid ``_BEND_GRID``, stacked
    ``(P, G, …)`` (padded with each piece's last value) so a search over every piece and
    bend is a few array operations: end poses, root trajectories (every 3rd frame) and
    the sampled limb points, all canonical (first frame at the origin, heading 0)."""

    def __init__(self, pieces):
        self.pieces = list(pieces)
        ends = [p.end_pose(_BEND_GRID) for p in self.pieces]
        self.ex, self.ey, self.eh = (np.array([e[i] for e in ends]) for i in range(3))
        self.reach = max(p.length for p in self.pieces)
        self.lead_in = np.array([p.lead_in for p in self.pieces])
        self.lead_out = np.array([p.lead_out for p in self.pieces])
        self.traj = self._stack([p.trajectory(_BEND_GRID) for p in self.pieces])
        bodies = []
        for p in self.pieces:
            xy = p.body_points_world((0.0, 0.0, 0.0), _BEND_GRID)
            bodies.append(xy[..., 0] + 1j * xy[..., 1])
        self.body = self._stack(bodies)
        self.final_offsets = np.array([p.body_offsets[-1] for p in self.pieces])     # limbs at the last frame

    @staticmethod
    def _stack(rows):
        n = max(r.shape[-1] for r in rows)
        return np.stack([np.concatenate([r, np.repeat(r[..., -1:], n - r.shape[-1], -1)], -1)
                         for r in rows])


def _end_table(locoset, kind) -> _EndTable:
    cache = locoset.__dict__.setdefault("_end_tables", {})
    if kind not in cache:
        cache[kind] = _EndTable(getattr(locoset, kind))
    return cache[kind]


def _clearance_penalty_z(clearance, z, need):
    """:func:`_clearance_penalty` of points given as complex numbers x + iy (…, n): a field
    with ``at_xy`` (:class:`~.path.GridClearance`) reads their parts without a stacked copy."""
    if clearance is None:
        return 0.0
    at_xy = getattr(clearance, "at_xy", None)
    return _shortfall_cost(at_xy(z.real, z.imag) if at_xy is not None else
                           clearance(np.stack([z.real, z.imag], -1)), need)


def _best_per_piece(tab, cost, ok, body_world, clearance, kind, place, top):
    """Each piece's cheapest bend, with its swinging limbs checked against obstacles: the
    ``top`` cheapest pieces ``(cost, placed, piece, bend)``, cheapest first (placed only those)."""
    cost = np.where(ok, cost, np.inf)
    rows = np.arange(len(tab.pieces))
    k = np.argmin(cost, axis=1)
    best = cost[rows, k]
    if clearance is not None:
        # The limbs' penalty of the pieces that may be among the ``top``: those within
        # _BOUND_MARGIN of the top-th cheapest first, then any other no dearer than the
        # top-th with its penalty (the penalty is never negative).
        finite = np.isfinite(best)
        ranked = np.sort(best[finite])
        if len(ranked) > top:
            with_limbs = np.full(best.shape, np.inf)     # inf: not costed (never among the top)

            def add_limbs(picked):
                with_limbs[picked] = best[picked] + _clearance_penalty_z(
                    clearance, body_world(rows[picked], k[picked]), BODY_POINT_CLEARANCE)
            add_limbs(finite & (best <= ranked[top - 1] + _BOUND_MARGIN))
            kth = np.sort(with_limbs)[top - 1]
            rest = finite & np.isinf(with_limbs) & (best <= kth * (1.0 + 1e-9) + 1e-9)
            if rest.any():
                add_limbs(rest)
            best = with_limbs
        else:
            best = best + _clearance_penalty_z(clearance, body_world(rows, k), BODY_POINT_CLEARANCE)
    kept = sorted((i for i in range(len(rows)) if np.isfinite(best[i])), key=lambda i: float(best[i]))[:top]
    return [(float(best[i]), _Placed(tab.pieces[i], *place(i, k[i]), kind=kind), i, int(k[i])) for i in kept]


def _cheapest_bends(lower, cost_of, ok):
    """Costs (P, G) of each piece's bends that may be its cheapest, inf for the others and where
    not ``ok``: ``lower`` (P, G) bounds every cost from below, and ``cost_of(mask)`` gives
    the costs of the bends in ``mask`` (P, G).  The bends within ``_BOUND_MARGIN`` of their
    piece's least bound are costed first, then any other whose bound is not above the
    piece's least cost so far (seldom: on the sample scenes a few dozen bends of the 420 are
    costed, in one pass; the path deviation and clearance of a bend's whole trajectory are
    the ranking's expensive part, its end's aim is cheap)."""
    lower = np.where(ok, lower, np.inf)
    finite = np.isfinite(lower)
    picked = finite & (lower <= np.min(lower, axis=1, keepdims=True) + _BOUND_MARGIN)
    cost = np.full(lower.shape, np.inf)
    if picked.any():
        cost[picked] = cost_of(picked)
    # (The slack keeps a bound that ties its cost within rounding: such a bend may be the cheapest.)
    rest = ~picked & finite & (lower <= np.min(cost, axis=1, keepdims=True) * (1.0 + 1e-9) + 1e-9)
    if rest.any():
        cost[rest] = cost_of(rest)
    return cost


_BOUND_MARGIN = 1.0     # cost units (a path fit's: (15 cm)²): bends costed in the first pass


class _EndFit:
    """The fit to a path of every departure (or arrival) and bend that one ranking of a plan
    computes and the other reuses (:func:`_departure_candidates`): the trajectories ``z``
    (P, G, F) complex, the end's aim terms ``aim`` (P, G) and the trajectories' largest
    distance from the path, found only for the bends that are asked (:meth:`fit`)."""

    def __init__(self, curve, near, z, aim):
        self.curve, self.near, self.z, self.aim = curve, near, z, aim
        self.dev = np.full(aim.shape, np.nan)

    def fit(self, mask):
        """The fit (n,) of the bends in ``mask`` (P, G)."""
        todo = mask & np.isnan(self.dev)
        if todo.any():
            zt = self.z[todo]
            self.dev[todo] = np.max(self.curve.project_xy(zt.real, zt.imag, self.near)[1], axis=-1)
        return self.aim[mask] + (self.dev[mask] / 0.15) ** 2 + _BEND_COST[np.nonzero(mask)[1]]


_BEND_COST = 0.5 * (_BEND_GRID / MAX_BEND) ** 2


def _departure_candidates(locoset, curve, start, top, clearance=None, need=0.0, shared=None):
    """The ``top`` departures ``(cost, placed, s_exit)`` at ``start``, best first.  ``shared``
    (a dict, optional) keeps their fit to the path for another ranking of the same path."""
    tab = _end_table(locoset, "departures")
    rot, origin = np.exp(1j * start[2]), complex(start[0], start[1])
    fitted = shared.get("departures") if shared is not None else None
    if fitted is None:
        yaw_off, lat_off = locoset.gait_offsets()
        x, y, h = pose_compose(start, (tab.ex, tab.ey, tab.eh))                 # (P, G)
        near = (0.0, tab.reach + 0.5)    # a departure ends within its own length of the start
        s_e, _ = curve.project_xy(x, y, near)
        dist, tangent = _aim_error(curve, s_e, x, y, lat_off[tab.lead_out][:, None])
        err = wrap(h - yaw_off[tab.lead_out][:, None] - tangent)
        # Sharp-turn steps put the exit beside the path; the walk steps take it back, so
        # direction matters more than a few centimetres sideways.
        fit = _EndFit(curve, near, tab.traj * rot + origin, (dist / 0.15) ** 2 + (err / math.radians(8.0)) ** 2)
        # A trajectory deviates from the path no less than at its last point.
        last = fit.z[..., -1]
        fitted = (s_e, fit, (curve.project_xy(last.real, last.imag, near)[1] / 0.15) ** 2)
        if shared is not None:
            shared["departures"] = fitted
    s_e, fit, last_dev = fitted
    z = fit.z
    lower = fit.aim + last_dev + _BEND_COST
    if clearance is None:
        cost_of = fit.fit
    else:
        lower = lower + _clearance_penalty_z(clearance, z[..., -1:], need)

        def cost_of(mask):
            return fit.fit(mask) + _clearance_penalty_z(clearance, z[mask], need)
    ok = s_e < curve.length - 0.05
    cost = _cheapest_bends(lower, cost_of, ok)
    found = _best_per_piece(tab, cost, ok,
                            lambda rows, k: tab.body[rows, k] * rot + origin, clearance, "departure",
                            lambda i, k: (tuple(start), float(_BEND_GRID[k])), top)
    return [(c, placed, float(s_e[i, k])) for c, placed, i, k in found]


def _goal_pose_penalty(final_offsets, goal, clearance):
    """(P,) :func:`_clearance_penalty` of arrivals' last frames standing at ``goal``, given their
    limb points' ``final_offsets`` (P, K) (:class:`_EndTable`'s, or a piece's ``body_offsets[-1:]``):
    the goal pose, which no repair moves (an arm held out there stays in the obstacle)."""
    return _clearance_penalty_z(clearance, final_offsets * np.exp(1j * goal[2]) + complex(*goal[:2]),
                                BODY_POINT_CLEARANCE)


def _arrival_candidates(locoset, curve, goal, top, clearance=None, need=0.0, shared=None):
    """The ``top`` arrivals ``(cost, placed, s_entry)`` ending at ``goal``, best first; ``shared``
    as for :func:`_departure_candidates`."""
    tab = _end_table(locoset, "arrivals")
    fitted = shared.get("arrivals") if shared is not None else None
    if fitted is None:
        yaw_off, lat_off = locoset.gait_offsets()
        gx, gy, gh = goal
        h0 = gh - tab.eh                                                        # (P, G)
        c, s = np.cos(h0), np.sin(h0)
        x0, y0 = gx - (c * tab.ex - s * tab.ey), gy - (s * tab.ex + c * tab.ey)
        near = (curve.length - tab.reach - 0.5, curve.length)
        s_a, off = curve.project_xy(x0, y0, near)
        dist, tangent = _aim_error(curve, s_a, x0, y0, lat_off[tab.lead_in][:, None])
        err = wrap(h0 - yaw_off[tab.lead_in][:, None] - tangent)
        rot, origin = np.exp(1j * h0), x0 + 1j * y0
        fit = _EndFit(curve, near, tab.traj * rot[..., None] + origin[..., None],
                      (dist / 0.15) ** 2 + (err / math.radians(8.0)) ** 2)
        fitted = (x0, y0, h0, s_a, off, rot, origin, fit)
        if shared is not None:
            shared["arrivals"] = fitted
    x0, y0, h0, s_a, off, rot, origin, fit = fitted
    # A trajectory's first point is the entry: it deviates from the path, and comes near
    # obstacles, no less than that.
    lower = fit.aim + (off / 0.15) ** 2 + _BEND_COST
    if clearance is None:
        cost_of = fit.fit
    else:
        # The walk and transition steps lead into the entry: it must lie in the corridor the
        # planner verified (no farther from the path than the path's free margin there).
        beyond = np.maximum(off - (clearance(curve.point_at(s_a)) - need), 0.0)
        corridor = (beyond / CORRIDOR_SCALE) ** 2
        at_goal = np.broadcast_to(_goal_pose_penalty(tab.final_offsets, goal, clearance)[:, None], lower.shape)
        entry = np.stack([x0, y0], -1)[:, :, None]
        lower = lower + _clearance_penalty(clearance, entry, need) + corridor + at_goal

        def cost_of(mask):
            pen = _clearance_penalty_z(clearance, fit.z[mask], need)
            return fit.fit(mask) + pen + corridor[mask] + at_goal[mask]
    ok = s_a > 0.05
    cost = _cheapest_bends(lower, cost_of, ok)
    found = _best_per_piece(tab, cost, ok,
                            lambda rows, k: tab.body[rows, k] * rot[rows, k, None] + origin[rows, k, None],
                            clearance, "arrival",
                            lambda i, k: ((float(x0[i, k]), float(y0[i, k]), float(h0[i, k])),
                                          float(_BEND_GRID[k])), top)
    return [(c, placed, float(s_a[i, k])) for c, placed, i, k in found]


# -- 2. walk steps --------------------------------------------------------------
def _aim_error(curve, s, x, y, lateral):
    """Distance from (x, y) to the path point at ``s`` (arc lengths on the path, as its
    projections give them) shifted sideways by the gait's sway, and the path's smoothed
    tangent there (:meth:`PathCurve.tangent_at`, in the same lookup)."""
    dx, dy, t = _aim_offsets(curve, s, x, y, lateral)
    return np.hypot(dx, dy), t


def _aim_offsets(curve, s, x, y, lateral):
    """:func:`_aim_error` as the offsets ``(dx, dy)`` of (x, y) from the aimed point (a
    search needs only their squared length) and the tangent."""
    qx, qy, vx, vy = curve.aim_frames(s)
    # The sideways shift along the chord's unit normal (its length is never 0 on a path of
    # distinct points; a floor keeps a degenerate one from dividing by it).
    side = lateral / np.sqrt(np.maximum(vx * vx + vy * vy, 1e-300))
    return x - (qx - vy * side), y - (qy + vx * side), np.arctan2(vy, vx)


def _field_at(field, x, y):
    """A clearance field read at points given as coordinate arrays (one lookup without
    stacking them when the field takes coordinates, as :class:`~.path.GridClearance` does)."""
    at_xy = getattr(field, "at_xy", None)
    return at_xy(x, y) if at_xy is not None else field(np.stack([x, y], -1))


def _corridor_excess(corridor, points, s_lo, s_hi):
    """How far points (…, 2) lie beyond the planner's corridor (0 inside): their distance
    from the path minus the free margin at the nearest path point (clearance minus the
    root's required clearance), the path searched between arc lengths ``s_lo``…``s_hi``."""
    path, clearance, need = corridor
    pts = np.asarray(points, dtype=float)
    s, off, qx, qy = path.nearest_xy(pts[..., 0], pts[..., 1], (s_lo, s_hi))
    return _beyond_margin(off, _field_at(clearance, qx, qy), need), s


def _beyond_margin(off, c, need):
    """How far a distance ``off`` from the path exceeds the free margin there (0 within it):
    ``c`` the clearance at the nearest path point, less the root's required ``need``."""
    return np.maximum(off - np.maximum(c - need, 0.0), 0.0)


_AIM_UNIT = 1.0 / 0.03 ** 2                     # cost of a touchdown 3 cm from its aim, squared
_YAW_UNIT = 1.0 / math.radians(4.0) ** 2        # cost of a heading 4° off the path's, squared


def _step_costs(locoset, curve, poses, foot, speeds, s_cur, clearance, need,
                corridor=None, s_path=None, min_progress=0.02, exact_best=None, shape_cost=None):
    """Cost of every walk step (starting on ``foot``) × bend from each of the ``poses``
    ``(x, y, heading)`` arrays (B,): touchdown on the path plus the gait's sway, facing
    along it plus the gait's yaw, steady speed (``speeds`` (B,) the walker's current),
    straight and full length unless the path asks otherwise (:data:`_FOLLOW_PENALTY`),
    clear of obstacles and, with ``corridor`` (planned path, clearance, need), the
    touchdown and the step's middle inside the planner's corridor (``s_path`` (B,): the
    walkers' arc lengths on the planned path).  Steps must advance ``min_progress`` along
    the route; ``shape_cost`` (optional) maps the touchdowns' arc lengths to a cost added.
    Returns the pieces, the cost (B, P, G), the touchdown poses, their arc lengths along
    ``curve`` and, with a clearance field and ``corridor``, along the planned path (the
    walkers' :func:`_path_s_at`; NaN for touchdowns whose terms were not scored, None without).

    With ``exact_best`` n, only each walker's n cheapest candidates are needed, and the
    others are left at infinity: the obstacle and corridor terms (the costly part) are added
    to the candidates cheapest without them, enough of them that the n cheapest are provably
    among them (:func:`_add_terms`)."""
    yaw_off, lat_off = locoset.gait_offsets()
    pieces, ends, th, step_speed = _follow_table(locoset, foot)
    if not pieces:
        return pieces, None, None, None, None
    px, py, ph = (np.asarray(v, dtype=float).reshape(-1, 1, 1) for v in poses)
    start = px + 1j * py
    z = start + np.exp(1j * ph) * ends                                         # (B, P, C)
    x, y, h = z.real, z.imag, ph + th
    s_cur = np.asarray(s_cur, dtype=float)
    f_out = 1 - foot
    # _aim_offsets from the projection's own offsets (the aimed point is the closest path
    # point shifted sideways along the smoothing chord's normal) and the chord alone.
    s_e, ox, oy = curve.offsets_xy(x, y, _search_window(s_cur))
    s_lo = float(s_e.min())
    line = curve.chord_line(s_lo, float(s_e.max()))
    constant = line is not None and not (line[2] or line[4])
    if line is None:
        vx, vy = curve.chords_at(s_e)
    else:
        # The touchdowns between two of the chord's breakpoints: its line, without a table
        # lookup per touchdown (and a constant, floats, where the path runs straight).
        b0, vx, dvx, vy, dvy = line
        if not constant:
            d = s_e - b0
            vx, vy = vx + d * dvx, vy + d * dvy
    side = lat_off[f_out] / np.sqrt(np.maximum(vx * vx + vy * vy, 1e-300))
    dx, dy = ox + vy * side, oy - vx * side
    aim = np.arctan2(vy, vx)
    err = h - yaw_off[f_out] - aim
    if not constant or not _within_half_turns(locoset, foot, ph.ravel().tolist(), float(yaw_off[f_out] + aim)):
        err -= (2.0 * math.pi) * np.rint(err * (0.5 / math.pi))               # wrapped (it is squared)
    cost = (dx * dx + dy * dy) * _AIM_UNIT + err * err * _YAW_UNIT + _steady_costs(locoset, foot, speeds)
    if shape_cost is not None:
        cost = cost + shape_cost(s_e)
    if not s_lo > max(s_cur.tolist()) + min_progress:               # (else every step advances)
        cost = np.where(s_e > s_cur.reshape(-1, 1, 1) + min_progress, cost, np.inf)
    s_corridor = None
    if clearance is not None:
        cost, s_corridor = _add_terms(cost, z, start, clearance, need, corridor, s_path, exact_best)
    return pieces, cost, (x, y, h), s_e, s_corridor


def _within_half_turns(locoset, foot, headings, aim) -> bool:
    """Whether every walk step of :func:`_follow_table` from walkers facing ``headings`` ends
    facing less than 3 rad (under half a turn, with room for rounding) from the heading
    ``aim``: then their heading errors need no wrapping (it would subtract 0)."""
    cache = locoset.__dict__.setdefault("_follow_turns", {})
    if foot not in cache:
        th = _follow_table(locoset, foot)[2]
        cache[foot] = (float(th.min()), float(th.max()))
    return all(abs(h + turn - aim) < 3.0 for h in headings for turn in cache[foot])


def _steady_costs(locoset, foot, speeds):
    """:data:`_FOLLOW_PENALTY` plus the cost of each walk step's speed change from each
    walker's ``speeds`` (B,) (speed jumps read as stumbles): (B, P, C).  A walk's speeds are
    the step table's few (a piece's mean speed times a stride) and its departures' exit
    speeds, so the costs are kept per set, foot and speeds (the same arithmetic, the same
    costs; the arrays are shared: never written to)."""
    vs = speeds.tolist() if isinstance(speeds, np.ndarray) else [float(v) for v in speeds]
    cache = locoset.__dict__.setdefault("_steady_by_speeds", {})
    key = (foot, *vs)
    found = cache.get(key)
    if found is None:
        if len(cache) > 512:                          # (not a walk's: many distinct speeds)
            cache.clear()
        step_speed = _follow_table(locoset, foot)[3]
        found = cache[key] = _FOLLOW_PENALTY + ((step_speed - np.array(vs).reshape(-1, 1, 1)) / 0.08) ** 2
    return found


def _add_terms(cost, z, start, clearance, need, corridor, s_path, exact_best):
    """:func:`_step_costs`' costs (B, P, C) of the steps from ``start`` (B, 1, 1) to the
    touchdowns ``z`` (complex, as the costs), with the obstacle and corridor terms added:
    to every finite candidate, or with ``exact_best`` n to the cheapest without them first,
    in growing batches per walker (of each only those cheaper without the terms than its n-th
    best full cost so far), until its n-th best full cost is no more than the cheapest cost
    without the terms left out (those stay at infinity: the terms are never negative).
    Returns the costs and the touchdowns' arc lengths on the planned path (NaN where not
    scored; None without ``corridor`` or where no term needed scoring)."""
    B = cost.shape[0]
    flat, zf, start = cost.reshape(B, -1), z.reshape(B, -1), start.reshape(B)
    path_window = None if corridor is None else _search_window(s_path)
    n_all = flat.shape[1]
    size = n_all if exact_best is None else min(n_all, max(_FIRST_BATCH * exact_best, 12))
    if size < n_all:
        # The cheapest of each walker first: one batch nearly always proves the n best (their
        # terms are mostly alike), and a small one keeps the box _terms_vanish bounds small.
        bound = np.partition(flat, size, axis=1)[:, size:size + 1]        # (B, 1)
        first = flat < bound
        if _terms_vanish(zf[first], start, clearance, need, corridor, path_window):
            # On open floor their terms are 0: they are the n best as they are.
            return np.where(first, flat, np.inf).reshape(cost.shape), None
    s_corridor = None if corridor is None else np.full(flat.shape, np.nan)
    full = np.full(flat.shape, np.inf)

    def score(todo):
        """Score the candidates where ``todo`` (B, n_all) is set: their full costs."""
        b, k = np.nonzero(todo)
        terms, s_td = _step_terms(zf[b, k], start[b], clearance, need, corridor, path_window)
        full[b, k] = flat[b, k] + terms
        if s_corridor is not None:
            s_corridor[b, k] = s_td

    def result():
        return full.reshape(cost.shape), None if s_corridor is None else s_corridor.reshape(cost.shape)

    if size == n_all:
        score(np.isfinite(flat))
        return result()
    need_n = min(exact_best, n_all)

    def nth_best():
        """Each walker's n-th best full cost so far (B, 1)."""
        return np.partition(full, need_n - 1, axis=1)[:, need_n - 1:need_n]

    score(first & np.isfinite(flat))
    nth = nth_best()
    todo_rows = nth[:, 0] > bound[:, 0]
    if not todo_rows.any():
        return result()
    # Growing batches, for the walkers not proven yet, in order of the cost without the
    # terms: of each batch only the candidates cheaper without them than the walker's n-th
    # best full cost so far (no other can be among its n best).
    order = np.argsort(flat, axis=1)
    rows = np.arange(B)
    done = size
    while True:
        done = min(_BATCH_GROWTH * done, n_all)
        todo = np.zeros(flat.shape, dtype=bool)
        todo[np.nonzero(todo_rows)[0][:, None], order[todo_rows, :done]] = True
        score(todo & (flat < nth) & np.isinf(full) & np.isfinite(flat))
        if done >= n_all:
            return result()
        nth = nth_best()
        todo_rows &= nth[:, 0] > flat[rows, order[:, done]]
        if not todo_rows.any():
            return result()


def _terms_vanish(touchdowns, starts, clearance, need, corridor, path_window) -> bool:
    """Whether :func:`_step_terms` is provably 0 for the steps from ``starts`` to
    ``touchdowns`` (complex arrays): the field's lower bound over the box around them and their
    middles keeps ``need``, and no point of the box lies farther from the planned path than
    its free margin (the field's lower bound around the box, as far out as their nearest path
    points can lie, less the corridor's need).  False for fields without ``lowest_in``."""
    lowest_in = getattr(clearance, "lowest_in", None)
    if lowest_in is None or not len(touchdowns):
        return False
    # The box of the touchdowns and the starts holds the middles too; a millimetre of margin
    # for the rounding of the bilinear blend.
    xy = touchdowns.view(float).reshape(-1, 2)                                # (re, im) pairs
    (lo_x, lo_y), (hi_x, hi_y) = xy.min(axis=0).tolist(), xy.max(axis=0).tolist()
    for p in starts.tolist():
        lo_x, lo_y, hi_x, hi_y = min(lo_x, p.real), min(lo_y, p.imag), max(hi_x, p.real), max(hi_y, p.imag)
    lo_x, lo_y, hi_x, hi_y = lo_x - 1e-3, lo_y - 1e-3, hi_x + 1e-3, hi_y + 1e-3
    if lowest_in(lo_x, lo_y, hi_x, hi_y) < need + 1e-9:
        return False
    if corridor is None:
        return True
    path, field, margin_need = corridor
    field_lowest = getattr(field, "lowest_in", None)
    if field_lowest is None:
        return False
    far = path.farthest_in_box(lo_x, lo_y, hi_x, hi_y, path_window)
    return far <= field_lowest(lo_x - far, lo_y - far, hi_x + far, hi_y + far) - margin_need - 1e-9


def _step_terms(touchdown, start, clearance, need, corridor, path_window):
    """The obstacle and corridor cost of steps from ``start`` to ``touchdown`` (complex, (M,)):
    the root's shortfall of ``need`` at the step's middle and touchdown and, with ``corridor``,
    their corridor excess (:func:`_corridor_excess`, the path searched over ``path_window``),
    the field read at the step's points and at their nearest path points in one lookup; and
    the touchdowns' arc lengths on the planned path (None without ``corridor``)."""
    ends = np.empty((len(touchdown), 2), dtype=complex)
    ends[:, 0] = 0.5 * (touchdown + start)
    ends[:, 1] = touchdown
    ex, ey = ends.real, ends.imag
    if corridor is None:
        return _shortfall_cost(_field_at(clearance, ex, ey), need), None
    path, field, margin_need = corridor
    s, off, qx, qy = path.nearest_xy(ex, ey, path_window)
    if field is clearance:
        c = _field_at(clearance, np.concatenate([ex, qx], -1), np.concatenate([ey, qy], -1))
        c_ends, c_path = c[:, :2], c[:, 2:]
    else:
        c_ends, c_path = _field_at(clearance, ex, ey), _field_at(field, qx, qy)
    beyond = _beyond_margin(off, c_path, margin_need) * (1.0 / CORRIDOR_SCALE)
    # _shortfall_cost of the two points, and the corridor cost of both, column by column.
    short = np.maximum(need - np.minimum(c_ends[:, 0], c_ends[:, 1]), 0.0) * (1e3 / 0.02)
    return short + (beyond[:, 0] * beyond[:, 0] + beyond[:, 1] * beyond[:, 1]), s[:, 1]


def _search_window(s):
    """The arc lengths searched for the touchdowns of walkers at arc lengths ``s`` (a sequence):
    a step travels less than a metre, so only the path just ahead of them (each segment
    reaching into the window is searched whole; fewer segments, fewer comparisons per point)."""
    return min(s) - 0.2, max(s) + _SEARCH_AHEAD


def _follow_table(locoset, foot):
    """The walk steps starting on ``foot`` and their end poses as ``_step_costs`` searches
    them: columns are every stride of ``WALK_STRIDES`` × every ``_FOLLOW_STRIDE``-th bend
    of ``BEND_TABLE`` (stride-major), the end positions already scaled by the stride;
    ``(pieces, end position (complex), heading, mean speed)``, arrays (P, C).  Derived once
    per set, in memory."""
    cache = locoset.__dict__.setdefault("_follow_tables", {})
    if foot not in cache:
        pieces, tx, ty, th = locoset.steps_for(foot)
        cols = slice(None, None, _FOLLOW_STRIDE)
        scale = np.repeat(WALK_STRIDES, len(BEND_TABLE[cols]))[None]
        tx, ty, th = (np.tile(t[:, cols], len(WALK_STRIDES)) for t in (tx, ty, th))
        speed = np.array([p.mean_speed for p in pieces]).reshape(-1, 1) * scale
        cache[foot] = (pieces, scale * tx + 1j * (scale * ty), th, speed)
    return cache[foot]


def _follow_limbs(locoset, foot):
    """The sampled limb points of :func:`_follow_table`'s steps, for
    :meth:`Piece.body_points_world` on many candidates in one pass: per piece and column the
    stride-scaled root positions ``(P, C, F)`` (complex, canonical) and headings ``(P, C, F)``
    at the sampled frames, and the limb offsets ``(P, F, K)`` (pieces with fewer sampled
    frames padded with their last one, which leaves every point set's nearest obstacle as it
    is).  The same arithmetic as ``body_points_world``, so the same points bit for bit."""
    cache = locoset.__dict__.setdefault("_follow_limbs", {})
    if foot not in cache:
        pieces = _follow_table(locoset, foot)[0]
        bends = BEND_TABLE[::_FOLLOW_STRIDE]
        grid, strides = np.tile(bends, len(WALK_STRIDES)), np.repeat(WALK_STRIDES, len(bends))
        n = max(len(p.body_frames) for p in pieces)

        def pad(a):                                               # (…, F) → (…, n)
            return np.concatenate([a, np.repeat(a[..., -1:], n - a.shape[-1], -1)], -1)
        root = np.stack([pad(strides[:, None] * p.trajectory(grid, every=1)[:, p.body_frames])
                         for p in pieces])
        head = np.stack([pad(p._heading0[p.body_frames][None] + grid[:, None] * p._progress[p.body_frames][None])
                         for p in pieces])
        offsets = np.stack([pad(p.body_offsets.T).T for p in pieces])
        z = root[..., None] + offsets[:, None] * np.exp(1j * head)[..., None]
        # The box every step's limb points lie in (canonical; a micrometre added for the
        # rounding of the points placed in the world).
        box = (z.real.min() - 1e-6, z.imag.min() - 1e-6, z.real.max() + 1e-6, z.imag.max() + 1e-6)
        cache[foot] = (root, head, offsets, box)
    return cache[foot]


def _limbs_clear(locoset, foot, pose, clearance) -> bool:
    """Whether every limb point of every walk step starting on ``foot`` at ``pose`` keeps
    ``BODY_POINT_CLEARANCE`` (so the limb screening's shortfalls are all 0): the field's
    lower bound over the world box around the steps' canonical box (``clearance.lowest_in``;
    False for a field without one)."""
    return _limbs_clear_each(locoset, foot, [pose], clearance)[0]


def _limbs_clear_each(locoset, foot, poses, clearance) -> list:
    """:func:`_limbs_clear` of each of ``poses``: all True from one lookup when the field's
    bound over the union of their boxes clears (near each other, as a walk's candidates are)."""
    lowest_in = getattr(clearance, "lowest_in", None)
    if lowest_in is None:
        return [False] * len(poses)
    x0, y0, x1, y1 = _follow_limbs(locoset, foot)[3]
    boxes = []
    for pose in poses:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        xs = [pose[0] + c * x - s * y for x in (x0, x1) for y in (y0, y1)]
        ys = [pose[1] + s * x + c * y for x in (x0, x1) for y in (y0, y1)]
        # A millimetre of margin for the box's rotation's rounding and the bilinear blend's.
        boxes.append((min(xs) - 1e-3, min(ys) - 1e-3, max(xs) + 1e-3, max(ys) + 1e-3))
    need = BODY_POINT_CLEARANCE + 1e-9
    if len(boxes) > 1 and lowest_in(*(min(b[k] for b in boxes) for k in (0, 1)),
                                    *(max(b[k] for b in boxes) for k in (2, 3))) >= need:
        return [True] * len(poses)
    return [lowest_in(*box) >= need for box in boxes]


def _stop_cost(r, even):
    """Cost of handing ``r`` mean steps to the transition, whose step count must be even
    (``even``) or odd to land on the arrival's foot: its stride scale's distance from 1
    (unit 0.1), large beyond ``SIGMA_RANGE``; two steps are best (more share one bend and
    cut corners, one cannot shift sideways).  ``r`` a float or an array."""
    counts = range(2 if even else 1, TRANSITION_STEPS + 1, 2)
    if isinstance(r, float):
        # One walker's distance to go (every step of the walk asks, many times over in
        # _ending_cost): the array branch's terms in plain arithmetic, twice as fast.
        least = math.inf
        for k in counts:
            dev = abs(r / k - 1.0)
            over = max(dev - (SIGMA_RANGE[1] - 1.0), 0.0)
            least = min(least, (dev / 0.1) ** 2 + (over / 0.02) ** 2 + 1.5 * abs(k - 2))
        return least
    r = np.asarray(r, dtype=float)
    least = None
    for k in counts:
        dev = np.abs(r / k - 1.0)
        over = np.maximum(dev - (SIGMA_RANGE[1] - 1.0), 0.0)
        cost = (dev / 0.1) ** 2 + (over / 0.02) ** 2 + 1.5 * abs(k - 2)
        least = cost if least is None else np.minimum(least, cost)
    return least


def _ending_cost(r, even, depth=2):
    """Least cost of stopping now or after up to ``depth`` more walk steps (full or
    shortened stride, the foot alternating) with ``r`` mean steps to go: walk steps
    are chosen so the transition gets a distance it can cover with steps near full length."""
    now = _stop_cost(r, even)
    if depth == 0:
        return now
    if isinstance(now, float):
        later = math.inf
        for stride in WALK_STRIDES:
            later = min(later, _ending_cost(r - stride, not even, depth - 1))
        return min(now, later + 0.1)
    later = [_ending_cost(r - stride, not even, depth - 1) for stride in WALK_STRIDES]
    return np.minimum(now, functools.reduce(np.minimum, later) + 0.1)


@dataclass
class _WalkState:
    """A walk between two steps (:func:`_follow`): the steps so far, the pose, foot and speed
    after them, their arc lengths on the route and on the planned path, how many more steps
    it may take, and the next step's search the last one's lookahead made and what it knew
    of the limbs there (``carried``, ``limbs_known``: None when none)."""
    steps: list
    pose: tuple
    foot: int
    speed: float
    s_cur: float
    s_path: float
    rounds: int
    carried: tuple = None
    limbs_known: bool = None


def _follow(locoset, curve, placed, foot, s_stop, mean_step, clearance=None, need=0.0,
            corridor=None, s_path=0.0, entry_foot=None, resume=None):
    """Path following one step at a time, looking one step further ahead.

    Each step is scored at its touchdown (:func:`_step_costs`); the best few
    are scored again with the best step that could follow them, so corners are
    anticipated a step early, and with the swinging hands and feet against
    obstacles.  Straight walking is chosen on straight paths.  Every step costs
    the same on any path length (the path is searched only ahead of the walker).
    ``curve`` is the route to follow; ``corridor`` (planned path, clearance, need) the
    corridor to stay in, ``s_path`` the departure exit's arc length on the planned path.
    Over the last few steps, with ``entry_foot`` (the arrival's), the walk stops where
    the transition can land on that foot with steps near full length (:func:`_ending_cost`).

    Returns the steps, the pose, foot and planned-path arc length after them, and the
    :class:`_WalkState` where the planned ending began (None when it never did: the walk
    is then the one without ``entry_foot``).  Up to there a walk without ``entry_foot`` takes
    the same steps: ``resume`` (such a state) continues from it instead of walking them again.
    """
    if resume is None:
        pose = placed.end()
        resume = _WalkState([], pose, foot, placed.piece.exit_speed,
                            curve.arc_length_at(pose[0], pose[1], (0.0, _STEP_REACH)), s_path,
                            int(curve.length / max(0.05, 0.5 * mean_step)) + 4)
    steps, pose, foot, speed = list(resume.steps), resume.pose, resume.foot, resume.speed
    s_cur, s_path = resume.s_cur, resume.s_path
    # This step's search, made by the last step's lookahead: _step_costs' results for the
    # chosen walker, whether every candidate was scored (then the ending's cost may be added)
    # and how many best candidates it proves; and whether the limbs of every step from the
    # chosen touchdown clear (the lookahead tests it; None: not known).  A resumed walk goes
    # on with the state's: a fresh search from the pose may differ in the last bits (the
    # lookahead searched from the table's touchdown), and mirrored twin steps, which tie to
    # ~1e-16, would then be chosen by those bits.
    carried, limbs_known = resume.carried, resume.limbs_known
    grid, strides = _FOLLOW_GRID.tolist(), _FOLLOW_STRIDES.tolist()     # the columns of _step_costs
    ending_began = None
    for rounds in range(resume.rounds, 0, -1):
        left = (s_stop - s_cur) / mean_step
        ending = entry_foot is not None and left < ENDING_STEPS
        if ending and ending_began is None:
            ending_began = _WalkState(list(steps), pose, foot, speed, s_cur, s_path, rounds, carried, limbs_known)
        if left < (0.8 if ending else 2.2):
            break
        if ending:
            even = foot == entry_foot
            onward = min(_ending_cost(left - stride, not even) for stride in WALK_STRIDES) + 0.1
            if _stop_cost(left, even) <= onward:
                break
        # Near obstacles more candidates are screened for their swinging limbs; where no limb
        # can come near one, every limb's shortfall is 0 and the best LOOKAHEAD stay the best.
        limbs_clear = clearance is not None and (
            limbs_known if limbs_known is not None else _limbs_clear(locoset, foot, pose, clearance))
        limbs_known = None
        screened = LOOKAHEAD if clearance is None or limbs_clear else 2 * LOOKAHEAD
        # Over the last steps, prefer the strides after which the walk can end well.
        ending_cost = None if not ending else (lambda s_e, even=foot != entry_foot: ENDING_WEIGHT *
                                              _ending_cost((s_stop - s_e) / mean_step, even, 1))
        if carried is not None and carried[2] >= screened and (ending_cost is None or carried[1]):
            pieces, cost, (x, y, h), s_e, s_corr = carried[0]
            if ending_cost is not None:
                # Every candidate scored (no clearance field): the ending's cost on top is
                # the search the ending makes (steps not advancing stay at infinity).
                cost = cost + ending_cost(s_e)
        else:
            pieces, cost, (x, y, h), s_e, s_corr = _step_costs(
                locoset, curve, ([pose[0]], [pose[1]], [pose[2]]), foot, [speed], [s_cur], clearance, need,
                corridor, [s_path], exact_best=screened, shape_cost=ending_cost)
        carried = None
        if cost is None:
            break
        if not np.isfinite(cost).any():
            # Facing away from the path (a library whose departures barely turn): a step that
            # turns towards it without advancing yet.
            pieces, cost, (x, y, h), s_e, s_corr = _step_costs(
                locoset, curve, ([pose[0]], [pose[1]], [pose[2]]), foot, [speed], [s_cur], clearance,
                need, corridor, [s_path], min_progress=-0.5 * mean_step)
        cost, x, y, h, s_e = cost[0], x[0], y[0], h[0], s_e[0]
        # The touchdowns' arc lengths on the planned path, where the search scored them.
        s_corr = None if s_corr is None else s_corr[0]
        # The best candidates (infinite costs sort last) as (piece, column), and their costs
        # (a handful: plain lists).
        order = np.argsort(cost, axis=None, kind="stable")[:screened]
        n_cols = cost.shape[1]
        cands = [(k // n_cols, k % n_cols) for k in order.tolist()]
        total = cost.reshape(-1)[order].tolist()
        cands = [c for c, t in zip(cands, total) if t < math.inf]
        total = total[:len(cands)]                      # (infinite costs sort last)
        if not cands:
            break
        if clearance is not None and not limbs_clear:
            # Every candidate's limb points against obstacles in one lookup.
            root, head, offsets, _ = _follow_limbs(locoset, foot)
            ti, tj = np.array([c[0] for c in cands]), np.array([c[1] for c in cands])
            z = (root[ti, tj] * np.exp(1j * pose[2]) + complex(pose[0], pose[1]))[..., None] + \
                offsets[ti] * np.exp(1j * (head[ti, tj] + pose[2]))[..., None]      # (M, F, K)
            short = np.maximum(BODY_POINT_CLEARANCE - _field_at(clearance, z.real, z.imag), 0.0)
            total = [t + limb for t, limb in zip(total, (1e3 * np.max(short, axis=(1, 2)) / 0.02).tolist())]
            keep = sorted(range(len(cands)), key=total.__getitem__)[:LOOKAHEAD]
            cands, total = [cands[k] for k in keep], [total[k] for k in keep]
        # The best step that could follow each candidate, all candidates in one batch.  Each
        # candidate's row is the search its own next step would make (as many best candidates
        # proven, from its touchdown as the table places it), so the chosen one's is kept for
        # the next step when the batch searched the same stretch of path it would alone.
        ahead = [n for n, (i, j) in enumerate(cands) if s_stop - float(s_e[i, j]) >= 2.2 * mean_step]
        onward = None
        if ahead:
            walkers = [cands[n] for n in ahead]
            si, sj = np.array([w[0] for w in walkers]), np.array([w[1] for w in walkers])
            nxt = (x[si, sj], y[si, sj], h[si, sj])
            s_from = s_e[si, sj].tolist()
            s_nxt = [math.nan] if s_corr is None else s_corr[si, sj].tolist()
            if any(s != s for s in s_nxt):                                     # NaN: not scored
                s_nxt = [_path_s_at(corridor, px, py, s_path) for px, py in zip(nxt[0].tolist(), nxt[1].tolist())]
            # Without a clearance field, when the next step may plan the walk's ending (the
            # test below), every candidate is scored, so its search can take the ending's cost.
            complete = clearance is None and entry_foot is not None and \
                min(s_stop - s for s in s_from) < ENDING_STEPS * mean_step
            # As many as the next step screens (the test it makes, from the touchdowns).
            foot_nxt = pieces[walkers[0][0]].lead_out
            clear_nxt = [False] * len(walkers) if clearance is None else \
                _limbs_clear_each(locoset, foot_nxt, list(zip(*(a.tolist() for a in nxt))), clearance)
            proven = LOOKAHEAD if clearance is None or all(clear_nxt) else 2 * LOOKAHEAD
            # The candidates' speeds: the table's, their pieces' mean speeds times their strides.
            speeds_nxt = _follow_table(locoset, foot)[3][si, sj]
            onward = _step_costs(locoset, curve, nxt, foot_nxt, speeds_nxt, s_from, clearance,
                                 need, corridor, s_nxt, exact_best=None if complete else proven)
            if onward[1] is not None:
                best_onward = (0.7 * onward[1].reshape(len(walkers), -1).min(axis=1)).tolist()
                for n, more in zip(ahead, best_onward):
                    total[n] += more
        i, j = cands[min(range(len(total)), key=total.__getitem__)]
        if onward is not None and onward[1] is not None and (i, j) in walkers:
            k = walkers.index((i, j))
            limbs_known = clear_nxt[k] if clearance is not None else None
            if curve.segments_in(_search_window(s_from)) == curve.segments_in(_search_window(s_from[k:k + 1])) \
                    and (corridor is None or corridor[0].segments_in(_search_window(s_nxt)) ==
                         corridor[0].segments_in(_search_window(s_nxt[k:k + 1]))):
                carried = ((onward[0], onward[1][k:k + 1], tuple(a[k:k + 1] for a in onward[2]),
                            onward[3][k:k + 1], None if onward[4] is None else onward[4][k:k + 1]),
                           complete, proven)
        step = _Placed(pieces[i], pose, grid[j], sigma=strides[j], kind="walk")
        steps.append(step)
        pose = step.end()
        s_cur = float(s_e[i, j])
        # From the placed step's own end (not the search's touchdown, which differs in the
        # last bits by the pose it was searched from): a walk resumed where the planned ending
        # began ends exactly where the walk from the departure does.
        s_path = _path_s_at(corridor, pose[0], pose[1], s_path)
        foot = step.piece.lead_out
        speed = step.piece.mean_speed * step.sigma
    return steps, pose, foot, s_path, ending_began


def _path_s_at(corridor, x, y, s_from) -> float:
    """Arc length on the planned path of the point ``(x, y)`` a step or so ahead of ``s_from``."""
    if corridor is None:
        return s_from
    return corridor[0].arc_length_at(x, y, (s_from - 0.2, s_from + _STEP_REACH))


def _route(curve, dep, s_dep, arr, s_arr, locoset):
    """The curve the walk steps follow: from the departure's exit, along the path, into the
    arrival's entry along its own direction (both may sit beside the path)."""
    yaw_off, _ = locoset.gait_offsets()
    exit_pose = dep.end()
    entry = arr.start
    entry_dir = entry[2] - yaw_off[arr.piece.lead_in]
    lead = min(0.6, 0.4 * max(s_arr - s_dep, 0.0))
    # Follow the planned path itself, through its corners (a chord across a corner cuts
    # towards the obstacle the corner wraps), and leave it only over the last metre or
    # so, where the arrival's entry may sit beside it.
    a, b = s_dep + 0.4, s_arr - lead - 0.9
    corners = curve.s[(curve.s > a) & (curve.s < b)]
    inner = list(curve.point_at(np.concatenate([[a], corners, [b]]))) if b > a else []
    approach = np.array(entry[:2]) - lead * np.array([math.cos(entry_dir), math.sin(entry_dir)])
    pts = [np.array(exit_pose[:2])] + inner + [approach, np.array(entry[:2])]
    return PathCurve(np.array(pts), smoothing=curve.smoothing)


# -- 3. transition by inverse blending -----------------------------------------
def _blend_pieces(a: Piece, b: Piece, alpha: float) -> Piece:
    """A walk step between two steps of the same foot (see :func:`blend_clips`; what it
    reads of the library's steps is kept on them).  Its duration blends too: captured steps
    of one foot may last 2 and 15 frames (CMU 131_02), and their blend played in the
    shorter one's time would jump the root several centimetres in a frame.  The contacts
    are the dominant step's, time-normalised."""
    if alpha <= 1e-6 or a is b:
        return a
    if alpha >= 1.0 - 1e-6:
        return b
    n = max(2, int(round((1.0 - alpha) * a.n_frames + alpha * b.n_frames)))
    parts = [p.__dict__.setdefault("_blend_parts", {}).get(n) for p in (a, b)]
    for p, k in zip((a, b), (0, 1)):
        if parts[k] is None:
            parts[k] = p.__dict__["_blend_parts"][n] = _blend_parts(p.clip, n)
    clip = blend_clips([a.clip, b.clip], [1.0 - alpha, alpha], n, parts)
    main = a if alpha < 0.5 else b
    contacts = main.contacts if main.n_frames == n else \
        main.contacts[np.round(np.linspace(0, main.n_frames - 1, n)).astype(int)]
    return Piece(f"{a.name}~{b.name}@{alpha:.2f}", "walk_step", clip, contacts, a.lead_in,
                 a.lead_out, dict(a.meta))


class _StepFamily:
    """The walk steps of one foot, sorted by turn, with their end-pose tables stacked
    (:class:`_StepChain` evaluates them for a sequence of feet).
    ``straight`` is the turn of the foot's straightest step: a straight walk
    turns by it and back (the pelvis' yaw swing), so a step's *curvature*, how
    much it turns the walk, is its turn plus its bend minus ``straight``.
    ``chords``: the shortest and longest unscaled, unbent step (m).
    """

    def __init__(self, pieces):
        self.pieces = sorted(pieces, key=lambda p: p.end_pose()[2])
        self.turns = np.array([p.end_pose()[2] for p in self.pieces])
        self.tx = np.array([p.table_x for p in self.pieces])
        self.ty = np.array([p.table_y for p in self.pieces])
        self.speeds = np.array([p.mean_speed for p in self.pieces])
        self.straight = float(self.turns[int(np.argmin([abs(p.meta.get("cycle_turn", 0.0))
                                                        for p in self.pieces]))])
        length = np.hypot(*(np.array([p.end_pose()[:2] for p in self.pieces]).T))
        self.chords = (float(length.min()), float(length.max()))
        self.r0 = BEND_TABLE[0]
        self.dr = BEND_TABLE[1] - BEND_TABLE[0]
        # The end-pose tables as rows (step, bend) of (x, y), and the turns and speeds, with
        # the last step repeated: :class:`_StepChain` reads step k + 1 without a bounds check
        # (a lone step blends with itself at weight 0).
        self._nb = len(BEND_TABLE)
        self._xy = np.concatenate([np.stack([self.tx, self.ty], -1), [np.stack([self.tx[-1], self.ty[-1]], -1)]]
                                  ).reshape(-1, 2)
        self._turns1 = np.append(self.turns, self.turns[-1])
        self._speeds1 = np.append(self.speeds, self.speeds[-1])

    def bracket(self, turn):
        turn = np.asarray(turn, dtype=float)
        if len(self.pieces) == 1:
            return np.zeros(turn.shape, int), np.zeros(turn.shape)
        # minimum/maximum: np.clip costs several times as much on these small arrays.
        k = np.minimum(np.maximum(np.searchsorted(self.turns, turn) - 1, 0), len(self.pieces) - 2)
        lo = self.turns.take(k)
        span = np.maximum(self.turns.take(k + 1) - lo, 1e-9)
        return k, np.minimum(np.maximum((turn - lo) / span, 0.0), 1.0)

    def piece(self, turn):
        k, alpha = self.bracket(turn)
        k = int(k)
        return _blend_pieces(self.pieces[k], self.pieces[min(k + 1, len(self.pieces) - 1)], float(alpha))


class _StepChain:
    """The blended walk steps of a sequence of feet (a transition's, alternating), evaluated
    for parameter arrays (N, m) in one pass over both feet's :class:`_StepFamily` tables.

    Step j is the blend of the two steps of its foot bracketing its turn (linear in the
    blend weight) and the end-pose table read at its bend (linear over the table); the
    arithmetic is :class:`_StepFamily`'s per element, on the two families' tables laid end
    to end (the solve evaluates it thousands of times on arrays of a few hundred values,
    where every numpy call's fixed cost counts, not the arithmetic).
    """

    def __init__(self, fams, feet):
        order = sorted(set(feet))
        first = {}
        n = 0
        for f in order:
            first[f] = n
            n += len(fams[f]._turns1)
        nb = fams[order[0]]._nb
        self._nb, self.r0, self.dr = nb, fams[order[0]].r0, fams[order[0]].dr

        def ahead(values, by):          # values[g + by] at g (the tail is never read)
            return np.concatenate([values[by:], np.repeat(values[-1:], by, 0)])
        turns = np.concatenate([fams[f]._turns1 for f in order])
        self._turn0 = turns
        self._inv_span = 1.0 / np.maximum(ahead(turns, 1) - turns, 1e-9)
        self._inv_dr = 1.0 / self.dr
        # Rows (step k, bend i) of x, y, turn and speed, and the bilinear corners (k, i),
        # (k, i + 1), (k + 1, i), (k + 1, i + 1) as the blend's coefficients: the value at
        # bend fraction f and blend weight w is A + f B + w C + f w D.  (The turn and speed
        # are the same along a step's bends, so their blend is the blend over k alone.)
        table = np.concatenate([np.column_stack([fams[f]._xy, np.repeat(fams[f]._turns1, nb),
                                                 np.repeat(fams[f]._speeds1, nb)]) for f in order])
        a, b, c, d = (ahead(table, by) for by in (0, 1, nb, nb + 1))
        self._coefficients = np.stack([a, b - a, c - a, d - c - b + a])        # (4, rows, 4)
        self._first = np.array([first[f] for f in feet])
        # Per step, its foot's turns but the first and the last, padded with +inf: the count
        # below a turn is the step bracketing it (searchsorted less one, within 0 … P - 2).
        width = max(max(len(fams[f].pieces) - 2 for f in order), 1)
        self._inner = np.full((len(feet), width), np.inf)
        for j, f in enumerate(feet):
            inner = fams[f].turns[1:-1]
            self._inner[j, :len(inner)] = inner
        self.straight = np.array([fams[f].straight for f in feet])
        # The parameter bounds (3m,): turn, stride scale, bend per step.
        self.lo = np.array([[fams[f].turns[0], SIGMA_RANGE[0], -MAX_BEND] for f in feet]).ravel()
        self.hi = np.array([[fams[f].turns[-1], SIGMA_RANGE[1], MAX_BEND] for f in feet]).ravel()
        lone = np.array([len(fams[f].pieces) == 1 for f in feet])
        self._blends = (~lone).astype(float) if lone.any() else None    # 0 where a foot has one step

    def ends(self, turn, r, sigma):
        """``(x, y, heading, speed)`` of every blended step's end (arrays of the shape of ``turn``,
        (…, m)), its stride scaled by ``sigma``, bent by ``r``."""
        end, _, _ = self.table(turn, r)
        return end[..., 0] * sigma, end[..., 1] * sigma, end[..., 2] + r, end[..., 3] * sigma

    def table(self, turn, r):
        """The end-pose tables blended at every step's turn and read at its bend: unscaled
        ``(x, y, turn, speed)`` (…, m, 4), and its derivatives by the turn and by the bend
        (…, m, 4): piecewise linear in each, the slope of the piece the value is read on
        (zero where the turn or the bend is held at the table's end)."""
        k = (turn[..., None] > self._inner).sum(-1) + self._first
        inv_span = self._inv_span.take(k)
        raw = (turn - self._turn0.take(k)) * inv_span
        alpha = np.minimum(np.maximum(raw, 0.0), 1.0)
        d_alpha = np.where(alpha == raw, inv_span, 0.0)
        if self._blends is not None:
            alpha, d_alpha = alpha * self._blends, d_alpha * self._blends
        raw = (r - self.r0) * self._inv_dr
        u = np.minimum(np.maximum(raw, 0.0), self._nb - 1.001)
        i = u.astype(int)
        f = (u - i)[..., None]
        d_f = np.where(u == raw, self._inv_dr, 0.0)[..., None]
        a, b, c, d = self._coefficients.take(k * self._nb + i, 1)
        w = alpha[..., None]
        along_turn = c + f * d
        along_bend = b + w * d
        return a + f * b + w * along_turn, along_turn * d_alpha[..., None], along_bend * d_f


def _chain(locoset, fams, feet) -> _StepChain:
    cache = locoset.__dict__.setdefault("_step_chains", {})
    key = tuple(int(f) for f in feet)
    if key not in cache:
        cache[key] = _StepChain(fams, key)
    return cache[key]


def _family(locoset, foot) -> _StepFamily:
    cache = locoset.__dict__.setdefault("_families", {})
    if foot not in cache:
        pieces = [p for p in locoset.steps if p.lead_in == foot]
        if not pieces:
            raise LocomotionError(f"motion library has no walk step starting on the "
                                  f"{'left' if foot == 0 else 'right'} foot")
        cache[foot] = _StepFamily(pieces)
    return cache[foot]


class _ReachTable:
    """Where a transition of ``m`` steps starting on a foot can put its last touchdown, without
    solving: for each bin of the touchdown's bearing seen from the start pose and of the
    heading change, the least and greatest distance from the start that sampled step
    shapes reach (:func:`_reach_tables`).  The bins are widened by one on every side: the
    table errs towards calling a landing possible (the solve decides).

    The samples are kept too, sorted by bin, with their first step's curvature: after a walk
    step the first transition step's curvature changes by at most ``TURN_CHANGE`` (the
    solve's penalty; :func:`_predicted_miss` allows ``REACH_TURN_SLACK`` more per further
    step), so only the samples whose first step may follow it count (:meth:`miss` with
    ``first_kappa``).

    ``bearing``, ``turn`` (n,): the sampled shapes' last touchdowns; ``near``, ``far`` (n,) the
    least and greatest distance each reaches with its strides scaled alike (NaN: not a
    bound for the near side); ``first`` (n,) their first step's curvature."""

    def __init__(self, lo, hi, cells, first, near, far):
        self.lo, self.hi = lo, hi           # (bins², ) least and greatest distance per bin
        # The samples sorted by bin (``cells``), and where each bin's begin (bins² + 1,).
        self.cells, self.first, self.near, self.far = cells, first, near, far
        self.begins = np.concatenate([[0], np.cumsum(np.bincount(cells, minlength=self._bins ** 2))])

    @classmethod
    def sampled(cls, bearing, turn, near, far, first) -> "_ReachTable":
        cell = cls._cells(bearing, turn)
        nb = cls._bins
        lo = np.full(nb * nb, np.inf)
        hi = np.full(nb * nb, -np.inf)
        counted = ~np.isnan(near)
        np.minimum.at(lo, cell[counted], near[counted])
        np.maximum.at(hi, cell, far)
        order = np.argsort(cell, kind="stable")
        # (Stored small: 16-bit bins, 32-bit floats; the solve decides, not the last digit.)
        return cls(cls._widened(lo.reshape(nb, nb), np.minimum), cls._widened(hi.reshape(nb, nb), np.maximum),
                   cell[order].astype(np.int16), *(v[order].astype(np.float32) for v in (first, near, far)))

    @staticmethod
    def _widened(table, pick):
        out = table.copy()
        for a in (-1, 0, 1):
            for b in (-1, 0, 1):
                pick(out, np.roll(table, (a, b), (0, 1)), out=out)
        return out.ravel()

    _bins = int(round(2 * math.pi / math.radians(3.0)))

    @classmethod
    def _cells(cls, bearing, turn):
        width = 2 * math.pi / cls._bins
        i = np.floor((np.asarray(bearing) + math.pi) / width).astype(int) % cls._bins
        j = np.floor((np.asarray(wrap(turn)) + math.pi) / width).astype(int) % cls._bins
        return i * cls._bins + j

    def miss(self, start_pose, entry_pose, first_kappa=None, allowed=TURN_CHANGE) -> float:
        """How far (m) the entry lies beyond the distances the table reaches in its bin
        (0 inside them, inf when no sampled shape comes near its bearing and heading);
        ``first_kappa`` (optional): the curvature of the step before the transition's first:
        only the samples whose first step's curvature lies within ``allowed`` of it count."""
        dx, dy = entry_pose[0] - start_pose[0], entry_pose[1] - start_pose[1]
        c, s = math.cos(start_pose[2]), math.sin(start_pose[2])
        x, y = c * dx + s * dy, -s * dx + c * dy
        cell = int(self._cells(math.atan2(y, x), entry_pose[2] - start_pose[2]))
        lo, hi = self.lo[cell], self.hi[cell]
        if lo > hi:
            return math.inf
        if first_kappa is not None:
            lo, hi = self._following(cell, first_kappa, allowed)
            if lo > hi:
                return math.inf
        rho = math.hypot(x, y)
        return max(lo - rho, rho - hi, 0.0)

    def _following(self, cell, first_kappa, allowed):
        """The least and greatest distance of the samples in ``cell`` and its neighbours (the
        widened bin) whose first step's curvature lies within ``allowed`` of ``first_kappa``."""
        nb = self._bins
        i, j = divmod(cell, nb)
        firsts, ends = [], []
        for a in (i - 1, i, i + 1):
            row = (a % nb) * nb
            if 0 < j < nb - 1:
                firsts.append(row + j - 1)          # three bins in a row
                ends.append(row + j + 2)
            else:
                firsts += [row + b % nb for b in (j - 1, j, j + 1)]
                ends += [row + b % nb + 1 for b in (j - 1, j, j + 1)]
        bounds = self.begins[firsts + ends].tolist()
        k = len(firsts)
        take = np.concatenate([np.arange(a, b) for a, b in zip(bounds[:k], bounds[k:])])
        if not len(take):
            return math.inf, -math.inf
        keep = take[np.abs(self.first[take] - first_kappa) <= allowed]
        near = self.near[keep]
        near = near[~np.isnan(near)]
        return (float(near.min()) if len(near) else math.inf), (float(self.far[keep].max()) if len(keep) else -math.inf)


def _reach(locoset, fams, foot, m) -> _ReachTable | None:
    """The :class:`_ReachTable` of ``m`` steps starting on ``foot`` (None beyond ``REACH_MAX_STEPS``)."""
    if m > REACH_MAX_STEPS:
        return None
    cache = locoset.__dict__.setdefault("_reach_tables", {})
    if foot not in cache:
        names = ("lo", "hi", "cells", "first", "near", "far")

        def build():
            units = {f: _unit_steps(locoset, fams, f) for f in fams}
            # Seeded per foot: the same library always predicts the same.
            tables = _reach_tables(units, foot, np.random.default_rng(1000 + foot))
            got = {k: np.stack([getattr(t, k) for t in tables]) for k in ("lo", "hi", "first", "near", "far")}
            got["cells"] = np.stack([t.cells for t in tables])
            return got
        bins = (REACH_MAX_STEPS, _ReachTable._bins ** 2)
        samples = (REACH_MAX_STEPS, _REACH_SAMPLES)
        got = _derived_arrays(locoset, f"reach-{foot}", build, {k: bins if k in ("lo", "hi") else samples
                                                                 for k in names})
        cache[foot] = [_ReachTable(*(got[k][t] for k in names)) for t in range(REACH_MAX_STEPS)]
    return cache[foot][m - 1]


@functools.lru_cache(maxsize=None)
def _derived_source() -> str:
    return prepcache.source_digest(sys.modules[__name__], metrics, kinematics)


def _derived_arrays(locoset, name, build, shapes) -> dict:
    """``build()``'s arrays (a dict of the given ``shapes``), read from the disk cache
    (``prepcache``, kind ``walk-tables``) when a set of the same library and this code derived
    them before: the reach tables and the limbs' reach cost ~50 and ~110 ms to build, which a
    one-shot plan would pay every time.  A set not made by ``LocomotionSet.from_library``
    builds them; a file of other arrays or shapes is a miss."""
    base = locoset.prepared_key()
    key = None if base is None else prepcache.digest(base, name, _derived_source())
    got = prepcache.load("walk-tables", key) if key is not None else None
    if got is None or {k: v.shape for k, v in got.items()} != shapes:
        got = build()
        if key is not None:
            prepcache.save("walk-tables", key, got, keep=12)     # three entries per library
    return got


def _reach_tables(units, foot, rng):
    """The :class:`_ReachTable` of 1 … ``REACH_MAX_STEPS`` steps starting on ``foot``, from
    ``_REACH_SAMPLES`` sampled shapes of that many steps (each table reads their first steps).

    Each step's turn, bend and stride scale lie within the solve's bounds: its curvature
    changes by at most ``TURN_CHANGE`` from step to step, and the step is one of the unit
    steps (:func:`_unit_steps`) nearest that curvature, picked at random among the
    turn/bend splits near it (a turning blend bent back is a shape of its own).  A shape's
    strides all scaled alike keep its bearing and heading change, so each sample stands for
    the distances of every common scale its strides allow."""
    m, n = REACH_MAX_STEPS, _REACH_SAMPLES
    feet = [foot if j % 2 == 0 else 1 - foot for j in range(m)]
    lo = np.array([units[f][0][0] for f in feet])
    hi = np.array([units[f][0][-1] for f in feet])
    # Half the shapes random walks of curvature, strides scaled one by one (those come
    # nearest); half bending smoothly, the curvature a quadratic along the steps, the strides
    # all alike (those reach farthest for a bearing and heading change).
    kappa = np.empty((n, m))
    kappa[:, 0] = rng.uniform(lo[0], hi[0], n)
    for j in range(1, m):
        kappa[:, j] = kappa[:, j - 1] + rng.uniform(-TURN_CHANGE, TURN_CHANGE, n)
    smooth = n // 2
    ramp = np.arange(m) - 0.5 * (m - 1)
    kappa[:smooth] = rng.uniform(lo.min(), hi.max(), (smooth, 1)) + \
        rng.uniform(-TURN_CHANGE, TURN_CHANGE, (smooth, 1)) * ramp + \
        rng.uniform(-0.5 * TURN_CHANGE, 0.5 * TURN_CHANGE, (smooth, 1)) * (ramp ** 2 - np.mean(ramp ** 2)) + \
        rng.uniform(-_REACH_SPLIT, _REACH_SPLIT, (smooth, m))
    kappa = np.clip(kappa, lo, hi)
    x = np.empty((n, m))
    y = np.empty((n, m))
    h = np.empty((n, m))
    for j, f in enumerate(feet):
        k_sorted, ux, uy, uh = units[f]
        pick = np.minimum(np.searchsorted(k_sorted, kappa[:, j] + rng.uniform(-_REACH_SPLIT, _REACH_SPLIT, n)),
                          len(k_sorted) - 1)
        x[:, j], y[:, j], h[:, j] = ux[pick], uy[pick], uh[pick]
        if j == 0:
            first = k_sorted[pick]          # the first step's curvature
    sigma = rng.uniform(SIGMA_RANGE[0], SIGMA_RANGE[1], (n, m))
    sigma[:smooth] = 1.0
    heading = np.cumsum(h, axis=1)
    before = np.concatenate([np.zeros((n, 1)), heading[:, :-1]], axis=1)
    z = np.cumsum(np.exp(1j * before) * (x + 1j * y) * sigma, axis=1)         # touchdowns
    rho = np.abs(z)
    near = rho * SIGMA_RANGE[0] / np.minimum.accumulate(sigma, axis=1)
    # (The smooth shapes shortened to the least stride come nearer than solves land: bends
    # and curvature changes at their limits.  The near distance is the random walks'.)
    near[:smooth] = np.nan
    far = rho * SIGMA_RANGE[1] / np.maximum.accumulate(sigma, axis=1)
    bearing = np.angle(z)
    return [_ReachTable.sampled(bearing[:, k], heading[:, k], near[:, k], far[:, k], first) for k in range(m)]


def _unit_steps(locoset, fams, foot):
    """The blended steps of ``foot`` on a grid of turn × bend, unscaled, sorted by curvature
    (:class:`_StepFamily`): ``(curvature, x, y, heading change)`` arrays."""
    fam = fams[foot]
    # The steps' own turns as well: a blend between two steps is shorter than the longer one.
    turns = np.union1d(np.linspace(fam.turns[0], fam.turns[-1], 31), fam.turns)
    turn, bend = np.meshgrid(turns, _BEND_GRID)
    x, y, h, _ = _chain(locoset, fams, [foot]).ends(turn.reshape(-1, 1), bend.reshape(-1, 1), 1.0)
    kappa = h[:, 0] - fam.straight
    order = np.argsort(kappa)
    return kappa[order], x[order, 0], y[order, 0], h[order, 0]


def _transition(locoset, start_pose, foot, entry_pose, entry_foot, mean_step, clearance=None,
                need=0.0, corridor=None, s_path=0.0, route=None, incoming=None):
    """Inverse blending of the last steps onto the arrival's entry pose (paper §5, [15]).

    Every transition step has its own shape: a turn (the blend of the two walk
    steps of its foot bracketing it), a stride scale and a bend, so the steps
    can curve into the entry, straighten, or swing out and back (an S-curve).
    A damped Gauss-Newton solve (:func:`_damped_gauss_newton`) puts the last
    touchdown on the arrival's entry pose (:func:`_solve_transition` has the
    terms).  The step count has the parity that lands on the arrival's foot and
    is the one whose strides cover the rest of ``route`` (the curve the walk
    follows into the entry) nearest to full length, or the next nearest
    (:func:`_transition_counts`); the count the reach table predicts to land
    nearer (:func:`_predicted_miss`) is solved first, and the other when the
    first misses by more than ``TRANSITION_GOOD``.  Returns the placed steps and
    the pose they reach.
    """
    fams = {f: _family(locoset, f) for f in (foot, 1 - foot)}
    left, counts = _transition_counts(fams, start_pose, foot, entry_pose, entry_foot, mean_step, route)
    counts.sort(key=lambda m: _predicted_miss(locoset, fams, start_pose, foot, entry_pose, m, incoming))
    best = None
    for m in counts:
        found = _solve_transition(locoset, fams, start_pose, foot, entry_pose, entry_foot, m, left,
                                  clearance, need, corridor, s_path, route, incoming)
        if best is None or found[0] < best[0]:
            best = found
        if _transition_good(found):
            break
    return _placed_transition(fams, start_pose, best)


def _transition_counts(fams, start_pose, foot, entry_pose, entry_foot, mean_step, route):
    """The distance ``left`` along ``route`` (or straight) from ``start_pose`` to the entry, and
    the (at most two) step counts a transition from there tries: the parity that lands on
    ``entry_foot``, strides within ``SIGMA_RANGE`` of the steps' chords (10 % more either way:
    strides turning through the route are a little shorter than its arc), nearest to full
    strides first."""
    left = float(route.length - route.project(np.array(start_pose[:2]))[0]) if route is not None else \
        math.hypot(entry_pose[0] - start_pose[0], entry_pose[1] - start_pose[1])
    shortest = SIGMA_RANGE[0] * min(fam.chords[0] for fam in fams.values())
    longest = SIGMA_RANGE[1] * max(fam.chords[1] for fam in fams.values())
    first = 2 if foot == entry_foot else 1      # an even count lands on the foot standing now
    counts = range(first, first + 2 * int(left / max(shortest, 1e-3) / 2 + 2), 2)
    fits = [m for m in counts if 0.9 * shortest <= left / m <= 1.1 * longest] or \
        [min(counts, key=lambda m: abs(m * mean_step - left))]
    fits.sort(key=lambda m: abs(m * mean_step - left))
    return left, fits[:2]


def _predicted_miss(locoset, fams, start_pose, foot, entry_pose, m, incoming=None) -> float:
    """How far (m) ``m`` steps from ``start_pose`` after the placed step ``incoming`` (optional)
    are predicted to miss ``entry_pose`` by the reach table (:class:`_ReachTable`), no less
    than ``REACH_SLACK`` (nearer is as good as landing: the table's error); ``REACH_SLACK``
    for a count without a table."""
    table = _reach(locoset, fams, foot, m)
    if table is None:
        return REACH_SLACK
    # The transition's first step may change the curvature of the step before it by TURN_CHANGE,
    # and by REACH_TURN_SLACK more per further step (the solve's limit is a penalty, and the
    # further steps take over some of the first one's turn).
    allowed = TURN_CHANGE + REACH_TURN_SLACK * (m - 1)
    return max(table.miss(start_pose, entry_pose, _incoming_curvature(fams, incoming), allowed), REACH_SLACK)


def _incoming_curvature(fams, incoming):
    """The curvature (heading change less its foot's straight turn) of the placed step
    ``incoming`` before a transition, which the transition's first step continues; None
    when it is no walk or transition step (or None)."""
    if incoming is None or incoming.kind not in ("walk", "transition"):
        return None
    return float(incoming.piece.end_pose(incoming.r)[2]) - fams[incoming.piece.lead_in].straight


def _transition_good(found) -> bool:
    """Whether a solve (:func:`_solve_transition`) lands within ``TRANSITION_GOOD``."""
    return found[1] <= TRANSITION_GOOD[0] and found[2] <= TRANSITION_GOOD[1]


def _placed_transition(fams, start_pose, found):
    """The placed steps of a solve (:func:`_solve_transition`) from ``start_pose``, and the pose
    they reach."""
    _, _, _, feet, params = found
    placed = []
    pose = start_pose
    for f, (turn, sigma, r) in zip(feet, params):
        step = _Placed(fams[f].piece(turn), tuple(float(v) for v in pose), float(r), sigma=float(sigma),
                       kind="transition")
        placed.append(step)
        pose = step.end()
    return placed, pose


def _solve_transition(locoset, fams, start_pose, foot, entry_pose, entry_foot, m, left, clearance, need,
                      corridor, s_path, route, incoming):
    """The transition's ``m`` steps by damped Gauss-Newton on :func:`_transition_problem`'s
    residuals, solved from every first guess (:func:`_transition_guesses`) at once, the best
    kept.  Returns ``(cost, miss m, heading miss rad, feet, params (m, 3): turn, stride scale,
    bend per step)``."""
    problem = _transition_problem(locoset, fams, start_pose, foot, entry_pose, entry_foot, m, left,
                                  clearance, need, corridor, s_path, incoming)
    yaw_off = locoset.gait_offsets()[0]
    guesses = _transition_guesses(problem.chain, problem.feet, problem.straight, start_pose, entry_pose,
                                  yaw_off[foot], yaw_off[entry_foot], left, route, problem.lo, problem.hi)
    X, R = _damped_gauss_newton(problem.residuals, guesses, problem.lo, problem.hi)
    k = int(np.argmin(np.einsum("kr,kr->k", R, R)))
    x, r0 = X[k], R[k]
    scale = _TRANSITION_SCALE
    miss = math.hypot(r0[0] * scale[0], r0[1] * scale[1])
    return float(r0 @ r0), miss, abs(float(r0[2] * scale[2])), list(problem.feet), x.reshape(m, 3)


_TRANSITION_SCALE = (0.01, 0.01, math.radians(1.0))     # residual units of the landing: 1 cm, 1°
_TRANSITION_INV_SCALE = 1.0 / np.array(_TRANSITION_SCALE)
_PROBE_STEP = 1e-6      # m: the one-sided rows' gradients by their probe points moved this far
_PROBE_SHIFTS = np.array([0.0, _PROBE_STEP, 1j * _PROBE_STEP])[:, None, None]
_STRIDE_SCALED = np.array([1.0, 1.0, 0.0, 1.0])     # a step's x, y, heading, speed: those the stride scales
_HEADING_COLUMN = 1.0 - _STRIDE_SCALED


@dataclass
class _TransitionProblem:
    feet: tuple
    straight: np.ndarray        # per step, its foot's straight turn (:class:`_StepFamily`)
    lo: np.ndarray              # parameter bounds (3m,)
    hi: np.ndarray
    chain: _StepChain
    residuals: object           # P (N, 3m) → residual rows (N, R) and their Jacobian (N, 3m, R)


@functools.lru_cache(maxsize=None)
def _transition_layout(m, kappa_in, speed_in, clearance, corridor):
    """What :func:`_transition_problem`'s rows and Jacobian share for ``m`` steps and the terms
    present (an incoming curvature and speed, obstacle rows, corridor rows)."""
    d_kappa_cols = m - 1 + kappa_in
    d_speed_cols = m - 1 + speed_in
    # Residual columns: pose error (3), stride scales, bends, curvature change and its hinge,
    # speed change, then the obstacle rows (touchdowns) and the corridor rows (touchdowns and
    # step middles).
    width = 3 + 2 * m + 2 * d_kappa_cols + d_speed_cols + (m if clearance else 0) \
        + (2 * m if clearance and corridor else 0)
    cut = tuple(int(c) for c in np.cumsum([3, m, m, d_kappa_cols, d_kappa_cols, d_speed_cols, m]))
    # The Jacobian's constant parts, laid out (step, parameter, row): the stride and bend
    # rows' slopes, the step-to-step differences (step j's value enters change c with sign
    # ±1), which steps move which touchdowns, and which point each one-sided row reads.
    fixed = np.zeros((m, 3, 2 * m))
    fixed[np.arange(m), 1, np.arange(m)] = 0.3 / 0.1
    fixed[np.arange(m), 2, m + np.arange(m)] = BEND_WEIGHT / math.radians(10.0)

    def changes(cols):
        D = np.zeros((m, cols))
        first = cols - (m - 1)
        D[np.arange(m - 1), first + np.arange(m - 1)] = -1.0
        D[np.arange(1, m), first + np.arange(m - 1)] = 1.0
        if first:
            D[0, 0] = 1.0
        return D[:, None, :]
    moves = np.arange(m)[:, None] <= np.arange(m)[None, :]                   # step i moves touchdown j ≥ i
    turned = 1j * moves                     # its heading turns the path from touchdown i on
    # Each one-sided row's point as a blend of the touchdowns (m, rows): the touchdowns'
    # clearance rows, then (with a corridor) the touchdowns' and the step middles' corridor rows.
    downs = np.eye(m)
    middles = 0.5 * (downs + np.eye(m, k=1))
    probe_weights = np.concatenate([downs, downs, middles], 1) if corridor else downs
    # How much of an end's excess a point within a step of it is allowed: (start's, entry's)
    # weights for the touchdowns and for touchdowns then step middles (in steps from the start).
    at = np.arange(1, m + 1, dtype=float)

    def fade(at):
        return np.stack([np.clip(1.0 - at, 0.0, 1.0), np.clip(1.0 - (m - at), 0.0, 1.0)])
    return (width, cut, fixed, changes(d_kappa_cols), changes(d_speed_cols) * (0.3 / 0.08),
            moves[:, None, :].astype(float), turned, probe_weights[:, None, :] / _PROBE_STEP,
            fade(at), fade(np.concatenate([at, at - 0.5])))


def _transition_problem(locoset, fams, start_pose, foot, entry_pose, entry_foot, m, left, clearance, need,
                        corridor, s_path, incoming) -> _TransitionProblem:
    """The transition's ``m`` steps as least squares.  Residual rows: the last touchdown's
    pose error (units 1 cm, 1°); stride scales near 1 and bends near 0; the curvature
    (:class:`_StepFamily`) and speed changing little from step to step, from the walk step
    ``incoming`` on (a departure gives its exit speed only), and a hinge beyond
    ``TURN_CHANGE`` of curvature change; each touchdown keeping the root clear of obstacles
    and, with ``corridor`` (planned path, clearance, need; ``s_path`` the start's arc length
    on it), touchdowns and step middles inside the corridor.

    The Jacobian is analytic: the touchdowns are a running sum of the steps' end vectors,
    each rotated by the headings of the steps before it, so step i's parameters move
    touchdown j ≥ i by its own end vector's derivative (rotated) plus its heading's turn of
    the path from touchdown i to j; the step-to-step rows are linear in the steps' headings
    and speeds.  The one-sided rows (clearance, corridor) each read one point (a touchdown
    or a step middle): their gradients by that point are finite differences of the point
    moved by ``_PROBE_STEP`` in x and y, evaluated in the same batch."""
    feet = tuple(foot if j % 2 == 0 else 1 - foot for j in range(m))
    chain = _chain(locoset, fams, feet)
    straight = chain.straight
    kappa_in, speed_in = _incoming_curvature(fams, incoming), None
    if incoming is not None:
        speed_in = incoming.piece.mean_speed * incoming.sigma if kappa_in is not None else incoming.piece.exit_speed
    lo, hi = chain.lo, chain.hi
    scale = _TRANSITION_SCALE
    reach = (s_path - 0.2, s_path + left + 1.0)
    z0 = complex(start_pose[0], start_pose[1])
    layout = _transition_layout(m, kappa_in is not None, speed_in is not None, clearance is not None,
                                corridor is not None)
    width, cut, fixed, kappa_changes, speed_changes, moves, turned, probe_weights = layout[:8]
    d_kappa_cols, d_speed_cols = kappa_changes.shape[-1], speed_changes.shape[-1]
    # An end already too near an obstacle or beside the corridor (an entry placed off the
    # path) lets the points within a step of it as near or as far out, fading over the step.
    ends_xy = np.array([start_pose[:2], entry_pose[:2]])
    fade_downs, fade_probes = layout[8:]
    if clearance is not None:
        near = np.maximum(need - clearance(ends_xy), 0.0)
        near_allowance = np.maximum(near[0] * fade_downs[0], near[1] * fade_downs[1])
    if corridor is not None:
        ends, _ = _corridor_excess(corridor, ends_xy, *reach)
        allowance = np.maximum(ends[0] * fade_probes[0], ends[1] * fade_probes[1])   # touchdowns, middles
    shifts, inv_scale = _PROBE_SHIFTS, _TRANSITION_INV_SCALE

    def one_sided(probes):
        """The clearance and corridor rows (…, m or 3m) for touchdowns and step middles
        ``probes`` (…, 2m) complex."""
        if corridor is None:
            downs = np.empty(probes.shape[:-1] + (m, 2))
            downs[..., 0], downs[..., 1] = probes[..., :m].real, probes[..., :m].imag
            # Each touchdown keeps the root clear of obstacles (one-sided: zero when clear).
            return np.maximum(need - clearance(downs) - near_allowance, 0.0) / 0.005
        # As above, and touchdowns and step middles inside the corridor
        # (:func:`_corridor_excess`; its clearance and need are the solve's): the
        # touchdowns' and the nearest path points' clearances in one lookup.
        s_near, off = corridor[0].project_xy(probes.real, probes.imag, reach)
        pts = np.empty(probes.shape[:-1] + (3 * m, 2))
        pts[..., :m, 0], pts[..., :m, 1] = probes[..., :m].real, probes[..., :m].imag
        pts[..., m:, 0], pts[..., m:, 1] = corridor[0].xy_at(s_near)
        free = clearance(pts)
        out = np.empty(probes.shape[:-1] + (3 * m,))
        out[..., :m] = np.maximum(need - free[..., :m] - near_allowance, 0.0) / 0.005
        beyond = np.maximum(off - np.maximum(free[..., m:] - need, 0.0), 0.0)
        out[..., m:] = np.maximum(beyond - allowance, 0.0) / 0.005
        return out

    def residuals(P):
        """Residual rows (N, R) and their Jacobian (N, 3m, R) for parameter rows P (N, 3m):
        turn, stride scale, bend per step.  (Written into few arrays, numpy calls kept few:
        the batches are small and many.)"""
        N = len(P)
        P = P.reshape(N, m, 3)
        sigma, bend = P[..., 1], P[..., 2]
        end, by_turn, by_bend = chain.table(P[..., 0], bend)                 # (N, m, 4)
        # Each step's (x, y, heading, speed) and their derivatives (N, m, 3, 4) by its turn,
        # stride and bend; x, y and speed scale with the stride, the heading adds the bend.
        scaling = sigma[..., None] * _STRIDE_SCALED + _HEADING_COLUMN
        step = end * scaling
        step[..., 2] += bend
        d_step = np.empty((N, m, 3, 4))
        d_step[..., 0, :] = by_turn * scaling
        d_step[..., 1, :] = end * _STRIDE_SCALED
        d_step[..., 2, :] = by_bend * scaling + _HEADING_COLUMN
        rh = step[..., 2]
        heading = start_pose[2] + np.cumsum(rh, axis=1)                       # after each step
        before = np.empty((N, m))
        before[:, 0] = start_pose[2]
        before[:, 1:] = heading[:, :-1]
        rot = np.exp(1j * before)
        # (x, y) as one complex number: the rows' first two columns viewed as complex.
        z = z0 + np.cumsum(rot * step.view(complex)[..., 0], axis=1)          # touchdowns
        # d touchdown j / d parameter of step i (N, m, 3, m): zero for j < i.
        d_head = d_step[..., 2]
        dz = (rot[..., None] * d_step.view(complex)[..., 0])[..., None] * moves \
            + d_head[..., None] * ((z[:, None, :] - z[:, :, None]) * turned)[:, :, None, :]
        kappa = rh - straight
        out = np.empty((N, width))
        J = np.empty((N, m, 3, width))
        out[:, 0] = z[:, -1].real
        out[:, 1] = z[:, -1].imag
        out[:, 2] = heading[:, -1]
        out[:, :3] -= entry_pose
        out[:, 2] = wrap(out[:, 2])
        out[:, :3] *= inv_scale
        J[..., 0] = dz[..., -1].real * inv_scale[0]
        J[..., 1] = dz[..., -1].imag * inv_scale[1]
        J[..., 2] = d_head * inv_scale[2]
        out[:, cut[0]:cut[1]] = 0.3 * (sigma - 1.0) / 0.1
        out[:, cut[1]:cut[2]] = bend * (BEND_WEIGHT / math.radians(10.0))
        J[..., cut[0]:cut[2]] = fixed
        d_kappa = out[:, cut[2]:cut[3]]
        if kappa_in is not None:
            d_kappa[:, 0] = kappa[:, 0] - kappa_in
        np.subtract(kappa[:, 1:], kappa[:, :-1], out=d_kappa[:, d_kappa_cols - (m - 1):])
        excess = np.abs(d_kappa) - TURN_CHANGE
        out[:, cut[3]:cut[4]] = np.maximum(excess, 0.0) * (1.0 / math.radians(1.0))
        hinge = np.where(excess > 0.0, np.sign(d_kappa) * (1.0 / math.radians(1.0)), 0.0)
        d_kappa *= 0.5 / math.radians(10.0)
        J_kappa = d_head[..., None] * kappa_changes                          # (N, m, 3, cols)
        J[..., cut[2]:cut[3]] = J_kappa * (0.5 / math.radians(10.0))
        np.multiply(J_kappa, hinge[:, None, None, :], out=J[..., cut[3]:cut[4]])
        d_speed = out[:, cut[4]:cut[5]]
        speed = step[..., 3]
        if speed_in is not None:
            d_speed[:, 0] = speed[:, 0] - speed_in
        np.subtract(speed[:, 1:], speed[:, :-1], out=d_speed[:, d_speed_cols - (m - 1):])
        d_speed *= 0.3 / 0.08
        np.multiply(d_step[..., 3, None], speed_changes, out=J[..., cut[4]:cut[5]])
        if clearance is not None:
            # The one-sided rows at the probes and at the probes moved in x and in y, at once;
            # a step middle moves by half its two touchdowns (the start's is fixed).
            probes = np.empty((N, 2 * m), complex)                            # touchdowns, middles
            probes[:, :m] = z
            probes[:, m] = z0
            probes[:, m + 1:] = z[:, :-1]
            probes[:, m:] += z
            probes[:, m:] *= 0.5
            rows = one_sided(probes + shifts)
            out[:, cut[5]:] = rows[0]
            # Row r's slope by parameter p: Σ_j (∂x_j/∂p · ∂r/∂x + ∂y_j/∂p · ∂r/∂y) · weight(j, r),
            # as one product of the touchdowns' derivatives (x, y interleaved) and the rows'
            # gradients spread over the touchdowns (N, 2m, rows).
            spread = ((rows[1:] - rows[0]).transpose(1, 0, 2)[:, None] * probe_weights).reshape(N, 2 * m, -1)
            J[..., cut[5]:] = (dz.view(float).reshape(N, 3 * m, 2 * m) @ spread).reshape(N, m, 3, -1)
        return out, J.reshape(N, 3 * m, width)

    return _TransitionProblem(feet, straight, lo, hi, chain, residuals)


@functools.lru_cache(maxsize=None)
def _hermite_basis(m):
    """The cubic Hermite basis (8m + 1, 4) for start, start tangent, end, end tangent at 8
    samples per step."""
    w = np.linspace(0.0, 1.0, 8 * m + 1)[:, None]
    return np.hstack([2 * w ** 3 - 3 * w ** 2 + 1, w ** 3 - 2 * w ** 2 + w, -2 * w ** 3 + 3 * w ** 2, w ** 3 - w ** 2])


@functools.lru_cache(maxsize=None)
def _hermite_slopes(m):
    """The basis' derivatives (m, 4) at the end of every step."""
    s = np.arange(1, m + 1)[:, None] / m
    return np.hstack([6 * s ** 2 - 6 * s, 3 * s ** 2 - 4 * s + 1, 6 * s - 6 * s ** 2, 3 * s ** 2 - 2 * s])


def _transition_guesses(chain, feet, straight, start_pose, entry_pose, yaw_start, yaw_entry, left,
                        route, lo, hi):
    """First guesses (K, 3m) for the transition's parameters: the walking direction's change
    spread over the steps, read along ``route``, along a cubic from the start to the
    entry, and evenly; each step's stride scaled to an even share of the distance."""
    m = len(feet)
    d0 = start_pose[2] - yaw_start                 # walking directions at the two ends
    d1 = entry_pose[2] - yaw_entry
    u = np.arange(1, m + 1) / m
    dirs = []
    if route is not None and m > 1:
        s0 = float(route.project(np.array(start_pose[:2]))[0])
        tangent = route.tangent_at(s0 + u[:-1] * (route.length - s0))
        dirs.append((np.concatenate([tangent, [d1]]), left / m))
    # Hermite cubic from the start to the entry, tangents along the two walking directions
    # (points as complex numbers), sampled 8 times per step.
    p0, p1 = complex(*start_pose[:2]), complex(*entry_pose[:2])
    gap = abs(p1 - p0)
    t0, t1 = gap * cmath.exp(1j * d0), gap * cmath.exp(1j * d1)
    ends = np.array([p0, t0, p1, t1])
    curve, vel = _hermite_basis(m) @ ends, _hermite_slopes(m) @ ends
    cubic_dirs = np.angle(vel)
    cubic_dirs[-1] = d1
    dirs.append((cubic_dirs, float(np.abs(np.diff(curve)).sum()) / m))
    dirs.append((d0 + u * float(wrap(d1 - d0)), gap / m))
    heading = np.array([d for d, _ in dirs])                               # (D, m)
    chord = np.array([c for _, c in dirs])[:, None]
    kappa = wrap(np.diff(np.concatenate([np.full((len(dirs), 1), d0), heading], 1), axis=1))
    turn = np.clip(straight + kappa, lo[0::3], hi[0::3])
    bend = np.clip(kappa - (turn - straight), -MAX_BEND, MAX_BEND)
    x, y, _, _ = chain.ends(turn, bend, 1.0)
    length = np.hypot(x, y)
    sigma = np.clip(chord / np.maximum(length, 1e-6), SIGMA_RANGE[0], SIGMA_RANGE[1])
    return np.stack([turn, sigma, bend], -1).reshape(len(dirs), -1)


_DAMPING_LEVELS = (0.3, 1.0, 3.0, 10.0, 100.0, 1000.0)   # dampings tried at once, times a start's


def _damped_gauss_newton(residuals, X, lo, hi, iterations=20):
    """Least squares by damped Gauss-Newton (Levenberg-Marquardt) within the box lo…hi, from
    every start row of ``X`` (K, n) at once (one batch of residual rows per iteration).

    ``residuals`` maps parameter rows (N, n) to residual rows (N, R) and their Jacobian
    (N, n, R).  Every iteration tries each start's step at all of ``_DAMPING_LEVELS`` times
    its damping in the same batch and keeps the best (the batches are small, so a wider
    one costs little more, where a rejected step would cost an iteration).  Parameters
    that the descent direction holds against a bound are left out of the step (a projected
    full step would keep trying to leave the box and stall).  A start is done when its
    step gains under 1 % of its cost, or under 0.03 (residual units are 1 cm and 1°: a
    near-zero cost creeping by more than 1 % moves the steps by under 2 mm; the blended
    steps are piecewise linear in the turn, so the solve creeps at kinks), or when the
    linear model predicts under half that gain for every damping (the step is not tried).
    Returns the solutions (K, n) and their residual rows (K, R)."""
    X = np.array(X, dtype=float)
    K, n = X.shape
    levels = np.array(_DAMPING_LEVELS)
    L = len(levels)
    r, Jt = residuals(X)
    cost = np.einsum("kr,kr->k", r, r).tolist()
    lam = [1e-2] * K
    live = list(range(K))
    at_lo, at_hi = lo + 1e-9, hi - 1e-9
    for _ in range(iterations):
        k = len(live)
        x, J, r_live = (X, Jt, r) if k == K else (X[live], Jt[live], r[live])
        g = (J @ r_live[:, :, None])[..., 0]
        held = ((x <= at_lo) & (g > 0.0)) | ((x >= at_hi) & (g < 0.0))
        A = J @ J.transpose(0, 2, 1)
        # (A + λ D) step = −g for every damping λ at once, D = diag(A): with A's symmetric
        # eigendecomposition scaled by D, S = D^-½ A D^-½ = Q Λ Qᵀ, step = −D^-½ Q (Qᵀ D^-½ g) / (Λ + λ).
        # A held parameter's row and column are left out (zero), its right side 0: no step.
        inv = np.where(held, 0.0, 1.0 / np.sqrt(A.diagonal(axis1=1, axis2=2) + 1e-9))
        w, Q = np.linalg.eigh(A * inv[:, :, None] * inv[:, None, :])
        damping = np.array([lam[i] for i in live])[:, None] * levels                  # (k, L)
        y = ((inv * g)[:, None] @ Q) / (w[:, None, :] + damping[:, :, None] + 1e-12)   # (k, L, n)
        cand = np.minimum(np.maximum(x[:, None] - (y @ Q.transpose(0, 2, 1)) * inv[:, None, :], lo), hi)
        d = cand - x[:, None]
        gain = -((d @ A + 2.0 * g[:, None]) * d).sum(-1)                 # the linear model's
        hopeful = (gain.max(1) >= 0.5 * np.maximum(1e-2 * np.array([cost[i] for i in live]), 0.03)).tolist()
        if not all(hopeful):
            live = [i for i, h in zip(live, hopeful) if h]
            if not live:
                break
            cand, damping = cand[hopeful], damping[hopeful]
            k = len(live)
        cand = cand.reshape(k * L, n)
        r_new, J_new = residuals(cand)
        c_new = np.einsum("kr,kr->k", r_new, r_new).reshape(k, L).tolist()
        damping = damping.tolist()
        done = set()
        for a, i in enumerate(live):
            row = c_new[a]
            best = min(range(L), key=row.__getitem__)
            if row[best] < cost[i]:
                if cost[i] - row[best] < max(1e-2 * cost[i], 0.03):
                    done.add(i)
                won = a * L + best
                X[i], r[i], Jt[i], cost[i] = cand[won], r_new[won], J_new[won], row[best]
                lam[i] = damping[a][best] * 0.3
            else:
                lam[i] = damping[a][-1] * 10.0
                if lam[i] > 1e6:
                    done.add(i)
        # Starts far behind the best are not worth their iterations.
        worst = 4.0 * min(cost) + 100.0
        live = [i for i in live if i not in done and cost[i] <= worst]
        if not live:
            break
    return X, r


# -- 4. short range -------------------------------------------------------------
def _blend_order(pieces, weights):
    """The pieces of a blend that take part (weight over 1e-4), dominant first, and their
    weights normalised to sum to one."""
    # (Sorted as plain floats: a few weights, many blends; equal weights, which np.argsort
    # may order either way, last first.)
    weights = np.asarray(weights, dtype=float).tolist()
    order = [i for i in sorted(range(len(weights)), key=weights.__getitem__)[::-1] if weights[i] > 1e-4]
    kept = np.array([weights[i] for i in order])
    return [pieces[i] for i in order], kept / kept.sum()


def _blend_many(pieces, weights) -> Piece:
    """Blend of stepping clips with the same step pattern (see :func:`blend_clips`; what it
    reads of the library's clips, time-normalised, is kept on them); the contacts are the
    dominant clip's, time-normalised."""
    pieces, weights = _blend_order(pieces, weights)
    if len(pieces) == 1:
        return pieces[0]
    main = pieces[0]
    n = max(p.n_frames for p in pieces)
    parts = []
    for p in pieces:
        kept = p.__dict__.setdefault("_blend_parts", {})
        if n not in kept:
            kept[n] = _blend_parts(p.clip, n)
        parts.append(kept[n])
    clip = blend_clips([p.clip for p in pieces], weights, n, parts)
    idx = np.round(np.linspace(0, main.n_frames - 1, n)).astype(int)
    name = "+".join(f"{p.name}*{w:.2f}" for p, w in zip(pieces, weights))
    return Piece(name, main.category, clip, main.contacts[idx], main.lead_in, main.lead_out, dict(main.meta))


def _blend_steps(locoset, blends):
    """The root floor steps of :func:`_blend_many` for each of ``blends`` (``[(pieces,
    weights)]`` as :func:`_blend_order` gives them), without blending the joints: ``(steps,
    s_mid, turn)`` (B, T), (B, T), (B,) as :func:`_stepping_fits` reads them (rows padded
    with zero steps), the same end poses as the blended clips' roots.

    The root steps of :func:`blend_clips` are the weighted sum of each clip's (on its cached
    time-normalised root, :func:`_root_parts`); the heading turned is the blend of the clips'
    turns plus the yaw of the blended root tilt at the last frame less the first (the heading
    is a yaw about the vertical, so it adds to the tilt's own: two frames instead of all)."""
    frames = [max(p.n_frames for p in ps) for ps, _ in blends]
    B, M, T = len(blends), max(len(ps) for ps, _ in blends), max(frames) - 1
    W, D, turned = np.zeros((B, M)), np.zeros((B, M, T), complex), np.zeros((B, M))
    tilt = np.zeros((B, M, 2, 4))
    for b, ((ps, ws), n) in enumerate(zip(blends, frames)):
        for m, (p, w) in enumerate(zip(ps, ws)):
            W[b, m] = w
            D[b, m, :n - 1], turned[b, m], tilt[b, m] = _root_parts(locoset, p, n)
    steps = np.einsum("bm,bmt->bt", W, D)
    tilt = np.where(np.sum(tilt * tilt[:, :1], -1, keepdims=True) < 0.0, -tilt, tilt)
    first, last = np.moveaxis(quat.yaw_of(quat.normalize(np.einsum("bm,bmfk->bfk", W, tilt)),
                                          blends[0][0][0].clip.skeleton.forward), -1, 0)
    # The progress of :func:`~.deform.progress_xy` on each blended root, at each step's middle.
    length = np.abs(steps)
    total = length.sum(axis=1)
    s = np.zeros((B, T + 1))
    s[:, 1:] = np.cumsum(length, axis=1) / np.maximum(total, 1e-9)[:, None]
    for b in np.flatnonzero(total < 1e-3):
        s[b, :frames[b]] = np.linspace(0.0, 1.0, frames[b])
    return steps, 0.5 * (s[:, 1:] + s[:, :-1]), np.sum(W * turned, axis=1) + (last - first)


def _root_parts(locoset, piece, n):
    """What :func:`_blend_steps` reads of a piece's root time-normalised to ``n`` frames (as
    :func:`blend_clips` samples it): its floor steps (n - 1,) complex, the heading turned from
    the first frame to the last, and the root rotation without its heading at those two
    frames (2, 4); cached per piece and length (the library's alone)."""
    cache = locoset.__dict__.setdefault("_root_parts", {})
    key = (piece.name, n)
    if key not in cache:
        clip = piece.clip
        if clip.n_frames != n:
            root, rot = clip.sample_root(np.linspace(0.0, clip.duration, n))
        else:
            root, rot = clip.root_translation, clip.rotations[:, 0]
        heading = np.unwrap(quat.yaw_of(rot, clip.skeleton.forward))
        d = np.diff(root[:, :2], axis=0)
        ends = [0, -1]
        cache[key] = (d[:, 0] + 1j * d[:, 1], float(heading[-1] - heading[0]),
                      quat.mul(quat.from_yaw(-heading[ends]), rot[ends]))
    return cache[key]


def blend_clips(clips, weights, n_frames: int, parts=None) -> Clip:
    """Weighted blend of canonical clips, each time-normalised to ``n_frames``.

    The root's floor trajectory blends as (x, y, unwrapped heading) so clips
    that turn differently blend into an in-between turn; the root's tilt and
    every joint's local rotation blend as sign-aligned normalised averages.
    ``parts``: the clips' :func:`_blend_parts`, when the caller keeps them.
    """
    skel = clips[0].skeleton
    xy = np.zeros((n_frames, 2))
    z = np.zeros(n_frames)
    heading = np.zeros(n_frames)
    rots = np.zeros((n_frames, skel.n_joints, 4))
    ref = None
    for (cxy, ch, cz, q, _), w in zip(parts or [_blend_parts(c, n_frames) for c in clips], weights):
        if ref is None:
            ref = q             # (the first aligns with itself)
        else:
            q = q * np.where(np.sum(q * ref, -1, keepdims=True) < 0.0, -1.0, 1.0)
        xy += w * cxy
        z += w * cz
        heading += w * (ch - ch[0])
        rots += w * q
    rots = quat.normalize(rots)
    base = parts[0][4] if parts else clips[0].floor_trajectory()[1][0]
    rots[:, 0] = quat.mul(quat.from_yaw(heading + base), rots[:, 0])
    root = np.column_stack([xy, z])
    return clips[0].replace(root_translation=root, rotations=rots)


def _blend_parts(clip, n_frames):
    """What :func:`blend_clips` reads of ``clip`` time-normalised to ``n_frames``: floor
    positions, unwrapped headings, root heights, the rotations with the root's heading taken
    out, and the unsampled clip's first heading."""
    first = clip.floor_trajectory()[1][0]
    if clip.n_frames != n_frames:               # a clip of that length is its own sampling
        clip = clip.sample(np.linspace(0.0, clip.duration, n_frames))
    cxy, ch = clip.floor_trajectory()
    q = clip.rotations.copy()
    q[:, 0] = quat.mul(quat.from_yaw(-ch), q[:, 0])   # root without its heading
    return cxy, ch, clip.root_translation[:, 2], q, first


def _pattern(p: Piece):
    downs = sum(1 for f in (0, 1) for a, _ in contact_runs(p.contacts[:, f]) if a > 0)
    return (p.lead_in, p.lead_out, downs)


_SERIES_TERMS = 24    # |r (s − ½)| ≤ π/2: the tail of the series, (π/2)^24 / 24!, is below 1e-19


def _step_moments(steps, s_mid):
    """The moments (P, ``_SERIES_TERMS``) of root floor steps (P, T) about the middle of the
    progress, ``M_n = Σ_k d_k (s_k − ½)^n / n!``: then ``Σ_k d_k e^{i r s_k}``, a clip's end
    after bend ``r``, is ``e^{i r / 2} Σ_n M_n (i r)^n`` (:func:`_series_ends`), a few terms
    per clip instead of one per frame."""
    u = s_mid - 0.5
    moments, term = np.empty((len(steps), _SERIES_TERMS), complex), steps
    for n in range(_SERIES_TERMS):
        moments[:, n] = term.sum(axis=1)
        term = term * u / (n + 1)
    return moments


def _series_ends(moments, r):
    """End positions (P,) complex at stride 1 of clips with ``moments`` (:func:`_step_moments`)
    after bends ``r`` (P,), |r| ≤ π."""
    powers = np.cumprod(np.repeat((1j * r)[:, None], _SERIES_TERMS - 1, axis=1), axis=1)
    return np.exp(0.5j * r) * (moments[:, 0] + np.sum(moments[:, 1:] * powers, axis=1))


def _stepping_fits(steps, s_mid, turn, start, goal, moments=None):
    """Deform stepping clips onto ``goal`` (x, y, heading; or (P, 3), one per clip), all at
    once: each clip's bend aims its end at the goal, its heading offset turns it to the goal's
    heading and its stride scales it to the distance, clamped to the bounds (``MAX_BEND``,
    ``MAX_TURN``, ``MAX_SLIP``, ``SIGMA_RANGE``).

    A clip is given by its root floor steps ``steps`` (P, T) complex (rows padded with zero
    steps), the progress at each step's middle ``s_mid`` (P, T) and the heading it turns
    ``turn`` (P,): the closed-form end poses of :class:`~.pieces.Piece`; ``moments``: the
    steps' :func:`_step_moments`, when kept (the ends after bending then cost a few terms a
    clip, and ``steps`` and ``s_mid`` are not read: None will do).  Returns the bend, heading
    offset and stride, the distance (m) and heading error (rad) of the deformed end from the
    goal, and that end's world pose x, y and heading: (P,) each."""

    def bent_ends(r, rows):
        if moments is not None:
            return _series_ends(moments[rows], r)
        return np.sum(np.exp(1j * r[:, None] * s_mid[rows]) * steps[rows], axis=1)

    gx, gy, gh = np.asarray(goal, dtype=float).T
    c, s = math.cos(-start[2]), math.sin(-start[2])
    dx, dy = gx - start[0], gy - start[1]
    rel_x, rel_y = c * dx - s * dy, s * dx + c * dy
    rel_h = wrap(gh - start[2])
    dist = np.sqrt(rel_x * rel_x + rel_y * rel_y)
    rest = steps.sum(axis=1) if moments is None else moments[:, 0]     # end positions undeformed
    bends = (np.abs(rest) > 0.05) & (dist > 0.02)
    r = np.where(bends, wrap(np.arctan2(rel_y, rel_x) - np.angle(rest)), 0.0)
    bent = np.where(bends, bent_ends(r, slice(None)), rest)
    sigma = np.where(bends, dist / np.maximum(np.abs(bent), 1e-9), 1.0)
    h = wrap(rel_h - turn)
    r_c = np.clip(r, -MAX_BEND, MAX_BEND)
    h_c = np.minimum(np.maximum(h, np.maximum(-MAX_TURN, r_c - MAX_SLIP)), np.minimum(MAX_TURN, r_c + MAX_SLIP))
    sigma_c = np.clip(sigma, *SIGMA_RANGE)
    clamped = r_c != r
    if clamped.any():
        bent[clamped] = bent_ends(r_c[clamped], clamped)
    end = bent * sigma_c * complex(math.cos(start[2]), math.sin(start[2]))
    # The heading as _Placed.end rounds it: the bent end's heading (turn + r), less the bend,
    # plus the heading offset.
    end_x, end_y, end_h = start[0] + end.real, start[1] + end.imag, start[2] + (turn + r_c - r_c + h_c)
    pos_err = np.hypot(end_x - gx, end_y - gy)
    head_err = np.abs(wrap(end_h - gh))
    return r_c, h_c, sigma_c, pos_err, head_err, end_x, end_y, end_h


def _wrap1(a: float) -> float:
    """:func:`~.pieces.wrap` of one angle, as a float."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class _ShortRangeTable:
    """The short-range clips as :func:`_stepping_fits` reads them, stacked (rows padded with
    zero steps), their end poses undeformed (P, 3) and their indices grouped by step pattern
    (lead foot in and out, touchdowns)."""
    steps: np.ndarray
    s_mid: np.ndarray
    turn: np.ndarray
    moments: np.ndarray             # the steps' _step_moments
    ends: np.ndarray
    groups: list
    members: np.ndarray             # (patterns, most clips in one) the groups' indices, padded
    member_ok: np.ndarray           # (patterns, most clips in one) False where padded


def _short_range_table(locoset) -> _ShortRangeTable:
    """:class:`_ShortRangeTable` of the set's short-range clips, derived once per set."""
    cache = locoset.__dict__.setdefault("_short_range_table", {})
    if not cache:
        pieces = locoset.short_range
        n = max(p.n_frames for p in pieces)
        steps, s_mid = np.zeros((len(pieces), n - 1), complex), np.zeros((len(pieces), n - 1))
        groups: dict = {}
        for i, p in enumerate(pieces):
            # The closed-form end poses' own steps (pieces._floor_steps), bit for bit.
            xy, _ = p.clip.floor_trajectory()
            d, s = np.diff(xy, axis=0), progress(p.clip)
            steps[i, :len(d)] = d[:, 0] + 1j * d[:, 1]
            s_mid[i, :len(d)] = 0.5 * (s[1:] + s[:-1])
            groups.setdefault(_pattern(p), []).append(i)
        turn = np.array([p.end_point(0.0)[2] for p in pieces])
        ends = np.column_stack([steps.sum(axis=1).real, steps.sum(axis=1).imag, turn])
        groups = list(groups.values())
        members = np.zeros((len(groups), max(map(len, groups))), int)
        member_ok = np.zeros(members.shape, bool)
        for g, group in enumerate(groups):
            members[g, :len(group)], member_ok[g, :len(group)] = group, True
        cache["v"] = _ShortRangeTable(steps, s_mid, turn, _step_moments(steps, s_mid), ends, groups,
                                      members, member_ok)
    return cache["v"]


class _Move:
    """A short-range move (:func:`_short_range`): a stepping clip, one of the library's
    (``piece``) or a blend of several (``blend``: pieces and weights, as :func:`_blend_many`
    takes them), placed at ``start`` with bend ``r``, heading offset ``h`` and stride
    ``sigma``, ending at the world pose ``end``.  ``steps`` and ``s_mid`` are its root
    floor steps as :func:`_stepping_fits` reads them.  A blend's clip is built when first
    read (:attr:`placed`): a chain tries moves it does not keep, and checks their root on
    the root steps alone (:meth:`root_xy`)."""

    def __init__(self, start, r, h, sigma, end, steps, s_mid, piece=None, blend=None):
        self.start, self.r, self.h, self.sigma, self.end = tuple(start), r, h, sigma, end
        self._steps, self._s_mid, self._piece, self._blend = steps, s_mid, piece, blend

    @functools.cached_property
    def placed(self) -> _Placed:
        piece = self._piece if self._blend is None else _blend_many(*self._blend)
        return _Placed(piece, self.start, self.r, self.h, self.sigma, kind="short_range")

    def root_xy(self) -> np.ndarray:
        """World root floor positions (T, 2) of the move's frames (those of :attr:`placed`:
        :meth:`~.pieces.Piece.placed_root`'s arithmetic on the same steps)."""
        z = np.cumsum(np.exp(1j * (self.start[2] + self.r * self._s_mid)) * self._steps) * self.sigma
        z = np.concatenate([[0.0], z]) + complex(self.start[0], self.start[1])
        return np.column_stack([z.real, z.imag])


def _blends_tried(locoset, table, targets):
    """The blends that inverse blending tries for each of the end poses ``targets`` (x, y,
    heading relative to the start): for each step pattern, its four clips nearest the target
    among those turning alike, blended by convex weights aimed at it, every target's and
    pattern's blend at once.  (Aiming again by the blend's miss, as iterated inverse blending
    does, gains nothing here: a blend's root end is linear in the weights but for its tilt's
    small yaw, so a target the clips surround is met; on 1500 random targets two more rounds
    changed no move's landing, and beyond rounding changed the move itself in 2, for one
    landing as near.)  Returns per target ``[(blend, steps, s_mid, turn)]`` for the blends
    of several clips, pattern by pattern (``blend``: pieces and weights as :func:`_blend_many`
    takes them; the rest its root as :func:`_stepping_fits` reads it); a blend of one clip
    is that clip, fitted alone already."""
    pieces, ends = locoset.short_range, table.ends
    # A radian of turn weighs like half a metre of displacement.
    metric = np.array([1.0, 1.0, 0.5])
    targets = np.asarray(targets, dtype=float).reshape(-1, 3)
    # Every target's distance to every pattern's clips (T, patterns, clips), at once.
    E = ends[table.members]
    d = np.linalg.norm((E - targets[:, None, None]) * metric, axis=-1)
    # Blend only clips that turn alike: poses half a turn apart have no natural mean.
    close = table.member_ok & (np.abs(E[..., 2] - targets[:, None, None, 2]) <= math.radians(SR_BLEND_TURN))
    # The (up to) four nearest of each pattern, nearest first: the clips turning alike lead.
    order = np.argsort(np.where(close, d, np.inf), axis=-1)[..., :4]
    near = np.take_along_axis(np.broadcast_to(table.members, close.shape), order, -1)
    counts = np.take_along_axis(close, order, -1).sum(-1)
    # Convex weights: non-negative least squares with a heavy sum-to-one row (columns: the
    # clips' ends, then 10).
    A = np.full(near.shape[:2] + (4, near.shape[2]), 10.0)
    A[..., :3, :] = (ends[near] * metric).transpose(0, 1, 3, 2)
    b = np.concatenate([targets * metric, np.full((len(targets), 1), 10.0)], 1)
    several = []                    # (target, blend, the clips taking part)
    for t, g in zip(*(i.tolist() for i in np.nonzero(counts))):
        c = int(counts[t, g])
        w, _ = nnls(A[t, g, :, :c], b[t])
        if w.sum() <= 1e-9:
            continue
        blend = ([pieces[k] for k in near[t, g, :c].tolist()], w / w.sum())
        taking_part = _blend_order(*blend)
        if len(taking_part[0]) > 1:
            several.append((t, blend, taking_part))
    tried = [[] for _ in targets]
    if several:
        steps, s_mid, turn = _blend_steps(locoset, [s[2] for s in several])
        for i, (t, blend, taking_part) in enumerate(several):
            n = max(p.n_frames for p in taking_part[0]) - 1
            tried[t].append((blend, steps[i, :n], s_mid[i, :n], turn[i]))
    return tried


def _short_range(locoset, start, goal, memo=None):
    """Short-range stepping from ``start`` to ``goal``: :func:`_short_ranges` of one goal."""
    return _short_ranges(locoset, start, [goal], memo)[0]


def _short_ranges(locoset, start, goals, memo=None):
    """Short-range stepping (paper §5, Fig. 13) from ``start`` to each of ``goals``: inverse
    blending of the stepping clips that share a step pattern and surround the wanted
    displacement and turn, then a bounded deformation onto the exact goal.  Returns, per goal,
    ``(move, distance, heading error)`` of the move's end from the goal: the nearest reachable
    stance if none fits.

    For all goals at once, every clip alone, and then every blend tried
    (:func:`_blends_tried`), are deformed onto the goal (:func:`_stepping_fits`); the first
    best wins, clips alone first.  Blends are scored on their root alone (:func:`_blend_steps`:
    the same end poses as the blended clip), and the clip of the best is built when the move
    is kept (:class:`_Move`).  ``memo`` (a dict, kept by the caller) holds the moves found
    already: synthesize asks again for the same moves (a chain's, the straight one) when the
    walk it tried instead misses."""
    if not locoset.short_range:
        raise LocomotionError("the path is too short for a departure and an arrival, and the motion "
                              "library has no short_range clips")
    start = tuple(start)
    memo = {} if memo is None else memo
    todo = [g for g in dict.fromkeys(tuple(g) for g in goals) if (start, g) not in memo]
    if todo:
        for goal, move in zip(todo, _moves(locoset, start, todo)):
            memo[(start, goal)] = move
    return [memo[(start, tuple(g))] for g in goals]


def _moves(locoset, start, goals):
    """The moves of :func:`_short_ranges` for ``goals``, none of them known yet."""
    table, pieces = _short_range_table(locoset), locoset.short_range
    P, G = len(pieces), len(goals)
    fits = _stepping_fits(None, None, np.tile(table.turn, G), start, np.repeat(goals, P, axis=0),
                          np.tile(table.moments, (G, 1)))
    scores = (fits[3] / 0.02 + fits[4] / math.radians(3.0)).reshape(G, P)
    best = []                       # per goal: (score, fit as _stepping_fits returns it, root, clip or blend)
    for i, k in enumerate(np.argmin(scores, axis=1)):
        n = pieces[k].n_frames - 1
        best.append((scores[i, k], [f[i * P + k] for f in fits], (table.steps[k, :n], table.s_mid[k, :n]),
                     pieces[k]))
    c, s = math.cos(-start[2]), math.sin(-start[2])
    targets = [np.array([c * (gx - start[0]) - s * (gy - start[1]), s * (gx - start[0]) + c * (gy - start[1]),
                         _wrap1(gh - start[2])]) for gx, gy, gh in goals]
    tried = [(i, *t) for i, per_goal in enumerate(_blends_tried(locoset, table, targets)) for t in per_goal]
    if tried:
        n = max(len(t[2]) for t in tried)
        steps, s_mid = np.zeros((len(tried), n), complex), np.zeros((len(tried), n))
        for j, (_, _, d, sm, _) in enumerate(tried):
            steps[j, :len(d)], s_mid[j, :len(d)] = d, sm
        fits = _stepping_fits(steps, s_mid, np.array([t[4] for t in tried]), start,
                              np.array([goals[t[0]] for t in tried]))
        scores = fits[3] / 0.02 + fits[4] / math.radians(3.0)
        for j, (i, blend, d, sm, _) in enumerate(tried):
            if scores[j] < best[i][0]:
                best[i] = (scores[j], [f[j] for f in fits], (d, sm), blend)
    moves = []
    for _, (r, h, sigma, pos_err, head_err, *end), root, chosen in best:
        move = _Move(start, float(r), float(h), float(sigma), tuple(float(v) for v in end), *root,
                     **({"piece": chosen} if isinstance(chosen, Piece) else {"blend": chosen}))
        moves.append((move, float(pos_err), float(head_err)))
    return moves


# -- 5. assembly -----------------------------------------------------------------
@functools.lru_cache(maxsize=64)
def _smooth_decay(n):
    """Weights (n,) falling from near 1 to near 0 by smoothstep (read-only: shared)."""
    t = np.arange(1, n + 1) / (n + 1)
    w = 1.0 - t * t * (3.0 - 2.0 * t)
    w.flags.writeable = False
    return w


def _join(placed_list, fps):
    """Pieces end to end: each starts on the previous one's last frame (dropped from it).

    Offset blending: the next piece starts in the previous pose and the joint
    rotation and root height differences decay smoothly over ``JOIN_BLEND_S``,
    so pose and velocity stay continuous.  The root's floor path is placed
    exactly by the searches; its velocity is blended by :func:`_smooth_joins`.
    """
    J = placed_list[0].piece.clip.skeleton.n_joints
    sizes = [pl.piece.n_frames - (k > 0) for k, pl in enumerate(placed_list)]
    T = sum(sizes)
    root, rots = np.empty((T, 3)), np.empty((T, J, 4))
    contacts = np.empty((T, 2), bool)
    segments = []
    n_blend = max(1, int(round(JOIN_BLEND_S * fps)))
    # Every piece's root rotation (all its frames) in one product.
    placed = [pl.piece.placed_root_yaw(pl.start, pl.r, pl.h, pl.sigma) for pl in placed_list]
    root_q = quat.mul(quat.from_yaw(np.concatenate([yaw for _, yaw in placed])),
                      np.concatenate([pl.piece.clip.rotations[:, 0] for pl in placed_list]))
    heads = []                   # (first frame, piece's own first pose (J, 4), weights) to blend
    frame, at = 0, 0
    for k, pl in enumerate(placed_list):
        r = placed[k][0]
        q0 = root_q[at:at + pl.piece.n_frames]
        at += pl.piece.n_frames
        q = pl.piece.clip.rotations
        skip = int(k > 0)
        n = sizes[k]
        out = slice(frame, frame + n)
        root[out] = r[skip:]
        rots[out, 1:] = q[skip:, 1:]
        rots[out, 0] = q0[skip:]
        contacts[out] = pl.piece.contacts[skip:]
        if k > 0:
            dz = root[frame - 1, 2] - r[0, 2]
            m = min(n_blend, n)
            w = _smooth_decay(m)
            root[frame:frame + m, 2] += dz * w
            heads.append((frame, np.concatenate([q0[:1], q[0, 1:]]), w))
            if m == n:
                # The blend reaches this piece's last frame, which the next join starts from.
                _blend_heads(rots, heads)
                heads = []
        segments.append((pl.kind, pl.piece.name, frame, frame + n - 1))
        frame += n
    _blend_heads(rots, heads)
    _smooth_joins(root, [seg[2] for seg in segments[1:]], [seg[3] - seg[2] + 1 for seg in segments],
                  fps)
    # Every rotation is a library pose's, or a product of unit quaternions and slerps (unit to
    # rounding): not normalised again (the foot planting that follows normalises what it solves).
    clip = Clip.trusted(placed_list[0].piece.clip.skeleton, fps, root, rots)
    return clip, contacts, segments


def _blend_heads(rots, heads):
    """Offset blending of pieces' first frames onto the frames before them, in place, all
    in one vectorised pass: ``heads`` (first frame, the piece's own first pose (J, 4),
    decaying weights) at disjoint frames, none covering a frame another's offset reads."""
    if not heads:
        return
    starts = np.array([a for a, _, _ in heads])
    offsets = quat.mul(rots[starts - 1], quat.inv(np.stack([first for _, first, _ in heads])))   # (H, J, 4)
    sizes = np.array([len(w) for _, _, w in heads])
    frames = np.repeat(starts, sizes) + (np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes))
    offsets = np.repeat(offsets, sizes, axis=0)
    weights = np.concatenate([w for _, _, w in heads])
    J = rots.shape[1]
    rots[frames] = quat.mul(quat.slerp(quat.identity((len(frames), J)), offsets,
                                       np.broadcast_to(weights[:, None], (len(frames), J))), rots[frames])


def _smooth_joins(root, joins, lengths, fps):
    """Blend the root's floor velocity across every join, in place.

    Pieces are cut at touchdowns but walk at slightly different speeds (a
    departure leaves slower than a walk step), so the root's speed would jump
    at the join.  Over ``JOIN_SPEED_S`` either side of the join the floor
    path is replaced by the cubic Hermite curve that meets the path and its
    velocity at both window ends: positions outside the windows are exact,
    speed changes gradually inside.  Windows never reach past the middle of a
    neighbouring piece, so they are disjoint and done together.
    """
    half = max(1, int(round(JOIN_SPEED_S * fps)))
    xy = root[:, :2]
    spans = []
    for k, b in enumerate(joins):
        w = min(half, (lengths[k] - 1) // 2, (lengths[k + 1] - 1) // 2)
        i0, i1 = b - 1 - w, b - 1 + w
        if w >= 1 and i0 >= 1 and i1 < len(xy) - 1:
            spans.append((i0, i1))
    if not spans:
        return
    # Every window's frames, and each frame's window ends, in one pass over all windows.
    first, last = np.array(spans).T
    sizes = last - first + 1
    i0, i1 = np.repeat(first, sizes), np.repeat(last, sizes)
    frames = i0 + (np.arange(len(i0)) - np.repeat(np.cumsum(sizes) - sizes, sizes))
    D = (i1 - i0)[:, None]
    t = (frames - i0)[:, None] / D
    h00, h10 = 2 * t ** 3 - 3 * t ** 2 + 1, t ** 3 - 2 * t ** 2 + t
    h01, h11 = -2 * t ** 3 + 3 * t ** 2, t ** 3 - t ** 2
    # The velocity (np.gradient's central difference) at the window ends, before any change:
    # every end lies inside the motion.
    v0, v1 = (xy[i0 + 1] - xy[i0 - 1]) / 2.0, (xy[i1 + 1] - xy[i1 - 1]) / 2.0
    xy[frames] = h00 * xy[i0] + h10 * D * v0 + h01 * xy[i1] + h11 * D * v1


def _limb_capsule_samples(locoset):
    """Capsules of the swinging limbs (arms to the finger tips, knees to the toes):
    ``(parent, child, radius)`` arrays, from the shared metrics' body capsules."""
    cache = locoset.__dict__.setdefault("_limb_capsules", {})     # also holds "legs", "repair"
    if "v" not in cache:
        par, chi, rad = metrics.body_capsules(locoset.skeleton)
        limb = np.isin(par, locoset.body_joints) | np.isin(chi, locoset.body_joints)
        cache["v"] = (par[limb], chi[limb], rad[limb])
    return cache["v"]


def _leg_capsules(locoset):
    """(C,) bool: which of :func:`_limb_capsule_samples`' capsules are legs (end at or below
    a knee), which foot planting holds and no arm tuck can move."""
    cache = locoset.__dict__.setdefault("_limb_capsules", {})
    if "legs" not in cache:
        skel = locoset.skeleton
        below_knee = np.zeros(skel.n_joints, bool)
        below_knee[skel.indices([leg[1] for leg in locoset.legs])] = True
        for j in range(1, skel.n_joints):          # parents come before their children
            below_knee[j] |= below_knee[skel.parents[j]]
        cache["legs"] = below_knee[_limb_capsule_samples(locoset)[1]]
    return cache["legs"]


def prepare(locoset) -> None:
    """Build now what the first :func:`synthesize` on ``locoset`` builds lazily (the departure
    and arrival end tables, the short-range table, the step families, the step search's tables
    and limb points, the transitions' reach tables, the limb capsules, the arms' reach): a host calls this when it loads a
    library, so that the first plan of a session costs what the later ones do."""
    for kind in ("departures", "arrivals"):
        if getattr(locoset, kind):          # a library without them fails in synthesize, not here
            _end_table(locoset, kind)
    if locoset.short_range:
        _short_range_table(locoset)
    for foot in (0, 1):
        if any(p.lead_in == foot for p in locoset.steps):
            _family(locoset, foot)
            _follow_limbs(locoset, foot)        # and the step search's table
    if all(any(p.lead_in == foot for p in locoset.steps) for foot in (0, 1)):
        fams = {foot: _family(locoset, foot) for foot in (0, 1)}
        for foot in (0, 1):
            _reach(locoset, fams, foot, 1)
    _repair_shares(locoset)             # and the limb capsules
    _limb_groups(locoset)
    _limb_reach(locoset)
    arms = arm_chains(locoset.skeleton)
    if arms:
        arm_reach(locoset, arms)


def _limb_groups(locoset):
    """The limb capsules of :func:`_limb_capsule_samples` in groups that foot planting and arm
    tucks change apart (the legs, then the rest: the arms), laid out as :func:`_repair`'s
    sampled points are (the root first, then per group its capsules' heads, tails and
    middles: a group's points are one run of columns), and (K,) the group of each point (the
    root's -1).  Per group: its columns ``lo:hi``, its capsules, their end joints, (J,) which
    joints' rotations move them (those ends and their ancestors) and whether it is the legs;
    built once."""
    cache = locoset.__dict__.setdefault("_limb_capsules", {})
    if "groups" not in cache:
        skel = locoset.skeleton
        par, chi, _ = _limb_capsule_samples(locoset)
        legs = _leg_capsules(locoset)
        groups, group_of, lo = [], [-1], 1
        for mask, are_legs in ((legs, True), (~legs, False)):
            caps = np.flatnonzero(mask)
            if len(caps):
                ends = np.unique(np.concatenate([par[caps], chi[caps]]))
                moves = np.zeros(skel.n_joints, bool)
                moves[[j for e in ends.tolist() for j in skel.chain(e)]] = True
                group_of += [len(groups)] * (3 * len(caps))
                groups.append((lo, lo + 3 * len(caps), caps, ends, moves, are_legs))
                lo += 3 * len(caps)
        cache["groups"] = (tuple(groups), np.array(group_of))
    return cache["groups"]


def _group_layout(locoset, which):
    """For the :func:`_limb_groups` ``which`` (a tuple): their capsule end joints (sorted), and
    per group where its capsules' heads and tails are among them; built once."""
    cache = locoset.__dict__.setdefault("_limb_capsules", {}).setdefault("layouts", {})
    if which not in cache:
        par, chi, _ = _limb_capsule_samples(locoset)
        groups, _ = _limb_groups(locoset)
        ends = np.unique(np.concatenate([groups[g][3] for g in which]))
        cache[which] = (ends, [(g, np.searchsorted(ends, par[groups[g][2]]),
                                np.searchsorted(ends, chi[groups[g][2]])) for g in which])
    return cache[which]


def _group_points(pos, heads, tails):
    """A limb group's sampled points (n, 3 C, 2): its capsules' heads, tails and middles, from
    the floor positions ``pos`` (n, ·, 2) of joints, ``heads`` and ``tails`` (C,) indexing them."""
    a, b = pos[:, heads], pos[:, tails]
    return np.concatenate([a, b, 0.5 * (a + b)], 1)


def _repair_shares(locoset):
    """Per sampled limb point of :func:`_repair` (laid out by :func:`_limb_groups`; the root
    is prepended): its need (radius plus ``CAPSULE_SLACK``), the share of slack the corridor
    pull may spend and, on legs only, that share again (root entries 0); built once."""
    cache = locoset.__dict__.setdefault("_limb_capsules", {})
    if "repair" not in cache:
        _, _, rad = _limb_capsule_samples(locoset)
        groups, _ = _limb_groups(locoset)
        need = np.concatenate([np.tile(rad[caps] + CAPSULE_SLACK, 3) for _, _, caps, _, _, _ in groups])
        corridor_share = np.concatenate([[0.0], np.full(len(need), 0.5 * CAPSULE_SLACK)])
        on_legs = np.concatenate([[False]] + [np.full(hi - lo, legs) for lo, hi, _, _, _, legs in groups])
        cache["repair"] = (need, corridor_share, np.where(on_legs, corridor_share, 0.0))
    return cache["repair"]


def _limb_reach(locoset) -> float:
    """How far (m, on the floor) any limb capsule end gets from the root in the library's
    pieces (every frame), plus ``_REACH_MARGIN``: blends, bends, foot planting and arm tucks
    of these poses reach no farther, so a frame whose root clearance beyond this is more
    than a limb's need has no limb :func:`_repair` must read; built once."""
    cache = locoset.__dict__.setdefault("_limb_capsules", {})
    if "reach" not in cache:
        def build():
            par, chi, _ = _limb_capsule_samples(locoset)
            ends = np.unique(np.concatenate([par, chi]))
            clips = [p.clip for p in locoset._pieces()]
            root = np.concatenate([c.root_translation for c in clips])
            pos, _ = fk_joints(locoset.skeleton, root, np.concatenate([c.rotations for c in clips]), ends)
            return {"reach": np.max(np.linalg.norm(pos[:, ends, :2] - root[:, None, :2], axis=-1))}
        cache["reach"] = float(_derived_arrays(locoset, "limb-reach", build, {"reach": ()})["reach"]) \
            + _REACH_MARGIN
    return cache["reach"]


def _dilate(push, half):
    """Each frame's push replaced by the largest (by length) within ``half`` frames."""
    if half < 1 or len(push) < 2:
        return push
    # np.linalg.norm, np.pad and sliding_window_view written out: the same numbers, far
    # fewer calls (this runs twice per repair round).
    padded = np.full(len(push) + 2 * half, -1.0)
    padded[half:-half] = np.sqrt(push[:, 0] * push[:, 0] + push[:, 1] * push[:, 1])
    windows = np.lib.stride_tricks.as_strided(padded, (len(push), 2 * half + 1), 2 * padded.strides)
    pick = np.arange(len(push)) - half + np.argmax(windows, axis=1)
    return push[pick]


def _spread_push(push, half, sigma, weight, gain_cap=2.0, scalable=None):
    """``push`` (T, 2), non-zero on some frames, spread to the frames around them
    (:func:`_dilate`), smoothed (Gaussian ``sigma`` frames) and weighted by ``weight``
    (T, 1); a push's own frame would get only part of it (about 0.7 of a lone frame's,
    less where neighbours push other ways), so each pushing frame's push is first scaled
    up by what the spreading took from it there (at most ``gain_cap`` times; only frames of
    the ``scalable`` mask (T,), if given): one round then moves the frames that asked by
    about what they asked, not by a share of it."""
    from scipy.ndimage import gaussian_filter1d
    asking = np.flatnonzero(push.any(axis=1) if scalable is None else push.any(axis=1) & scalable)
    spread = gaussian_filter1d(_dilate(push, half), sigma, axis=0, mode="nearest")
    if len(asking) and gain_cap > 1.0:
        want = push[asking]
        wanted = np.einsum("nc,nc->n", want, want)
        got = np.einsum("nc,nc->n", spread[asking], want)     # |asked| times the part moved
        gain = np.where(got > 0.0, wanted / np.maximum(got, 1e-12), gain_cap)
        push = push.copy()
        push[asking] *= np.clip(gain, 1.0, gain_cap)[:, None]
        spread = gaussian_filter1d(_dilate(push, half), sigma, axis=0, mode="nearest")
    return spread * weight


def _end_fade(n_frames: int, fps: float, fade_s: float = 0.5) -> np.ndarray:
    """Weights (T,) that are 0 at the first and last frames (the exact start and goal) and
    rise to 1 over ``fade_s`` by smoothstep, so a push fades in without a speed jump."""
    t = np.arange(n_frames) / fps
    u = np.clip(np.minimum(t, t[-1] - t) / fade_s, 0.0, 1.0) if n_frames > 1 else np.zeros(n_frames)
    return u * u * (3.0 - 2.0 * u)


def _repair(clip: Clip, locoset, clearance, need_root: float, corridor=None, walking=None,
            rounds: int = 8, smooth_s: float = 0.2, stall_m: float = 0.002, memo=None) -> Clip:
    """Push the body sideways, smoothly, where the root or a swinging limb comes closer to an
    obstacle than allowed, or a walking frame's root has left the planner's corridor;
    returns ``clip`` itself when nothing does.

    Checked: the root against ``need_root``, the limb capsules (ends and middle)
    against their radius plus ``CAPSULE_SLACK`` (the clearance grid's interpolation
    error), and, with ``corridor`` (planned path, clearance, need) and the
    ``walking`` frame mask, the root's excess over the corridor (pushed towards the
    nearest path point, at most ``CORRIDOR_PUSH`` per round, and shortened, once spread
    and smoothed, on every frame where it would take a body point past its slack; a limb
    there may spend half its ``CAPSULE_SLACK`` on the pull, and a leg's shortfall on such a
    frame is counted net of that share, so the obstacle push does not take the pull back).
    Per frame the obstacle pushes add; each is spread to the frames around it (the largest within 1.5 σ wins) and
    smoothed (Gaussian σ = ``smooth_s``) so the deepest frames get nearly all of
    theirs, and the push fades to zero at the first and last frames (:func:`_end_fade`),
    which stay at the exact start and goal.  Feet are planted again afterwards by the caller.
    Stops early once a round has shrunk neither the largest corridor excess nor the deepest
    obstacle shortfall by ``stall_m``: the pull and the push then trade a limb's last few
    millimetres back and forth (or a body too wide for a gap between both hands), and only
    the caller's foot planting and arm tuck between calls give either of them room again.
    ``memo`` (a dict the caller keeps between calls on versions of one motion) carries the
    sampled points and slack of the clip returned last: a frame's limb group (the legs, the
    arms) the caller has not changed since is neither sampled nor read again.
    """
    from scipy.ndimage import gaussian_filter1d, minimum_filter1d
    par, chi, _ = _limb_capsule_samples(locoset)
    limb_need, corridor_share, leg_share = _repair_shares(locoset)
    need = np.concatenate([[need_root], limb_need])
    T = clip.n_frames
    window = _end_fade(T, clip.fps)
    sigma = max(1.0, smooth_s * clip.fps)
    walk_idx = np.flatnonzero(walking) if corridor is not None and walking is not None else np.zeros(0, int)
    root0 = clip.root_translation
    root = root0.copy()
    # The sampled points (T, K, 2): the root now, the limbs (capsule heads, tails, middles)
    # once a frame's slack is first read (forward kinematics of only those frames).
    pts = np.zeros((T, len(need), 2))
    pts[:, 0] = root0[:, :2]
    groups, group_of = _limb_groups(locoset)
    have = np.zeros((T, len(groups)), bool)         # which limb groups' points a frame has
    held = window < 0.5
    moved = False
    rows = np.arange(T)
    half = int(round(1.0 * sigma))
    obstacle_weight = 1.1 * window[:, None]
    # Slack holds a lower bound of every point's clearance beyond its need, read exactly only
    # where a bound could decide something: clearance is 1-Lipschitz, so a point whose frame
    # moved by d since it was read keeps at least its old slack minus d, and a point whose
    # bound is not negative can be no frame's shortfall, nor limit a corridor push shorter
    # than its room.  A limb's first bound is its root's clearance less the limbs' reach and
    # a grid cell (the interpolation): frames away from obstacles get no forward kinematics.
    last = memo.get("clip") if memo is not None else None
    if last is not None and last.n_frames != T:
        last = None
    # A root where the clip returned last had it (foot planting and arm tucks leave the root)
    # keeps what was found for it then: its clearance (if it was not pushed before it got
    # there) and its corridor excess.
    same_root = np.all(last.root_translation == root0, axis=1) if last is not None else np.zeros(T, bool)
    root_slack = memo["root_slack"].copy() if last is not None else np.full(T, np.nan)
    root_slack[~same_root] = np.nan
    unknown = np.isnan(root_slack)
    root_slack[unknown] = clearance(root0[unknown, :2]) - need_root
    slack = np.empty(pts.shape[:2])                                                       # (T, K)
    slack[:, 0] = root_slack
    slack[:, 1:] = (root_slack + need_root - _limb_reach(locoset)
                    - getattr(clearance, "cell", 0.0))[:, None] - limb_need[None]
    K = slack.shape[1]
    if last is not None:
        # Foot planting changes the legs only, an arm tuck the arms only: a limb group whose
        # joints (and their ancestors) and root are as they were returned has its points as
        # they were, and its slack is at least what was known then (both are lower bounds:
        # the larger one is kept).
        # (A joint's four rotation components compared at once: their four booleans as one word.)
        changed = (last.rotations != clip.rotations).view(np.uint32)[..., 0] != 0        # (T, J)
        same = np.zeros((T, len(groups) + 1), bool)             # the last column: the root's
        for g, (_, _, _, _, moves, _) in enumerate(groups):
            same[:, g] = same_root & ~np.any(changed[:, moves], axis=1)
        have = np.where(same[:, :-1], memo["have"], False)
        kept = same[:, group_of]                                                          # (T, K)
        slack = np.where(kept, np.maximum(slack, memo["slack"]), slack)
        # A point not kept is sampled again before it is read: the kept ones are copied with it.
        pts = memo["pts"].copy()
        pts[:, 0] = root0[:, :2]
    # Flat views of the sampled points (T, K, 2) and their slack, and the need of every entry.
    flat_pts, flat_slack, need_flat = pts.reshape(-1, 2), slack.reshape(-1), np.tile(need, T)

    def read(entries):
        """Exact slack of the flat ``entries``, the limb groups their frames lack sampled first
        (one forward kinematics call, of the joints of the groups lacked)."""
        first = np.zeros(T, bool)
        first[entries // K] = True
        lacking = first[:, None] & ~have                                               # (T, G)
        at = np.flatnonzero(lacking.any(axis=1))
        if len(at):
            ends, layout = _group_layout(locoset, tuple(np.flatnonzero(lacking[at].any(axis=0)).tolist()))
            pos = fk_positions(clip.skeleton, root0[at], clip.rotations[at], ends)[..., :2]
            # The body moves rigidly with its root: add the pushes so far.
            shift = root[at, None, :2] - root0[at, None, :2]
            for g, heads, tails in layout:
                pts[at, groups[g][0]:groups[g][1]] = _group_points(pos, heads, tails) + shift
                have[at, g] = True
        flat_slack[entries] = clearance(flat_pts[entries]) - need_flat[entries]

    off_walk = np.ones(T, bool)
    off_walk[walk_idx] = False
    if len(walk_idx):
        # Each walking root's excess and nearest path point, found again only for the
        # frames a round's push moves (a point's projection depends on that point alone).
        path = corridor[0]
        walk_slot = np.full(T, -1)
        walk_slot[walk_idx] = np.arange(len(walk_idx))
        if last is not None and memo.get("corridor") is corridor \
                and np.array_equal(memo["walk_idx"], walk_idx):
            beyond, s = memo["beyond"].copy(), memo["s"].copy()
            again = np.flatnonzero(~same_root[walk_idx])
            beyond[again], s[again] = _corridor_excess(corridor, root[walk_idx[again], :2], 0.0,
                                                       path.length)
        else:
            beyond, s = _corridor_excess(corridor, root[walk_idx, :2], 0.0, path.length)
    last_excess, last_shortfall = np.inf, np.inf
    for _ in range(rounds):
        short_bound = flat_slack < 0.0
        if not len(walk_idx) or beyond.max() <= 2e-3:
            # Nothing to pull into the corridor: this round pushes only if a point of a frame
            # that can move is more than 2 mm short.  Read the points whose bound says they
            # may be, and end here if none is (what the round would find, with less work).
            checked = np.flatnonzero(((slack < -2e-3) & ~held[:, None]).reshape(-1))
            read(checked)
            if slack[~held].min(initial=0.0) >= -2e-3:
                break
            short_bound[checked] = False        # read now: exact already
        read(np.flatnonzero(short_bound))
        toward_path = np.zeros((T, 2))
        excess = 0.0
        if len(walk_idx):
            walker = root[walk_idx, :2]
            out = np.flatnonzero(beyond > 2e-3)
            excess = float(beyond.max())
            if len(out):
                toward = path.point_at(s[out]) - walker[out]
                toward /= np.maximum(np.linalg.norm(toward, axis=1, keepdims=True), 1e-9)
                toward_path[walk_idx[out]] = toward * np.minimum(beyond[out] + CORRIDOR_INSET,
                                                                 CORRIDOR_PUSH)[:, None]
        # Where the corridor pulls the root, a leg's shortfall is counted with the share of
        # its slack the pull may spend, or the obstacle push would undo the pull every round
        # (an arm is left to the caller's tuck, which makes it room instead).
        counted = slack.copy()
        if len(walk_idx):
            counted[walk_idx[out]] += leg_share
        k = np.argmin(counted, axis=1)
        deepest = -counted[rows, k]
        short = np.flatnonzero(deepest > 2e-3)
        shortfall = float(deepest[~held].max(initial=0.0))
        if last_excess - excess < stall_m and last_shortfall - shortfall < stall_m:
            break
        last_excess, last_shortfall = excess, shortfall
        at = pts[short, k[short]]
        push = deepest[short, None] * clearance.gradient(at)
        # Within a cell of a thin wall the interpolated gradient may point through it: push
        # the way that gains clearance.
        push[clearance(at - push) > clearance(at + push)] *= -1.0
        per_frame = np.zeros((T, 2))
        per_frame[short] = push
        # Frames held near the fixed start and goal cannot take their push: leave them out,
        # or their unmet push would be spread onto their neighbours round after round.
        per_frame[held] = 0.0
        toward_path[held] = 0.0
        # A push alone is scaled up for what spreading takes from it; where the obstacle and
        # the corridor both push, they may push against each other: neither is (scaling
        # both would only trade larger pushes back and forth).  Nor is an obstacle push on
        # a walking frame: scaled, it throws the root out of the corridor where a limb is
        # pinched (the pull and the push then trade centimetres until the rounds run out).
        pulled, pushing = bool(np.any(toward_path)), bool(np.any(per_frame))
        if not pulled and not pushing:
            break
        smoothed = _spread_push(per_frame, half, sigma, obstacle_weight, 1.0 if pulled else 2.0,
                                off_walk)
        if pulled:
            # Never into an obstacle: the corridor push, as spread and smoothed, is shortened
            # on every frame so no body point loses more than its slack there (to first
            # order: a shift by p changes clearance by p·∇); a limb may spend half its grid
            # allowance for the corridor.  Checked after spreading, since spreading carries
            # a push onto frames whose limbs have no room for it.
            spread = _spread_push(toward_path, half, sigma, window[:, None], 1.0 if pushing else 2.0)
            # A point loses at most the push's length: only points with less room limit it.
            length = np.linalg.norm(spread, axis=1)[:, None]
            read(np.flatnonzero(slack + corridor_share[None] < length))
            room = np.maximum(slack + corridor_share[None], 0.0)
            tight = room < length
            fi, ki = np.nonzero(tight)
            closing = -np.einsum("nc,nc->n", clearance.gradient(pts[fi, ki]), spread[fi])
            share = np.ones(T)
            np.minimum.at(share, fi, np.where(closing > 1e-9, room[fi, ki] / np.maximum(closing, 1e-9), 1.0))
            share = np.clip(share, 0.0, 1.0)
            # The shortening must itself be smooth: the least share within 1 σ, smoothed with
            # σ (a wider reach holds the root out of narrow gaps it must be pulled into, and
            # out of the corridor; what the tails let through is pushed back next round).
            reach = int(math.ceil(1.0 * sigma))
            share = gaussian_filter1d(minimum_filter1d(share, 2 * reach + 1, mode="nearest"), sigma,
                                      mode="nearest")
            smoothed = smoothed + spread * share[:, None]
        # The body moves rigidly with its root: shift the sampled points instead of new FK
        # (of the frames the push reaches: the Gaussian's tails end exactly at zero).
        shifted = np.flatnonzero(smoothed.any(axis=1))
        root_slack[shifted] = np.nan            # (of the root before the push)
        step = smoothed[shifted]
        root[shifted, :2] += step
        pts[shifted] += step[:, None]
        slack[shifted] -= np.sqrt(step[:, 0] * step[:, 0] + step[:, 1] * step[:, 1])[:, None]
        moved = True
        if len(walk_idx):
            again = walk_slot[shifted]
            again = again[again >= 0]
            beyond[again], s[again] = _corridor_excess(corridor, root[walk_idx[again], :2], 0.0,
                                                       path.length)
    # Only the root moved: the rotations are the clip's, already normalised.
    out = Clip.trusted(clip.skeleton, clip.fps, root, clip.rotations) if moved else clip
    if memo is not None:
        memo.update(clip=out, pts=pts, slack=slack, have=have, root_slack=root_slack)
        if len(walk_idx):
            memo.update(corridor=corridor, walk_idx=walk_idx, beyond=beyond, s=s)
    return out


def _clear_of_obstacles(clip, locoset, clearance, need, corridor, walking, contacts, tuck_first):
    """The planted ``clip`` repaired (:func:`_repair`), its feet planted again after every
    push and its arms tucked (:func:`~.armswing.tuck_arms`); and whether a last repair
    found nothing to push within ``2 * REPAIR_ROUNDS`` calls.

    With ``tuck_first`` the hands swinging towards an obstacle are tucked in before the
    body is pushed (on a walk the push made for them fights the corridor's pull until the
    repair stalls, and a second repair has to follow the tuck); that tuck stands after the
    first push (a push only gives room where it is needed, and the repair after it checks
    the arms too) and is tucked further only if that repair still pushes.  Otherwise the
    arms are left to the first push and tucked after every push (each tuck bends a tight
    arm further: in a hard corner that room is what lets the repair settle)."""
    tucked = tuck_first
    if tucked:
        clip = tuck_arms(clip, locoset, clearance, CAPSULE_SLACK)
    # Planting moves the legs: check again after it, and plant again after a push.  A repair
    # that stalls returns early, so more calls are allowed than it needs when it converges.
    pushes, memo, settled = 0, {}, False
    for _ in range(2 * REPAIR_ROUNDS):
        pushed = _repair(clip, locoset, clearance, need, corridor, walking, memo=memo)
        if pushed is clip:
            settled = True
            break
        # The push moves the root on some frames only: their contact runs are planted again.
        moved = np.any(pushed.root_translation != clip.root_translation, axis=1)
        clip = replant_feet(pushed, locoset.legs, contacts, moved)
        pushes += 1
        if pushes > 1 or not tucked:
            clip = tuck_arms(clip, locoset, clearance, CAPSULE_SLACK)
            tucked = True
    # A clip the loop tucked is not tucked again: the repair after that tuck found it clear
    # (and a tuck costs a quarter of this function on short stepping moves).
    if not tucked:
        clip = tuck_arms(clip, locoset, clearance, CAPSULE_SLACK)
    return clip, settled


def _result(locoset, placed_list, goal, mode, curve, warnings, clearance=None, need=0.0,
            land=None):
    clip, contacts, segments = _join(placed_list, locoset.fps)
    if land if land is not None else mode == "regular":
        clip = _land_on_goal(clip, segments, goal)
    clip = plant_feet(clip, locoset.legs, contacts)
    corridor, walking = None, None
    if clearance is not None and curve is not None and mode == "regular":
        corridor = (curve, clearance, need)
        walking = np.zeros(clip.n_frames, bool)
        for kind, _, a, b in segments:
            if kind in ("walk", "transition"):
                walking[a:b + 1] = True
    if clearance is not None:
        # On a walk the arms are tucked first (see _clear_of_obstacles); where the repair
        # then cannot settle, the push made for a swinging hand may be what keeps the legs
        # clear in a gap: the walk is repaired again from its planted version, arms last.
        cleared, settled = _clear_of_obstacles(clip, locoset, clearance, need, corridor, walking,
                                               contacts, tuck_first=corridor is not None)
        if not settled and corridor is not None:
            cleared, _ = _clear_of_obstacles(clip, locoset, clearance, need, corridor, walking,
                                             contacts, tuck_first=False)
        clip = cleared
    xy, heading = clip.floor_trajectory()
    reached = (float(xy[-1, 0]), float(xy[-1, 1]), float(heading[-1]))
    dev = float(np.max(curve.project(xy)[1])) if curve is not None else 0.0
    events = {"departure_start": 0.0, "locomotion_end": clip.duration}
    for kind, _, a, b in segments:
        if kind == "departure":
            events["departure_end"] = b / clip.fps
        if kind == "arrival":
            events["arrival_start"] = a / clip.fps
    return LocomotionResult(
        clip=clip, contacts=contacts, segments=segments, mode=mode,
        arrival_error_m=math.hypot(reached[0] - goal[0], reached[1] - goal[1]),
        arrival_heading_error_deg=abs(math.degrees(float(wrap(reached[2] - goal[2])))),
        max_path_deviation_m=dev, goal_reached=reached, events=events, warnings=warnings)


def _ranked_pairs(locoset, curve, start, goal, mean_step, need, rank_clearance, shared=None,
                  count=MAX_ATTEMPTS):
    """The ``count`` best departure/arrival pairs ``(dep, s_dep, arr, s_arr)``, ranked
    with ``rank_clearance`` (or by their fit to the path alone when None); ``shared`` (a dict,
    optional) keeps the candidates' fit to the path for the other ranking.

    The arrivals are ranked first: an exit's arc length is never negative, so when no arrival
    enters more than the pair gap along the path (a short path), no pair fits and the
    departures are not ranked."""
    gap = PAIR_GAP * mean_step
    arrs = _arrival_candidates(locoset, curve, goal, 6, rank_clearance, need, shared)
    if all(sa <= gap for _, _, sa in arrs):
        return []
    deps = _departure_candidates(locoset, curve, start, 6, rank_clearance, need, shared)
    pairs = sorted(((cd + ca, d, sd, a, sa) for cd, d, sd in deps for ca, a, sa in arrs
                    if sa - sd > gap), key=lambda t: t[0])
    return [pair[1:] for pair in pairs[:count]]


def _pair_key(pair):
    dep, _, arr, _ = pair
    return (dep.piece.name, dep.r, arr.piece.name, arr.r, arr.start)


class _PairMemo(dict):
    """The pairs of one plan tried so far (see :func:`_attempt_pair`), by key: their attempt, or
    for a pair put off its planned-ending walk (an :class:`_Ending`; None when not walked yet).
    With ``defer``, a pair whose planned-ending walk no transition is predicted to end
    (:meth:`_Ending.may_land`) is put off (its attempt None) until no other pair is good, and
    so is one whose arrival stands at the goal with a limb in an obstacle (before its walk)."""
    defer = False


def _attempt_pair(locoset, curve, goal, pair, mean_step, clearance, need, tried):
    """The attempt ``(score, dep, steps, trans, end, arr, miss, miss_heading, wander, limbs)``
    of one departure/arrival pair: walk steps between them, then the transition.  ``tried``
    maps pairs walked already (under another ranking) to their attempt: a pair is walked once
    (a :class:`_PairMemo` may put the pair off: None)."""
    dep, s_dep, arr, s_arr = pair
    key = _pair_key(pair)
    if isinstance(tried.get(key), tuple):
        return tried[key]
    corridor = (curve, clearance, need) if clearance is not None else None
    # An arrival standing at the goal with a limb in an obstacle loses to any other: such a
    # pair is put off before its walk (walked, if ever, when no other pair is good).
    at_goal = float(_goal_pose_penalty(arr.piece.body_offsets[-1:], goal, clearance)[0]) \
        if clearance is not None else 0.0
    walk = tried.get(key)
    defer = getattr(tried, "defer", False)
    if defer and at_goal > 0.0:
        tried[key] = walk
        return None
    # The walk's last steps are planned for the transition (:func:`_ending_cost`); when a
    # limb brushes an obstacle there (the walk may have stopped in a narrow gap), the pair
    # is walked again stopping about two steps before the entry, and the better kept.
    if walk is None:
        walk = _Ending(locoset, curve, _route(curve, dep, s_dep, arr, s_arr, locoset), dep, s_dep, arr,
                       mean_step, clearance, need, corridor, arr.piece.lead_in)
    if defer and not walk.may_land():
        tried[key] = walk
        return None
    attempt = walk.attempt()
    # (A walk that never planned its ending is the legacy stop's walk already.)
    if not _attempt_good(attempt) and _stop_may_help(attempt) and walk.began is not None:
        walked = _walk_to_arrival(locoset, curve, walk.route, dep, s_dep, arr, mean_step, clearance, need,
                                  corridor, None, {"began": walk.began})
        if walked[0] < attempt[0]:
            attempt = walked
    attempt = (attempt[0] + at_goal,) + attempt[1:]
    tried[key] = attempt
    return attempt


def _walk_to_arrival(locoset, curve, route, prev, s_prev, arr, mean_step, clearance, need, corridor,
                     entry_foot, ending=None):
    """Walk steps from the placed piece ``prev`` (a departure, or a walk step when a walk is
    re-planned) along ``route`` and the transition onto the arrival ``arr``; ``entry_foot``
    plans the walk's ending for the transition (None: the legacy stop).  Returns the attempt
    ``(score, prev, steps, trans, end, arr, miss, miss_heading, wander, limbs)`` (``limbs``: the
    last walk step's limb shortfall, m, see :func:`_stop_limbs`); :class:`_Ending` has how the
    transition is chosen.

    ``ending`` (a dict, optional) is shared by the walks of one pair: a walk with
    ``entry_foot`` keeps under ``"began"`` where its planned ending began (None: it never
    did, and the walk without ``entry_foot`` would be the same), and a walk without it
    continues from there (:func:`_follow`)."""
    return _Ending(locoset, curve, route, prev, s_prev, arr, mean_step, clearance, need, corridor,
                   entry_foot, ending).attempt()


class _Ending:
    """A walk to an arrival (:func:`_follow`, arguments as :func:`_walk_to_arrival`'s) and the
    transitions that may end it, solved only when :meth:`attempt` asks.

    A transition's steps cover only some distances (stride scales within ``SIGMA_RANGE``, the
    step count's parity fixed by the arrival's foot): from the walk's last touchdown, or with
    the last one or two walk steps handed to it (``HANDED_STEPS``: the other parity, a longer
    reach), each with the counts :func:`_transition_counts` gives.  Those the reach table
    predicts to land nearest (:func:`_predicted_miss`) are solved first (no steps handed over
    first among those predicted to land), until the attempt is good (:func:`_attempt_good`);
    the attempt that lands best is kept.  The predictions count the curvature of the step
    before the transition (:meth:`_ReachTable.miss`).  When some option is predicted to land
    (that step's curvature aside), those predicted to miss by more than ``REACH_DEFER`` are
    not solved but the first (on the bench pairs that left every plan's best solve as it
    was).  Steps are not handed over when the walk wandered before the
    steps it could hand over (no ending saves it then)."""

    def __init__(self, locoset, curve, route, prev, s_prev, arr, mean_step, clearance, need, corridor,
                 entry_foot, ending=None):
        resume = None if ending is None or entry_foot is not None else ending.get("began")
        steps, pose, foot, s_walked, began = _follow(locoset, route, prev, prev.piece.lead_out, route.length,
                                                     mean_step, clearance, need, corridor, s_prev, entry_foot,
                                                     resume)
        if ending is not None and entry_foot is not None:
            ending["began"] = began
        self.began = began          # where the planned ending began (None: never, or no entry_foot)
        self.locoset, self.curve, self.route, self.prev, self.arr = locoset, curve, route, prev, arr
        self.clearance, self.need, self.corridor = clearance, need, corridor
        self.steps = steps
        self.best = None
        self._best_handed, self._best_landed = None, False     # the best's handing-over, its solve good
        self._landed = set()        # handing-overs with a solve within TRANSITION_GOOD
        self._fams = {f: _family(locoset, f) for f in (0, 1)}
        # Options (predicted miss, handed, count, start pose, foot, arc length on the path,
        # distance left).
        options = []
        feasible = False
        handed_most = min(len(steps), HANDED_STEPS) if _settled_wander(curve, steps) <= MAX_WANDER else 0
        for handed in range(handed_most + 1):
            last = steps[len(steps) - handed - 1] if len(steps) > handed else prev
            if handed:
                pose, foot = last.end(), last.piece.lead_out
                s_walked = float(curve.project(np.array(pose[:2]), (s_walked - _STEP_REACH, s_walked))[0])
            fams = {f: self._fams[f] for f in (foot, 1 - foot)}
            left, counts = _transition_counts(fams, pose, foot, arr.start, arr.piece.lead_in, mean_step, route)
            options += [(_predicted_miss(locoset, fams, pose, foot, arr.start, m, last), handed, m, pose, foot,
                         s_walked, left) for m in counts]
            # Whether some option is predicted to land, the step before it aside: then those
            # predicted to miss (after that step) by more than REACH_DEFER are not solved.
            # (When none may land, all are: on a bench pair one of those took over every
            # walk step with an S-curve where the next pair walks straight.)
            feasible = feasible or any(_predicted_miss(locoset, fams, pose, foot, arr.start, m) <= REACH_SLACK
                                       for m in counts)
        self._pending = sorted(options, key=lambda o: o[0])
        self._feasible = feasible

    def may_land(self) -> bool:
        """Whether the reach table predicts some transition to end this walk within
        ``REACH_DEFER`` of the arrival."""
        return any(o[0] <= REACH_DEFER for o in self._pending) or \
            (self.best is not None and _attempt_good(self.best))

    def attempt(self):
        """The best attempt, solving the options still pending until one is good."""
        while self._pending:
            if self.best is not None and _attempt_good(self.best):
                # A good attempt whose solve missed ``TRANSITION_GOOD`` tries the other count
                # of its handing-over, when the table predicts it to land.
                predicted, handed = self._pending[0][:2]
                if self._best_landed or predicted > REACH_SLACK or handed != self._best_handed:
                    break
            predicted, handed, m, pose, foot, s_walked, left = self._pending.pop(0)
            if handed in self._landed:
                continue        # a solve of this handing-over landed: its other count is not tried
            if predicted > REACH_DEFER and self._feasible and self.best is not None:
                break           # those predicted to land were solved: the others are predicted to miss more
            kept = self.steps[:len(self.steps) - handed]
            last = kept[-1] if kept else self.prev
            fams = {f: self._fams[f] for f in (foot, 1 - foot)}
            found = _solve_transition(self.locoset, fams, pose, foot, self.arr.start, self.arr.piece.lead_in, m,
                                      left, self.clearance, self.need, self.corridor, s_walked, self.route, last)
            trans, end = _placed_transition(fams, pose, found)
            attempt = self._scored(kept, trans, end)
            if _transition_good(found):
                self._landed.add(handed)
            if self.best is None or attempt[0] < self.best[0]:
                self.best, self._best_handed, self._best_landed = attempt, handed, _transition_good(found)
        return self.best

    def _scored(self, kept, trans, end):
        arr = self.arr
        miss = math.hypot(end[0] - arr.start[0], end[1] - arr.start[1])
        miss_h = abs(float(wrap(end[2] - arr.start[2])))
        # Touchdowns that wander from the planned corridor disqualify the attempt.
        downs = np.array([st.end()[:2] for st in kept + trans]) if kept + trans else np.zeros((0, 2))
        wander = float(np.max(self.curve.project(downs)[1])) if len(downs) else 0.0
        # The root of the last walk steps and the transition outside the corridor, and the
        # last walk step's limbs near obstacles, cost like a few times as much landing
        # error (the final repair pushes the body back, a little).
        outside = _corridor_outside(self.corridor, kept[-HANDED_STEPS:] + trans)
        limbs = _stop_limbs(kept, self.clearance)
        score = miss / 0.01 + math.degrees(miss_h) + (1e4 if wander > MAX_WANDER else 0.0) \
            + limbs / LIMB_SCALE + outside / 0.003
        return (score, self.prev, kept, trans, end, arr, miss, miss_h, wander, limbs)


def _stop_may_help(attempt) -> bool:
    """Whether walking a pair again with the legacy stop may fix ``attempt``: when the planned
    ending stopped with a limb against an obstacle.  (An ending that wandered from the path
    is not walked again: on the 120 bench pairs the legacy stop voided such a walk as well
    23 times in 25, and never gave a good attempt.)"""
    return attempt[9] > 0.0


def _settled_wander(curve, steps) -> float:
    """How far (m) from the path the touchdowns of the walk steps that no transition takes
    over (all but the last ``HANDED_STEPS``) come: beyond ``MAX_WANDER`` no ending saves
    the walk."""
    early = steps[:len(steps) - HANDED_STEPS]
    if not early:
        return 0.0
    return float(np.max(curve.project(np.array([st.end()[:2] for st in early]))[1]))


def _stop_limbs(kept, clearance) -> float:
    """How far (m) the swinging limbs of the walk's last step come closer to an obstacle than
    ``BODY_POINT_CLEARANCE`` (0 when clear): a walk whose ending is planned for the
    transition may stop inside a narrow gap, where the final repair has no room to push
    them clear, and the transition would then start turning there."""
    if clearance is None or not kept:
        return 0.0
    pts = kept[-1].piece.body_points_world(kept[-1].start, [kept[-1].r], kept[-1].sigma)
    return max(0.0, float(np.max(BODY_POINT_CLEARANCE - clearance(pts))))


def _corridor_outside(corridor, placed) -> float:
    """How far (m) the root of the placed pieces leaves the corridor at most (0 inside)."""
    if corridor is None or not placed:
        return 0.0
    # (The roots alone: placed_root_yaw gives the same translations without the rotations.)
    xy = np.concatenate([pl.piece.placed_root_yaw(pl.start, pl.r, pl.h, pl.sigma)[0][::2, :2] for pl in placed])
    s = float(corridor[0].project(xy[0])[0])
    beyond, _ = _corridor_excess(corridor, xy, s - 0.5, s + 8.0)
    return float(beyond.max())


def _best_attempt(locoset, curve, start, goal, mean_step, clearance, body_radius, beaten=None):
    """The best departure/arrival attempt (see :func:`_attempt_pair`), or None; the first good
    one (:func:`_attempt_good`) is taken, and no more pairs are walked once ``beaten`` (optional,
    called with the best attempt that is not good) says another motion already wins.

    Pairs are ranked with their clearance and, near obstacles, also by their fit to the path
    alone: there every departure or arrival may brush an obstacle, and ranked by that the
    best may face away from the path and never recover (walk steps still keep clear; the
    body is repaired afterwards).  The two rankings take turns, best first, so a pair that
    fits the path is walked before the clearance ranking's third choice.  A pair whose walk
    no transition is predicted to end (:class:`_PairMemo`) waits until the others are
    walked.  When every pair waits, the next ``RESERVE_ATTEMPTS`` of each ranking are walked
    (in turn) and taken only when a transition is predicted to end their walk: the pairs
    waiting were predicted to miss (the observers scene: its three pairs share an arrival
    whose entry lies too far for two steps and too near for three or four, and their nine
    solves missed by 5-25 cm; the fourth departure's first solve lands)."""
    tried = _PairMemo()     # a pair in both rankings is walked once
    # Pairs whose walk no transition is predicted to end wait for the others, but not on a
    # short path, where clear stepping beating a walk ends the search (:func:`synthesize`).
    tried.defer = beaten is None
    best = None
    walked = []
    rankings = {}
    for pair in _pairs_in_turn(locoset, curve, start, goal, mean_step, clearance, body_radius, rankings):
        walked.append(pair)
        attempt = _attempt_pair(locoset, curve, goal, pair, mean_step, clearance, body_radius, tried)
        if attempt is None:
            continue
        if best is None or attempt[0] < best[0]:
            best = attempt
        if _attempt_good(best) or (beaten is not None and beaten(best)):
            return best
    if best is None and walked:
        # Every pair was put off: the reserve pairs that a transition is predicted to end
        # (the others stay put off and are not walked again).
        for pair in _reserve_pairs(rankings):
            attempt = _attempt_pair(locoset, curve, goal, pair, mean_step, clearance, body_radius, tried)
            if attempt is None:
                continue
            if best is None or attempt[0] < best[0]:
                best = attempt
            if _attempt_good(best):
                return best
    # No pair was good: the pairs put off (no transition predicted to end their walk, or an
    # arrival at the goal in an obstacle), in order.
    tried.defer = False
    for pair in walked:
        key = _pair_key(pair)
        if key in tried and not isinstance(tried[key], tuple):         # put off
            attempt = _attempt_pair(locoset, curve, goal, pair, mean_step, clearance, body_radius, tried)
            if best is None or attempt[0] < best[0]:
                best = attempt
            if _attempt_good(best) or (beaten is not None and beaten(best)):
                break
    return best


def _pairs_in_turn(locoset, curve, start, goal, mean_step, clearance, need, rankings=None):
    """The clearance ranking's pairs and (with a clearance field) the fit ranking's, taking
    turns: clearance first, then fit first, clearance second, …, ``MAX_ATTEMPTS`` of each;
    the fit ranking is made only when the first pair is walked and not taken.
    ``rankings`` (a dict, optional) keeps both rankings, ``RESERVE_ATTEMPTS`` deeper, for
    :func:`_reserve_pairs`."""
    depth = MAX_ATTEMPTS + RESERVE_ATTEMPTS
    rankings = {} if rankings is None else rankings
    shared = {}         # the candidates' fit to the path, the same in both rankings
    by_clearance = rankings["clearance"] = _ranked_pairs(locoset, curve, start, goal, mean_step, need, clearance,
                                                         shared, depth)
    yield from by_clearance[:1]
    by_fit = rankings["fit"] = _ranked_pairs(locoset, curve, start, goal, mean_step, need, None, shared, depth) \
        if clearance is not None else []
    for k in range(MAX_ATTEMPTS):
        yield from by_fit[k:k + 1]
        yield from by_clearance[k + 1:min(k + 2, MAX_ATTEMPTS)]


def _reserve_pairs(rankings):
    """The pairs ranked after :func:`_pairs_in_turn`'s (kept in its ``rankings``), taking
    turns the same way, clearance first."""
    by_clearance, by_fit = rankings["clearance"], rankings.get("fit", [])
    for k in range(MAX_ATTEMPTS, MAX_ATTEMPTS + RESERVE_ATTEMPTS):
        yield from by_clearance[k:k + 1]
        yield from by_fit[k:k + 1]


def _attempt_good(attempt) -> bool:
    _, _, _, _, _, _, miss, miss_h, wander, limbs = attempt
    return miss <= 0.05 and miss_h <= math.radians(8.0) and wander <= MAX_WANDER and limbs <= 0.0


def synthesize(locoset: LocomotionSet, path, start, goal, clearance=None,
               body_radius: float = 0.0) -> LocomotionResult:
    """See the module contract.  ``clearance`` (optional) maps floor points (…, 2) to their
    distance from walking obstacles (e.g. :class:`~.path.GridClearance`); candidates whose
    root passes closer than ``body_radius`` are avoided."""
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[0] < 1 or path.shape[1] < 2 or not np.all(np.isfinite(path)):
        raise LocomotionError("path must be a list of at least one finite (x, y) point")
    start = tuple(float(v) for v in start)
    goal = tuple(float(v) for v in goal)
    if len(start) != 3 or len(goal) != 3 or not all(map(math.isfinite, start + goal)):
        raise LocomotionError("start and goal must be finite (x, y, heading) poses")
    warnings = []
    if math.hypot(path[0, 0] - start[0], path[0, 1] - start[1]) > 0.05 or \
            math.hypot(path[-1, 0] - goal[0], path[-1, 1] - goal[1]) > 0.05:
        raise LocomotionError("path must start at the start position and end at the goal position")
    length = float(np.sum(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1))) if len(path) > 1 else 0.0
    mean_step = float(np.median([p.length for p in locoset.steps]))

    short = bool(locoset.short_range) and 0.02 <= length < SHORT_PATH
    stepping = None
    memo = {}                   # short-range moves found, by (start, goal)
    if short:
        # Short paths: stepping clips first, when they land within the correction bound:
        # straight to the goal, or round the path's corners when that cuts one.
        stepping = _stepping(locoset, path, start, goal, clearance, body_radius, memo, split=False)
        if stepping is not None and _lands(*stepping[-1][1:]):
            return _short_result(locoset, stepping, goal, path, warnings, clearance, body_radius)

    if length > 0.5 * mean_step:
        curve = PathCurve(path)
        # A walk that wanders far from the path, or lands worse, loses to clear stepping,
        # which may now also stop halfway along a long segment (only now: where a walk is
        # good, it beats stopping to step twice).  That stepping is found after the first
        # walk that is not good: once it lands and beats the walks so far, no more pairs are
        # walked (on a short path a later pair is seldom good: on the 120 bench pairs, never).
        split = {}

        def split_stepping():
            if "moves" not in split:
                split["moves"] = _stepping(locoset, path, start, goal, clearance, body_radius, memo)
            return split["moves"]

        def stepping_lands_and_wins(attempt):
            moves = split_stepping()
            return moves is not None and _lands(*moves[-1][1:]) and _stepping_wins(moves, attempt)

        # A path no longer than a pair's gap between exit and entry fits no pair.
        best = _best_attempt(locoset, curve, start, goal, mean_step, clearance, body_radius,
                             stepping_lands_and_wins if short and _splits(path) else None) \
            if length > PAIR_GAP * mean_step else None
        if best is not None:
            _, dep, steps, trans, end, arr, miss, miss_h = best[:8]
            good = _attempt_good(best)
            if short and not good and _splits(path):
                stepping = split_stepping()
            if stepping is not None and not good and _stepping_wins(stepping, best):
                return _short_result(locoset, stepping, goal, path, warnings, clearance, body_radius)
            if not good:
                warnings.append(f"the transition steps miss the arrival clip by {miss * 100:.1f} cm / "
                                f"{math.degrees(miss_h):.1f}° and wander up to {best[8] * 100:.0f} cm "
                                f"from the path; the arrival is bent to absorb the miss")
            # The arrival is anchored at the goal; the transition's small miss is absorbed by
            # placing the arrival where the transition landed and bending it onto the goal.
            arr = _Placed(arr.piece, end, arr.r, kind="arrival")
            return _result(locoset, [dep] + steps + trans + [arr], goal, "regular", curve, warnings,
                           clearance, body_radius)
        if not locoset.short_range:
            raise LocomotionError(f"no departure/arrival pair fits a {length:.2f} m path and the "
                                  f"library has no short_range clips")
    curve = PathCurve(path) if length > 1e-6 else None
    if length < 0.02 and abs(float(wrap(goal[2] - start[2]))) < math.radians(2.0):
        idle = locoset.short_range[0] if locoset.short_range else locoset.departures[0]
        clip = canonical(idle.clip)[0:1].transformed(start[2], start[:2])
        return LocomotionResult(clip, idle.contacts[:1], [], "none", 0.0, 0.0, 0.0, start,
                                {"departure_start": 0.0, "locomotion_end": 0.0}, warnings)
    if short and _splits(path):
        stepping = _stepping(locoset, path, start, goal, clearance, body_radius, memo)
    if stepping is None:
        stepping = [_short_range(locoset, start, goal, memo)]
    return _short_result(locoset, stepping, goal, path, warnings, clearance, body_radius)


def _stepping_wins(moves, attempt) -> bool:
    """Whether short-range ``moves`` (:func:`_stepping`) beat a walk ``attempt`` that is not
    good: it wanders farther than ``MAX_WANDER`` from the path, or lands worse."""
    _, pos_err, head_err = moves[-1]
    miss, miss_h, wander = attempt[6:9]
    return wander > MAX_WANDER or \
        pos_err / 0.01 + math.degrees(head_err) < miss / 0.01 + math.degrees(miss_h)


def _lands(pos_err, head_err) -> bool:
    """Whether a short-range move ends within ``SHORT_CORRECTION`` of its stance."""
    return pos_err <= SHORT_CORRECTION[0] and head_err <= math.radians(SHORT_CORRECTION[1])


def _splits(path) -> bool:
    """Whether a chain of stepping moves may stop halfway along a segment of ``path``."""
    return bool(np.any(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1) > CHAIN_SPLIT))


def _stepping(locoset, path, start, goal, clearance, need, memo, split=True):
    """Short-range stepping for a short path: the moves ``[(move, pos_err, head_err)]``
    from ``start`` to ``goal``, or None when no stepping keeps clear.

    Moves chained along the path (:func:`_chain_moves`, ``split``: also halfway along long
    segments; a single move straight to the goal when that lands and keeps clear); else
    the straight move when clear, landing as near as it can."""
    moves = _chain_moves(locoset, path, start, goal, clearance, need, memo, split)
    if moves is not None:
        return moves
    move = _short_range(locoset, start, goal, memo)
    return [move] if _stepping_clear(move[0], clearance, need) else None


def _chain_moves(locoset, path, start, goal, clearance, need, memo, split):
    """Short-range moves chained along the path: from where the last move ended, each steps
    to the farthest stance ahead that it reaches clear (:func:`_stepping_clear`) and within
    ``SHORT_CORRECTION``: the goal, else a corner of the path or (``split``) the middle of
    a segment longer than ``CHAIN_SPLIT``, standing facing along the path there.  At most
    ``CHAIN_MOVES`` moves, the last onto the goal; None when the chain cannot reach it."""
    stances = []
    for k, ((x, y), (nx, ny)) in enumerate(zip(path[:-1, :2], path[1:, :2])):
        along = math.atan2(ny - y, nx - x)
        if k:
            stances.append((float(x), float(y), along))             # a corner
        if split and math.hypot(nx - x, ny - y) > CHAIN_SPLIT:
            stances.append((0.5 * float(x + nx), 0.5 * float(y + ny), along))
    stances.append(tuple(goal))
    here, first, moves = start, 0, []
    while len(moves) < CHAIN_MOVES:
        # The moves to every stance ahead are found at once; the farthest that serves is kept.
        ahead = _short_ranges(locoset, here, stances[first:], memo)
        for j in range(len(stances) - 1, first - 1, -1):
            move = ahead[j - first]
            if _lands(*move[1:]) and _stepping_clear(move[0], clearance, need):
                break
        else:
            return None
        moves.append(move)
        if j == len(stances) - 1:
            return moves
        here, first = move[0].end, j + 1
    return None


def _stepping_clear(move, clearance, need) -> bool:
    """Whether a short-range move's root (a :class:`_Move`) keeps clear of obstacles: it steps
    straight to its stance, ignoring the path, so around an obstacle it may cut a corner.  Its
    weight shifts sway the root by a few centimetres, which the final repair pushes back:
    ``STEPPING_SLACK`` of shortfall is allowed."""
    if clearance is None:
        return True
    return bool(np.min(clearance(move.root_xy())) >= need - STEPPING_SLACK)


def _short_result(locoset, moves, goal, path, warnings, clearance=None, need=0.0):
    """Assemble short-range ``moves`` ``[(move, pos_err, head_err)]`` (:func:`_short_range`); the last one's
    residual is spread over its frames when within ``SHORT_CORRECTION``."""
    _, pos_err, head_err = moves[-1]
    correct = _lands(pos_err, head_err)
    if not correct:
        warnings.append(f"no short-range clip reaches the exact placement: nearest reachable stance "
                        f"is {pos_err * 100:.1f} cm / {math.degrees(head_err):.1f}° away")
    curve = PathCurve(path) if len(path) > 1 and np.ptp(path[:, :2], axis=0).max() > 1e-6 else None
    # A small remaining error is spread over the steps (each lands a little elsewhere,
    # the feet are planted again): invisible, unlike stopping short of the placement.
    return _result(locoset, [move.placed for move, _, _ in moves], goal, "short_range", curve, warnings,
                   clearance, need, land=correct)


def _land_on_goal(clip: Clip, segments, goal) -> Clip:
    """Spread the arrival's small floor-pose error over its frames (a bounded deformation).

    The arrival was placed on where the transition landed; this rotates and
    shifts its frames progressively so the last frame is the exact goal pose.
    Short-range stepping is corrected the same way over its last move's frames.
    """
    a = next((seg[2] for seg in segments if seg[0] == "arrival"), segments[-1][2])
    xy, heading = clip.floor_trajectory()
    dh = float(wrap(goal[2] - heading[-1]))
    if math.hypot(goal[0] - xy[-1, 0], goal[1] - xy[-1, 1]) < 1e-5 and abs(dh) < 1e-5:
        return clip
    n = clip.n_frames - a
    t = np.linspace(0.0, 1.0, n)
    ramp = t * t * (3.0 - 2.0 * t)
    root = clip.root_translation.copy()
    rots = clip.rotations.copy()
    # Rotate the tail about the arrival's first root position, then translate.
    pivot = root[a, :2].copy()
    yaw = dh * ramp
    c, s = np.cos(yaw), np.sin(yaw)
    rel = root[a:, :2] - pivot
    root[a:, 0] = pivot[0] + c * rel[:, 0] - s * rel[:, 1]
    root[a:, 1] = pivot[1] + s * rel[:, 0] + c * rel[:, 1]
    root[a:, :2] += ramp[:, None] * (np.array(goal[:2]) - root[-1, :2])
    rots[a:, 0] = quat.mul(quat.from_yaw(yaw), rots[a:, 0])
    # The root rotations are products of unit quaternions (unit to rounding, as _join's are),
    # the other joints the clip's: not normalised again.
    return Clip.trusted(clip.skeleton, clip.fps, root, rots)
