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
        feet = [foot if j % 2 == 0 else 1 - foot for j in range(m)]
        kappa = np.cumsum(rng.uniform(-0.6, 0.6, m) * syn.TURN_CHANGE) + rng.uniform(-0.3, 0.3)
        turn = np.clip([fams[f].straight + c for f, c in zip(feet, kappa)],
                       [fams[f].turns[0] for f in feet], [fams[f].turns[-1] for f in feet])
        bend = np.clip(kappa - (turn - [fams[f].straight for f in feet]), -syn.MAX_BEND, syn.MAX_BEND)
        params = np.stack([turn, rng.uniform(0.85, 1.15, m), bend], -1)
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
    # and lands; at most 2 transitions are solved (5 before), and the plan lands.
    calls, demo = _solves_planning("arm_obstacle", monkeypatch)
    assert len(calls) <= 2, calls
    assert not any("transition steps miss" in w for w in demo.warnings), demo.warnings


def test_the_narrow_passage_solves_the_transition_predicted_to_land_first(monkeypatch):
    # The narrow passage's walk stops 1.44 m before its entry for an odd count: 3 steps are
    # too long there, so are 4 and 5 from one step back; 3 steps from two steps back land.
    # The reach tables order the solves so that one is solved first and only it (4 before).
    calls, demo = _solves_planning("narrow_passage", monkeypatch)
    assert len(calls) == 1, calls
    assert not any("transition steps miss" in w for w in demo.warnings), demo.warnings
