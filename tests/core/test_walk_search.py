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


def test_step_search_finds_the_cheapest_steps_it_proves(locoset):
    # With exact_best n the search scores the obstacle and corridor terms of only some
    # candidates, per walker, in growing batches: each walker's n cheapest costs must be
    # exactly those of the search that scores every candidate, and every candidate it leaves
    # unscored (at infinity) must cost at least that n-th in full.  Walkers near random paths
    # in a cluttered room, open floor and tight spots alike (on 3 walkers at a time, as the
    # walk's lookahead searches).
    scene = scene_from_dict(random_room_scene(seed=8, n_obstacles=24))
    grid = nav_grid_for_scene(scene, body_radius=0.28)
    field = GridClearance(grid)
    lo, hi = (np.asarray(v, dtype=float) for v in scene.bounds_xy())
    rng = np.random.default_rng(31)
    tested = partial = 0
    for _ in range(200):
        a, b = rng.uniform(lo + 0.3, hi - 0.3, (2, 2))
        if np.linalg.norm(b - a) < 1.5 or not grid.points_clear(np.array([a, b])).all():
            continue
        path = plan_path(grid, a, b)
        if not path.ok:
            continue
        curve = PathCurve(path.points)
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
