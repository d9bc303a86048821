"""The walk-step search's shortcuts (locomotion.synthesis._step_costs and the path lookups it
reads): each must give the answers of the plain computation it stands for."""

import os

import numpy as np
import pytest

from place_addon.core.library import load_library
from place_addon.core.locomotion import synthesis as S
from place_addon.core.locomotion.path import GridClearance, PathCurve
from place_addon.core.locomotion.pieces import LocomotionSet
from place_addon.core.navigation import nav_grid_for_scene, plan_path
from place_addon.core.scene import scene_from_dict
from place_addon.core.scene_builders import random_room_scene

LIB_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "place_addon", "data", "builtin_library.npz")
LEGS = (("LeftUpLeg", "LeftLeg", "LeftFoot"), ("RightUpLeg", "RightLeg", "RightFoot"))


@pytest.fixture(scope="module")
def locoset():
    return LocomotionSet.from_library(load_library(LIB_PATH), LEGS)


def _random_curve(rng):
    pts = np.cumsum(rng.uniform(-1.0, 1.0, (int(rng.integers(2, 10)), 2)) * rng.uniform(0.05, 2.0), axis=0)
    return PathCurve(pts, smoothing=float(rng.choice([0.1, 0.35, 1.0]))), pts


def test_chord_line_is_chords_at_between_breakpoints():
    # Where no breakpoint of the chord table lies between two arc lengths, chord_line gives
    # the chord there as one line: the same values as chords_at, bit for bit, at every arc
    # length between them; it declines (None) wherever one lies between.
    rng = np.random.default_rng(23)
    lines = declined = 0
    for _ in range(200):
        curve, _ = _random_curve(rng)
        s_lo = float(rng.uniform(0.0, curve.length))
        s_hi = min(s_lo + float(rng.uniform(0.0, 0.6)), curve.length)
        s = np.concatenate([[s_lo, s_hi], rng.uniform(s_lo, s_hi, 50)])
        line = curve.chord_line(s_lo, s_hi)
        inner = curve._aim[0]
        if line is None:
            declined += 1
            assert np.any((inner > s_lo) & (inner <= s_hi))
            continue
        lines += 1
        b0, vx, dvx, vy, dvy = line
        ax, ay = curve.chords_at(s)
        assert np.array_equal(ax, vx + (s - b0) * dvx) and np.array_equal(ay, vy + (s - b0) * dvy)
    assert lines > 50 and declined > 20


def test_one_point_arc_length_is_project():
    # A walker's own arc length (plain arithmetic, one point) is project's, bit for bit.
    rng = np.random.default_rng(29)
    for trial in range(200):
        curve, pts = _random_curve(rng)
        window = None if trial % 3 == 0 else tuple(np.sort(rng.uniform(-0.5, curve.length + 0.5, 2)))
        for x, y in rng.uniform(pts.min(0) - 1.0, pts.max(0) + 1.0, (10, 2)).tolist():
            assert curve.arc_length_at(x, y, window) == curve.project(np.array([x, y]), window)[0]


def _walkable_curves(room_seed, n_obstacles, rng, min_length, tries):
    """The room's clearance field and, for up to ``tries`` random start/goal pairs at least
    ``min_length`` apart with both ends clear, the planned path as a curve."""
    scene = scene_from_dict(random_room_scene(seed=room_seed, n_obstacles=n_obstacles))
    grid = nav_grid_for_scene(scene, body_radius=0.28)
    field = GridClearance(grid)
    lo, hi = (np.asarray(v, dtype=float) for v in scene.bounds_xy())
    for _ in range(tries):
        a, b = rng.uniform(lo + 0.3, hi - 0.3, (2, 2))
        if np.linalg.norm(b - a) < min_length or not grid.points_clear(np.array([a, b])).all():
            continue
        path = plan_path(grid, a, b)
        if path.ok:
            yield field, PathCurve(path.points)


def test_open_floor_steps_skip_the_terms_only_where_they_are_zero(locoset):
    # A walk step's search skips the clearance and corridor terms of its cheapest candidates
    # when _terms_vanish proves them 0: wherever it says so, the terms computed in full must
    # be 0 for every candidate step (all pieces, bends and strides) from the poses tested.
    rng = np.random.default_rng(3)
    vanished = kept = 0
    for field, curve in _walkable_curves(4, 10, rng, 1.0, 300):
        corridor = (curve, field, 0.28)
        s0 = float(rng.uniform(0.0, max(curve.length - 1.0, 0.0)))
        x0, y0 = curve.point_at(s0) + rng.normal(0.0, 0.05, 2)
        heading = float(curve.tangent_at(s0)) + rng.normal(0.0, 0.2)
        foot = int(rng.integers(2))
        _, ends, _, _ = S._follow_table(locoset, foot)
        start = np.array([complex(x0, y0)])
        touchdowns = start[0] + np.exp(1j * heading) * ends.ravel()
        window = S._search_window([s0])
        if not S._terms_vanish(touchdowns, start, field, 0.28, corridor, window):
            kept += 1
            continue
        vanished += 1
        terms, _ = S._step_terms(touchdowns, np.full(len(touchdowns), start[0]), field, 0.28, corridor, window)
        assert np.all(terms == 0.0)
    assert vanished > 10 and kept > 20            # open floor and tight spots both occur


def test_step_search_finds_the_cheapest_steps_it_proves(locoset):
    # With exact_best n the search scores the obstacle and corridor terms of only some
    # candidates, per walker, in growing batches: each walker's n cheapest costs must be
    # exactly those of the search that scores every candidate, and every candidate it leaves
    # unscored (at infinity) must cost at least that n-th in full.  Walkers near random paths
    # in a cluttered room, open floor and tight spots alike (on 3 walkers at a time, as the
    # walk's lookahead searches).
    rng = np.random.default_rng(31)
    tested = partial = 0
    for field, curve in _walkable_curves(8, 24, rng, 1.5, 200):
        s0 = rng.uniform(0.0, max(curve.length - 1.0, 0.0), 3)
        xy = curve.point_at(s0) + rng.normal(0.0, 0.05, (3, 2))
        poses = (xy[:, 0], xy[:, 1], curve.tangent_at(s0) + rng.normal(0.0, 0.2, 3))
        speeds = rng.uniform(0.9, 1.4, 3)
        foot = int(rng.integers(2))
        args = (locoset, curve, poses, foot, speeds, s0, field, 0.28, (curve, field, 0.28), s0)
        everything = S._step_costs(*args)[1].reshape(3, -1)
        for n in (3, 6):
            found = S._step_costs(*args, exact_best=n)[1].reshape(3, -1)
            best = np.sort(everything, axis=1)[:, :n]
            assert np.array_equal(np.sort(found, axis=1)[:, :n], best)
            left = np.isinf(found) & np.isfinite(everything)
            assert np.all(everything[left] >= np.repeat(best[:, -1:], found.shape[1], 1)[left])
            partial += int(left.any())
        tested += 1
        if tested >= 25:
            break
    assert tested >= 25 and partial > 10


def test_walks_resumed_where_their_planned_ending_began_take_the_walk_from_the_departure(locoset):
    # A pair walked again with the legacy stop resumes from where the walk planning its ending
    # began (_WalkState): on many seeded walks through cluttered rooms it must take exactly
    # the steps the legacy stop's walk from the departure takes (the lookahead's carried
    # searches and a fresh search from the state must agree), bit for bit: the same pieces,
    # start poses, bends and strides, and the same final pose, foot and planned-path arc length.
    import math
    rng = np.random.default_rng(11)
    need = 0.28
    checked = steps_after = 0
    for room in (4, 7, 9):
        for field, curve in _walkable_curves(room, 8, rng, 3.0, 40):
            mean_step = float(np.median([p.length for p in locoset.steps]))
            start = (*curve.point_at(0.0), float(curve.tangent_at(0.0)) + rng.normal(0.0, 0.3))
            goal = (*curve.point_at(curve.length), float(rng.uniform(-math.pi, math.pi)))
            pairs = S._ranked_pairs(locoset, curve, start, goal, mean_step, need, field)
            if not pairs:
                continue
            dep, s_dep, arr, s_arr = pairs[0]
            route = S._route(curve, dep, s_dep, arr, s_arr, locoset)
            walk = (locoset, route, dep, dep.piece.lead_out, route.length, mean_step, field, need,
                    (curve, field, need), s_dep)
            began = S._follow(*walk, arr.piece.lead_in)[4]
            if began is None:
                continue
            fresh = S._follow(*walk, None)
            resumed = S._follow(*walk, None, began)

            def placed(steps):
                return [(st.piece.name, st.start, st.r, st.sigma) for st in steps]
            assert placed(resumed[0]) == placed(fresh[0])
            assert resumed[1:4] == fresh[1:4] and resumed[4] is None and fresh[4] is None
            checked += 1
            steps_after += len(fresh[0]) - len(began.steps)
    assert checked >= 15 and steps_after >= 2 * checked     # many walks, resumed for steps
