"""Seeded random rooms: the fixed task layout stays what existing callers get, and the
varied layout (``vary_task``) really varies and stays a valid task."""
from dataclasses import replace

import numpy as np
import pytest

from place_addon.core import scene_builders as sb
from place_addon.core.navigation import nav_grid_for_scene
from place_addon.core.pipeline import RankingScreen, planner_for, task_from_dict
from place_addon.core.placement import PlacementOptions, find_placements
from place_addon.core.scene import scene_from_dict

SIZE = 10.0
SEEDS = range(30)


def _task(d):
    return (np.array(d["target"]["position"]), np.array(d["observer"]["eye"]),
            np.array(d["demonstrator"]["position"]), d["demonstrator"]["heading_deg"])


@pytest.mark.parametrize("seed", [0, 3, 17])
def test_default_rooms_keep_the_fixed_task_layout(seed):
    target, eye, start, heading = _task(sb.random_room_scene(seed))
    np.testing.assert_allclose(target, [5.0, 5.0, 0.8], atol=1e-12)
    np.testing.assert_allclose(eye, [8.5, 6.0, 1.6], atol=1e-12)
    np.testing.assert_allclose(start, [0.7, 0.7], atol=1e-12)
    assert heading == 45.0
    # the obstacles are the seed's own: the varied layout leaves this room alone
    assert sb.random_room_scene(seed) == sb.random_room_scene(seed, vary_task=False)
    assert sb.random_room_scene(seed)["objects"] != sb.random_room_scene(seed + 1)["objects"]


def test_varied_layouts_vary_between_seeds():
    tasks = [_task(sb.random_room_scene(s, vary_task=True)) for s in SEEDS]
    targets = np.array([t[0] for t in tasks])
    eyes = np.array([t[1] for t in tasks])
    starts = np.array([t[2] for t in tasks])
    headings = np.array([t[3] for t in tasks])
    for pts in (targets[:, :2], eyes[:, :2], starts):
        # no two seeds share a spot (5 cm), and the spots spread over the room (std > 1.5 m per axis)
        gaps = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(len(pts)) * 1e9
        assert gaps.min() > 0.05
        assert np.all(pts.std(axis=0) > 1.5), pts.std(axis=0)
    assert np.ptp(targets[:, 2]) > 0.4 and np.ptp(eyes[:, 2]) > 0.15
    assert np.ptp(headings) > 270.0
    holders = {sb.random_room_layout(s).holder["name"] for s in SEEDS}
    assert holders == {"table", "plinth"}
    # the same seed gives the same room
    assert sb.random_room_scene(7, vary_task=True) == sb.random_room_scene(7, vary_task=True)


@pytest.mark.parametrize("seed", SEEDS)
def test_varied_layouts_are_valid(seed):
    d = sb.random_room_scene(seed, vary_task=True)
    lay = sb.random_room_layout(seed)
    target, eye, start, _ = _task(d)
    sc = scene_from_dict(d)
    # target at 0.8-1.5 m, on the table's top (support) or free-standing on a plinth
    assert 0.8 <= target[2] <= 1.5
    holder = next(o for o in d["objects"] if o["name"] == lay.holder["name"])
    top = max(v[2] for v in holder["vertices"])
    edge = sc.support_edge(target)
    if holder["name"] == "table":
        assert edge is not None and edge.object_name == "table"
        assert 0.04 <= target[2] - top <= 0.06          # the cup's centre, 5 cm above the top
        assert edge.distance >= 0.12 - 1e-9             # 12 cm in from the table's edge or more
    else:
        assert edge is None and not holder["support"]
        assert target[2] - top == pytest.approx(0.1, abs=1e-6)   # the vase's centre on the plinth
    # observer 2-5 m from the target, eye at 1.5-1.8 m, inside the room and inside nothing
    assert 2.0 <= np.linalg.norm(eye[:2] - target[:2]) <= 5.0
    assert 1.5 <= eye[2] <= 1.8
    assert np.all((eye[:2] > 0.0) & (eye[:2] < SIZE))
    assert sc.objects_containing(eye[None]) == [[]]
    # the start is inside the room, a body radius (0.25 m) clear of every walking obstacle
    assert np.all((start > 0.0) & (start < SIZE))
    grid = nav_grid_for_scene(sc, body_radius=0.25)
    assert grid.point_clearance(start[None], cap=1.0)[0] >= 0.25


@pytest.mark.parametrize("seed", range(8))
def test_varied_layouts_have_a_reachable_placement(seed):
    d = sb.random_room_scene(seed, vary_task=True)
    sc = scene_from_dict(d)
    planner = planner_for()
    action = RankingScreen(planner.action_model(task_from_dict(d, sc)))
    opt = PlacementOptions(body=replace(PlacementOptions().body, radius=planner.body_radius + 0.05))
    res = find_placements(sc, action, options=opt)
    assert res.ok, res.failure_summary()


def test_varied_layout_refuses_a_room_too_small_for_it():
    with pytest.raises(ValueError, match="size 4.0 m is too small"):
        sb.random_room_scene(0, size=4.0, vary_task=True)
    assert sb.random_room_layout(0, size=6.0).observer_eye[2] >= 1.5


@pytest.mark.parametrize("seed", range(10))
def test_a_seeded_plant_adds_only_itself_and_leaves_the_target_in_view(seed):
    plain = sb.random_room_scene(seed, vary_task=True)
    d = sb.random_room_scene(seed, vary_task=True, plant=True)
    # the room is the plain one plus the plant (opacity 0.5): the seeds keep their meaning
    assert [o for o in d["objects"] if o["name"] != "plant"] == plain["objects"]
    assert {k: v for k, v in d.items() if k != "objects"} == {k: v for k, v in plain.items() if k != "objects"}
    plant = next(o for o in d["objects"] if o["name"] == "plant")
    assert plant["sight"] == 0.5 and plant["walk"] == "block"
    # the observer still sees the target unhindered (exactly as without the plant)
    target, eye, start, _ = _task(d)
    sc = scene_from_dict(d)
    names = ("viewer", d["target"]["name"])
    assert sc.visibility(eye[None], target[None], target_radius=0.03, n_rays=5, exclude=names)[0] == \
        scene_from_dict(plain).visibility(eye[None], target[None], target_radius=0.03, n_rays=5, exclude=names)[0]
    # and it stands 1 m from the start and the target, 0.6 m from the observer
    centre = np.mean(np.array(plant["vertices"])[:, :2], axis=0)
    assert min(np.linalg.norm(centre - start), np.linalg.norm(centre - target[:2])) >= 1.0 - 1e-9
    assert np.linalg.norm(centre - eye[:2]) >= 0.6 - 1e-9


def test_the_seeded_plant_makes_visibility_matter():
    """Without a plant no room's observer is partly hidden; with it, in most of 8 rooms some
    placements see the observer only partly (0 < v_o < 1) or are rejected for visibility."""
    planner = planner_for()
    touched = 0
    for seed in range(8):
        seen = []
        for plant in (False, True):
            d = sb.random_room_scene(seed, vary_task=True, plant=plant)
            sc = scene_from_dict(d)
            res = find_placements(sc, RankingScreen(planner.action_model(task_from_dict(d, sc))))
            vo = np.array([c.visibility_observer for c in res.candidates])
            seen.append(bool(((vo > 0.0) & (vo < 1.0)).any() or res.rejection_counts().get("visibility")))
        assert not seen[0], seed
        touched += seen[1]
    assert touched >= 5, touched
