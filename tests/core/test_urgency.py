"""Urgency (the paper's §9 emergency example): one parameter from 0 (comfort) to 1 (emergency)
trades the comfort ranking for a shorter walk."""
import json
from dataclasses import replace

import numpy as np
import pytest

from place_addon.__main__ import main
from place_addon.core import scene_builders
from place_addon.core.pipeline import RankingScreen, plan, planner_for, task_from_dict
from place_addon.core.placement import PlacementError, PlacementOptions, find_placements
from place_addon.core.scene import scene_from_dict

URGENCIES = np.linspace(0.0, 1.0, 11)


def _ranked(d, urgency=None):
    planner = planner_for()
    sc = scene_from_dict(d)
    action = RankingScreen(planner.action_model(task_from_dict(d, sc)))
    opt = PlacementOptions(body=replace(PlacementOptions().body, radius=planner.body_radius + 0.05))
    if urgency is not None:
        opt = replace(opt, urgency=float(urgency))
    return find_placements(sc, action, options=opt), opt


def test_urgency_zero_is_the_comfort_ranking_of_the_paper():
    d = scene_builders.living_room_scene()
    today, opt = _ranked(d)
    zero, _ = _ranked(d, 0.0)
    assert [c.rotation_deg for c in zero.candidates] == [c.rotation_deg for c in today.candidates]
    w = opt.weights
    for a, b in zip(today.candidates, zero.candidates):
        assert b.cost == a.cost == a.comfort_cost
        # the paper's f_c from the candidate's own terms
        assert a.cost == pytest.approx(w.visibility * a.e_vis + w.neck * a.e_neck + w.action * a.e_action
                                       + w.path * a.path_length, abs=1e-12)


def test_path_length_never_grows_with_urgency_and_the_trade_off_exists():
    d = scene_builders.urgency_scene()
    best = [_ranked(d, u)[0].best for u in URGENCIES]
    paths = np.array([c.path_length for c in best])
    assert np.all(np.diff(paths) <= 1e-9), paths
    # the emergency walks at most 60% of the comfortable walk, with a much larger head turn
    assert paths[-1] <= 0.6 * paths[0]
    assert abs(best[-1].neck_deg) >= abs(best[0].neck_deg) + 60.0
    assert best[-1].comfort_cost > best[0].comfort_cost
    # at urgency 1 the ranking is the walk alone: the shortest valid path wins
    r1, _ = _ranked(d, 1.0)
    assert best[-1].path_length == pytest.approx(min(c.path_length for c in r1.candidates), abs=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_path_length_never_grows_with_urgency_in_seeded_rooms(seed):
    d = scene_builders.random_room_scene(seed)
    paths = np.array([_ranked(d, u)[0].best.path_length for u in URGENCIES])
    assert np.all(np.diff(paths) <= 1e-9), paths


def test_the_demonstration_walks_less_when_urgent():
    d = scene_builders.urgency_scene()
    sc = scene_from_dict(d)
    walked = []
    for u in (0.0, 0.5, 1.0):
        demo = plan(sc, replace(task_from_dict(d, sc), urgency=u))
        assert demo.ok, (u, demo.reason)
        walked.append(demo.steps[0].path.length)
    assert walked[0] >= walked[1] >= walked[2] and walked[2] <= 0.6 * walked[0], walked


def test_urgency_out_of_range_is_an_error():
    d = scene_builders.urgency_scene()
    with pytest.raises(PlacementError, match="urgency"):
        _ranked(d, 1.5)


@pytest.mark.parametrize("value", [-0.1, 1.01, "high", True, None])
def test_bad_urgency_in_scene_json_gives_exit_2(tmp_path, capsys, value):
    d = scene_builders.urgency_scene()
    d["urgency"] = value
    p = tmp_path / "scene.json"
    p.write_text(json.dumps(d))
    out = tmp_path / "r.json"
    rc = main(["plan", str(p), "--out", str(out)])
    err = capsys.readouterr().err
    if value is None:                      # null: not given, the default
        assert rc == 0, err
        return
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "urgency" in err, err
    assert not out.exists()


def test_urgency_flag_overrides_scene_json(tmp_path, capsys):
    d = scene_builders.urgency_scene()
    d["urgency"] = 0.0
    p = tmp_path / "scene.json"
    p.write_text(json.dumps(d))
    runs = {}
    for flag in (None, "1"):
        out = tmp_path / f"r{flag}.json"
        rc = main(["plan", str(p), "--out", str(out)] + (["--urgency", flag] if flag else []))
        assert rc == 0, capsys.readouterr().err
        runs[flag] = json.loads(out.read_text())
    assert runs[None]["urgency"] == 0.0 and runs["1"]["urgency"] == 1.0
    assert runs["1"]["demonstrations"][0]["path_length"] < 0.6 * runs[None]["demonstrations"][0]["path_length"]
    rc = main(["plan", str(p), "--out", str(tmp_path / "bad.json"), "--urgency", "2"])
    err = capsys.readouterr().err
    assert rc == 2 and "--urgency" in err and len(err.strip().splitlines()) == 1
