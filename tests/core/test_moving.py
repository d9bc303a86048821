"""Moving targets and observers: placement re-planned during the approach, the walk continued."""
import copy
import json
import os

import numpy as np
import pytest

from place_addon.core import metrics as M
from place_addon.core.moving import HORIZON_S, Track, TrackError, tracks_from_dict
from place_addon.core.pipeline import PlanInputError, plan, task_from_dict
from place_addon.core.scene import scene_from_dict

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MOVING = os.path.join(ROOT, "sample_scenes", "moving_target.json")


def _load(edit=None):
    with open(MOVING) as fh:
        data = json.load(fh)
    if edit:
        edit(data)
    sc = scene_from_dict(data)
    return sc, task_from_dict(data, sc)


@pytest.fixture(scope="module")
def moving():
    sc, task = _load()
    return sc, task, plan(sc, task)


def test_the_target_moves_a_couple_of_metres_and_the_placement_follows(moving):
    sc, task, d = moving
    assert d.ok, d.reason
    track = task.target_motion
    fps = d.clip.fps
    stroke_t = d.steps[0].metrics["stroke_frame"] / fps
    start, at_stroke = track.at(0.0), track.at(stroke_t)
    assert np.linalg.norm(at_stroke - start) >= 2.0
    mv = d.metrics["moving"]
    assert sum(c["replanned"] for c in mv["replans"]) >= 1
    # The final placement is for where the target is at the stroke (the prediction made at
    # the last re-plan came true within 5 cm), and the pointing bound of the action issue
    # (2°) holds against the moved target, measured on the motion at the stroke frame.
    assert mv["prediction_error_m"] <= 0.05
    f = d.steps[0].metrics["stroke_frame"]
    pos, _ = d.clip[f].fk()
    skel = d.clip.skeleton
    hand = d.steps[0].metrics["hand"]
    w, tip = skel.index(d.roles[f"{hand}_wrist"]), skel.index(d.roles[f"{hand}_index_tip"])
    assert M.pointing_error_deg(pos[0, w], pos[0, tip], at_stroke) <= 2.0
    # The placement stands by the target's final position, not its first one.
    here = d.steps[0].placement.position
    assert np.linalg.norm(here - at_stroke[:2]) < np.linalg.norm(here - start[:2])
    assert d.steps[0].metrics["visibility"] >= 0.6 and d.metrics["clearance_m"] >= 0.0


def test_re_plans_continue_the_walk_without_pops(moving):
    sc, task, d = moving
    mv = d.metrics["moving"]
    loco = d.steps[0].locomotion
    kinds = [s[0] for s in loco.segments]
    assert kinds.count("departure") == 1 and kinds[0] == "departure"     # no new departure
    fps = d.clip.fps
    # The walker never stops at a re-plan: floor speed stays a walking speed across each cut.
    speed = np.linalg.norm(np.diff(d.clip.root_translation[:, :2], axis=0), axis=1) * fps
    for s in mv["splices"]:
        f = s["frame"]
        assert speed[f - 5:f + 5].min() > 0.6
        # What was played stays: the frames before the step in progress exactly; the step in
        # progress (its landing foot re-planted for the new next step, the root eased into the
        # re-assembled walk's) by at most 1.5 cm at the root, its joints only in the last 0.2 s.
        assert s["before_step_root_cm"] <= 1e-9, s
        assert s["prefix_changed_from"] >= f - round(0.2 * fps), s
        assert s["prefix_root_cm"] <= 1.5, s
    # The locomotion issue's join metrics at the re-plan cuts, on the final motion: no larger
    # than the same figures inside clips; foot skate per contact median ≤ 1 cm, worst ≤ 2 cm.
    assert len(mv["splices"]) == sum(c["replanned"] for c in mv["replans"])
    assert mv["root_speed_jump"] <= mv["root_speed_jump_inside"]
    assert mv["angular_velocity_jump"] <= mv["angular_velocity_jump_inside"]
    assert mv["skate_cm"] <= 1.0 and mv["skate_max_cm"] <= 2.0


def test_only_the_plan_the_walk_ends_with_has_its_action_solved(monkeypatch):
    # A re-plan superseded at a later touchdown is never shown: its action, coordination
    # and gaze are not synthesised (the sample re-plans three times; one action is solved).
    from place_addon.core import action as A
    synthesized = []
    synthesize = A.BlendedAction.synthesize

    def counted(self, *a, **k):
        synthesized.append(1)
        return synthesize(self, *a, **k)

    monkeypatch.setattr(A.BlendedAction, "synthesize", counted)
    sc, task = _load()
    d = plan(sc, task)
    assert d.ok, d.reason
    assert sum(c["replanned"] for c in d.metrics["moving"]["replans"]) == 3
    assert len(synthesized) == 1


def test_a_last_re_plan_outside_the_bounds_is_dropped_and_the_walk_goes_on(moving, monkeypatch):
    # The last re-plan's demonstration is made to miss its pointing bound: it is dropped (its
    # reason recorded), the checks are followed again on the previous plan's walk, and the
    # demonstration is that plan's, within every bound, for the target it predicted.
    from place_addon.core import pipeline
    _, _, d = moving
    last = d.steps[0].target.position.copy()
    leg_metrics = pipeline.Planner._leg_metrics

    def off_at_last(self, scene, clip, world, co, loco, ar, cand, tpos, *a, **k):
        mets, timeline = leg_metrics(self, scene, clip, world, co, loco, ar, cand, tpos, *a, **k)
        if np.allclose(tpos, last, atol=1e-12):
            mets = dict(mets, pointing_error_deg=45.0)
        return mets, timeline

    monkeypatch.setattr(pipeline.Planner, "_leg_metrics", off_at_last)
    sc, task = _load()
    d2 = plan(sc, task)
    assert d2.ok, d2.reason
    assert not np.allclose(d2.steps[0].target.position, last)
    assert d2.steps[0].metrics["pointing_error_deg"] <= 2.0
    checks = d2.metrics["moving"]["replans"]
    dropped = [c for c in checks if "pointing error 45.00" in c.get("reason", "")]
    assert len(dropped) >= 1 and not any(c["replanned"] for c in dropped)
    kept = [c for c in checks if c["replanned"]]
    assert np.allclose(kept[-1]["predicted"], d2.steps[0].target.position)
    assert len(d2.metrics["moving"]["splices"]) == len(kept)


def test_a_still_target_is_not_re_planned():
    def still(data):
        p = data["target"]["position"]
        data["target"]["motion"] = [{"t": 0.0, "position": p}, {"t": 5.0, "position": p}]
    sc, task = _load(still)
    d = plan(sc, task)
    assert d.ok
    assert all(not c["replanned"] and c["moved_m"] <= 1e-9 for c in d.metrics["moving"]["replans"])
    assert d.metrics["moving"]["splices"] == []
    static = plan(sc, task.__class__(task.targets, task.action, task.preferred_distance, task.hand))
    assert np.allclose(d.steps[0].placement.position, static.steps[0].placement.position, atol=1e-9)


def test_a_moving_observer_is_looked_at_where_it_is_at_the_stroke():
    def walker(data):
        e = data["observer"]["eye"]
        data["observer"]["motion"] = [{"t": 0.0, "position": [e[0] - 1.0, e[1], e[2]]},
                                      {"t": 3.0, "position": [e[0] + 1.0, e[1], e[2]]}]
        del data["target"]["motion"]
    sc, task = _load(walker)
    assert task.target_motion is None and task.observer_motion is not None
    d = plan(sc, task)
    assert d.ok, d.reason
    assert any(c["replanned"] for c in d.metrics["moving"]["replans"])
    fps = d.clip.fps
    f = d.steps[0].metrics["stroke_frame"]
    eye_at = task.observer_motion.at(f / fps)
    pos, rot = d.clip[f].fk()
    skel = d.clip.skeleton
    for r in ("left_eye", "right_eye"):
        j = skel.index(d.roles[r])
        assert M.gaze_error_deg(pos[0, j], rot[0, j], d.forward[r], eye_at) <= 2.0


def test_track_interpolates_and_predicts_only_from_the_past():
    tr = Track(np.array([0.0, 2.0, 4.0]), np.array([[0.0, 0, 0], [2.0, 0, 0], [2.0, 2.0, 0]]))
    assert np.allclose(tr.at(1.0), [1, 0, 0]) and np.allclose(tr.at(9.0), [2, 2, 0])
    assert np.allclose(tr.at(-1.0), [0, 0, 0])
    # At t = 1.5 the target is seen moving at 1 m/s along x; it turns at t = 2, which the
    # prediction cannot know, and the guess is carried forward HORIZON_S at most.
    assert np.allclose(tr.predict(1.5, 2.5), [2.5, 0, 0])
    assert np.allclose(tr.predict(1.5, 10.0), [1.5 + HORIZON_S, 0, 0])
    assert np.allclose(tr.predict(0.0, 3.0), [0, 0, 0])          # nothing seen moving yet


@pytest.mark.parametrize("motion, message", [
    ("fast", "target.motion: expected a non-empty list"),
    ([], "target.motion: expected a non-empty list"),
    ([{"position": [0, 0, 1]}], r"target.motion\[0\].t: missing"),
    ([{"t": 0, "position": [0, 0]}], r"target.motion\[0\].position: expected three finite numbers"),
    ([{"t": 0, "position": [0, 0, 1]}, {"t": 0, "position": [1, 0, 1]}], r"target.motion\[1\].t: times must increase"),
    ([{"t": float("nan"), "position": [0, 0, 1]}], r"target.motion\[0\].t: expected a finite number"),
])
def test_bad_motion_samples_are_one_clear_error(motion, message):
    def bad(data):
        data["target"]["motion"] = motion
    with pytest.raises(PlanInputError, match=message):
        _load(bad)


def test_motion_on_a_tour_is_refused():
    with open(MOVING) as fh:
        data = json.load(fh)
    data["targets"] = [copy.deepcopy(data["target"])]
    with pytest.raises(TrackError, match=r"targets\[0\].motion"):
        tracks_from_dict(data)


def test_cli_plans_a_moving_target(tmp_path):
    from place_addon.core.cli import main
    out = tmp_path / "result.json"
    assert main([MOVING, "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    mv = res["metrics"]["moving"]
    assert any(c["replanned"] for c in mv["replans"]) and mv["pointing_error_deg"] <= 2.0


@pytest.mark.parametrize("requested", [9.0, 12.0])
def test_a_moving_target_with_a_stroke_time(requested):
    from dataclasses import replace
    sc, task = _load()
    d = plan(sc, replace(task, stroke_time=requested))
    assert d.ok, d.reason
    fps = d.clip.fps
    f = d.steps[0].metrics["stroke_frame"]
    assert f == round(requested * fps) and abs(d.steps[0].timeline["stroke"] - requested) <= 1 / fps
    mv = d.metrics["moving"]
    # The target is pointed at where it is at the requested time, on the retimed clock.
    at_stroke = task.target_motion.at(requested)
    assert np.allclose(mv["target_at_stroke"], at_stroke)
    pos, _ = d.clip[f].fk()
    skel = d.clip.skeleton
    hand = d.steps[0].metrics["hand"]
    w, tip = skel.index(d.roles[f"{hand}_wrist"]), skel.index(d.roles[f"{hand}_index_tip"])
    assert M.pointing_error_deg(pos[0, w], pos[0, tip], at_stroke) <= 2.0
    assert mv["root_speed_jump"] <= mv["root_speed_jump_inside"]
    assert mv["angular_velocity_jump"] <= mv["angular_velocity_jump_inside"]
    assert mv["skate_cm"] <= 1.0 and mv["skate_max_cm"] <= 2.0
