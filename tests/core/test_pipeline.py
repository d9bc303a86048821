"""The whole pipeline on the sample scenes, a tour and a seeded random room."""
import math
import os

import numpy as np
import pytest

from place_addon.core import scene_builders
from place_addon.core.coordination import BLEND_RANGE_S, TRANSITION_S
from place_addon.core.pipeline import PipelineOptions, PlanCancelled, PlanInputError, Task, plan
from place_addon.core.scene import Target, load_scene, scene_from_dict

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SAMPLES = os.path.join(ROOT, "sample_scenes")


@pytest.fixture(scope="module")
def living():
    sc = load_scene(os.path.join(SAMPLES, "living_room.json"))
    return sc, plan(sc)


@pytest.fixture(scope="module")
def narrow():
    sc = load_scene(os.path.join(SAMPLES, "narrow_passage.json"))
    return sc, plan(sc, options=PipelineOptions(max_attempts=2))


def _check_motion_bounds(step):
    m = step.metrics
    assert m["arrival_error_cm"] <= 2.0 and m["arrival_heading_error_deg"] <= 3.0
    assert m["pointing_error_deg"] <= 2.0
    assert m["gaze_error_deg"] <= 2.0
    assert m["head_within_limit"] and abs(m["head_yaw_from_z_deg"]) <= m["head_limit_deg"] + 0.5


def _check_timeline(step):
    tl = step.timeline
    assert tl["departure"] <= tl["arrival"] <= tl["locomotion_end"]
    if tl["locomotion_end"] - tl["departure"] >= TRANSITION_S:
        assert tl["action_start"] == pytest.approx(tl["locomotion_end"] - TRANSITION_S, abs=1e-9)
    assert tl["action_start"] < tl["stroke"] <= tl["stroke_end"] <= tl["action_end"] <= tl["end"] + 1e-9
    assert BLEND_RANGE_S[0] <= tl["blend_window_s"] <= BLEND_RANGE_S[1]
    g = tl["gaze"]
    assert g[0]["kind"] == "floor" and g[0]["start"] == pytest.approx(tl["departure"])
    for a, b in zip(g, g[1:]):
        assert a["end"] == pytest.approx(b["start"])
    obs = [e for e in g if e["kind"] == "observer"]
    assert obs[0]["start"] == pytest.approx(tl["stroke"] + tl["gaze_delta_t"])
    assert obs[0]["start"] < tl["stroke"] < obs[0]["end"]


def test_living_room_meets_every_bound(living):
    sc, d = living
    assert d.ok, d.reason
    s = d.steps[0]
    _check_motion_bounds(s)
    _check_timeline(s)
    assert d.metrics["clearance_m"] >= 0.0
    assert d.metrics["visibility"] >= 0.6
    assert d.metrics["foot_skate_cm_mean"] < 2.0
    # The chosen placement is a valid candidate; each earlier one has a recorded failure.
    assert s.placement is s.candidates[s.rank]
    assert [a.rank for a in s.attempts] == list(range(s.rank + 1))
    assert s.attempts[-1].ok and all(not a.ok and a.reason for a in s.attempts[:-1])
    for key in ("placement", "locomotion", "action", "coordination", "gaze", "total"):
        assert d.timings_ms[key] >= 0.0


def test_a_checkpoint_that_raises_stops_the_plan_at_that_stage(living):
    sc, reference = living
    seen = []
    d = plan(sc, checkpoint=seen.append)
    # Every stage of the chosen candidate is announced, in the order the pipeline runs them.
    assert seen[:2] == ["navigation", "placement"]
    assert seen[-1] == "metrics" and seen.count("locomotion") == len(reference.steps[0].attempts)
    for stage in ("path", "coordination", "gaze", "join"):
        assert stage in seen
    assert d.ok == reference.ok and d.clip.n_frames == reference.clip.n_frames      # no effect otherwise
    np.testing.assert_allclose(d.clip.rotations, reference.clip.rotations, atol=1e-12)
    for k in range(len(seen)):
        calls = []

        def cancel_at_k(stage):
            calls.append(stage)
            if len(calls) > k:
                raise PlanCancelled(f"cancelled at {stage}")

        with pytest.raises(PlanCancelled, match=f"cancelled at {seen[k]}"):
            plan(sc, checkpoint=cancel_at_k)
        assert len(calls) == k + 1          # nothing ran past the cancelling checkpoint
    # The planner's caches are intact after cancelled plans: the next plan is the same.
    again = plan(sc)
    np.testing.assert_allclose(again.clip.rotations, reference.clip.rotations, atol=1e-12)


def test_narrow_passage_arrival_pointing_and_gaze(narrow):
    sc, d = narrow
    s = d.steps[0]
    _check_motion_bounds(s)
    _check_timeline(s)
    assert s.nav_margin < 0.05          # the 0.6 m gap only fits a smaller tracking margin


def test_narrow_passage_clearance(narrow):
    sc, d = narrow
    assert d.ok and d.metrics["clearance_m"] >= 0.0


def test_a_walk_contact_skips_the_candidates_whose_path_crosses_it(narrow):
    # Every way to the table crosses the passage; once one walk touched its wall there, later
    # candidates are not synthesised again only to touch it the same way.
    sc, d = narrow
    s = d.steps[0]
    first = s.attempts[0]
    if first.ok:                      # once locomotion clears the wall, nothing else is tried
        assert len(s.attempts) == 1
    else:
        assert first.stage == "bounds" and "clearance" in first.reason
        assert all(a.stage == "locomotion" and "touched an obstacle" in a.reason for a in s.attempts[1:])
        assert len(s.attempts) == 2
        assert d.reason.startswith("target 0: clearance")     # the kept demonstration's failure


def _brute_force_clearance(pos, scene, capsules, cap=0.1):
    """Every capsule of every frame against every walking-obstacle triangle (reference)."""
    from place_addon.core.geometry import segment_triangle_distance
    tri = np.concatenate([o.vertices[o.triangles] for o in scene.objects if o.walk == "block"])
    par, chi, rad = capsules
    p0 = pos[:, par].reshape(-1, 1, 3)
    p1 = pos[:, chi].reshape(-1, 1, 3)
    d = segment_triangle_distance(p0, p1, tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]).min(axis=1)
    d = d - np.tile(rad, len(pos))
    k = int(np.argmin(d))
    return min(float(d[k]), cap), k // len(rad), int(chi[k % len(rad)])


@pytest.mark.parametrize("which", ["living", "narrow"])
def test_clearance_metric_is_exact_on_every_frame(which, request):
    from place_addon.core import metrics as M
    from place_addon.core.pipeline import planner_for
    sc, d = request.getfixturevalue(which)
    pos, _ = d.clip.fk()
    caps = planner_for(None).capsules
    value, frame, joint = M.clearance(pos, sc, caps)
    ref = _brute_force_clearance(pos, sc, caps)
    assert value == pytest.approx(ref[0], abs=1e-12)
    if value < M.CLEARANCE_CAP:
        assert (frame, joint) == ref[1:]
    assert d.metrics["clearance_m"] == pytest.approx(value, abs=1e-12)


def test_stroke_addresses_the_target_from_where_the_walk_stopped(living):
    # The action is synthesised where coordination leaves it, so the final motion points as
    # exactly as the inverse blending does (its residual is ~1e-4°), not 0.35° off.
    sc, d = living
    s = d.steps[0]
    assert s.metrics["pointing_error_deg"] < 0.1
    dx, dy, _, dyaw = s.coordinated.alignment
    assert math.hypot(dx, dy) < 5e-4 and abs(dyaw) < 1e-4


def test_tour_walks_from_one_placement_to_the_next_with_declining_gaze():
    data = scene_builders.living_room_scene()
    sc = scene_from_dict(data)
    second = Target("shelf_book", np.array([1.2, 5.5, 1.2]))
    d = plan(sc, Task((sc.target, second)))
    assert len(d.steps) == 2, d.reason
    a, b = d.steps
    assert b.first_frame == a.last_frame
    assert b.timeline["departure"] == pytest.approx(a.timeline["end"])
    assert b.gaze_plan.observer_s < a.gaze_plan.observer_s
    assert b.gaze_plan.repetition == 1
    for s in d.steps:
        _check_motion_bounds(s)
    # The second leg starts where the first demonstration ended.
    xy, _ = d.clip[a.last_frame].floor_trajectory()
    assert np.linalg.norm(b.path.points[0] - xy[0]) < 0.05
    # Feet stay planted across the junction: no foot on the floor there slides more than the
    # 1 cm per contact allowed to locomotion, and none jumps between the two legs' frames.
    assert d.metrics["junction_contacts"][0] >= 2
    assert max(d.metrics["junction_skate_cm"]) <= 1.0
    from place_addon.core.pipeline import planner_for
    P = planner_for(None)
    pos, _ = d.clip[a.last_frame - 1:a.last_frame + 3].fk()
    feet = pos[:, P.foot_joints, :2]
    on_floor = pos[0, P.foot_joints, 2] < np.asarray(P.foot_offsets) + 0.02
    step = np.linalg.norm(np.diff(feet, axis=0), axis=-1)[:, on_floor]
    assert on_floor.any() and step.max() < 0.002, step


def _tour_failing_from(placements):
    """The living-room tour (fax, then the shelf book) with the second leg made to fail
    whenever it starts within 5 cm of one of ``placements`` (None: the fax's best one)."""
    from dataclasses import replace

    from place_addon.core.pipeline import Attempt, Planner
    plan_leg = Planner._plan_leg
    starts = []

    def leg(self, geo, scene, action, target, start, k, *args):
        step, clip, why = plan_leg(self, geo, scene, action, target, start, k, *args)
        if k == 0 and placements is not None and not placements:
            placements.append(step.placement.position.copy())        # the first plan's best
        if k == 1:
            starts.append(np.array(start[:2]))
            stances = placements if placements is not None else []
            if any(np.linalg.norm(np.array(start[:2]) - p) < 0.05 for p in stances):
                step = replace(step, ok=False, attempts=step.attempts[:-1] + (
                    Attempt(step.rank, "bounds", False, "clearance -1.0 cm (test)"),))
        return step, clip, why

    return leg, starts


def test_a_tour_leg_failing_from_a_placement_replans_the_previous_target(monkeypatch):
    from place_addon.core.pipeline import Planner
    sc = scene_from_dict(scene_builders.living_room_scene())
    task = Task((sc.target, Target("shelf_book", np.array([1.2, 5.5, 1.2]))))
    first = []
    leg, starts = _tour_failing_from(first)
    monkeypatch.setattr(Planner, "_plan_leg", leg)
    d = plan(sc, task)
    assert d.ok, d.reason
    a, b = d.steps
    # The fax is demonstrated from a later candidate standing apart from the failed one,
    # and the record says why the earlier ranks were left.
    assert a.rank > 0 and np.linalg.norm(a.placement.position - first[0]) >= 0.25
    assert [x.rank for x in a.attempts] == list(range(a.rank + 1))
    assert a.attempts[0].stage == "next_leg" and "target 1 (shelf_book) failed" in a.attempts[0].reason
    assert all(x.stage == "next_leg" for x in a.attempts[:-1]) and a.attempts[-1].ok
    # The book's leg was planned from the new stance and starts where the fax ended.
    assert np.linalg.norm(starts[-1] - first[0]) >= 0.25
    xy, _ = d.clip[a.last_frame].floor_trajectory()
    assert np.linalg.norm(b.path.points[0] - xy[0]) < 0.05
    for s in d.steps:
        _check_motion_bounds(s)


def test_a_tour_replan_that_does_not_help_keeps_the_plan_as_first_found(monkeypatch):
    from place_addon.core.pipeline import Planner
    sc = scene_from_dict(scene_builders.living_room_scene())
    task = Task((sc.target, Target("shelf_book", np.array([1.2, 5.5, 1.2]))))
    leg, starts = _tour_failing_from(None)

    def always_fail(self, geo, scene, action, target, start, k, *args):
        step, clip, why = leg(self, geo, scene, action, target, start, k, *args)
        if k == 1:
            from dataclasses import replace
            step = replace(step, ok=False)
        return step, clip, why

    monkeypatch.setattr(Planner, "_plan_leg", always_fail)
    plain = plan(sc, task, options=PipelineOptions(max_replans=0))
    starts.clear()
    d = plan(sc, task, options=PipelineOptions(max_replans=2))
    assert len(starts) == 3                       # the first plan and two re-plans
    assert not d.ok and [s.rank for s in d.steps] == [s.rank for s in plain.steps] == [0, 0]
    # The same motion (successive plans agree to rounding: BLAS reduction order).
    np.testing.assert_allclose(d.clip.rotations, plain.clip.rotations, atol=1e-12)
    assert d.steps[0].attempts == plain.steps[0].attempts


def test_coincident_observer_is_an_input_error():
    data = scene_builders.living_room_scene()
    data["observer"]["eye"] = [0.8, 3.0, 1.6]
    with pytest.raises(PlanInputError, match="observer.eye"):
        plan(scene_from_dict(data))


def test_seeded_random_room():
    sc = scene_from_dict(scene_builders.random_room_scene(seed=3))
    d = plan(sc, options=PipelineOptions(max_attempts=3))
    assert d.steps or d.reason
    if d.ok:
        _check_motion_bounds(d.steps[0])
        _check_timeline(d.steps[0])
        assert d.metrics["clearance_m"] >= 0.0


def _planned_tour(scene_name):
    """``(scene, task, demonstration)`` of a two-leg living-room tour or the table sample's."""
    import json

    from place_addon.core.pipeline import task_from_dict
    if scene_name == "living_room_tour":
        sc = scene_from_dict(scene_builders.living_room_scene())
        task = Task((sc.target, Target("shelf_book", np.array([1.2, 5.5, 1.2]))))
    else:
        path = os.path.join(os.path.dirname(__file__), "..", "..", "sample_scenes", "table_objects.json")
        sc = load_scene(path)
        with open(path, encoding="utf-8") as fh:
            task = task_from_dict(json.load(fh), sc)
    d = plan(sc, task)
    assert len(d.steps) == len(task.targets) >= 2, d.reason
    return sc, task, d


@pytest.mark.parametrize("scene_name", ["living_room_tour", "table_objects"])
def test_tour_clearance_is_the_whole_motions(scene_name):
    # A tour's clearance reuses its legs' measurements outside the junctions; it must be
    # exactly the measurement of the whole joined motion (value, frame and joint), and the
    # span every join may change must hold every frame that differs from the legs' own.
    from dataclasses import replace

    from place_addon.core import metrics as M
    from place_addon.core.pipeline import _join_span, planner_for
    sc, task, d = _planned_tour(scene_name)
    P = planner_for(None)
    pos, _ = d.clip.fk()
    ref = M.clearance(pos, sc, P.capsules)
    got = (d.metrics["clearance_m"], d.metrics["clearance_frame"],
           P.skeleton.index(d.metrics["clearance_joint"]) if d.metrics["clearance_joint"] else -1)
    assert got[0] == pytest.approx(ref[0], abs=1e-12) and got[1:] == ref[1:]
    # The same when every leg's closest frame is claimed at a junction (a frame its join may
    # change): those legs are measured again as a whole.
    last = len(d.steps) - 1
    steps = tuple(replace(s, metrics={**s.metrics, "clearance_frame": 0 if i == last else s.last_frame - s.first_frame})
                  for i, s in enumerate(d.steps))
    for s in d.steps[1:]:
        (blo, bhi), _ = _join_span(s.first_frame, len(pos), d.clip.fps, PipelineOptions())
        assert blo <= s.first_frame < bhi
    again = P._tour_clearance(pos, sc, d.clip.fps, steps, PipelineOptions())
    assert again[0] == pytest.approx(ref[0], abs=1e-12) and again[1:] == ref[1:]
    # Where a join only re-planted the feet, a leg's closest foot capsule is measured again
    # (a wrong leg value is not believed) while an arm capsule's value is kept as measured.
    s0 = d.steps[0]
    (_, _), (flo, _) = _join_span(d.steps[1].first_frame, len(pos), d.clip.fps, PipelineOptions())
    for joint, kept in (("LeftFoot", False), ("RightHand", True)):
        fake = {**s0.metrics, "clearance_m": -1.0, "clearance_frame": flo + 1 - s0.first_frame,
                "clearance_joint": joint}
        got = P._tour_clearance(pos, sc, d.clip.fps, (replace(s0, metrics=fake),) + d.steps[1:],
                                PipelineOptions())
        assert (got[0] == -1.0) == kept, (joint, got)


def test_a_limb_pinched_against_an_obstacle_is_walked_again_with_less_margin(monkeypatch):
    # Seeded room 34: the path turns through a pinch where, with the full 5 cm tracking margin,
    # the root is held against one obstacle and the outer foot of the turn swings into another.
    # The walk's own repair now clears it at the full margin; with that repair cut to two rounds
    # per pass it cannot (the toe stays ~4 cm inside), and the pipeline must recover by itself:
    # the same candidate is walked again with the next smaller margins until its limbs clear,
    # and the root still keeps the body radius (plus that margin) from every obstacle.
    import functools
    from place_addon.core.locomotion import synthesis
    from place_addon.core.pipeline import planner_for
    sc = scene_from_dict(scene_builders.random_room_scene(seed=34, vary_task=True))
    full = plan(sc)
    assert full.ok and full.metrics["clearance_m"] >= 0.0
    assert full.steps[0].nav_margin == PipelineOptions().nav_margins[0]
    monkeypatch.setattr(synthesis, "_repair", functools.partial(synthesis._repair, rounds=2))
    sc = scene_from_dict(scene_builders.random_room_scene(seed=34, vary_task=True))
    d = plan(sc)
    assert d.ok and d.metrics["clearance_m"] >= 0.0
    s = d.steps[0]
    _check_motion_bounds(s)
    assert s.rank == 0 and s.nav_margin < PipelineOptions().nav_margins[0]
    first = s.attempts[0]
    assert first.rank == 0 and first.stage == "bounds" and "clearance" in first.reason
    assert s.attempts[-1].ok and all(a.rank == 0 for a in s.attempts)
    planner = planner_for()
    field = planner._clearance(sc, planner.body_radius, 0.05)
    walking = np.zeros(s.locomotion.clip.n_frames, bool)
    for kind, _, a, b in s.locomotion.segments:
        walking[a:b + 1] = kind in ("walk", "transition")
    root = s.locomotion.clip.root_translation[walking, :2]
    # Root clearance read from the grid (interpolation error within 1 cm at these points).
    assert field(root).min() >= planner.body_radius + s.nav_margin - 0.01


def test_a_prepared_planner_plans_what_an_unprepared_one_plans_and_shares_its_clusters(living):
    # Preparing builds the walk's tables, the arms' reach and the action clusters up front
    # (a host does it when it loads the library); a plan must not depend on whether it ran.
    from place_addon.core.library import load_library
    from place_addon.core.pipeline import BUILTIN_LIBRARY, Planner
    sc, lazy = living
    planner = Planner(load_library(BUILTIN_LIBRARY))
    planner.prepare()
    for built in ("_end_tables", "_families", "_arm_reach"):
        assert built in planner.locoset.__dict__, built
    assert "action_model" in planner.prepare_ms
    near = planner.action_model(Task((sc.target,), "point", 0.8))
    far = planner.action_model(Task((sc.target,), "point", 1.2))
    assert near is not far and near.clusters["right"] is far.clusters["right"]
    prepared = planner.plan(sc)
    # Float noise only (1e-9 m; numpy's SIMD reductions may round with array alignment).
    np.testing.assert_allclose(prepared.clip.root_translation, lazy.clip.root_translation, rtol=0, atol=1e-9)
    np.testing.assert_allclose(prepared.clip.rotations, lazy.clip.rotations, rtol=0, atol=1e-9)


def test_a_replan_from_the_same_start_reads_the_field_kept_for_it(living, monkeypatch):
    # The reach field depends on the grid and the start alone: a second target planned
    # from the same start builds none, and plans what a fresh planner plans; another
    # start (a tour's second leg) gets its own.
    from place_addon.core import pipeline as P
    from place_addon.core.library import load_library
    sc, _ = living
    built = []
    reach_from = P.reach_from
    monkeypatch.setattr(P, "reach_from", lambda grid, start: built.append(tuple(start)) or reach_from(grid, start))
    planner = P.Planner(load_library(P.BUILTIN_LIBRARY))
    book = Target("shelf_book", np.array([1.2, 5.5, 1.2]))
    planner.plan(sc)
    n = len(built)
    assert n >= 1
    again = planner.plan(sc, Task((book,)))
    assert len(built) == n
    fresh = P.Planner(load_library(P.BUILTIN_LIBRARY)).plan(sc, Task((book,)))
    assert again.ok == fresh.ok
    np.testing.assert_array_equal(again.steps[0].path.points, fresh.steps[0].path.points)
    tour = planner.plan(sc, Task((sc.target, book)))
    assert len(tour.steps) == 2
    assert tuple(tour.steps[1].path.points[0]) in {b[:2] for b in built[n:]}


@pytest.mark.parametrize("scene_name", ["living_room_tour", "table_objects"])
def test_tour_positions_are_the_joined_motions_fk(scene_name):
    # A tour's overall metrics read the joined motion's joint positions from its legs' own FK,
    # redoing it only where a join changed frames: they must be the FK of the whole joined
    # clip (every joint, every frame) up to rounding (1e-9 m).
    from place_addon.core.pipeline import planner_for
    _, _, d = _planned_tour(scene_name)
    P = planner_for(None)
    got = P._tour_positions(d.clip, d.steps, PipelineOptions())
    ref, _ = d.clip.fk()
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
