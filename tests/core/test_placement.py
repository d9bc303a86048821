"""Placement: Appendix A model, frame convention, search, validity and ranking."""
import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core import scene_builders as sb
from place_addon.core.navigation import nav_grid_for_scene, reach_from
from place_addon.core.placement import (
    ActionModel,
    ActionScreen,
    Feasibility,
    PlacementError,
    PlacementFrame,
    PlacementOptions,
    PlacementWeights,
    Stance,
    apply_model,
    find_placements,
    may_reach_placements,
    model_beta,
    model_phi,
    model_theta,
    placement_frame,
)
from place_addon.core.scene import scene_from_dict


class ReachLimited:
    """Test double for the action module: pointing works within ``reach`` metres and,
    optionally, only when the target is within ``cone_deg`` of the body heading."""

    def __init__(self, preferred=1.0, reach=1.6, cone_deg=None):
        self.preferred, self.reach, self.cone = preferred, reach, cone_deg
        self.calls = 0

    def preferred_distance(self, target_xyz):
        return self.preferred

    def feasible(self, stance, target_xyz, scene):
        self.calls += 1
        d = np.asarray(target_xyz)[:2] - stance.position
        if np.linalg.norm(d) > self.reach:
            return Feasibility(False, 0.0, False, "target out of reach")
        if self.cone is not None:
            off = math.degrees(abs((math.atan2(d[1], d[0]) - stance.heading + math.pi) % (2 * math.pi) - math.pi))
            if off > self.cone:
                return Feasibility(False, off - self.cone, False, f"target {off:.0f} deg off the body axis")
        return Feasibility(True, 0.0, False, "")


def run(data, action=None, **opts):
    scene = scene_from_dict(data)
    return scene, find_placements(scene, action or ReachLimited(), options=PlacementOptions(**opts) if opts else None)


def eye_of(c, height=1.6, forward=0.08):
    return np.r_[c.position + forward * np.array([math.cos(c.heading), math.sin(c.heading)]), height]


# ---------------------------------------------------------------- model and frame


def test_appendix_a_polynomials():
    # values of the published coefficients, evaluated by hand
    assert_allclose(model_beta([0.0, 90.0, -90.0, 180.0]), [-6.062, 8.462128, -15.635408, 38.399584], atol=1e-6)
    assert_allclose(model_theta([0.0, 90.0, -90.0, 180.0]), [11.29, 45.73768, -13.06832, 90.27472], atol=1e-6)
    assert_allclose(model_phi([0.0, 90.0, -90.0, 180.0]), [2.073, 68.10213, -53.14587, 144.94152], atol=1e-6)


def test_frame_from_table_edge_and_angle_signs():
    """Fig. 5: table edge along X at y = -0.4, table towards +Y, so +Z = +Y."""
    scene = scene_from_dict(sb.open_table_scene(observer_xy=(-3.0, -0.05)))
    f = placement_frame(scene)
    assert f.source == "support" and f.support_object == "table"
    assert_allclose(f.z_axis, [0.0, 1.0], atol=1e-12)
    assert_allclose(f.origin, [0.0, -0.05])
    # counter-clockwise seen from above: an observer at -X (the left of someone facing +Y) is +90
    assert_allclose(f.angle_of([-3.0, -0.05]), 90.0)
    assert_allclose(f.angle_of([3.0, -0.05]), -90.0)
    assert_allclose(f.angle_of([0.0, 3.0]), 0.0)


def test_model_placement_geometry_in_world():
    """alpha = 0 (observer straight across the table): beta(0) = -6.062 from -Z."""
    origin = np.array([0.0, -0.05])
    m = apply_model(origin, math.pi / 2, [0.0, 3.0], 1.0)
    b = math.radians(-6.062)
    # -Z = -Y rotated by beta counter-clockwise is (sin b, -cos b)
    assert_allclose(m.alpha_deg, 0.0, atol=1e-12)
    assert_allclose(m.position, origin + [math.sin(b), -math.cos(b)], atol=1e-12)
    assert_allclose(m.heading, math.pi / 2 + math.radians(11.29), atol=1e-12)
    assert_allclose(m.head_limit_heading, math.pi / 2 + math.radians(2.073), atol=1e-12)
    # alpha = 90 (observer on the left): the body turns left towards it
    m = apply_model(origin, math.pi / 2, [-3.0, -0.05], 2.0)
    assert_allclose(m.alpha_deg, 90.0)
    b = math.radians(8.462128)
    assert_allclose(m.position, origin + 2.0 * np.array([math.sin(b), -math.cos(b)]), atol=1e-6)
    assert_allclose(m.heading, math.pi / 2 + math.radians(45.73768), atol=1e-6)


def test_frame_follows_a_rotated_table():
    yaw = math.radians(40)
    top = sb.box_mesh([-0.6, -0.4, 0.71], [0.6, 0.4, 0.75], yaw=yaw)
    data = sb.scene_dict(
        [sb.mesh_object("desk", top, support=True)] + sb.walls_objects((-5, -5), (5, 5)),
        target=("t", (0.3 * math.sin(yaw), -0.3 * math.cos(yaw), 0.8)),
        observer=("o", (0, 3, 1.6)), demonstrator=((0, -3), 90),
    )
    f = placement_frame(scene_from_dict(data))
    assert_allclose(f.z_axis, [-math.sin(yaw), math.cos(yaw)], atol=1e-6)


def test_frame_fallback_without_support_points_from_start_to_target():
    data = sb.scene_dict(sb.walls_objects((-5, -5), (5, 5)), target=("t", (1.0, 1.0, 1.0)),
                         observer=("o", (-2, 3, 1.6)), demonstrator=((-2.0, -3.0), 0))
    f = placement_frame(scene_from_dict(data))
    assert f.source == "start"
    assert_allclose(f.z_axis, np.array([3.0, 4.0]) / 5.0)


def test_reorientation_when_target_lies_between_observer_and_first_placement():
    scene, r = run(sb.open_table_scene(observer_xy=(0.6, 3.0)))
    assert r.reoriented and r.frame.source == "observer"
    to_obs = scene.observer.eye[:2] - r.frame.origin
    assert_allclose(r.frame.z_axis, to_obs / np.linalg.norm(to_obs), atol=1e-12)
    # observer at the side: the table's frame is kept
    _, r = run(sb.open_table_scene(observer_xy=(-3.0, 0.0)))
    assert not r.reoriented and r.frame.source == "support"


# ---------------------------------------------------------------- search and ranking


def test_search_covers_72_orientations_and_ranks_by_cost():
    _, r = run(sb.open_table_scene(observer_xy=(2.0, 2.5)))
    rot = sorted([c.rotation_deg for c in r.candidates] + [x.rotation_deg for x in r.rejected])
    assert_allclose(rot, np.arange(-175, 181, 5.0))
    w = PlacementWeights()
    costs = [c.cost for c in r.candidates]
    assert costs == sorted(costs)
    for c in r.candidates:
        assert_allclose(c.cost, w.visibility * c.e_vis + w.neck * c.e_neck + w.action * c.e_action)
        assert_allclose(c.e_vis, 1 - c.visibility_observer * c.visibility_target)
        assert_allclose(c.e_neck, abs(c.neck_deg) / 180)
        assert_allclose(c.distance, np.linalg.norm(c.position - r.frame.origin))


def test_clear_view_faces_the_observer_with_small_neck_rotation():
    """Fig. 8: with nothing in the way the best placement faces the observer."""
    scene, r = run(sb.open_table_scene(observer_xy=(2.0, 2.5)))
    b = r.best
    assert b.visibility_observer == 1.0 and b.visibility_target == 1.0
    to_obs = scene.observer.eye[:2] - eye_of(b)[:2]
    facing = math.degrees(abs((math.atan2(to_obs[1], to_obs[0]) - b.heading + math.pi) % (2 * math.pi) - math.pi))
    assert facing < 5.0
    assert_allclose(abs(b.neck_deg), facing, atol=1e-9)
    assert_allclose(b.distance, 1.0, atol=1e-9)  # no perturbation needed on an open floor


def test_house_plant_moves_the_choice_to_a_non_trivial_spot():
    """Fig. 2 (right): a plant (opacity 0.5) between the default choice and the observer."""
    obs = (2.5, 2.5)
    act = ReachLimited(preferred=1.5, reach=2.0)
    scene0, r0 = run(sb.open_table_scene(observer_xy=obs), act)
    b0 = r0.best
    e0 = eye_of(b0)[:2]
    plant = e0 + 0.3 * (np.array(obs) - e0)
    # the plant hides the observer from b0 but not the target from the observer
    t = scene0.target.position[:2]
    u = np.array(obs) - t
    s = np.clip(np.dot(plant - t, u) / np.dot(u, u), 0, 1)
    assert np.linalg.norm(plant - (t + s * u)) > 0.35 + 0.1
    scene1, r1 = run(sb.open_table_scene(observer_xy=obs, plant_xy=tuple(plant)), act)
    b1 = r1.best
    assert scene1.transmission(scene1.observer.eye, scene1.target.position, exclude=("fax",))[0] == 1.0
    blocked = [x for x in r1.rejected if x.rotation_deg == b0.rotation_deg]
    assert blocked and blocked[0].reason == "visibility" and "observer 50% visible" in blocked[0].detail
    assert np.linalg.norm(b1.position - b0.position) > 0.5
    assert abs(b1.rotation_deg - b0.rotation_deg) >= 15
    assert b1.visibility_observer == 1.0 and b1.visibility_target == 1.0


def sight_line_gap(scene, c, lo=0.25, hi=1.74):
    """Horizontal distance from a candidate's body axis to the observer->target sight
    line, over the heights the body occupies (dense sampling)."""
    eye, tgt = scene.observer.eye, scene.target.position
    s = np.linspace(0, 1, 2001)[:, None]
    line = eye + s * (tgt - eye)
    body = (line[:, 2] >= lo) & (line[:, 2] <= hi)
    return np.linalg.norm(line[body, :2] - c.position, axis=1).min()


@pytest.mark.parametrize("observer_xy", [(0.3, -2.6), (2.4, -1.5), (-2.0, -2.0), (1.5, 0.0)])
def test_demonstrator_never_hides_the_target_from_the_observer(observer_xy):
    data = sb.open_table_scene(observer_xy=observer_xy)
    data["observer"]["eye"][2] = 1.15  # seated: the standing body would block the view
    scene, r = run(data)
    assert r.ok
    for c in r.candidates:
        assert sight_line_gap(scene, c) > 0.2 - 0.03, c.rotation_deg


def test_body_in_the_sight_line_is_rejected_for_visibility():
    """With a wide body proxy the spots near the observer's line of sight hide the target."""
    from place_addon.core.placement import BodyProxy

    data = sb.open_table_scene(observer_xy=(0.3, -2.6))
    data["observer"]["eye"][2] = 1.15
    wide = BodyProxy(torso_radius=0.7)
    scene, r = run(data, body=wide)
    hidden = [x for x in r.rejected if x.reason == "visibility"]
    assert hidden and all("target 0% visible" in x.detail or "target 20% visible" in x.detail or "target 40% visible" in x.detail for x in hidden)
    for c in r.candidates:
        assert sight_line_gap(scene, c) > 0.7 - 0.03 or c.visibility_target >= 0.6
    assert r.ok


@pytest.mark.parametrize("torso_radius", [0.2, 0.7])
def test_target_visibility_skips_only_bodies_that_block_no_ray(torso_radius):
    """The bodies far from an observer's sight line are left out of the occluder test; the
    visibility is, bit for bit, that of every body tested, for bodies across the line, at
    the bound's distance from it on either side, and far away (two observers)."""
    from place_addon.core.placement import BodyProxy, _target_visibility

    data = sb.open_table_scene(observer_xy=(0.3, -2.6))
    data["observer"]["eye"][2] = 1.15
    scene = scene_from_dict(data)
    opt = PlacementOptions(body=BodyProxy(torso_radius=torso_radius))
    eyes = np.array([scene.observer.eye, [2.5, 1.0, 1.6]])
    tgt = scene.target.position
    reach = max(opt.body.torso_radius, opt.body.head_radius) + opt.target_radius
    along = eyes[0, :2] + np.linspace(0.05, 0.95, 7)[:, None] * (tgt[:2] - eyes[0, :2])
    u = (tgt[:2] - eyes[0, :2]) / np.linalg.norm(tgt[:2] - eyes[0, :2])
    normal = np.array([-u[1], u[0]])
    offsets = np.array([0.0, 0.5 * reach, reach - 1e-9, reach + 1e-3, -reach + 1e-9, 3.0])
    positions = (along[:, None] + offsets[None, :, None] * normal).reshape(-1, 2)
    positions = np.r_[positions, [[-3.0, 3.0], [tgt[0], tgt[1]]]]
    static = np.random.default_rng(3).uniform(0.5, 1.0, (2, opt.n_rays))
    k = len(positions)
    occ = opt.body.occluders(np.tile(positions, (2, 1)), scene.floor_z)
    every = scene.visibility(np.repeat(eyes, k, axis=0), np.repeat(tgt[None], 2 * k, axis=0),
                             target_radius=opt.target_radius, n_rays=opt.n_rays, occluders=occ,
                             scene_rays=False, per_ray=True).reshape(2, k, -1)
    want = (every * static[:, None, :]).mean(axis=2)
    got = _target_visibility(scene, opt, positions, eyes, static)
    assert np.array_equal(got, want)
    assert (want[0] < static[0].mean()).sum() >= 14          # bodies on the line do block


def test_collision_triggers_local_perturbation():
    data = sb.open_table_scene(observer_xy=(2.0, 2.5))
    scene0, r0 = run(data)
    first = {c.rotation_deg: c for c in r0.candidates}
    spot = first[0.0].position
    # a post right where the unperturbed rotation-0 candidate would stand
    data["objects"].append(sb.box_object("post", [spot[0] - 0.05, spot[1] - 0.05, 0], [spot[0] + 0.05, spot[1] + 0.05, 1.2]))
    scene, r = run(data)
    grid = nav_grid_for_scene(scene)
    moved = [c for c in r.candidates if c.perturbation != (0.0, 0.0)]
    assert moved
    for c in moved:
        assert grid.point_clearance(c.position[None])[0] >= 0.25
        assert_allclose(c.e_action, abs(c.distance - 1.0))
    assert all(c.perturbation == (0.0, 0.0) for c in r.candidates if c.rotation_deg in (90.0, -90.0, 180.0))


class ScreenedAtOneAngle(ReachLimited):
    """An action whose batched screen rejects (as a collision) every stance but those whose
    position lies within ``cone_deg`` of one direction from the target, and whose exact check
    records the stances it is asked about."""

    def __init__(self, bearing_deg, cone_deg):
        super().__init__()
        self.bearing, self.half = math.radians(bearing_deg), math.radians(cone_deg)
        self.asked = []

    def screen(self, positions, headings, target_xyz, scene):
        d = np.asarray(positions) - np.asarray(target_xyz)[:2]
        off = np.abs((np.arctan2(d[:, 1], d[:, 0]) - self.bearing + math.pi) % (2 * math.pi) - math.pi)
        ok = off <= self.half
        return ActionScreen(ok, ~ok, tuple("" if o else "arm hits the wall" for o in ok))

    def feasible(self, stance, target_xyz, scene):
        self.asked.append(stance)
        return super().feasible(stance, target_xyz, scene)


def test_the_exact_action_check_sees_the_stance_the_screen_perturbed_to():
    """A stance the screen rejected and a perturbation fixed is checked by ``feasible`` at its
    perturbed position *and* the heading the model gives there (not the unperturbed one's),
    and becomes the candidate with that same stance."""
    data = sb.open_table_scene(observer_xy=(2.0, 2.5))
    scene = scene_from_dict(data)
    probe = find_placements(scene, ReachLimited())
    c0 = next(c for c in probe.candidates if c.rotation_deg == 0.0)
    t = scene.target.position[:2]
    bearing = math.degrees(math.atan2(*(c0.position - t)[::-1])) + 2.0     # just off rotation 0
    act = ScreenedAtOneAngle(bearing, 1.0)
    r = find_placements(scene, act)
    moved = [c for c in r.candidates if c.perturbation[0] != 0.0]
    assert moved, "the screen's perturbation by frame angle found no stance"
    for c in moved:
        asked = [s for s in act.asked if np.array_equal(s.position, c.position)]
        assert asked and all(s.heading == c.heading for s in asked)


class ScreenOnly(ScreenedAtOneAngle):
    """The same screen and no test beyond it (``screen_only``, as the pipeline's ranking):
    its ``feasible`` would reject everything, and must not be asked."""

    screen_only = True

    def feasible(self, stance, target_xyz, scene):
        return Feasibility(False, 0.0, False, "asked")


class ScreenThenYes(ScreenedAtOneAngle):
    def feasible(self, stance, target_xyz, scene):
        return Feasibility(True)


def test_an_action_without_a_feasible_test_gets_the_stances_its_screen_passes():
    """``screen_only``: the candidates of an action whose exact check accepts every stance
    the screen passes, field for field, and their feasibility is ``Feasibility(True)``."""
    scene = scene_from_dict(sb.open_table_scene(observer_xy=(2.0, 2.5)))
    t = scene.target.position[:2]
    probe = find_placements(scene, ReachLimited())
    c0 = next(c for c in probe.candidates if c.rotation_deg == 0.0)
    bearing = math.degrees(math.atan2(*(c0.position - t)[::-1])) + 2.0
    only, yes = find_placements(scene, ScreenOnly(bearing, 40.0)), find_placements(scene, ScreenThenYes(bearing, 40.0))
    assert 0 < len(only.candidates) < 72 and only.rejection_counts().get("action", 0) > 0
    assert isinstance(ScreenOnly(bearing, 40.0), ActionModel)
    key = lambda c: (c.rotation_deg, c.cost, tuple(c.position), c.heading, c.perturbation, c.feasibility)
    assert [key(c) for c in only.candidates] == [key(c) for c in yes.candidates]
    assert [(x.rotation_deg, x.reason, x.detail) for x in only.rejected] == \
        [(x.rotation_deg, x.reason, x.detail) for x in yes.rejected]
    assert all(c.feasibility == Feasibility(True) for c in only.candidates)


def test_action_feasibility_rejections_carry_the_reason():
    _, r = run(sb.open_table_scene(observer_xy=(2.0, 2.5)), ReachLimited(cone_deg=25.0))
    act = [x for x in r.rejected if x.reason == "action"]
    assert act and all(x.detail.endswith("deg off the body axis") for x in act)
    assert r.ok


def test_unreachable_placements_and_the_failure_summary():
    objs = sb.walls_objects((-5, -5), (5, 5)) + sb.walls_objects((-1.6, -1.6), (1.6, 1.6), prefix="pen")
    objs += [sb.table_object("table", (0, 0), (1.2, 0.8)), sb.box_object("fax", [-0.1, -0.15, 0.75], [0.1, 0.05, 0.85], walk="free")]
    data = sb.scene_dict(objs, target=("fax", (0, -0.05, 0.8)), observer=("viewer", (3.5, 3.5, 1.6)), demonstrator=((-4, -4), 45))
    scene, r = run(data)
    assert not r.ok and r.best is None
    counts = r.rejection_counts()
    assert counts.get("unreachable", 0) > 0 and sum(counts.values()) == 72
    assert all(x.detail == "not connected to the start with enough clearance" for x in r.rejected if x.reason == "unreachable")
    msg = r.failure_summary()
    assert msg.startswith("no valid placement among 72 orientations: ") and f"{counts['unreachable']} unreachable" in msg
    with pytest.raises(PlacementError, match="no valid placement among 72"):
        r.require_best()


def test_reachability_precheck_says_no_only_when_every_orientation_is_unreachable():
    """``may_reach_placements`` is the pipeline's cheap test before a search with a wider
    tracking margin: False must mean the search finds every orientation unreachable (it is
    skipped), and wherever the search finds a valid placement it must say True."""
    objs = sb.walls_objects((-5, -5), (5, 5)) + sb.walls_objects((-1.6, -1.6), (1.6, 1.6), prefix="pen")
    objs += [sb.table_object("table", (0, 0), (1.2, 0.8)), sb.box_object("fax", [-0.1, -0.15, 0.75], [0.1, 0.05, 0.85], walk="free")]
    pen = sb.scene_dict(objs, target=("fax", (0, -0.05, 0.8)), observer=("viewer", (3.5, 3.5, 1.6)), demonstrator=((-4, -4), 45))
    rooms = [pen, sb.open_table_scene(observer_xy=(2.0, 2.5))]
    rooms += [sb.random_room_scene(seed=s, vary_task=True) for s in range(2)]
    said_no = 0
    for data in rooms:
        scene = scene_from_dict(data)
        for radius in (0.25, 0.35, 0.45):
            opt = PlacementOptions(body=replace(PlacementOptions().body, radius=radius))
            grid = nav_grid_for_scene(scene, radius)
            field = reach_from(grid, scene.demonstrator.position)
            if not field.ok:
                continue
            r = find_placements(scene, ReachLimited(), grid, field, opt)
            if not may_reach_placements(scene, ReachLimited(), field, opt):
                said_no += 1
                assert not r.ok and r.rejection_counts().get("unreachable", 0) > 0
                assert all(x.reason != "unreachable" or x.detail == "not connected to the start with enough clearance"
                           for x in r.rejected)
    assert said_no >= 1          # the pen at least: the start cannot reach the table


def test_stop_after_k_valid():
    act = ReachLimited()
    _, r = run(sb.open_table_scene(observer_xy=(2.0, 2.5)), act, stop_after=5)
    assert 5 <= len(r.candidates) < 72
    assert len(r.candidates) + len(r.rejected) < 72
    tested = sorted(abs(c.rotation_deg) for c in r.candidates)
    assert tested[0] == 0.0  # nearest orientations first


def test_path_length_term_prefers_closer_spots():
    data = sb.open_table_scene(observer_xy=(0.0, 3.0), start=((-4.0, 2.0), 0.0))
    _, r0 = run(data)
    _, r1 = run(data, weights=PlacementWeights(path=1.0))
    assert r1.best.path_length < r0.best.path_length
    for c in r1.candidates:
        assert_allclose(c.cost, 4 * c.e_vis + c.e_neck + c.e_action + c.path_length)


def test_prebuilt_grid_and_field_give_the_same_result():
    data = sb.open_table_scene(observer_xy=(2.0, 2.5))
    scene = scene_from_dict(data)
    grid = nav_grid_for_scene(scene)
    field = reach_from(grid, scene.demonstrator.position)
    a = find_placements(scene, ReachLimited(), grid, field)
    b = find_placements(scene, ReachLimited())
    assert [c.rotation_deg for c in a.candidates] == [c.rotation_deg for c in b.candidates]
    assert "grid" not in a.timings_ms and "grid" in b.timings_ms


# ---------------------------------------------------------------- bad input


def test_bad_input_gives_clear_errors():
    base = sb.open_table_scene(observer_xy=(2.0, 2.5))

    def err(mutate):
        d = sb.open_table_scene(observer_xy=(2.0, 2.5))
        mutate(d)
        with pytest.raises(PlacementError) as ei:
            find_placements(scene_from_dict(d), ReachLimited())
        return str(ei.value)

    assert err(lambda d: d["target"].__setitem__("position", [0.3, 0.0, 0.73])) == "target 'fax': inside obstacle table"
    assert err(lambda d: d["objects"].append(sb.box_object("cabinet", [1.5, 2.0, 0], [2.5, 3.0, 2.0]))) == "observer 'viewer': eye inside obstacle cabinet"
    assert err(lambda d: d["demonstrator"].__setitem__("position", [0.0, -0.3])).startswith("demonstrator start: start position is in collision")
    assert err(lambda d: d["target"].__setitem__("position", [0.0, 0.0, -0.5])).startswith("target 'fax': below the floor")
    assert err(lambda d: d.pop("observer")) == "observer: missing from the scene"
    assert err(lambda d: d["observer"].__setitem__("eye", [0.0, -0.05, 0.82])) == \
        "observer 'viewer': eye coincident with target 'fax' (0.020 m apart)"
    assert err(lambda d: d.__setitem__("floor_z", 1.0)) == "target 'fax': below the floor (z 0.80 < floor_z 1.00)"
    # a floor entirely covered by a low platform: nowhere to stand
    d = sb.scene_dict([sb.box_object("platform", [-3, -3, 0], [3, 3, 0.3])], target=("t", (0, 0, 1.0)),
                      observer=("o", (2, 2, 1.6)), demonstrator=((-2, -2), 0))
    scene = scene_from_dict(d)
    with pytest.raises(PlacementError, match="^no floor: no walkable floor area"):
        find_placements(scene, ReachLimited(), grid=nav_grid_for_scene(scene, margin=0.0))

    class Broken(ReachLimited):
        def preferred_distance(self, t):
            return float("nan")

    with pytest.raises(PlacementError, match="preferred distance must be a positive number"):
        find_placements(scene_from_dict(base), Broken())


def test_action_protocol_and_stance():
    assert isinstance(ReachLimited(), ActionModel)
    s = Stance(np.array([1.0, 2.0]), 0.5)
    assert ReachLimited().feasible(s, np.array([1.5, 2.0, 0.8]), None).ok
    assert isinstance(PlacementFrame(np.zeros(2), 0.0, "start").rotated(90).z_heading, float)


def test_search_builds_candidates_as_their_constructor_does():
    """The search packs its results with a fast maker (one dict update, not one
    ``object.__setattr__`` per field): the same fields and values as the dataclass
    constructor, still frozen, and a missing or unknown field is an error."""
    import dataclasses

    from place_addon.core import placement as pl

    values = {f.name: float(i) for i, f in enumerate(dataclasses.fields(pl.Candidate))}
    made, built = pl._new_candidate(**values), pl.Candidate(**values)
    assert made.__dict__ == built.__dict__ and made == built and hash(made) == hash(built)
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.cost = 0.0
    with pytest.raises(TypeError, match="ObserverTerms: expected the fields"):
        pl._new_observer_terms(name="viewer", importance=1.0)
    misspelt = dict(values)
    misspelt["costs"] = misspelt.pop("cost")
    with pytest.raises(TypeError, match="Candidate: expected the fields"):
        pl._new_candidate(**misspelt)
