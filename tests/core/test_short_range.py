"""Short-range stepping's batched fits against their definitions, one clip or blend at a time.

:func:`synthesis._short_range` deforms every stepping clip, and scores every blend it tries,
at once on their root steps (a series on moments for the library's clips, the blend's
summed steps for blends); these tests check those against the pieces' own closed-form end
poses and roots, so the move a plan keeps is where its score said it lands.
"""

import math
import os

import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core.library import load_library
from place_addon.core.locomotion import synthesis as S
from place_addon.core.locomotion.deform import within_bounds
from place_addon.core.locomotion.pieces import LocomotionSet

LIB_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "place_addon", "data", "builtin_library.npz")
LEGS = (("LeftUpLeg", "LeftLeg", "LeftFoot"), ("RightUpLeg", "RightLeg", "RightFoot"))
TOL = 1e-9          # m and rad: the batched values and the definitions differ by float rounding only


@pytest.fixture(scope="module")
def locoset():
    return LocomotionSet.from_library(load_library(LIB_PATH), LEGS)


def _queries(n, seed):
    """Seeded start and goal poses up to 2 m apart (the short-range path lengths), any headings."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        start = tuple(float(v) for v in (*rng.uniform(-3.0, 3.0, 2), rng.uniform(-math.pi, math.pi)))
        d, a = rng.uniform(0.0, 2.0), rng.uniform(-math.pi, math.pi)
        out.append((start, (start[0] + d * math.cos(a), start[1] + d * math.sin(a),
                            float(rng.uniform(-math.pi, math.pi)))))
    return out


def _fit_alone(piece, start, goal):
    """The deformation of one clip onto ``goal`` by its definition, on the piece's own closed
    form: the bend aims the clip's end at the goal, the heading offset turns it to the goal's
    heading, the stride scales it to the goal's distance, each clamped to its bounds."""
    c, s = math.cos(-start[2]), math.sin(-start[2])
    dx, dy = goal[0] - start[0], goal[1] - start[1]
    rel = complex(c * dx - s * dy, s * dx + c * dy)
    ex, ey, eh = piece.end_point(0.0)
    r, sigma = 0.0, 1.0
    if math.hypot(ex, ey) > 0.05 and abs(rel) > 0.02:
        r = S._wrap1(math.atan2(rel.imag, rel.real) - math.atan2(ey, ex))
        sigma = abs(rel) / math.hypot(*piece.end_point(r)[:2])
    h = S._wrap1(S._wrap1(goal[2] - start[2]) - eh)
    r = min(max(r, -S.MAX_BEND), S.MAX_BEND)
    h = min(max(h, max(-S.MAX_TURN, r - S.MAX_SLIP)), min(S.MAX_TURN, r + S.MAX_SLIP))
    return r, h, min(max(sigma, S.SIGMA_RANGE[0]), S.SIGMA_RANGE[1])


def test_every_clip_fitted_at_once_is_fitted_as_alone(locoset):
    table = S._short_range_table(locoset)
    for start, goal in _queries(15, seed=3):
        r, h, sigma, pos, head, ex, ey, eh = S._stepping_fits(table.steps, table.s_mid, table.turn,
                                                              start, goal, table.moments)
        for i, piece in enumerate(locoset.short_range):
            assert_allclose((r[i], h[i], sigma[i]), _fit_alone(piece, start, goal), atol=TOL)
            assert within_bounds(r[i], h[i])
            end = S._Placed(piece, start, float(r[i]), float(h[i]), float(sigma[i])).end()
            assert_allclose(end, (ex[i], ey[i], eh[i]), atol=TOL)
            assert pos[i] == pytest.approx(math.hypot(end[0] - goal[0], end[1] - goal[1]), abs=TOL)
            assert head[i] == pytest.approx(abs(S._wrap1(end[2] - goal[2])), abs=TOL)


def test_a_goal_at_a_clips_own_end_is_reached_by_it_undeformed(locoset):
    table = S._short_range_table(locoset)
    start = (0.7, -1.2, 2.5)
    for i, piece in enumerate(locoset.short_range):
        goal = S._Placed(piece, start, 0.0, 0.0, 1.0).end()
        r, h, sigma, pos, head, *_ = S._stepping_fits(table.steps, table.s_mid, table.turn, start, goal,
                                                      table.moments)
        assert max(abs(r[i]), abs(h[i]), abs(sigma[i] - 1.0), pos[i], head[i]) < TOL
        assert max(S._short_range(locoset, start, goal)[1:]) < TOL


def test_blends_scored_on_their_roots_end_where_the_blended_clips_do(locoset):
    table = S._short_range_table(locoset)
    rng = np.random.default_rng(5)
    blends = []
    for members in table.groups:
        for k in (2, 3, 4):
            if len(members) >= k:
                pieces = [locoset.short_range[i] for i in rng.choice(members, k, replace=False)]
                blends.append(S._blend_order(pieces, rng.dirichlet(np.ones(k))))
    steps, s_mid, turn = S._blend_steps(locoset, blends)
    for b, (pieces, weights) in enumerate(blends):
        clip = S._blend_many(pieces, weights)
        n = clip.n_frames - 1
        for r, sigma in ((0.0, 1.0), (S.MAX_BEND, 0.8), (-0.2, 1.2)):
            z = np.sum(np.exp(1j * r * s_mid[b]) * steps[b]) * sigma
            assert_allclose((z.real, z.imag, turn[b] + r), clip.end_point(r, sigma), atol=TOL)
        # A move on the blend's root steps has the built clip's root, frame by frame.
        move = S._Move((0.4, -0.3, 1.0), 0.1, 0.05, 0.9, None, steps[b, :n], s_mid[b, :n],
                       blend=(pieces, weights))
        assert_allclose(move.root_xy(), move.placed.world_root()[0][:, :2], atol=TOL)


def test_a_short_range_move_lands_where_its_score_says(locoset):
    for start, goal in _queries(12, seed=11):
        move, pos_err, head_err = S._short_range(locoset, start, goal)
        end = move.placed.end()
        assert_allclose(move.end, end, atol=TOL)
        assert math.hypot(end[0] - goal[0], end[1] - goal[1]) == pytest.approx(pos_err, abs=TOL)
        assert abs(S._wrap1(end[2] - goal[2])) == pytest.approx(head_err, abs=TOL)
        assert_allclose(move.root_xy(), move.placed.world_root()[0][:, :2], atol=TOL)


def test_moves_to_several_stances_found_at_once_are_those_found_one_by_one(locoset):
    start = (0.2, 0.4, -0.6)
    goals = [goal for _, goal in _queries(5, seed=13)]
    together = S._short_ranges(locoset, start, goals)
    for goal, (move, pos_err, head_err) in zip(goals, together):
        alone, pos_alone, head_alone = S._short_range(locoset, start, goal)
        assert move.placed.piece.name == alone.placed.piece.name
        assert_allclose((move.r, move.h, move.sigma, pos_err, head_err),
                        (alone.r, alone.h, alone.sigma, pos_alone, head_alone), atol=TOL)
        assert_allclose(move.end, alone.end, atol=TOL)
