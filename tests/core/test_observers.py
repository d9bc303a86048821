"""Several observers (beyond the paper's one): SCENE.json ``observers``, placement ranked over
all of them, and eye contact with each one — checked on RESULT.json's raw frames."""
import copy
import itertools
import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from frame_checks import angle_deg, rotate
from place_addon.__main__ import main
from place_addon.core import scene_builders
from place_addon.core.gaze import GazeTimeline, observer_order, plan_gaze
from place_addon.core.placement import PlacementOptions, find_placements, model_observer_xy
from place_addon.core.pipeline import RankingScreen, planner_for, task_from_dict
from place_addon.core.scene import MAX_OBSERVERS, Observer, SceneError, scene_from_dict

MIN_VIS = PlacementOptions().min_visibility      # 0.6: the placement's own threshold
CONTACT_DEG = 3.0                                # the bound for each observer's eye contact


# --------------------------------------------------------------------------- SCENE.json


def test_observers_list_parses_with_the_most_important_as_main_observer():
    d = scene_builders.observers_scene(3, importance=(1.0, 2.5, 2.5))
    sc = scene_from_dict(d)
    assert [o.name for o in sc.observers] == ["west", "east", "north"]
    assert [o.importance for o in sc.observers] == [1.0, 2.5, 2.5]
    assert sc.observer.name == "east"                # most important, first on the tie
    assert sc.observer_group == sc.observers
    assert_allclose(sc.observers[2].eye, scene_builders.OBSERVER_SEATS[2][1])


def test_single_observer_form_is_unchanged():
    sc = scene_from_dict(scene_builders.living_room_scene())
    assert sc.observers == () and sc.observer.name == "viewer" and sc.observer.importance == 1.0
    assert sc.observer_group == (sc.observer,)
    # with_task(observer=...) replaces a group by the one observer
    many = scene_from_dict(scene_builders.observers_scene(2))
    one = many.with_task(observer=Observer("solo", np.array([0.0, 3.0, 1.6])))
    assert [o.name for o in one.observer_group] == ["solo"]


def _bad(mutate):
    d = scene_builders.observers_scene(2)
    mutate(d)
    return d


BAD = [
    ("both forms", lambda d: d.__setitem__("observer", {"name": "x", "eye": [0, 3, 1.6]}), "observers"),
    ("empty list", lambda d: d.__setitem__("observers", []), "observers"),
    ("not a list", lambda d: d.__setitem__("observers", {"eye": [0, 0, 1]}), "observers"),
    ("entry not an object", lambda d: d["observers"].__setitem__(1, [1, 2, 3]), "observers[1]"),
    ("eye missing", lambda d: d["observers"][1].pop("eye"), "observers[1].eye"),
    ("eye NaN", lambda d: d["observers"][0]["eye"].__setitem__(2, float("nan")), "observers[0].eye[2]"),
    ("zero importance", lambda d: d["observers"][1].__setitem__("importance", 0), "observers[1].importance"),
    ("negative importance", lambda d: d["observers"][0].__setitem__("importance", -2), "observers[0].importance"),
    ("importance string", lambda d: d["observers"][0].__setitem__("importance", "high"), "observers[0].importance"),
    ("duplicate names", lambda d: d["observers"][1].__setitem__("name", "west"), "observers[1].name"),
    ("too many", lambda d: d.__setitem__("observers", [dict(d["observers"][0], name=f"o{i}")
                                                       for i in range(MAX_OBSERVERS + 1)]), "observers"),
    ("coincident with the start", lambda d: d["observers"][1].__setitem__("eye", [0.0, -3.5, 1.6]),
     "observers[1].eye"),
]


@pytest.mark.parametrize("name,mutate,field", BAD, ids=[b[0] for b in BAD])
def test_bad_observers_give_exit_2_and_one_line_naming_the_field(tmp_path, capsys, name, mutate, field):
    p = tmp_path / "scene.json"
    p.write_text(json.dumps(_bad(mutate)))
    out = tmp_path / "result.json"
    rc = main(["plan", str(p), "--out", str(out)])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (name, err)
    assert field in lines[0], (field, lines[0])
    assert not out.exists()


# --------------------------------------------------------------------------- placement


def test_model_observer_is_the_importance_weighted_mean_direction():
    o = np.zeros(2)
    a = Observer("a", np.array([3.0, 0.0, 1.6]))
    b = Observer("b", np.array([0.0, 5.0, 1.6]), importance=1.0)
    assert_allclose(model_observer_xy((a,), o), [3.0, 0.0])           # one observer: itself
    assert_allclose(model_observer_xy((a, b), o), np.array([1.0, 1.0]) / math.sqrt(2), atol=1e-12)
    heavy = Observer("b", b.eye, importance=3.0)                      # direction weighted 1:3
    m = model_observer_xy((a, heavy), o)
    assert math.degrees(math.atan2(m[1], m[0])) == pytest.approx(math.degrees(math.atan2(3.0, 1.0)), abs=1e-9)
    # opposite observers: the more important side wins; equal ones cancel and the first decides
    c = Observer("c", np.array([-2.0, 0.0, 1.6]), importance=2.0)
    assert_allclose(model_observer_xy((a, c), o), [-1.0, 0.0], atol=1e-12)
    assert_allclose(model_observer_xy((a, Observer("c", c.eye)), o), [3.0, 0.0])


def _placements(d, **opts):
    planner = planner_for()
    sc = scene_from_dict(d)
    action = RankingScreen(planner.action_model(task_from_dict(d, sc)))
    body = PlacementOptions().body
    from dataclasses import replace
    opt = PlacementOptions(body=replace(body, radius=planner.body_radius + 0.05), **opts)
    return sc, find_placements(sc, action, options=opt), opt


@pytest.mark.parametrize("n", [2, 3])
def test_every_candidate_keeps_every_observer_in_view_and_costs_are_weighted(n):
    d = scene_builders.observers_scene(n, importance=(1.0, 2.0, 0.5)[:n])
    sc, r, opt = _placements(d)
    assert r.ok and len(r.candidates) >= 5
    share = np.array([o.importance for o in sc.observers]) / sum(o.importance for o in sc.observers)
    names = ("fax",) + tuple(o.name for o in sc.observers)
    for c in r.candidates:
        assert [t.name for t in c.observers] == [o.name for o in sc.observers]
        # recomputed independently: rays from the candidate's eyes to each observer's eye
        eyes = opt.body.eyes(c.position[None], c.heading, sc.floor_z)
        for t, o in zip(c.observers, sc.observers):
            v = float(sc.visibility(eyes, o.eye[None], target_radius=opt.observer_head_radius,
                                    n_rays=opt.n_rays, exclude=names)[0])
            assert v == pytest.approx(t.visibility_observer, abs=1e-9) and v >= MIN_VIS
            assert t.visibility_target >= MIN_VIS
        e_vis = float(np.dot(share, [1 - t.visibility_observer * t.visibility_target for t in c.observers]))
        e_neck = float(np.dot(share, [abs(t.neck_deg) for t in c.observers])) / 180.0
        assert c.e_vis == pytest.approx(e_vis, abs=1e-12) and c.e_neck == pytest.approx(e_neck, abs=1e-12)
        assert abs(c.phi_deg) == pytest.approx(max(abs(t.phi_deg) for t in c.observers), abs=1e-9)
    # a rejected orientation hides at least one observer, and the reason names it
    vis_rejects = [x for x in r.rejected if x.reason == "visibility"]
    assert vis_rejects and all(any(f"'{o.name}'" in x.detail for o in sc.observers) for x in vis_rejects)


def test_ranking_over_all_observers_keeps_the_one_a_single_observer_ranking_hides():
    """The cabinet hides the east observer from where the west observer alone would put the
    demonstrator: ranking over both keeps east in view."""
    d = scene_builders.observers_scene(2)
    sc, both, opt = _placements(d)
    solo = copy.deepcopy(d)
    del solo["observers"]
    solo["observer"] = {"name": "west", "eye": d["observers"][0]["eye"]}
    _, west_only, _ = _placements(solo)
    east = sc.observers[1]

    def east_visibility(c):
        eyes = opt.body.eyes(c.position[None], c.heading, sc.floor_z)
        return float(sc.visibility(eyes, east.eye[None], target_radius=0.1, n_rays=5,
                                   exclude=("fax", "west", "east"))[0])

    assert east_visibility(west_only.best) < 0.1          # the scene discriminates
    assert east_visibility(both.best) >= MIN_VIS


# --------------------------------------------------------------------------- gaze order


def test_observer_order_is_the_least_head_travel_by_brute_force():
    rng = np.random.default_rng(11)
    head = np.array([0.0, 0.0, 1.6])
    for _ in range(20):
        target = np.r_[rng.uniform(-1, 1, 2) + [0.0, 1.0], 0.8]
        eyes = np.c_[rng.uniform(-4, 4, (3, 2)), np.full(3, 1.6)]
        order = observer_order(head, target, eyes)
        pts = np.vstack([target, eyes]) - head
        u = pts / np.linalg.norm(pts, axis=1, keepdims=True)

        def travel(p):
            stops = [0] + [i + 1 for i in p]
            return sum(math.degrees(math.acos(np.clip(u[a] @ u[b], -1, 1))) for a, b in zip(stops, stops[1:]))

        assert travel(order) == pytest.approx(min(travel(p) for p in itertools.permutations(range(3))), abs=1e-9)
    # symmetric observers: the same travel either way, the more important goes first
    eyes = np.array([[-2.0, 2.0, 1.6], [2.0, 2.0, 1.6]])
    target = np.array([0.0, 1.0, 1.6])
    assert observer_order(head, target, eyes, [1.0, 2.0]) == (1, 0)
    assert observer_order(head, target, eyes, [2.0, 1.0]) == (0, 1)


def test_gaze_plan_addresses_every_observer_once_before_the_end():
    tl = GazeTimeline(0.0, 4.0, 4.7, 6.0, 40.0, observers=(2, 0, 1))
    p = plan_gaze(tl)
    obs = [e for e in p.events if e.kind == "observer"]
    assert [e.observer for e in obs] == [2, 0, 1]
    assert obs[0].start == pytest.approx(4.7 + p.delta_t)
    assert obs[-1].end == pytest.approx(6.0)
    for a, b in zip(p.events, p.events[1:]):
        assert a.end == pytest.approx(b.start)
    lengths = [e.end - e.start for e in obs]
    assert_allclose(lengths, lengths[0], atol=1e-9)      # equal shares of the time left
    # one observer: the paper's plan (observer, re-glance, observer) is unchanged
    one = plan_gaze(GazeTimeline(0.0, 4.0, 4.7, 9.0, 40.0))
    assert [e.kind for e in one.events] == ["floor", "target", "observer", "target", "observer"]


# --------------------------------------------------------------------------- the whole pipeline


@pytest.mark.parametrize("n", [2, 3])
def test_eye_contact_with_each_observer_at_its_gaze_event_on_raw_frames(tmp_path, capsys, n):
    d = scene_builders.observers_scene(n)
    scene_path = tmp_path / "scene.json"
    scene_path.write_text(json.dumps(d))
    out = tmp_path / "result.json"
    rc = main(["plan", str(scene_path), "--out", str(out), "--frames"])
    assert rc == 0, capsys.readouterr().err
    r = json.loads(out.read_text())
    f = r["frames"]
    names, roles, fps = f["joints"], f["roles"], f["fps"]
    P, Q = np.array(f["position"]), np.array(f["rotation"])
    sc = scene_from_dict(d)
    eyes = {o.name: o.eye for o in sc.observers}
    events = [e for e in r["timeline"]["gaze"] if e["kind"] == "observer"]
    assert {e["observer"] for e in events} == set(eyes)      # every observer addressed
    contacts = r["metrics"].get("observer_gaze") or r["demonstrations"][0]["metrics"]["observer_gaze"]
    for name in eyes:
        ev = next(e for e in events if e["observer"] == name)       # its (first) gaze event
        g = next(c for c in contacts if c["observer"] == name)
        k = g["frame"]
        # the contact lies in the event, soon enough after it starts to be its eye contact
        assert ev["start"] - 0.5 / fps <= k / fps <= ev["end"] + 0.5 / fps
        assert k / fps <= ev["start"] + 0.5
        for side in ("left_eye", "right_eye"):
            j = names.index(roles[side])
            gaze = rotate(Q[k, j], np.array(f["forward_axes"][side]))
            err = angle_deg(gaze, eyes[name] - P[k, j])
            assert err <= CONTACT_DEG, (name, side, err)
    # at the stroke the first observer addressed has the eye contact (DESIGN §5 gaze error)
    ks = int(round(r["timeline"]["stroke"] * fps))
    first = events[0]["observer"]
    j = names.index(roles["left_eye"])
    assert angle_deg(rotate(Q[ks, j], np.array(f["forward_axes"]["left_eye"])), eyes[first] - P[ks, j]) <= 2.0
    # every observer sees the demonstrator's eyes where it demonstrates (the scene's own rays)
    mid = 0.5 * (P[ks, names.index(roles["left_eye"])] + P[ks, names.index(roles["right_eye"])])
    for o in sc.observers:
        v = float(sc.visibility(mid[None], o.eye[None], target_radius=0.1, n_rays=7,
                                exclude=("fax",) + tuple(eyes))[0])
        assert v >= MIN_VIS, (o.name, v)
    # candidates report each observer's terms
    assert [t["name"] for t in r["placement"]["terms"]["observers"]] == [o.name for o in sc.observers]
