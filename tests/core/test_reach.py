"""The transitions' reach tables (synthesis._ReachTable): where an m-step transition can land,
predicted without solving, and the walk's ending that uses them to solve fewer transitions."""

import json
import math
import os

import numpy as np
import pytest

from place_addon.core.library import load_library
from place_addon.core.locomotion import synthesis as syn
from place_addon.core.locomotion.pieces import LocomotionSet

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
LEGS = (("LeftUpLeg", "LeftLeg", "LeftFoot"), ("RightUpLeg", "RightLeg", "RightFoot"))


@pytest.fixture(scope="module")
def locoset():
    return LocomotionSet.from_library(load_library(os.path.join(ROOT, "place_addon", "data", "builtin_library.npz")),
                                      LEGS)


def _ends(locoset, fams, foot, params, start):
    """The last touchdown of the blended steps ``params`` (m, 3) from ``start``."""
    _, end = syn._placed_transition(fams, start, (0.0, 0.0, 0.0,
                                                      [foot if j % 2 == 0 else 1 - foot for j in range(len(params))],
                                                      params))
    return end


def _random_steps(rng, fams, foot, m):
    """``m`` random steps from ``foot`` within the solve's bounds, curvature changing by at
    most TURN_CHANGE from step to step: their feet, turns, bends and params (m, 3)."""
    feet = [foot if j % 2 == 0 else 1 - foot for j in range(m)]
    kappa = np.cumsum(rng.uniform(-0.6, 0.6, m) * syn.TURN_CHANGE) + rng.uniform(-0.3, 0.3)
    turn = np.clip([fams[f].straight + c for f, c in zip(feet, kappa)],
                   [fams[f].turns[0] for f in feet], [fams[f].turns[-1] for f in feet])
    bend = np.clip(kappa - (turn - [fams[f].straight for f in feet]), -syn.MAX_BEND, syn.MAX_BEND)
    return feet, turn, bend, np.stack([turn, rng.uniform(0.85, 1.15, m), bend], -1)


@pytest.mark.parametrize("m", [2, 3, 4])
def test_entries_that_steps_reach_are_predicted_to_land_and_entries_out_of_reach_to_miss(locoset, m):
    # Entries placed where m random steps within the solve's bounds (curvature changing by at
    # most TURN_CHANGE) put the last touchdown are predicted to land (within REACH_SLACK) in
    # at least 90 % of cases; the same entries moved 30 % farther from the start or 40 %
    # nearer, where the solve misses by more than 10 cm, are predicted to miss in at least
    # 90 % of cases (the walk solves the transitions predicted to land first).
    rng = np.random.default_rng(7)
    fams = {f: syn._family(locoset, f) for f in (0, 1)}
    start = (1.0, 2.0, 0.4)
    reached, out_of_reach = [], []
    for k in range(24):
        foot = k % 2
        feet, turn, bend, params = _random_steps(rng, fams, foot, m)
        entry = _ends(locoset, fams, foot, params, start)
        reached.append(syn._predicted_miss(locoset, fams, start, foot, entry, m) <= syn.REACH_SLACK)
        scale = 1.3 if k % 4 < 2 else 0.6
        moved = (start[0] + scale * (entry[0] - start[0]), start[1] + scale * (entry[1] - start[1]), entry[2])
        found = syn._solve_transition(locoset, fams, start, foot, moved, 1 - feet[-1], m,
                                      math.hypot(moved[0] - start[0], moved[1] - start[1]),
                                      None, 0.0, None, 0.0, None, None)
        if found[1] > 0.10:
            out_of_reach.append(syn._predicted_miss(locoset, fams, start, foot, moved, m) > syn.REACH_SLACK)
    assert np.mean(reached) >= 0.9, reached
    assert len(out_of_reach) >= 6 and np.mean(out_of_reach) >= 0.9, out_of_reach


def _walk_step_ending_at(fams, foot, kappa, pose):
    """A placed walk step of ``foot`` with curvature ``kappa`` (its turn, and a bend for the
    rest) that ends at ``pose``."""
    fam = fams[foot]
    turn = float(np.clip(fam.straight + kappa, fam.turns[0], fam.turns[-1]))
    bend = float(np.clip(kappa - (turn - fam.straight), -syn.MAX_BEND, syn.MAX_BEND))
    x, y, heading = syn._Placed(fam.piece(turn), (0.0, 0.0, 0.0), bend, kind="walk").end()
    rot = pose[2] - heading
    c, s = math.cos(rot), math.sin(rot)
    return syn._Placed(fam.piece(turn), (pose[0] - (c * x - s * y), pose[1] - (s * x + c * y), rot), bend,
                       kind="walk")


@pytest.mark.parametrize("m", [2, 3])
def test_after_a_walk_step_entries_only_a_sharp_change_of_curvature_reaches_are_predicted_to_miss(locoset, m):
    # The transition's first step changes the curvature of the walk step before it by at
    # most TURN_CHANGE (the solve's penalty).  Entries that m random steps reach are
    # predicted to land after a walk step curving like their first step give or take
    # 0.8 TURN_CHANGE (at least 90 %); after a step curving 2.5 TURN_CHANGE away (at the
    # steps' limits) at least half are predicted to miss, and the solve after that step
    # misses those by more than TRANSITION_GOOD (at least 90 % of them; it misses by
    # 2.3-13 cm, the prediction without the walk step said they land).
    rng = np.random.default_rng(11)
    fams = {f: syn._family(locoset, f) for f in (0, 1)}
    start = (1.0, 2.0, 0.4)
    reached, predicted_miss, solve_missed = [], [], []
    for k in range(24):
        foot = k % 2
        feet, turn, bend, params = _random_steps(rng, fams, foot, m)
        entry = _ends(locoset, fams, foot, params, start)
        first = float(turn[0] - fams[foot].straight + bend[0])
        assert syn._predicted_miss(locoset, fams, start, foot, entry, m) <= syn.REACH_SLACK
        sign = 1.0 if k % 3 else -1.0
        near = _walk_step_ending_at(fams, 1 - foot, first + sign * 0.8 * syn.TURN_CHANGE, start)
        reached.append(syn._predicted_miss(locoset, fams, start, foot, entry, m, near) <= syn.REACH_SLACK)
        sharp = _walk_step_ending_at(fams, 1 - foot, first + sign * 2.5 * syn.TURN_CHANGE, start)
        if syn._predicted_miss(locoset, fams, start, foot, entry, m, sharp) > syn.REACH_SLACK:
            predicted_miss.append(k)
            found = syn._solve_transition(locoset, fams, start, foot, entry, 1 - feet[-1], m,
                                          math.hypot(entry[0] - start[0], entry[1] - start[1]),
                                          None, 0.0, None, 0.0, None, sharp)
            solve_missed.append(found[1] > syn.TRANSITION_GOOD[0])
    assert np.mean(reached) >= 0.9, reached
    assert len(predicted_miss) >= 12, predicted_miss
    assert np.mean(solve_missed) >= 0.9, solve_missed


def _solves_planning(name, monkeypatch):
    from place_addon.core import pipeline, scene as sc
    calls = []
    real = syn._solve_transition

    def counted(*args):
        calls.append(args[6])
        return real(*args)
    monkeypatch.setattr(syn, "_solve_transition", counted)
    path = os.path.join(ROOT, "sample_scenes", f"{name}.json")
    scene = sc.load_scene(path)
    demo = pipeline.plan(scene, pipeline.task_from_dict(json.load(open(path)), scene))
    return calls, demo


def test_the_arm_obstacle_walk_waits_for_a_pair_some_transition_ends(monkeypatch):
    # The arm obstacle's first departure/arrival pair leaves 1.75 m for an even number of
    # transition steps: 2 are too short, 4 too long, and all three of its transitions missed
    # by 12-20 cm.  The reach tables say so without solving: the next pair is walked first
    # and lands.  There 2 steps after the last walk step would have to change its curvature
    # by more than TURN_CHANGE (that solve missed by 5.8 cm): 3 steps from a step back are
    # solved first and only they (5 solves two sessions ago, 2 before), and the plan lands.
    calls, demo = _solves_planning("arm_obstacle", monkeypatch)
    assert calls == [3], calls
    assert not any("transition steps miss" in w for w in demo.warnings), demo.warnings


def test_the_narrow_passage_solves_the_transition_predicted_to_land_first(monkeypatch):
    # The narrow passage's walk stops 1.44 m before its entry for an odd count: 3 steps are
    # too long there, so are 4 and 5 from one step back; 3 steps from two steps back land.
    # The reach tables order the solves so that one is solved first and only it (4 before).
    calls, demo = _solves_planning("narrow_passage", monkeypatch)
    assert len(calls) == 1, calls
    assert not any("transition steps miss" in w for w in demo.warnings), demo.warnings


def test_a_walk_whose_transitions_all_need_a_sharper_turn_than_its_last_step_allows_still_ends(
        locoset, monkeypatch):
    # Every option predicted to land only without the step before it (the walk's last step
    # curving too differently) is an ending that must still give an attempt: the best
    # predicted option is solved (a plan among bench_pipeline's 50 random rooms failed here).
    from place_addon.core import humanoid
    from place_addon.core.locomotion.path import GridClearance
    from place_addon.core.navigation import nav_grid_for_scene, plan_path
    from place_addon.core.scene import scene_from_dict
    from place_addon.core.scene_builders import scene_dict, walls_objects
    real = syn._predicted_miss

    def after_the_step_out_of_reach(*args, **kwargs):
        incoming = args[6] if len(args) > 6 else kwargs.get("incoming")
        return math.inf if incoming is not None else real(*args[:6])
    monkeypatch.setattr(syn, "_predicted_miss", after_the_step_out_of_reach)
    scene = scene_from_dict(scene_dict(walls_objects((0.0, 0.0), (8.0, 8.0)), target=("t", (6.0, 6.0, 1.0)),
                                       observer=("o", (1.0, 1.0, 1.6)), demonstrator=((2.0, 2.0), 0.0)))
    radius = humanoid.body_radius(locoset.skeleton) + 0.03
    grid = nav_grid_for_scene(scene, body_radius=radius)
    start, goal = (2.0, 2.0, 0.0), (5.5, 3.0, 1.2)
    path = plan_path(grid, np.array(start[:2]), np.array(goal[:2]))
    res = syn.synthesize(locoset, path.points, start, goal, GridClearance(grid), radius)
    assert res.mode == "regular" and res.arrival_error_m <= 0.02, (res.mode, res.arrival_error_m, res.warnings)


def test_the_observers_walk_takes_a_reserve_pair_a_transition_is_predicted_to_end(monkeypatch):
    # The observers' three ranked pairs share an arrival whose entry lies 1.7-1.8 m from the
    # exit after one walk step: too far for two steps, too near for three or four.  The reach
    # tables predict every transition of those walks to miss, and their nine solves missed by
    # 5-25 cm (a bent arrival and a warning).  The pairs ranked next are walked before those
    # solves: the fourth departure's walk is predicted to land, its one solve lands.
    calls, demo = _solves_planning("observers", monkeypatch)
    assert calls == [3], calls
    assert not any("transition steps miss" in w for w in demo.warnings), demo.warnings


def test_a_replan_tries_first_the_arrivals_a_transition_is_predicted_to_end(monkeypatch):
    # The moving target's walk is begun and re-planned three times.  At the last re-plan
    # one walk step is left before the first arrival's entry, where every transition is
    # predicted to miss: that arrival waits (its solve missed by 10 cm), the second lands.
    # One solve per plan.
    calls, demo = _solves_planning("moving_target", monkeypatch)
    assert calls == [2, 3, 3, 2], calls
    assert not any("miss" in w for w in demo.warnings), demo.warnings
