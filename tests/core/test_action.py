"""Action synthesis (paper §6): inverse blending of the built-in pointing cluster, coverage,
touching, collision avoidance in blending space and the feasibility query for placement.

Every measurement here is taken on the synthesized clip itself (forward kinematics of the
output) and, for clearance, with a brute-force distance computation over the scene's
triangles that does not go through the action module or the BVH.
"""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from numpy.testing import assert_allclose

from place_addon.core import geometry, quat
from place_addon.core import scene_builders as sb
from place_addon.core.action import (ActionSettings, BlendedAction, _Obstacles, _obstacles_for,
                                     clusters_from_library, pointing_error_deg)
from place_addon.core.builtin_library import load_builtin_library
from place_addon.core.humanoid import ROLES
from place_addon.core.library import MotionLibrary
from place_addon.core.placement import ActionModel, Stance
from place_addon.core.scene import load_scene, scene_from_dict
from sample_scenes import fig20_lamp

# Capsule radii of the arm (shoulder→elbow, elbow→wrist, wrist→index knuckle, finger),
# restated here so the clearance test does not trust the module's own table.
CAPSULES = (("RightArm", "RightForeArm", 0.05), ("RightForeArm", "RightHand", 0.045),
            ("RightHand", "RightHandIndex1", 0.035), ("RightHandIndex1", "RightHandIndexTip", 0.012))


@pytest.fixture(scope="module")
def library():
    return load_builtin_library()


@pytest.fixture(scope="module")
def pointing(library):
    return BlendedAction.from_library(library)


def _stroke_points(result, side="Right"):
    pos, _ = result.clip.fk()
    sk = result.clip.skeleton
    f = result.stroke_frame
    return (pos[f, sk.index(side + "Hand")], pos[f, sk.index(side + "HandIndexTip")])


def _target_around(stance, distance, height, azimuth_deg):
    """World point at ``distance`` (floor) and ``azimuth`` (CCW from the facing) from a stance."""
    a = stance.heading + math.radians(azimuth_deg)
    return np.array([stance.position[0] + distance * math.cos(a),
                     stance.position[1] + distance * math.sin(a), height])


def _brute_clearance(clip, scene, side="Right"):
    """Per-frame min(distance(capsule axis, triangles) − radius), brute force over all triangles."""
    pos, _ = clip.fk()
    sk = clip.skeleton
    tris = np.concatenate([o.vertices[o.triangles] for o in scene.objects])
    out = np.full(clip.n_frames, np.inf)
    for a, b, r in CAPSULES:
        p0 = pos[:, sk.index(a.replace("Right", side))][:, None]
        p1 = pos[:, sk.index(b.replace("Right", side))][:, None]
        d = geometry.segment_triangle_distance(p0, p1, tris[None, :, 0], tris[None, :, 1],
                                               tris[None, :, 2]).min(axis=1)
        out = np.minimum(out, d - r)
    return out


def _lamp_scene():
    """Fig. 20 in spirit: a floor lamp right-front of the body, in the arm's way up and down."""
    return scene_from_dict(fig20_lamp.scene_dict())


LAMP_STANCE = fig20_lamp.stance()                  # at the origin, facing −Y
LAMP_TARGET = np.array(fig20_lamp.TARGET)          # beyond the lamp, right-front


# -- the cluster and its alignment -----------------------------------------------------------

def test_cluster_alignment_keeps_each_example_stroke(library, pointing):
    cl = pointing.clusters["right"]
    clips = [c for c in library.category("action:point") if c.meta["hand"] == "right"]
    assert cl.n_examples == len(clips) >= 12
    # A one-hot blend at the common stroke frame is that example's own stroke pose.
    for k, c in enumerate(clips):
        w = np.zeros(cl.n_examples)
        w[k] = 1.0
        blended = cl.blend(w)
        pos_b, _ = blended.fk()
        pos_e, _ = c.clip.fk()
        sk = c.clip.skeleton
        tip, wrist = sk.index(ROLES["right_index_tip"]), sk.index(ROLES["right_wrist"])
        f = int(c.meta["stroke_frame"])
        # Both in their own body frame: compare the wrist → tip ray and the tip's height.
        ray_b = pos_b[cl.stroke_frame, tip] - pos_b[cl.stroke_frame, wrist]
        ray_e = pos_e[f, tip] - pos_e[f, wrist]
        assert_allclose(np.linalg.norm(ray_b), np.linalg.norm(ray_e), atol=1e-6)
        assert_allclose(pos_b[cl.stroke_frame, tip, 2], pos_e[f, tip, 2], atol=1e-4)
        # The example's recorded pointing target is still addressed after alignment.
        target = np.asarray(c.meta["target"], float)
        xy, h = c.clip.floor_trajectory()
        yaw = -0.5 * math.pi - h[int(c.meta["gesture_start_frame"])]
        start_xy = xy[int(c.meta["gesture_start_frame"])]
        target_b = quat.rotate(quat.from_yaw(yaw), target - np.r_[start_xy, 0.0])
        err = pointing_error_deg(pos_b[cl.stroke_frame, wrist], pos_b[cl.stroke_frame, tip], target_b)
        assert err <= float(c.meta["pointing_error_deg"]) + 0.05
    # Key frames: gesture start at 0, stroke, end of hold, gesture end last.
    assert cl.key_frames[0] == 0 and cl.key_frames[-1] == cl.n_frames - 1
    assert 0 < cl.stroke_frame < cl.stroke_end_frame < cl.n_frames - 1


def test_action_model_protocol_and_stance_frame(pointing):
    assert isinstance(pointing, ActionModel)
    stance = Stance(np.array([2.0, -1.0]), 0.7)
    r = pointing.synthesize(stance, _target_around(stance, 1.5, 1.0, -30.0))
    xy, heading = r.clip.floor_trajectory()
    assert_allclose(xy[0], stance.position, atol=1e-9)
    assert_allclose(math.remainder(heading[0] - stance.heading, 2 * math.pi), 0.0, atol=1e-9)
    assert r.hand == "right" and r.stroke_time == pytest.approx(r.stroke_frame / r.clip.fps)


# -- inverse blending precision --------------------------------------------------------------

def test_pointing_error_over_a_seeded_grid(pointing):
    rng = np.random.default_rng(20240601)
    n = 300
    errs, covered = [], []
    for _ in range(n):
        stance = Stance(rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi))
        target = _target_around(stance, rng.uniform(0.5, 3.0), rng.uniform(0.0, 2.0),
                                rng.uniform(-90.0, 90.0))
        r = pointing.synthesize(stance, target)
        side = "Right" if r.hand == "right" else "Left"
        wrist, tip = _stroke_points(r, side)
        err = float(pointing_error_deg(wrist, tip, target))     # measured on the clip's FK
        assert_allclose(err, r.residual_deg, atol=1e-6)
        errs.append(err)
        covered.append(r.covered)
    errs, covered = np.array(errs), np.array(covered)
    inside = errs[covered]
    print(f"\npointing error over {covered.sum()} of {n} grid targets inside coverage: "
          f"mean {inside.mean():.4f}°, p95 {np.percentile(inside, 95):.4f}°, max {inside.max():.4f}°"
          f"; outside coverage ({(~covered).sum()}): max {errs[~covered].max(initial=0.0):.3f}°")
    assert covered.sum() >= 200
    assert inside.max() <= 2.0
    assert np.percentile(inside, 95) <= 0.5


def test_out_of_coverage_degrades_gracefully(library):
    act = BlendedAction.from_library(library, hand="right")
    cl = act.clusters["right"]
    stance = Stance(np.array([0.0, 0.0]), 0.0)
    # Per joint, the largest rotation away from identity any example shows over its gesture.
    example_angle = quat.angle(cl.rotations, quat.identity(cl.rotations.shape[:-1])).max(axis=(0, 1))
    for target in (_target_around(stance, 1.5, 1.2, 180.0),        # behind the back
                   _target_around(stance, 2.5, 0.1, 180.0),        # behind, on the floor
                   np.array([0.05, 0.0, 3.5])):                      # straight overhead
        r = act.synthesize(stance, target)
        assert not r.covered and not r.within_tolerance and not r.feasible
        assert "coverage" in r.reason
        wrist, tip = _stroke_points(r)
        assert_allclose(pointing_error_deg(wrist, tip, target), r.residual_deg, atol=1e-6)
        assert r.residual_deg > 2.0 and np.isfinite(r.residual_deg)
        rot = r.clip.rotations
        assert np.all(np.isfinite(rot)) and np.all(np.isfinite(r.clip.root_translation))
        assert_allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-9)
        # A blend of natural examples: no joint (the root's heading aside) turns further
        # from identity than the examples do, within 2°.
        ang = quat.angle(rot[:, 1:], quat.identity(rot[:, 1:].shape[:-1])).max(axis=0)
        assert np.all(ang <= example_angle[1:] + math.radians(2.0))
        w = r.weights
        assert_allclose(w.sum(axis=1), 1.0, atol=1e-9)
        assert w.min() >= -act.settings.weight_margin - 1e-9
        assert w.max() <= 1.0 + act.settings.weight_margin + 1e-9


def test_inside_coverage_joints_stay_in_the_examples_range(pointing):
    rng = np.random.default_rng(11)
    stance = Stance(np.array([0.0, 0.0]), -0.5 * math.pi)
    limits = {h: quat.angle(c.rotations, quat.identity(c.rotations.shape[:-1])).max(axis=(0, 1))
              for h, c in pointing.clusters.items()}
    negative = []
    for _ in range(40):
        target = _target_around(stance, rng.uniform(0.5, 3.0), rng.uniform(0.0, 2.0),
                                rng.uniform(-90.0, 90.0))
        r = pointing.synthesize(stance, target)
        rot = r.clip.rotations[:, 1:]
        ang = quat.angle(rot, quat.identity(rot.shape[:-1])).max(axis=0)
        assert np.all(ang <= limits[r.hand][1:] + math.radians(2.0))
        w = r.weights[r.stroke_frame]
        negative.append(-np.minimum(w, 0.0).sum())
        assert negative[-1] <= pointing.settings.negative_budget + 1e-3
    assert np.median(negative) <= 0.1     # mostly convex blends


def test_touching_reaches_reachable_targets(library):
    act = BlendedAction.from_library(library, mode="touch", hand="right")
    cl = act.clusters["right"]
    rng = np.random.default_rng(7)
    stance = Stance(np.array([0.5, 0.3]), 1.1)
    yaw = stance.heading + 0.5 * math.pi
    dists = []
    for _ in range(12):
        # A reachable target: the fingertip of a random blend of three neighbouring examples.
        k = rng.choice(cl.n_examples, 3, replace=False)
        w = np.zeros(cl.n_examples)
        w[k] = rng.dirichlet(np.ones(3))
        tip_b = cl.arm_points(w[None], [cl.stroke_frame])[0, 4]
        target = quat.rotate(quat.from_yaw(yaw), tip_b) + np.r_[stance.position, 0.0]
        r = act.synthesize(stance, target)
        _, tip = _stroke_points(r)
        dists.append(float(np.linalg.norm(tip - target)))
        assert_allclose(dists[-1], r.fingertip_distance, atol=1e-9)
    print(f"\ntouching: fingertip distance mean {np.mean(dists) * 100:.3f} cm, "
          f"max {np.max(dists) * 100:.3f} cm")
    assert max(dists) <= 0.01
    # preferred_distance from arm reach: a target straight ahead of the shoulder at that
    # floor distance and shoulder height is touched.
    target_b = np.array([cl.shoulder[0], 0.0, cl.shoulder[2]])
    d = act.preferred_distance(np.array([0.0, 0.0, cl.shoulder[2]]))
    target_b[1] = -math.sqrt(d * d - cl.shoulder[0] ** 2)
    target = quat.rotate(quat.from_yaw(yaw), target_b) + np.r_[stance.position, 0.0]
    r = act.synthesize(stance, target)
    assert r.covered and r.fingertip_distance <= 0.02


def test_preferred_distance(library):
    lib = library
    assert BlendedAction.from_library(lib).preferred_distance(np.array([3.0, 1.0, 0.8])) == 1.0
    assert BlendedAction.from_library(lib, pointing_distance=1.4).preferred_distance(np.zeros(3)) == 1.4
    touch = BlendedAction.from_library(lib, mode="touch")
    low = touch.preferred_distance(np.array([0.0, 0.0, 0.5]))
    mid = touch.preferred_distance(np.array([0.0, 0.0, 1.4]))
    assert 0.2 <= low < mid < 1.0       # lower targets are touched from closer
    assert BlendedAction.from_library(lib, mode="touch", preferred_distance=0.4).preferred_distance(
        np.zeros(3)) == 0.4


def test_missing_hand_is_mirrored(library):
    right_only = MotionLibrary(library.skeleton, [
        c for c in library.clips if c.category == "action:point" and c.meta["hand"] == "right"])
    clusters = clusters_from_library(right_only)
    assert clusters["left"].mirrored_from_other_hand and not clusters["right"].mirrored_from_other_hand
    act = BlendedAction(clusters, hand="left")
    stance = Stance(np.array([0.0, 0.0]), -0.5 * math.pi)
    target = _target_around(stance, 1.2, 1.1, 40.0)
    r = act.synthesize(stance, target)
    wrist, tip = _stroke_points(r, "Left")
    assert r.hand == "left" and pointing_error_deg(wrist, tip, target) <= 2.0


# -- collision avoidance in blending space ------------------------------------------------------

def test_fig20_lamp_avoidance(library):
    scene = _lamp_scene()
    act = BlendedAction.from_library(library, hand="right")
    raw = act.synthesize(LAMP_STANCE, LAMP_TARGET, scene, avoid=False)
    depth = -_brute_clearance(raw.clip, scene).min()
    print(f"\nFig. 20 lamp: penetration without avoidance {depth * 100:.1f} cm")
    assert depth > 0.01 and not raw.feasible
    assert_allclose(raw.clearance_before, -depth, atol=1e-6)

    r = act.synthesize(LAMP_STANCE, LAMP_TARGET, scene)
    clear = _brute_clearance(r.clip, scene)
    wrist, tip = _stroke_points(r)
    err = float(pointing_error_deg(wrist, tip, LAMP_TARGET))
    d2 = np.abs(np.diff(r.weights, 2, axis=0)).max()
    print(f"with avoidance: min clearance {clear.min() * 100:.1f} cm, stroke error {err:.3f}°, "
          f"hold error {r.hold_error_deg:.3f}°, deformation {r.deformation * 100:.1f} cm, "
          f"{r.adjusted_frames} adjustments, {r.mesh_checks} mesh checks, max |Δ²w| {d2:.4f}")
    assert r.feasible, r.reason
    assert clear.min() >= 0.02
    assert_allclose(min(clear.min(), act.settings.clearance_cap), r.min_clearance, atol=1e-6)
    assert err <= 3.0 and r.hold_error_deg <= 3.0
    assert 0.0 < r.deformation <= act.settings.max_deformation
    assert r.mesh_checks > 0 and r.adjusted_frames > 0
    # The weight curve is smooth: bounded second difference (per frame²) …
    assert d2 <= 0.05
    # … because of the smoothing window: without it the same avoidance jumps.
    rough = BlendedAction.from_library(library, hand="right",
                                       settings=ActionSettings(smooth_window_s=1.0 / 30.0))
    r_rough = rough.synthesize(LAMP_STANCE, LAMP_TARGET, scene)
    assert np.abs(np.diff(r_rough.weights, 2, axis=0)).max() > 2.0 * d2


def _whole_scene_spheres(scene, spacing):
    """Sphere centres of the whole scene, restated: every triangle's barycentric grid (at most
    ``spacing`` along its longest edge), duplicates within a spacing/4 snapping cell dropped
    (the first in triangle order kept)."""
    pts = []
    for a, b, c in np.concatenate([o.vertices[o.triangles] for o in scene.objects]):
        n = max(1, math.ceil(max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c))
                             / spacing))
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        pts.append(a + (i[keep] / n)[:, None] * (b - a) + (j[keep] / n)[:, None] * (c - a))
    p = np.concatenate(pts)
    _, first = np.unique(np.round(p / (0.25 * spacing)).astype(np.int64), axis=0, return_index=True)
    return p[np.sort(first)]


def _sorted_rows(x):
    return x[np.lexsort(x.T[::-1])]


def test_spheres_sampled_where_the_arm_comes_match_the_whole_scene():
    # The short-range room: walls and floor of ~250k spheres; blocks are sampled on demand.
    scene = load_scene("sample_scenes/short_range.json")
    spacing = ActionSettings().sphere_spacing
    whole = _whole_scene_spheres(scene, spacing)
    whole_tree = cKDTree(whole)
    obs = _obstacles_for(scene, spacing)
    rng = np.random.default_rng(7)
    reach = 0.2
    for _ in range(6):
        # A cloud of arm-sized extent around some surface point, queried as the avoidance does.
        pts = whole[rng.integers(len(whole))] + rng.normal(0.0, 0.3, (200, 3))
        spheres = obs.spheres_near(pts, reach)
        want = np.unique(np.concatenate([whole[l] for l in whole_tree.query_ball_point(pts, reach)]
                                        + [np.zeros((0, 3))]), axis=0)
        got = (np.unique(np.concatenate([spheres.centres[l] for l in spheres.tree.query_ball_point(pts, reach)]
                                        + [np.zeros((0, 3))]), axis=0)
               if spheres.tree is not None else np.zeros((0, 3)))
        assert len(want) and got.shape == want.shape and np.array_equal(got, want)
        # Every block sampled holds exactly the whole scene's spheres of its snapping cells.
        b0, b1 = spheres.box
        block = np.round(whole / (0.25 * spacing)).astype(np.int64) // _Obstacles._BLOCK
        inside = whole[np.all((block >= b0) & (block <= b1), axis=1)]
        assert np.array_equal(_sorted_rows(spheres.centres), _sorted_rows(inside))
    # One arm's reach in a fresh model samples a small part of the room.
    fresh = _Obstacles(scene, spacing)
    arm = np.array([0.0, 0.0, 1.2]) + rng.normal(0.0, 0.25, (40, 3))
    assert 0 < len(fresh.spheres_near(arm, reach).centres) < 0.1 * len(whole)


def test_deformation_bound_makes_the_action_infeasible(library):
    scene = _lamp_scene()
    tight = BlendedAction.from_library(library, hand="right", settings=ActionSettings(max_deformation=0.03))
    f = tight.feasible(LAMP_STANCE, LAMP_TARGET, scene)
    assert not f.ok and f.collides and "deformation" in f.reason


def test_target_behind_a_wall_is_infeasible(pointing):
    stance = Stance(np.array([1.0, 2.0]), 0.3)
    forward = np.array([math.cos(0.3), math.sin(0.3)])
    # A wall 0.4 m in front of the body, 3 m wide, 2.4 m high, perpendicular to the facing.
    verts, tris = sb.box_mesh([-0.05, -1.5, 0.0], [0.05, 1.5, 2.4])
    c, s = math.cos(0.3), math.sin(0.3)
    verts[:, :2] = verts[:, :2] @ np.array([[c, s], [-s, c]]) + stance.position + 0.45 * forward
    scene = scene_from_dict(sb.scene_dict([sb.mesh_object("wall", (verts, tris))]))
    target = _target_around(stance, 1.5, 1.2, 0.0)
    f = pointing.feasible(stance, target, scene)
    assert not f.ok and f.collides and "wall" in f.reason
    # The same stance and target with the wall far away are fine.
    verts2 = verts + np.array([20.0, 0.0, 0.0])
    far = scene_from_dict(sb.scene_dict([sb.mesh_object("wall", (verts2, tris))]))
    ok = pointing.feasible(stance, target, far)
    assert ok.ok and not ok.collides and ok.residual_deg <= 2.0


# -- hands, the stance alignment and limbs through surfaces ---------------------------------------

def test_auto_hand_prefers_the_other_hand_to_avoidance(library, pointing):
    """Fig. 20's lamp is in the right arm's way (the test above: it penetrates without
    avoidance). With ``hand="auto"`` the left hand, whose gesture clears the lamp as it is,
    points instead: no adjustment, no deformation, full clearance, on target."""
    scene = _lamp_scene()
    right = BlendedAction.from_library(library, hand="right").synthesize(LAMP_STANCE, LAMP_TARGET, scene,
                                                                          avoid=False)
    assert right.clearance_before < pointing.settings.clearance_goal
    r = pointing.synthesize(LAMP_STANCE, LAMP_TARGET, scene)
    assert r.hand == "left" and r.feasible, r.reason
    assert r.adjusted_frames == 0 and r.deformation == 0.0
    assert _brute_clearance(r.clip, scene, "Left").min() >= pointing.settings.clearance_goal - 1e-9
    wrist, tip = _stroke_points(r, "Left")
    assert float(pointing_error_deg(wrist, tip, LAMP_TARGET)) <= 2.0


def test_align_moves_each_hand_to_its_own_stance(pointing):
    """``synthesize(..., align=f)`` asks ``f`` for the stance of the hand it synthesises, with
    that hand's stroke weights, and synthesises there: the same action as asked for at that
    stance directly (the pipeline aligns on the walk's end this way, for either hand)."""
    stance = Stance(np.array([1.0, 2.0]), 0.4)
    target = _target_around(stance, 1.4, 1.1, 35.0)           # on the left: the left hand
    asked = []

    def align(cl, w):
        asked.append((cl.hand, np.asarray(w).copy()))
        return stance.position[0] + 0.05, stance.position[1] - 0.03, stance.heading + 0.02

    r = pointing.synthesize(stance, target, align=align)
    assert [h for h, _ in asked] == [r.hand] == ["left"]
    assert asked[0][1].sum() == pytest.approx(1.0)
    direct = pointing.synthesize(Stance(np.array([1.05, 1.97]), 0.42), target)
    assert_allclose(r.clip.root_translation, direct.clip.root_translation, atol=1e-4)
    assert_allclose(r.weights, direct.weights, atol=1e-3)
    assert r.residual_deg <= 0.05 and direct.residual_deg <= 0.05


def test_synthesis_reuses_a_solve_of_the_same_aligned_stance(pointing):
    """``solve(..., align=f)`` solves each hand where ``synthesize`` with the same ``f`` will;
    handed to ``synthesize`` as ``near`` from that stance, its weights are the synthesis's
    (no optimiser run: the result equals a synthesis solving afresh to 1e-9).  From another
    stance (a walk that did not arrive as planned) the synthesis solves again and is on
    target there, not at the stance ``near`` was solved for."""
    stance = Stance(np.array([1.0, 2.0]), 0.4)
    target = _target_around(stance, 1.4, 1.1, -30.0)

    def align(cl, w):
        return stance.position[0] + 0.004, stance.position[1] - 0.003, stance.heading + 0.002

    sol = pointing.solve(stance, target, align=align)
    fresh = pointing.synthesize(stance, target, align=align)
    runs, guesses = [], []
    solve_body, guess_weights = pointing._solve_body, pointing._guess_weights
    pointing._solve_body = lambda *a, **k: runs.append(1) or solve_body(*a, **k)
    pointing._guess_weights = lambda *a, **k: guesses.append(1) or guess_weights(*a, **k)
    try:
        reused = pointing.synthesize(stance, target, align=align, near=sol)
        assert runs == [] and guesses == []        # solve's initial guess placed the stance too
        moved = Stance(np.array([1.03, 2.0]), 0.4)
        elsewhere = pointing.synthesize(moved, target, near=sol)
        assert runs == [1]
        pointing.synthesize(moved, target, align=align, near=sol)
        assert guesses == [1]                      # another body-frame target: guessed afresh
    finally:
        del pointing._solve_body, pointing._guess_weights
    assert reused.hand == fresh.hand == sol.hand
    assert_allclose(reused.weights, fresh.weights, atol=1e-9)
    assert_allclose(reused.clip.rotations, fresh.clip.rotations, atol=1e-9)
    assert reused.residual_deg == pytest.approx(fresh.residual_deg, abs=1e-7)
    direct = pointing.synthesize(moved, target)
    assert_allclose(elsewhere.weights, direct.weights, atol=1e-12)
    assert elsewhere.residual_deg <= 0.1


def _table_top_scene():
    """A 4 cm table top at 1.05 m whose near edge is 0.2 m in front of a body at the origin
    facing −Y, on its right: the right arm rises through it."""
    top = sb.mesh_object("table", sb.box_mesh([-0.8, -1.0, 1.01], [0.4, -0.2, 1.05]))
    return scene_from_dict(sb.scene_dict([top]))


def test_an_arm_through_a_surface_is_infeasible_without_a_search(library):
    """Avoidance in blending space bends the arm around obstacles near it; a forearm that
    rises through a table top is reported at once, and the screen says the same. From 0.6 m
    further back the same gesture clears the table and both accept it."""
    scene = _table_top_scene()
    act = BlendedAction.from_library(library, hand="right")
    stance, target = Stance(np.array([0.0, 0.0]), -0.5 * math.pi), np.array([-0.3, -1.4, 1.2])
    raw = act.synthesize(stance, target, scene, avoid=False)
    # Independently: the forearm's axis meets one of the table's triangles on some frame.
    pos, _ = raw.clip.fk()
    sk = raw.clip.skeleton
    tris = np.concatenate([o.vertices[o.triangles] for o in scene.objects])
    hits, _ = geometry.segment_triangle_intersect(
        pos[:, sk.index("RightForeArm")][:, None], pos[:, sk.index("RightHand")][:, None],
        tris[None, :, 0], tris[None, :, 1], tris[None, :, 2])
    assert hits.any()
    r = act.synthesize(stance, target, scene)
    assert not r.feasible and "right forearm passes through 'table'" in r.reason, r.reason
    assert r.adjusted_frames == 0 and r.mesh_queries == 1
    scr = act.screen(stance.position[None], [stance.heading], target, scene)
    assert not scr.ok[0] and scr.collides[0]
    assert scr.reason[0].startswith("gesture passes through the scene: the right forearm")
    back = Stance(np.array([0.0, 0.6]), stance.heading)
    assert act.synthesize(back, target, scene).feasible
    assert act.screen(back.position[None], [back.heading], target, scene).ok[0]
