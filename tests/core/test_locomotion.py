"""Locomotion synthesis (paper §5): deformation, foot planting, departures to arrivals, short range.

Quality is measured by :mod:`place_addon.core.locomotion.quality` from the motion itself
(contacts found by the shared analysis thresholds, not by the synthesis' annotations).
Tolerances are the issue's: arrival ≤ 2 cm / 3° (median), ≤ 5 cm / 8° (95th percentile),
foot skate ≤ 1 cm per contact (median).
"""

import math
import os

import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core import humanoid, metrics
from place_addon.core.analysis import foot_contacts, foot_skate
from place_addon.core.library import LibraryError, MotionLibrary, load_library
from place_addon.core.locomotion.deform import DeformationError, MAX_BEND, deform
from place_addon.core.locomotion.footfix import plant_feet, replant_feet
from place_addon.core.locomotion.path import GridClearance, PathCurve
from place_addon.core.locomotion.pieces import LocomotionSet, leg_chains
from place_addon.core.locomotion.quality import measure
from place_addon.core.locomotion.synthesis import SHORT_CORRECTION, LocomotionError, synthesize
from place_addon.core.navigation import nav_grid_for_scene, plan_path, straighten_narrow_passages
from place_addon.core.scene import scene_from_dict
from place_addon.core.scene_builders import narrow_passage_scene

LIB_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "place_addon", "data", "builtin_library.npz")
LEGS = (("LeftUpLeg", "LeftLeg", "LeftFoot"), ("RightUpLeg", "RightLeg", "RightFoot"))


@pytest.fixture(scope="module")
def library():
    return load_library(LIB_PATH)


@pytest.fixture(scope="module")
def locoset(library):
    return LocomotionSet.from_library(library, LEGS)


def skate_cm(clip):
    sk = clip.skeleton
    fi = sk.indices(["LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase"])
    pos, _ = clip.fk()
    contacts = foot_contacts(pos[:, fi], clip.fps, humanoid.foot_floor_offsets(sk))
    return foot_skate(pos[:, fi], contacts) * 100.0


def test_zero_deformation_is_identity_and_bounds_are_enforced(library):
    clip = library.category("walk_cycle")[0].clip
    assert deform(clip, 0.0, 0.0) is clip
    with pytest.raises(DeformationError, match="exceeds the bounds"):
        deform(clip, MAX_BEND * 1.5, MAX_BEND * 1.5)
    with pytest.raises(DeformationError, match="r−h"):
        deform(clip, math.radians(20), math.radians(-5))


def test_deformation_bends_travel_and_turns_heading(library):
    clip = library.category("walk_cycle")[0].clip
    r, h = math.radians(15.0), math.radians(10.0)
    bent = deform(clip, r, h)
    xy0, h0 = clip.floor_trajectory()
    xy1, h1 = bent.floor_trajectory()
    assert_allclose(xy1[0], xy0[0], atol=1e-12)
    assert_allclose(h1[-1] - h0[-1], h, atol=1e-9)            # final heading offset
    # The last displacement is rotated by the full bend.
    d0, d1 = xy0[-1] - xy0[-2], xy1[-1] - xy1[-2]
    angle = math.atan2(d1[1], d1[0]) - math.atan2(d0[1], d0[0])
    assert abs(angle - r) < math.radians(1.5)
    # Root height and the joints below the root are untouched.
    assert_allclose(bent.root_translation[:, 2], clip.root_translation[:, 2])
    assert_allclose(bent.rotations[:, 1:], clip.rotations[:, 1:])


def test_leg_ik_restores_contacts_after_deformation(library):
    entry = library.category("walk_cycle")[0]
    clip = entry.clip
    bent = deform(clip, math.radians(20.0), math.radians(18.0))
    before = skate_cm(bent)
    fixed = plant_feet(bent, LEGS, entry.annotations["contacts"])
    after = skate_cm(fixed)
    assert before.max() > 1.0                      # deformation slides the planted feet...
    assert np.median(after) <= 0.5 and after.max() <= 1.0   # ...and the IK plants them again


def test_replanting_after_a_local_push_plants_only_the_runs_it_moved(locoset):
    # A planted 7 m walk whose root is then pushed sideways on a stretch of frames (a
    # smooth 6 cm bump, as the clearance repair makes).  Planting again only the contact
    # runs the push reaches (and their ramps) solves those frames as planting the whole
    # clip does (the same rotations to 1e-9), keeps the other frames (to 1e-12: the clip
    # renormalises its quaternions) and leaves every contact's skate as planting the
    # whole clip leaves it (to 1e-6 cm).  Planting the whole clip again would also move
    # the swing ramps beside the other contacts: a second blend is not a no-op there.
    res = synthesize(locoset, np.array([[0.0, 0.0], [7.0, 0.0]]), (0.0, 0.0, 0.0), (7.0, 0.0, 0.0))
    planted, contacts = res.clip, res.contacts
    T = planted.n_frames
    bump = np.zeros(T)
    a, b = T // 3, T // 3 + 20
    bump[a:b] = 0.06 * np.sin(np.linspace(0.0, math.pi, b - a))
    root = planted.root_translation.copy()
    root[:, 1] += bump
    pushed = planted.replace(root_translation=root)
    moved = bump != 0.0
    assert skate_cm(pushed).max() > 2.0                        # the push slides a planted foot
    again = replant_feet(pushed, locoset.legs, contacts, moved)
    whole = plant_feet(pushed, locoset.legs, contacts)
    kept = np.abs(again.rotations - pushed.rotations).max(axis=(1, 2)) <= 1e-12
    assert kept.sum() > T // 2 and not kept[moved].all()
    assert_allclose(again.rotations[~kept], whole.rotations[~kept], atol=1e-9)
    assert_allclose(skate_cm(again), skate_cm(whole), atol=1e-6)
    assert replant_feet(pushed, locoset.legs, contacts, np.zeros(T, bool)) is pushed


def test_straight_walk_arrives_exactly(locoset):
    path = np.array([[0.0, 0.0], [7.0, 0.0]])
    start, goal = (0.0, 0.0, 0.0), (7.0, 0.0, math.radians(70.0))
    res = synthesize(locoset, path, start, goal)
    m = measure(res, locoset, goal, path=path)
    assert res.mode == "regular"
    kinds = [s[0] for s in res.segments]
    assert kinds[0] == "departure" and kinds[-1] == "arrival" and "walk" in kinds
    assert m["arrival_cm"] <= 2.0 and m["arrival_deg"] <= 3.0
    assert m["skate_cm"] <= 1.0
    # Walk steps stay on the path; only the last metre leaves it for the arrival's entry,
    # which sits beside the path when the final heading differs from the walking direction.
    from place_addon.core.locomotion.path import PathCurve
    xy, _ = res.clip.floor_trajectory()
    curve = PathCurve(path)
    walk = [s for s in res.segments if s[0] == "walk"]
    mid = np.concatenate([xy[a:b + 1] for _, _, a, b in walk[:-2]])
    assert curve.project(mid)[1].max() <= 0.05
    ev = res.events
    assert 0.0 < ev["departure_end"] < ev["arrival_start"] < ev["locomotion_end"] == res.clip.duration
    # It starts exactly at the start pose.
    xy, heading = res.clip.floor_trajectory()
    assert_allclose(xy[0], start[:2], atol=1e-9)
    assert abs(heading[0] - start[2]) < 1e-9


def test_seeded_pairs_in_an_open_room(locoset):
    rng = np.random.default_rng(7)
    arrival, heading, skate = [], [], []
    for _ in range(12):
        a = rng.uniform(1.0, 9.0, 2)
        b = rng.uniform(1.0, 9.0, 2)
        if np.linalg.norm(a - b) < 2.5:
            b = a + (b - a) / max(np.linalg.norm(b - a), 1e-9) * 3.0
        start = (a[0], a[1], rng.uniform(-math.pi, math.pi))
        goal = (b[0], b[1], rng.uniform(-math.pi, math.pi))
        res = synthesize(locoset, np.array([a, b]), start, goal)
        m = measure(res, locoset, goal)
        arrival.append(m["arrival_cm"])
        heading.append(m["arrival_deg"])
        skate.append(m["skate_cm"])
    assert np.median(arrival) <= 2.0 and np.percentile(arrival, 95) <= 5.0, arrival
    assert np.median(heading) <= 3.0 and np.percentile(heading, 95) <= 8.0, heading
    assert np.median(skate) <= 1.0, skate


def _walk_through_gap(locoset, start, goal_xy):
    scene = scene_from_dict(narrow_passage_scene(gap=0.6))
    body = humanoid.body_radius(locoset.skeleton)
    radius = body + 0.03          # the planner's radius: the body's plus a 3 cm tracking margin
    grid = nav_grid_for_scene(scene, body_radius=radius)
    path = straighten_narrow_passages(grid, plan_path(grid, start[:2], goal_xy))
    assert path.ok, path.reason
    goal = (float(goal_xy[0]), float(goal_xy[1]), math.pi / 2)
    res = synthesize(locoset, path.points, start, goal, GridClearance(grid), radius)
    # The corridor: the root may leave the path by the path's clearance minus the body radius.
    m = measure(res, locoset, goal, scene=scene, path=path.points, clearance=GridClearance(grid),
                body_radius=body)
    xy, _ = res.clip.floor_trajectory()
    k = int(np.argmin(np.abs(xy[:, 1] - 3.0)))
    return m, xy[k]


def test_narrow_passage_is_walked_through_without_penetration(locoset):
    # A 0.6 m gap for a 0.5 m wide body, approached head-on.
    m, crossing = _walk_through_gap(locoset, (6.3, 1.0, math.pi / 2), np.array([4.8, 4.6]))
    assert m["clearance_m"] >= 0.0, m
    assert m["arrival_cm"] <= 2.0
    assert abs(crossing[0] - 6.3) < 0.3          # it really went through the gap


def test_narrow_passage_approached_obliquely(locoset):
    m, crossing = _walk_through_gap(locoset, (2.0, 1.0, math.pi / 2), np.array([4.5, 4.6]))
    assert m["clearance_m"] >= 0.0 and abs(crossing[0] - 6.3) < 0.3, m


@pytest.mark.parametrize("start, goal_xy", [((6.3, 1.0, math.pi / 2), (4.8, 4.6)),
                                            ((2.0, 1.0, math.pi / 2), (4.5, 4.6))])
def test_walk_steps_stay_in_the_planned_corridor(locoset, start, goal_xy):
    # Every walk and transition frame: root-to-path distance ≤ the path's free margin there
    # (its clearance minus the 0.25 m body radius; about 3 cm in the 0.6 m gap).
    m, _ = _walk_through_gap(locoset, start, np.array(goal_xy))
    assert m["corridor_excess_cm"] <= 0.0, m


def test_joins_are_no_rougher_than_the_inside_of_clips(locoset):
    # At every clip boundary the change of root speed between frames and of any joint's
    # angular velocity stays within the largest change inside the clips of the same motion.
    rng = np.random.default_rng(11)
    for _ in range(8):
        a, b = rng.uniform(1.0, 9.0, 2), rng.uniform(1.0, 9.0, 2)
        if np.linalg.norm(a - b) < 2.5:
            b = a + (b - a) / max(np.linalg.norm(b - a), 1e-9) * 3.0
        goal = (b[0], b[1], rng.uniform(-math.pi, math.pi))
        res = synthesize(locoset, np.array([a, b]), (a[0], a[1], rng.uniform(-math.pi, math.pi)), goal)
        m = measure(res, locoset, goal)
        assert len(res.segments) >= 3
        assert m["root_speed_jump"] <= m["root_speed_jump_inside"], m
        assert m["angular_velocity_jump"] <= m["angular_velocity_jump_inside"], m


def _room(objects):
    from place_addon.core.scene_builders import scene_dict, walls_objects
    return scene_from_dict(scene_dict(walls_objects((0.0, 0.0), (6.0, 6.0)) + objects,
                                      target=("t", (3.0, 3.0, 1.0)), observer=("o", (1.0, 1.0, 1.6)),
                                      demonstrator=((1.0, 2.0), 0.0)))


def test_clearance_field_is_a_distance_beyond_the_grid_cap():
    # The navigation grid knows clearances only up to a little over the body radius; the
    # corridor margins need them further out.  The field must stay within its stated
    # interpolation error (cell / √2 above, one cell more below) of the exact distance.
    from place_addon.core.scene_builders import random_room_scene
    scene = scene_from_dict(random_room_scene(seed=1, n_obstacles=30))
    grid = nav_grid_for_scene(scene, body_radius=0.28)
    field = GridClearance(grid)
    lo, hi = scene.bounds_xy()
    pts = np.random.default_rng(0).uniform(lo, hi, (2000, 2))
    exact = grid.point_clearance(pts, cap=1.5)
    near = exact < 1.4
    err = field(pts)[near] - exact[near]
    assert grid.clearance_cap < 0.5 and (exact[near] > 0.6).sum() > 200   # really beyond the cap
    assert err.max() <= grid.cell / math.sqrt(2.0) and err.min() >= -(grid.cell / math.sqrt(2.0) + grid.cell)


def test_clearance_gradient_points_away_from_obstacles():
    # The repair pushes the body along the field's gradient: it must be the unit direction of
    # the central differences over one cell either side (its stated definition), inside the
    # grid and at its border, and clearance must grow along it.
    from place_addon.core.scene_builders import random_room_scene
    scene = scene_from_dict(random_room_scene(seed=2, n_obstacles=30))
    grid = nav_grid_for_scene(scene, body_radius=0.28)
    field = GridClearance(grid)
    lo, hi = scene.bounds_xy()
    pts = np.random.default_rng(4).uniform(np.asarray(lo) - 0.2, np.asarray(hi) + 0.2, (3000, 2))
    h = field.cell
    ex, ey = np.array([h, 0.0]), np.array([0.0, h])
    diff = np.stack([field(pts + ex) - field(pts - ex), field(pts + ey) - field(pts - ey)], -1)
    norm = np.linalg.norm(diff, axis=1, keepdims=True)
    expected = np.where(norm > 1e-9, diff / np.maximum(norm, 1e-9), 0.0)
    assert_allclose(field.gradient(pts), expected, atol=1e-9)
    assert_allclose(field.gradient(pts.reshape(30, 100, 2)), expected.reshape(30, 100, 2), atol=1e-9)
    # Near obstacles (inside the field's cap), a small step along the gradient gains clearance.
    near = (field(pts) > 0.05) & (field(pts) < 0.5)
    step = pts[near] + 0.01 * field.gradient(pts[near])
    assert np.mean(field(step) > field(pts[near])) > 0.95


def test_walk_steps_skip_the_limb_screening_only_where_no_limb_can_reach_an_obstacle(locoset):
    # A walk step skips screening its candidates' swinging hands and feet where
    # _limbs_clear says none can come within BODY_POINT_CLEARANCE of an obstacle: that must
    # hold for every limb point of every walk step (either foot, every bend and stride), the
    # field read at the points themselves; and lowest_in must bound the field from below
    # over its box (0 where the box reaches the grid's border).
    from place_addon.core.locomotion import synthesis as S
    from place_addon.core.scene_builders import random_room_scene
    scene = scene_from_dict(random_room_scene(seed=3, n_obstacles=8))
    field = GridClearance(nav_grid_for_scene(scene, body_radius=0.28))
    lo, hi = (np.asarray(v, dtype=float) for v in scene.bounds_xy())
    rng = np.random.default_rng(5)
    for _ in range(200):
        a, b = np.sort(rng.uniform(lo - 0.5, hi + 0.5, (2, 2)), axis=0)
        pts = rng.uniform(a, b, (50, 2))
        assert field.lowest_in(a[0], a[1], b[0], b[1]) <= field(pts).min()
    assert field.lowest_in(lo[0] - 1.0, lo[1], lo[0] + 1.0, lo[1] + 1.0) == 0.0
    bends = S.BEND_TABLE[::S._FOLLOW_STRIDE]
    grid, strides = np.tile(bends, len(S.WALK_STRIDES)), np.repeat(S.WALK_STRIDES, len(bends))
    clear = 0
    for _ in range(300):
        foot = int(rng.integers(2))
        pose = (*rng.uniform(lo, hi), rng.uniform(-math.pi, math.pi))
        if not S._limbs_clear(locoset, foot, pose, field):
            continue
        clear += 1
        for piece in S._follow_table(locoset, foot)[0]:
            for j in range(len(grid)):
                limbs = piece.body_points_world(pose, grid[j:j + 1], strides[j])
                assert field(limbs).min() >= S.BODY_POINT_CLEARANCE
    assert clear > 20                                   # the room has open floor: many poses are clear
    assert not S._limbs_clear(locoset, 0, (lo[0] + 0.1, lo[1] + 0.1, 0.0), field)    # at a wall


def test_path_lookups_agree_with_their_definitions():
    # The walk's search reads the path through shortcuts: aim_frames (point and smoothing
    # chord from one table), nearest_xy (the projection with its closest points) and
    # farthest_in_box (a bound of the projection distance over a box).  They must agree with
    # xy_at / tangent_at / project_xy to rounding (1e-12 m), and the bound must hold.
    rng = np.random.default_rng(11)
    for trial in range(150):
        pts = np.cumsum(rng.uniform(-1.0, 1.0, (int(rng.integers(2, 10)), 2)) * rng.uniform(0.05, 2.0), axis=0)
        curve = PathCurve(pts, smoothing=float(rng.choice([0.1, 0.35, 1.0])))
        s = np.concatenate([rng.uniform(0.0, curve.length, 300), curve.s,
                            np.clip(curve.s + curve.smoothing, 0.0, curve.length)])
        qx, qy, vx, vy = curve.aim_frames(s)
        chord = curve.point_at(s + curve.smoothing) - curve.point_at(s - curve.smoothing)
        assert_allclose(np.stack([qx, qy], -1), curve.point_at(s), atol=1e-12)
        assert_allclose(np.stack([vx, vy], -1), chord, atol=1e-12)
        window = None if trial % 3 == 0 else tuple(np.sort(rng.uniform(-0.5, curve.length + 0.5, 2)))
        p = rng.uniform(pts.min(0) - 1.0, pts.max(0) + 1.0, (9, 11, 2))
        s_p, d_p = curve.project_xy(p[..., 0], p[..., 1], window)
        s_n, d_n, nx, ny = curve.nearest_xy(p[..., 0], p[..., 1], window)
        assert np.array_equal(s_n, s_p) and np.array_equal(d_n, d_p)
        assert_allclose(np.stack([nx, ny], -1), curve.point_at(s_p), atol=1e-12)
        lo, hi = np.sort(rng.uniform(pts.min(0) - 1.0, pts.max(0) + 1.0, (2, 2)), axis=0)
        inside = rng.uniform(lo, hi, (200, 2))
        bound = curve.farthest_in_box(lo[0], lo[1], hi[0], hi[1], window)
        assert curve.project(inside, window)[1].max() <= bound + 1e-12


def test_the_walks_ending_costs_one_walker_as_it_costs_many():
    # _stop_cost and _ending_cost take one walker's distance to go as a float (plain
    # arithmetic, every step asks) or many as an array: the same costs, on distances from
    # none to well beyond the longest transition, for both parities (within 1e-15 relative:
    # Python's float power and numpy's square may round a square apart by one unit).
    from place_addon.core.locomotion import synthesis as S
    r = np.concatenate([np.random.default_rng(5).uniform(0.0, S.TRANSITION_STEPS + 2.0, 400), [0.0, 1.0, 2.0]])
    for even in (True, False):
        for cost in (S._stop_cost, S._ending_cost):
            assert_allclose([cost(float(v), even) for v in r], cost(r, even), rtol=1e-15, atol=0.0)


def test_a_few_points_project_as_they_do_in_a_batch():
    # A walker's own pose is projected alone (a few points, in plain arithmetic) while its
    # candidates are projected in batches: a point must get the same answers, bit for bit,
    # either way (a resumed walk must end where the walk it resumes does).
    rng = np.random.default_rng(17)
    for trial in range(200):
        pts = np.cumsum(rng.uniform(-1.0, 1.0, (int(rng.integers(2, 10)), 2)) * rng.uniform(0.05, 2.0), axis=0)
        curve = PathCurve(pts)
        window = None if trial % 3 == 0 else tuple(np.sort(rng.uniform(-0.5, curve.length + 0.5, 2)))
        p = rng.uniform(pts.min(0) - 1.0, pts.max(0) + 1.0, (40, 2))
        batch_p, batch_n = curve.project_xy(p[:, 0], p[:, 1], window), curve.nearest_xy(p[:, 0], p[:, 1], window)
        batch_o = curve.offsets_xy(p[:, 0], p[:, 1], window)
        for k in range(0, 40, 3):
            few = slice(k, k + 1 + k % 3)
            for alone, batch in ((curve.project_xy(p[few, 0], p[few, 1], window), batch_p),
                                 (curve.nearest_xy(p[few, 0], p[few, 1], window), batch_n),
                                 (curve.offsets_xy(p[few, 0], p[few, 1], window), batch_o)):
                for a, b in zip(alone, batch):
                    assert np.array_equal(a, b[few])
        s0, d0 = curve.project(p[0], window)                 # one point: 0-d answers
        assert s0.shape == () and s0 == batch_p[0][0] and d0 == batch_p[1][0]
    # The offsets are the points less their closest path points.
    s, ox, oy = batch_o
    assert_allclose(np.stack([ox, oy], -1), p - curve.point_at(s), atol=1e-12)


def test_short_path_around_an_obstacle_is_walked_not_stepped_through(locoset):
    # Start and goal 1.3 m apart with a pillar between them: the planned path goes round it
    # (under the short-range length), and stepping straight to the goal would cross it.
    from place_addon.core.scene_builders import box_object
    scene = _room([box_object("pillar", (2.8, 2.8, 0.0), (3.2, 3.2, 1.0))])
    body = humanoid.body_radius(locoset.skeleton)
    grid = nav_grid_for_scene(scene, body_radius=body + 0.03)
    path = plan_path(grid, (2.35, 3.0), (3.65, 3.0))
    assert path.ok and 1.5 < path.length < 2.0, path.length
    goal = (3.65, 3.0, 0.0)
    res = synthesize(locoset, path.points, (2.35, 3.0, 0.0), goal, GridClearance(grid), body + 0.03)
    m = measure(res, locoset, goal, scene=scene)
    assert m["clearance_m"] >= 0.0, (res.mode, m)
    assert m["arrival_cm"] <= 2.0 and m["arrival_deg"] <= 3.0, m


def test_cluttered_pairs_stay_clear_and_in_the_corridor(locoset):
    # Seeded start/placement pairs in a cluttered room: no penetration anywhere, and the
    # walk and transition steps stay in the planner's corridor on at least 7 of 8 pairs
    # (the bench's figure on 100 pairs is ≥ 95 %; see the report).
    from place_addon.core.scene_builders import random_room_scene
    scene = scene_from_dict(random_room_scene(seed=5, n_obstacles=30))
    body = humanoid.body_radius(locoset.skeleton)
    grid = nav_grid_for_scene(scene, body_radius=body + 0.03)
    field = GridClearance(grid)
    rng = np.random.default_rng(3)
    lo, hi = scene.bounds_xy()
    inside, tried = 0, 0
    while tried < 8:
        a, b = rng.uniform(lo + 0.5, hi - 0.5), rng.uniform(lo + 0.5, hi - 0.5)
        if np.linalg.norm(a - b) < 3.0 or not grid.points_clear(np.array([a, b])).all():
            continue
        path = plan_path(grid, a, b)
        if not path.ok:
            continue
        tried += 1
        goal = (b[0], b[1], rng.uniform(-math.pi, math.pi))
        res = synthesize(locoset, path.points, (a[0], a[1], rng.uniform(-math.pi, math.pi)), goal,
                         field, body + 0.03)
        m = measure(res, locoset, goal, scene=scene, path=path.points, clearance=field, body_radius=body)
        assert m["clearance_m"] >= 0.0, m
        assert m["arrival_cm"] <= 5.0 and m["arrival_deg"] <= 8.0, m
        inside += m.get("corridor_excess_cm", 0.0) <= 0.0
    assert inside >= 7, inside


def test_short_path_round_a_table_corner_steps_along_the_path(locoset):
    # The second leg of sample_scenes/table_objects.json: 1.08 m hugging the table's corner.
    # Stepping straight to the goal cuts the corner, and the walk there looped round in a
    # figure-eight up to 0.9 m off the path.  Stepping moves chained along the path instead
    # stop on its corners facing along it; the body keeps to the corridor the planner verified.
    from place_addon.core.scene_builders import box_object
    scene = _room([box_object("table", (2.8, 2.6, 0.0), (4.2, 3.4, 0.75))])
    body = humanoid.body_radius(locoset.skeleton)
    need = body + 0.05                                   # the pipeline's first tracking margin
    field = GridClearance(nav_grid_for_scene(scene, body_radius=need))
    path = np.array([[2.474, 3.172], [2.45, 3.55], [2.75, 3.75], [3.087, 3.747]])
    start, goal = (2.474, 3.172, 0.043), (3.087, 3.747, -0.362)
    res = synthesize(locoset, path, start, goal, field, need)
    m = measure(res, locoset, goal, scene=scene)
    assert m["clearance_m"] >= 0.0, m                    # no penetration (exact capsules)
    assert m["arrival_cm"] <= 0.5 and m["arrival_deg"] <= 0.5, m
    skate = skate_cm(res.clip)
    assert np.median(skate) <= 1.0 and skate.max() <= 2.5, skate
    assert not res.warnings, res.warnings
    # The root keeps within the path's clearance margin plus 4 cm (of the 5 cm tracking margin).
    xy, heading = res.clip.floor_trajectory()
    curve = PathCurve(path)
    s, dev = curve.project(xy)
    margin = field(curve.point_at(s)) - need
    assert np.max(dev - margin) <= 0.04, float(np.max(dev - margin))
    # Between moves the body stands (both feet down) on a corner, facing along the next segment.
    joins = [a for _, _, a, _ in res.segments[1:]]
    assert joins, res.segments
    for f in joins:
        assert res.contacts[f].all(), f
        corner = int(np.argmin(np.linalg.norm(path[1:-1] - xy[f], axis=1))) + 1
        assert np.linalg.norm(path[corner] - xy[f]) <= SHORT_CORRECTION[0]
        along = math.atan2(*(path[corner + 1] - path[corner])[::-1])
        assert abs(math.degrees(math.remainder(heading[f] - along, 2 * math.pi))) <= SHORT_CORRECTION[1]


def test_short_path_uses_short_range_stepping(locoset):
    start, goal = (0.0, 0.0, 0.0), (0.8, 0.3, math.radians(90.0))
    res = synthesize(locoset, np.array([start[:2], goal[:2]]), start, goal)
    assert res.mode == "short_range"
    m = measure(res, locoset, goal)
    # Either the exact stance or the nearest reachable one, with the error reported.
    if m["arrival_cm"] > 2.0 or m["arrival_deg"] > 3.0:
        assert any("nearest reachable stance" in w for w in res.warnings)
    assert m["arrival_cm"] <= 25.0


def test_bad_input_names_the_problem(locoset, library):
    with pytest.raises(LocomotionError, match="path must"):
        synthesize(locoset, np.zeros((0, 2)), (0, 0, 0), (1, 0, 0))
    with pytest.raises(LocomotionError, match="start at the start"):
        synthesize(locoset, np.array([[5.0, 5.0], [6.0, 5.0]]), (0, 0, 0), (6, 5, 0))
    with pytest.raises(LocomotionError, match="finite"):
        synthesize(locoset, np.array([[0.0, 0.0], [1.0, 0.0]]), (0, 0, float("nan")), (1, 0, 0))
    no_arrivals = MotionLibrary(library.skeleton, [c for c in library.clips if c.category != "arrival"])
    with pytest.raises(LibraryError, match="arrival"):
        LocomotionSet.from_library(no_arrivals, LEGS)


@pytest.fixture(scope="module")
def cmu_locoset(cmu_dir):
    from place_addon.core.importer import find_roles, import_bvh_folder
    lib = import_bvh_folder(cmu_dir).library
    roles = find_roles(lib.skeleton)
    return LocomotionSet.from_library(lib, leg_chains(lib.skeleton, (roles.left_ankle, roles.right_ankle)))


@pytest.mark.parametrize("which", ["builtin", "cmu"])
def test_no_limb_of_a_repaired_walk_reaches_farther_from_its_root_than_the_limbs_reach(which, request):
    # The clearance repair reads no limb of a frame whose root clearance, less the limbs'
    # reach in the library (plus a margin), leaves every limb its need: that holds only if
    # blending, bending, planting, pushing and tucking never carry a limb capsule end
    # farther from the root (on the floor) than that reach.  Checked on every frame of a
    # walk through the 0.6 m gap (tucked and pushed) with the built-in and a CMU library.
    from place_addon.core.locomotion import synthesis
    locoset = request.getfixturevalue("locoset" if which == "builtin" else "cmu_locoset")
    scene = scene_from_dict(narrow_passage_scene(gap=0.6))
    radius = humanoid.body_radius(locoset.skeleton) + 0.03
    grid = nav_grid_for_scene(scene, body_radius=radius)
    start, goal = (2.0, 1.0, math.pi / 2), (4.5, 4.6, math.pi / 2)
    path = straighten_narrow_passages(grid, plan_path(grid, start[:2], goal[:2]))
    res = synthesize(locoset, path.points, start, goal, GridClearance(grid), radius)
    par, chi, _ = synthesis._limb_capsule_samples(locoset)
    pos, _ = res.clip.fk()
    ends = np.concatenate([par, chi])
    farthest = np.linalg.norm(pos[:, ends, :2] - res.clip.root_translation[:, None, :2], axis=-1).max()
    assert farthest <= synthesis._limb_reach(locoset), (farthest, synthesis._limb_reach(locoset))


def test_what_the_repair_keeps_between_calls_changes_no_motion(locoset, monkeypatch):
    # The clearance repair keeps, between its calls on versions of one walk, the limb
    # points it sampled (a limb group is sampled again only where foot planting or an arm
    # tuck changed it): through the 0.6 m gap (pushed, planted again and tucked) the motion
    # is the one found when every call samples afresh, to 1e-9.
    from place_addon.core.locomotion import synthesis
    scene = scene_from_dict(narrow_passage_scene(gap=0.6))
    radius = humanoid.body_radius(locoset.skeleton) + 0.03
    grid = nav_grid_for_scene(scene, body_radius=radius)
    start, goal = (2.0, 1.0, math.pi / 2), (4.5, 4.6, math.pi / 2)
    path = straighten_narrow_passages(grid, plan_path(grid, start[:2], goal[:2]))
    calls = []
    repair = synthesis._repair

    def counted(*args, **kwargs):
        calls.append(kwargs.get("memo"))
        return repair(*args, **kwargs)
    monkeypatch.setattr(synthesis, "_repair", counted)
    kept = synthesize(locoset, path.points, start, goal, GridClearance(grid), radius)
    assert len(calls) >= 2 and calls[-1].get("clip") is not None      # a memo was carried
    monkeypatch.setattr(synthesis, "_repair", lambda *a, **k: repair(*a, **{**k, "memo": None}))
    fresh = synthesize(locoset, path.points, start, goal, GridClearance(grid), radius)
    assert fresh.clip.n_frames == kept.clip.n_frames
    assert_allclose(kept.clip.root_translation, fresh.clip.root_translation, atol=1e-9)
    assert_allclose(kept.clip.rotations, fresh.clip.rotations, atol=1e-9)


def test_library_imported_from_real_capture_reaches_the_goal(cmu_locoset):
    cmu = cmu_locoset
    # The takes walk slowly and turn little: ask for what they cover.
    path = np.array([[0.0, 0.0], [3.0, 0.0]])
    start, goal = (0.0, 0.0, 0.0), (3.0, 0.0, 0.0)
    res = synthesize(cmu, path, start, goal)
    m = measure(res, cmu, goal, path=path)
    assert m["arrival_cm"] <= 5.0 and m["arrival_deg"] <= 8.0, m
    assert m["skate_cm"] <= 2.0, m


def test_blended_captured_steps_move_the_root_no_faster_than_the_steps_they_blend(cmu_locoset):
    # The captured steps of one foot last from 2 to 27 frames (contacts flicker around
    # double support); a transition step blending two of them is played in the blended
    # duration, so the root's floor speed in any frame stays within 25 % of the faster
    # source step's fastest frame (played in the shorter step's time, a blend jumped the
    # root ~10 cm in one frame: 2.9 m/s in a 0.3 m/s walk).
    from place_addon.core.locomotion import synthesis as S

    def top_speed(piece):
        xy = piece.clip.root_translation[:, :2]
        return float(np.max(np.linalg.norm(np.diff(xy, axis=0), axis=1))) * piece.clip.fps

    durations = {p.n_frames for p in cmu_locoset.steps}
    assert min(durations) <= 5 < 15 <= max(durations)        # the case this test is about
    for foot in (0, 1):
        pieces = S._family(cmu_locoset, foot).pieces
        for a, b in zip(pieces[:-1], pieces[1:]):
            for alpha in (0.3, 0.5, 0.7):
                blend = S._blend_pieces(a, b, alpha)
                assert len(blend.contacts) == blend.n_frames
                assert top_speed(blend) <= 1.25 * max(top_speed(a), top_speed(b)), (a.name, b.name, alpha)


@pytest.mark.parametrize("turn_deg, side_m", [(80.0, 0.0), (0.0, 0.3), (-60.0, -0.2)])
def test_transition_lands_turns_and_s_curves(locoset, turn_deg, side_m):
    # The transition's steps each have their own turn, stride and bend: three steps from a
    # straight walk land on an entry pose turned by up to 80°, or shifted sideways with the
    # same heading (an S-curve), within 1 cm / 1°, with strides and bends within their
    # bounds and no step turning the walk 25° more than the step before (walking, not
    # pivoting).
    from place_addon.core.locomotion import synthesis as S
    yaw, _ = locoset.gait_offsets()
    foot, entry_foot = 0, 1                      # three steps: left, right, left lead
    start = (1.0, 2.0, 0.3 + yaw[foot])           # walking along 0.3 rad
    turn = math.radians(turn_deg)
    reach = 1.8                                   # three steps of about 0.6 m
    if abs(turn) > 1e-6:                          # along an arc turning by `turn`
        radius = reach / turn
        dx, dy = radius * math.sin(turn), radius * (1.0 - math.cos(turn))
    else:
        dx, dy = reach, side_m
    c, s = math.cos(0.3), math.sin(0.3)
    entry = (start[0] + c * dx - s * dy, start[1] + s * dx + c * dy, 0.3 + turn + yaw[entry_foot])
    steps, end = S._transition(locoset, start, foot, entry, entry_foot, 0.63)
    assert math.hypot(end[0] - entry[0], end[1] - entry[1]) <= 0.01, (end, entry)
    assert abs(float(S.wrap(end[2] - entry[2]))) <= math.radians(1.0)
    assert len(steps) % 2 == 1
    curvature = []
    for st in steps:
        assert S.SIGMA_RANGE[0] - 1e-9 <= st.sigma <= S.SIGMA_RANGE[1] + 1e-9
        assert abs(st.r) <= MAX_BEND + 1e-9
        curvature.append(float(st.piece.end_pose(st.r)[2]) - S._family(locoset, st.piece.lead_in).straight)
    assert np.all(np.abs(np.diff(curvature)) <= S.TURN_CHANGE + math.radians(1.0)), np.degrees(curvature)


def test_transition_step_model_matches_the_placed_steps(locoset):
    # The transition's solve predicts each step's end from the end-pose tables
    # (_StepChain); the steps it then places are the blended clips themselves.  On random
    # turns, bends and strides over both feet, the prediction is the placed step's end
    # within 1 mm and 0.01°, and its speed the bracketing steps' speeds blended by the same
    # weight (within 1e-9 m/s).  A foot with a single walk step predicts that step.
    from place_addon.core.locomotion import synthesis as S
    fams = {f: S._family(locoset, f) for f in (0, 1)}
    feet = (0, 1, 0, 1, 0)
    chain = S._StepChain(fams, feet)
    rng = np.random.default_rng(3)
    turn = np.array([rng.uniform(fams[f].turns[0], fams[f].turns[-1], 12) for f in feet]).T
    bend = rng.uniform(-MAX_BEND, MAX_BEND, turn.shape)
    sigma = rng.uniform(*S.SIGMA_RANGE, turn.shape)
    x, y, h, speed = chain.ends(turn, bend, sigma)
    for n in range(len(turn)):
        for j, f in enumerate(feet):
            fam = fams[f]
            placed = S._Placed(fam.piece(turn[n, j]), (0.0, 0.0, 0.0), float(bend[n, j]), sigma=float(sigma[n, j]))
            end = placed.end()
            assert math.hypot(end[0] - x[n, j], end[1] - y[n, j]) <= 1e-3, (n, j)
            assert abs(end[2] - h[n, j]) <= math.radians(0.01), (n, j)
            k, alpha = fam.bracket(turn[n, j])
            blended = (1 - alpha) * fam.speeds[k] + alpha * fam.speeds[min(k + 1, len(fam.speeds) - 1)]
            assert abs(blended * sigma[n, j] - speed[n, j]) <= 1e-9, (n, j)
    lone = {0: S._StepFamily([fams[0].pieces[3]]), 1: fams[1]}
    x, y, h, _ = S._StepChain(lone, (0, 1, 0)).ends(np.full((1, 3), lone[0].turns[0]) + [[0.0, 0.0, 0.05]],
                                                     np.full((1, 3), 0.1), np.ones((1, 3)))
    piece = lone[0].pieces[0]
    for j in (0, 2):
        ex, ey, eh = piece.end_pose(0.1)
        assert math.hypot(ex - x[0, j], ey - y[0, j]) <= 1e-3 and abs(eh - h[0, j]) <= math.radians(0.01)


@pytest.mark.parametrize("with_corridor, incoming_kind", [(True, "walk"), (True, None), (False, "departure")])
def test_transition_jacobian_matches_finite_differences(locoset, with_corridor, incoming_kind):
    # The transition's Gauss-Newton solve uses an analytic Jacobian (the touchdowns' running
    # sum differentiated in closed form; the obstacle and corridor rows by their points moved
    # in x and y).  Through a narrow passage, where the obstacle and corridor rows are active,
    # it matches central finite differences of the residuals (step 1e-7 in every parameter)
    # within 1e-3 plus 1e-3 of the slope, at random parameters away from the box's edges;
    # piecewise-linear kinks inside a difference's span are the only misses allowed (under
    # 0.5 % of the entries).
    from place_addon.core.locomotion import synthesis as S
    scene = scene_from_dict(narrow_passage_scene(gap=0.6))
    need = humanoid.body_radius(locoset.skeleton) + 0.03
    grid = nav_grid_for_scene(scene, body_radius=need)
    path = straighten_narrow_passages(grid, plan_path(grid, (2.0, 1.0), (4.5, 4.6)))
    curve, field = PathCurve(path.points), GridClearance(grid)
    yaw, _ = locoset.gait_offsets()
    fams = {f: S._family(locoset, f) for f in (0, 1)}
    s0, s1 = 4.7, 6.9                                           # through the gap (s ≈ 5.7)
    (x0, y0), (x1, y1) = curve.point_at(s0), curve.point_at(s1)
    d0, d1 = curve.tangent_at(s0), curve.tangent_at(s1)
    start, entry = (x0, y0, d0 + yaw[0]), (x1, y1, d1 + yaw[1])
    incoming = None
    if incoming_kind == "walk":
        incoming = S._Placed(fams[1].pieces[2], (0.0, 0.0, 0.0), 0.05, sigma=0.95, kind="walk")
    elif incoming_kind == "departure":
        incoming = S._Placed(locoset.departures[0], (0.0, 0.0, 0.0), kind="departure")
    m = 3
    problem = S._transition_problem(locoset, fams, start, 0, entry, 1, m, s1 - s0, field, need,
                                    (curve, field, need) if with_corridor else None, s0, incoming)
    rng = np.random.default_rng(5)
    span = problem.hi - problem.lo
    P = problem.lo + span * rng.uniform(0.05, 0.95, (16, 3 * m))
    R, J = problem.residuals(P)
    one_sided = R[:, -(3 * m if with_corridor else m):]
    assert np.count_nonzero(one_sided) > 0.1 * one_sided.size, np.count_nonzero(one_sided)   # the case
    h = 1e-7
    fd = np.stack([(problem.residuals(P + h * e)[0] - problem.residuals(P - h * e)[0]) / (2 * h)
                   for e in np.eye(3 * m)], 1)
    assert J.shape == fd.shape
    miss = np.abs(J - fd) > 1e-3 + 1e-3 * np.abs(fd)
    assert miss.mean() < 0.005, np.argwhere(miss)[:5]


def test_legacy_stop_resumed_where_the_planned_ending_began_is_the_walk_from_scratch(locoset):
    # A pair walked again with the legacy stop continues from the state where the walk with
    # the planned ending began planning it (the steps before are the same): exactly the walk
    # the legacy stop takes from the departure, at a fraction of the steps.
    from place_addon.core.locomotion import synthesis as syn
    from place_addon.core.locomotion.path import PathCurve
    scene = scene_from_dict(narrow_passage_scene(gap=0.6))
    need = humanoid.body_radius(locoset.skeleton) + 0.03
    grid = nav_grid_for_scene(scene, body_radius=need)
    start, goal = (2.0, 1.0, math.pi / 2), (4.5, 4.6, math.pi / 2)
    path = straighten_narrow_passages(grid, plan_path(grid, start[:2], goal[:2]))
    curve, field = PathCurve(path.points), GridClearance(grid)
    mean_step = float(np.median([p.length for p in locoset.steps]))
    dep, s_dep, arr, s_arr = syn._ranked_pairs(locoset, curve, start, goal, mean_step, need, field)[0]
    route = syn._route(curve, dep, s_dep, arr, s_arr, locoset)
    walk = (locoset, route, dep, dep.piece.lead_out, route.length, mean_step, field, need,
            (curve, field, need), s_dep)
    planned = syn._follow(*walk, arr.piece.lead_in)
    began = planned[4]
    assert began is not None and 3 <= len(began.steps) < len(planned[0])
    fresh = syn._follow(*walk, None)
    resumed = syn._follow(*walk, None, began)

    def placed(steps):
        return [(st.piece.name, st.start, st.r, st.sigma) for st in steps]
    assert placed(resumed[0]) == placed(fresh[0]) and len(fresh[0]) > len(began.steps)
    assert resumed[1:4] == fresh[1:4] and resumed[4] is None and fresh[4] is None


def _narrow_pair_case(locoset):
    """The 0.6 m narrow passage's path as the walk ranks pairs on it: ``(curve, start, goal,
    mean step, need, clearance field)``."""
    from place_addon.core.locomotion.path import PathCurve
    scene = scene_from_dict(narrow_passage_scene(gap=0.6))
    need = humanoid.body_radius(locoset.skeleton) + 0.03
    grid = nav_grid_for_scene(scene, body_radius=need)
    start, goal = (2.0, 1.0, math.pi / 2), (4.5, 4.6, math.pi / 2)
    curve = PathCurve(straighten_narrow_passages(grid, plan_path(grid, start[:2], goal[:2])).points)
    mean_step = float(np.median([p.length for p in locoset.steps]))
    return curve, start, goal, mean_step, need, GridClearance(grid)


def test_pair_rankings_take_turns_and_the_first_good_attempt_is_taken(locoset, monkeypatch):
    # Near obstacles the pairs ranked by clearance and those ranked by fit to the path take
    # turns (clearance first, then fit first, ...); walking stops at the first good attempt.
    from place_addon.core.locomotion import synthesis as syn
    curve, start, goal, mean_step, need, field = _narrow_pair_case(locoset)
    by_clearance = syn._ranked_pairs(locoset, curve, start, goal, mean_step, need, field)
    by_fit = syn._ranked_pairs(locoset, curve, start, goal, mean_step, need, None)
    expected = [by_clearance[0], by_fit[0], by_clearance[1], by_fit[1], by_clearance[2], by_fit[2]]
    walked = []

    def attempt(locoset, curve, goal, pair, mean_step, clearance, need, tried, good_at=None):
        walked.append(pair)
        good = len(walked) == good_at
        return (10 - len(walked), pair[0], [], [], None, pair[2], 0.01 if good else 0.3, 0.0, 0.1, 0.0)
    monkeypatch.setattr(syn, "_attempt_pair", attempt)
    best = syn._best_attempt(locoset, curve, start, goal, mean_step, field, need)
    key = [(d.piece.name, d.r, a.piece.name, a.r) for d, _, a, _ in walked]
    assert key == [(d.piece.name, d.r, a.piece.name, a.r) for d, _, a, _ in expected] and best[0] == 4
    walked.clear()
    monkeypatch.setattr(syn, "_attempt_pair", lambda *a: attempt(*a, good_at=3))
    assert syn._best_attempt(locoset, curve, start, goal, mean_step, field, need)[0] == 7
    assert len(walked) == 3


def test_a_pair_standing_at_the_goal_in_an_obstacle_is_put_off_before_its_walk(locoset, monkeypatch):
    # A pair whose arrival stands at the goal with a limb in an obstacle loses to any other:
    # while pairs may be put off it is, without walking it (no _Ending is made), and walked
    # when none was good, the attempt is the one walking it at once gives (the at-goal
    # penalty added).  The goal check is made to find the first pair's arrival in an obstacle.
    from place_addon.core.locomotion import synthesis as syn
    curve, start, goal, mean_step, need, field = _narrow_pair_case(locoset)
    pair = syn._ranked_pairs(locoset, curve, start, goal, mean_step, need, field)[0]
    in_obstacle = pair[2].piece.body_offsets[-1:]
    check = syn._goal_pose_penalty
    monkeypatch.setattr(syn, "_goal_pose_penalty", lambda offsets, goal, clearance: check(offsets, goal, clearance)
                        + (50.0 if np.array_equal(offsets, in_obstacle) else 0.0))
    walks = []
    ending = syn._Ending

    class Counted(ending):
        def __init__(self, *a, **k):
            walks.append(a[3])
            super().__init__(*a, **k)
    monkeypatch.setattr(syn, "_Ending", Counted)
    tried = syn._PairMemo()
    tried.defer = True
    assert syn._attempt_pair(locoset, curve, goal, pair, mean_step, field, need, tried) is None and walks == []
    tried.defer = False
    later = syn._attempt_pair(locoset, curve, goal, pair, mean_step, field, need, tried)
    at_once = syn._attempt_pair(locoset, curve, goal, pair, mean_step, field, need, syn._PairMemo())
    assert len(walks) == 2 and later[0] == at_once[0] and later[0] >= 50.0
    assert [(st.piece.name, st.start) for st in later[2]] == [(st.piece.name, st.start) for st in at_once[2]]


def test_both_pair_rankings_sharing_the_fit_to_the_path_rank_as_alone(locoset):
    # The fit ranking reuses the candidates' fit to the path that the clearance ranking
    # computed; both rank the same pairs, at the same costs, as when each is made alone.
    from place_addon.core.locomotion import synthesis as syn
    curve, start, goal, mean_step, need, field = _narrow_pair_case(locoset)

    def key(pairs):
        return [(d.piece.name, d.r, sd, a.piece.name, a.r, a.start, sa) for d, sd, a, sa in pairs]
    shared = {}
    for ranking in (field, None):
        alone = syn._ranked_pairs(locoset, curve, start, goal, mean_step, need, ranking)
        assert key(syn._ranked_pairs(locoset, curve, start, goal, mean_step, need, ranking, shared)) == key(alone)
        assert len(alone) == syn.MAX_ATTEMPTS and set(shared) == {"departures", "arrivals"}
    for ranking in (field, None):
        deps = syn._departure_candidates(locoset, curve, start, 6, ranking, need)
        assert [c for c, _, _ in syn._departure_candidates(locoset, curve, start, 6, ranking, need, shared)] == \
            [c for c, _, _ in deps]
        arrs = syn._arrival_candidates(locoset, curve, goal, 6, ranking, need)
        assert [c for c, _, _ in syn._arrival_candidates(locoset, curve, goal, 6, ranking, need, shared)] == \
            [c for c, _, _ in arrs]

def test_a_short_path_stops_walking_pairs_once_clear_stepping_wins(locoset, monkeypatch):
    # A 1.8 m path across an open room (bench pair 13), turning 92° to the goal: stepping
    # straight to the goal misses it, a chain stopping halfway lands; the best pair's walk
    # misses its arrival by decimetres.  No other pair is walked then, and none would win.
    from place_addon.core.locomotion import synthesis as syn
    from place_addon.core.locomotion.path import PathCurve
    from place_addon.core.scene_builders import scene_dict, walls_objects
    scene = scene_from_dict(scene_dict(walls_objects((0.0, 0.0), (10.0, 10.0)), target=("t", (5.0, 5.0, 1.0)),
                                       observer=("o", (1.0, 1.0, 1.6)), demonstrator=((1.0, 2.0), 0.0)))
    need = humanoid.body_radius(locoset.skeleton) + 0.03
    field = GridClearance(nav_grid_for_scene(scene, body_radius=need))
    start, goal = (9.175, 4.628, 0.184), (7.397, 4.976, 1.796)
    path = np.array([start[:2], goal[:2]])
    walked = []
    real = syn._attempt_pair

    def attempt(*args):
        walked.append(args[3])
        return real(*args)
    monkeypatch.setattr(syn, "_attempt_pair", attempt)
    res = synthesize(locoset, path, start, goal, field, need)
    assert res.mode == "short_range" and not res.warnings and len(walked) == 1
    assert res.arrival_error_m <= 1e-3 and res.arrival_heading_error_deg <= 0.1
    memo = {}
    moves = syn._stepping(locoset, path, start, goal, field, need, memo)
    assert syn._lands(*moves[-1][1:]) and len(moves) == len(res.segments) >= 2
    curve = PathCurve(path)
    mean_step = float(np.median([p.length for p in locoset.steps]))
    others = list(syn._pairs_in_turn(locoset, curve, start, goal, mean_step, field, need))[1:]
    assert others
    for pair in others:
        walk = real(locoset, curve, goal, pair, mean_step, field, need, {})
        assert not syn._attempt_good(walk) and syn._stepping_wins(moves, walk)


def _goal_pose(piece, goal):
    """World joints of ``piece``'s last frame standing at ``goal`` (x, y, heading)."""
    pos, _ = piece.clip.fk()
    xy, heading = piece.clip.floor_trajectory()
    a = goal[2] - heading[-1]
    rot = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return (pos[-1] - [xy[-1, 0], xy[-1, 1], 0.0]) @ rot.T + [goal[0], goal[1], 0.0]


def test_an_arrival_holding_an_arm_into_an_obstacle_at_the_goal_is_avoided(cmu_dir):
    # The CMU arrivals end with one arm held out 0.53-0.57 m (the takes stop to point).  At
    # the goal nothing moves that pose (the repair keeps the last frame on the goal), so where
    # one arrival's hand would end inside an obstacle and another arrival stands clear (the
    # locomotion bench's CMU pair 13: a wrist 4 cm into a box), the synthesis must stand with
    # a clear one: no penetration on any frame (exact capsule distance), goal still reached.
    from place_addon.core.importer import find_roles, import_bvh_folder
    lib = import_bvh_folder(cmu_dir).library
    roles = find_roles(lib.skeleton)
    from place_addon.core.scene_builders import random_room_scene
    cmu = LocomotionSet.from_library(lib, leg_chains(lib.skeleton, (roles.left_ankle, roles.right_ankle)))
    scene = scene_from_dict(random_room_scene(seed=1, n_obstacles=30))
    start, goal = (3.90, 5.04, 2.963), (0.506, 4.940, -1.348)
    caps = metrics.body_capsules(lib.skeleton)
    clear_at_goal = [metrics.clearance(_goal_pose(p, goal)[None], scene, caps)[0] >= 0.0 for p in cmu.arrivals]
    assert not all(clear_at_goal) and any(clear_at_goal), clear_at_goal     # the case in point
    radius = humanoid.body_radius(lib.skeleton) + 0.03
    grid = nav_grid_for_scene(scene, body_radius=radius)
    path = plan_path(grid, start[:2], goal[:2])
    assert path.ok
    res = synthesize(cmu, path.points, start, goal, GridClearance(grid), radius)
    pos, _ = res.clip.fk()
    assert metrics.clearance(pos, scene, caps)[0] >= 0.0
    assert res.arrival_error_m <= 0.05 and res.arrival_heading_error_deg <= 8.0


def test_a_knee_reaching_towards_an_obstacle_does_not_hold_the_walk_out_of_the_corridor(cmu_dir):
    # The locomotion bench's CMU pair 8: the CMU departures turn at most 37°, so the first
    # walk steps turn the rest (~135°) near the start, facing a box 27 cm from the path with
    # the knees 25-28 cm ahead of the root.  The corridor pull may spend half a limb's grid
    # slack, but the obstacle push took it back every round, so the root ended 0.14 cm
    # beyond the path's 4.2 cm margin.  It must stay in the corridor, clear of the box.
    from place_addon.core.importer import find_roles, import_bvh_folder
    from place_addon.core.scene_builders import random_room_scene
    lib = import_bvh_folder(cmu_dir).library
    roles = find_roles(lib.skeleton)
    cmu = LocomotionSet.from_library(lib, leg_chains(lib.skeleton, (roles.left_ankle, roles.right_ankle)))
    scene = scene_from_dict(random_room_scene(seed=0, n_obstacles=30))
    start, goal = (8.6709, 4.2813, 1.0899), (5.8324, 0.5778, 2.6332)
    body = humanoid.body_radius(lib.skeleton)
    grid = nav_grid_for_scene(scene, body_radius=body + 0.03)
    field = GridClearance(grid)
    path = plan_path(grid, start[:2], goal[:2])
    assert path.ok
    res = synthesize(cmu, path.points, start, goal, field, body + 0.03)
    m = measure(res, cmu, goal, scene=scene, path=path.points, clearance=field, body_radius=body)
    assert m["clearance_m"] >= 0.0, m                    # no penetration (exact capsules)
    assert m["corridor_excess_cm"] <= 0.0, m
    assert m["arrival_cm"] <= 5.0 and m["arrival_deg"] <= 8.0, m


def test_free_corridor_holds_the_open_side_of_a_hugged_corner_and_nothing_closer():
    # A round obstacle (radius 0.5 m at the origin) and a path bending round it with its
    # vertex at exactly 0.28 m clearance (a 0.25 m body plus a 3 cm tracking margin): the
    # nearest-point corridor there is 3 cm wide, so a root 4 cm out on the open side leaves
    # it although it is 7 cm farther from the obstacle than the body radius needs.
    from place_addon.core.locomotion.path import PathCurve
    from place_addon.core.locomotion.quality import corridor_disk_excess, corridor_free_excess

    def clearance(p):
        return np.linalg.norm(np.asarray(p, float), axis=-1) - 0.5

    curve = PathCurve(np.array([[-1.5, 0.9], [0.0, 0.78], [1.5, 0.9]]))
    body = 0.25
    open_side, in_band, far_side = (0.0, 0.82), (0.0, 0.74), (0.0, -0.9)
    pts = np.array([open_side, in_band, far_side])
    assert corridor_disk_excess(curve, clearance, body, pts[:1])[0] > 0.0     # the strict corridor: out
    free = corridor_free_excess(curve, clearance, body, pts)
    assert free[0] == pytest.approx(-0.07, abs=1e-6)    # clear by 7 cm beyond the body radius
    assert free[1] == pytest.approx(0.01, abs=1e-6)     # 1 cm short of the body radius: out
    assert free[2] > 0.5                                # clear, but on the far side of the obstacle
