"""The action's cheap batched screen (``BlendedAction.screen``) against the full check.

The placement search judges every candidate with the screen and leaves the exact
synthesis (inverse blending + avoidance, ~0.15 s per stance) to the pipeline in rank
order, so the screen must never reject what the full check accepts, and should agree
with it on most stances.
"""
import math
import os
import re

import numpy as np
import pytest

from place_addon.core import scene_builders as sb
from place_addon.core import geometry
from place_addon.core.action import _BODY_HEADING, BlendedAction, _grouped_queries, _scene_triangles, _segments_distance_small, _triangle_boxes
from place_addon.core.builtin_library import load_builtin_library
from place_addon.core.placement import Feasibility, Stance, find_placements
from place_addon.core.scene import load_scene, scene_from_dict

SAMPLES = os.path.join(os.path.dirname(__file__), "..", "..", "sample_scenes")


@pytest.fixture(scope="module")
def pointing():
    return BlendedAction.from_library(load_builtin_library())


def _compare(pointing, seed, n, spread):
    """Screen and full check on n seeded stances per sample scene, 0.4-1.6 m from the
    target, body heading within ``spread`` radians of facing it."""
    rng = np.random.default_rng(seed)
    out = []
    for name in ("living_room", "narrow_passage", "arm_obstacle", "short_range"):
        scene = load_scene(os.path.join(SAMPLES, f"{name}.json"))
        tgt = scene.target.position
        d = rng.uniform(0.4, 1.6, n)
        ang = rng.uniform(-np.pi, np.pi, n)
        pos = tgt[:2] + d[:, None] * np.c_[np.cos(ang), np.sin(ang)]
        head = ang + math.pi + rng.uniform(-spread, spread, n)
        scr = pointing.screen(pos, head, tgt, scene)
        assert len(scr.reason) == n and all((r == "") == ok for r, ok in zip(scr.reason, scr.ok))
        for i in range(n):
            full = pointing.feasible(Stance(pos[i], head[i]), tgt, scene)
            out.append((bool(scr.ok[i]), full.ok, scr.reason[i], full.reason))
    return out


def _outside_deg(reason):
    m = re.search(r"is (\d+)° outside the examples' strokes", reason)
    return int(m.group(1)) if m else None


def test_screen_agrees_with_the_full_feasibility_check(pointing):
    """Placement-like stances (the target within 70° of the body heading) and, for reach,
    stances facing anywhere. Measured: 38 of 40 and 24 of 24 agree; the screen never
    rejects what the full check accepts. What it passes and the full check rejects:
    collisions during the gesture that avoidance could not clear (here a finger at the
    stroke 1–2 cm from the target's own object) or a limb through a surface that the
    screen's approximate gesture misses, and targets at most 30° (``screen_margin_deg``)
    outside the examples' strokes, where inverse blending sometimes reaches (up to 26°
    measured) and sometimes not."""
    front = _compare(pointing, 11, 10, 1.2)
    anywhere = _compare(pointing, 12, 6, math.pi)
    for sample, rate in ((front, 0.9), (anywhere, 0.7)):
        ok_screen = np.array([o[0] for o in sample])
        ok_full = np.array([o[1] for o in sample])
        assert 4 <= (~ok_full).sum() <= len(sample) - 4  # both verdicts occur
        assert not np.any(~ok_screen & ok_full), [o for o in sample if not o[0] and o[1]]
        assert (ok_screen == ok_full).mean() >= rate
        for s, f, _, why in sample:
            if s and not f:
                out = _outside_deg(why)
                assert ("cannot avoid" in why or "deformation" in why or "passes through" in why
                        or (out is not None and out <= 30)), why
    reasons = {o[2].split(":")[0] for o in front + anywhere if not o[0]}
    assert reasons <= {"target out of reach", "arm rest pose too close to the scene",
                       "pointing arm passes through the scene", "stroke pose too close to the scene",
                       "gesture passes through the scene"}
    assert "target out of reach" in reasons and "arm rest pose too close to the scene" in reasons


def test_screen_distances_are_the_exact_mesh_distances():
    """The box-filtered brute force used by the screen equals the scene BVH's exact
    segment distance (within the cap, inf beyond)."""
    scene = load_scene(os.path.join(SAMPLES, "living_room.json"))
    bvh = scene.all_bvh[0]
    rng = np.random.default_rng(3)
    p0 = rng.uniform([0, 0, 0], [6, 5, 2], (300, 3))
    p1 = p0 + rng.normal(scale=0.4, size=(300, 3))
    cap = rng.uniform(0.01, 0.3, 300)
    got = _segments_distance_small(p0, p1, cap, _scene_triangles(scene))
    want = bvh.segments_distance(p0, p1, cap)
    assert np.isfinite(got).sum() > 50
    assert np.array_equal(np.isfinite(got), np.isfinite(want))
    fin = np.isfinite(want)
    assert np.allclose(got[fin], want[fin], atol=1e-12)


def _arm_like_groups(scene, seed, groups, poses):
    """Random walks near the target: per group ``poses`` bundles of 3 consecutive segments."""
    rng = np.random.default_rng(seed)
    starts = scene.target.position + rng.uniform(-1.2, 1.2, (groups, 3)) * [1.0, 1.0, 0.6]
    walk = starts[:, None] + np.cumsum(rng.normal(scale=0.12, size=(groups, 3 * poses + 1, 3)), axis=1)
    return walk[:, :-1].reshape(-1, 3, 3), walk[:, 1:].reshape(-1, 3, 3)


def test_screen_grouped_query_is_the_brute_force_one():
    """The screen's grouped query (group boxes, then segment and bundle boxes, then a plane
    test) finds exactly the segments that meet a triangle of the scene (brute force over every
    pair), and gives the scene BVH's exact distances within the caps (inf beyond), for groups
    of arm-like segments (random walks near the target) of different sizes."""
    scene = load_scene(os.path.join(SAMPLES, "living_room.json"))
    x0, x1 = _arm_like_groups(scene, 4, 41, 4)                       # 41 groups of 4 bundles
    x_start = np.r_[0, np.cumsum(np.r_[np.full(40, 4), 4])]
    d0, d1 = x0.reshape(-1, 3)[:-3], x1.reshape(-1, 3)[:-3]           # 41 groups, the last of 9
    d_start = np.r_[np.arange(41) * 12, len(d0)]
    cap = np.random.default_rng(5).uniform(0.01, 0.3, len(d0))
    owner = np.repeat(np.arange(41), np.diff(d_start))
    lo, hi = np.minimum(d0, d1) - cap[:, None], np.maximum(d0, d1) + cap[:, None]
    d_box = (np.array([lo[owner == g].min(axis=0) for g in range(41)]),
             np.array([hi[owner == g].max(axis=0) for g in range(41)]))
    x_box = (np.minimum(x0, x1).reshape(41, -1, 3).min(axis=1), np.maximum(x0, x1).reshape(41, -1, 3).max(axis=1))
    dist, cross = _grouped_queries(d_box, d0, d1, cap, d_start, x_box, x0, x1, x_start, _triangle_boxes(scene))
    t = np.concatenate([o.vertices[o.triangles] for o in scene.objects])
    p0, p1 = x0.reshape(-1, 3), x1.reshape(-1, 3)
    want, _ = geometry.segment_triangle_intersect(p0[:, None], p1[:, None], t[None, :, 0], t[None, :, 1],
                                                  t[None, :, 2])
    assert 10 <= cross.sum() < len(cross) and np.array_equal(cross, want.any(axis=1))
    want = scene.all_bvh[0].segments_distance(d0, d1, cap)
    assert np.isfinite(dist).sum() > 50 and np.array_equal(np.isfinite(dist), np.isfinite(want))
    assert np.allclose(dist[np.isfinite(want)], want[np.isfinite(want)], atol=1e-12)


class _ScreenedPointing:
    """The pipeline's ranking use of the action: its screen, no exact synthesis."""

    def __init__(self, action):
        self.action = action

    def preferred_distance(self, target_xyz):
        return 1.0

    def screen(self, positions, headings, target_xyz, scene):
        return self.action.screen(positions, headings, target_xyz, scene)

    def feasible(self, stance, target_xyz, scene):
        return Feasibility(True)


def test_search_rejects_what_the_screen_rejects_and_counts_why(pointing):
    """A target 3.2 m up, over an open floor: out of the pointing examples' reach from
    every orientation (the full check agrees on the model's first stance); the search
    says so, with the count. At table height the same search finds placements."""
    data = sb.open_table_scene()
    data["objects"] = [o for o in data["objects"] if o["name"] != "table"]
    data["target"]["position"] = [0.0, 0.0, 3.2]
    scene = scene_from_dict(data)
    r = find_placements(scene, _ScreenedPointing(pointing))
    assert not r.ok
    assert r.rejection_counts() == {"action": 72}
    assert r.failure_summary() == ("no valid placement among 72 orientations: "
                                   "72 action (target out of reach for 72)")
    first = r.rejected[0]
    assert not pointing.feasible(Stance(first.position, first.heading), scene.target.position, scene).ok
    data["target"]["position"] = [0.0, 0.0, 0.8]
    r2 = find_placements(scene_from_dict(data), _ScreenedPointing(pointing))
    assert r2.ok and r2.rejection_counts().get("action", 0) == 0


def test_search_steps_back_where_the_gesture_would_rise_through_the_table(pointing):
    """Seeded random room 18 (varied task layout): the target stands 1.15 m high beyond a
    table edge. Without the gesture check every one of the first eight candidates stood
    where the rising arm passes through the table top (all infeasible: the room had no
    demonstration). The screen now flags those stances as colliding, the search moves them
    back (distance perturbation) or drops them, and the first six are feasible."""
    scene = scene_from_dict(sb.random_room_scene(seed=18, vary_task=True))
    r = find_placements(scene, _ScreenedPointing(pointing))
    first = r.candidates[:6]
    assert len(first) == 6
    assert all(pointing.feasible(c.stance, scene.target.position, scene).ok for c in first)
    assert any(c.perturbation[1] > 0.0 for c in first)
    assert r.rejection_counts().get("action", 0) >= 1


def test_touching_the_screen_leaves_the_finger_on_the_surface():
    """Touching a point on a cabinet's front: the finger is meant to reach the surface at the
    stroke, so the screen's stroke-pose test leaves it out (as the synthesis does). Here the
    approximate stroke pose has the finger through the face (−1.2 cm); the screen passes and
    the full check's only objection is coverage (the point is nearer the shoulder than the
    examples reach), not a collision."""
    touch = BlendedAction.from_library(load_builtin_library(), mode="touch", hand="right")
    cabinet = sb.mesh_object("cabinet", sb.box_mesh([-0.6, -1.05, 0.0], [0.3, -0.65, 1.8]))
    scene = scene_from_dict(sb.scene_dict([cabinet]))
    stance, target = Stance(np.array([0.0, 0.0]), -0.5 * math.pi), np.array([-0.2, -0.65, 1.2])
    scr = touch.screen(stance.position[None], [stance.heading], target, scene)
    assert scr.ok[0], scr.reason[0]
    full = touch.feasible(stance, target, scene)
    assert not full.ok and "coverage" in full.reason and "cannot avoid" not in full.reason


def test_screen_with_both_hands_is_each_hand_screened_alone(pointing):
    """The "auto" screen judges each stance's second hand in the first hand's round where the
    first hand may collide (its arm has pairs left for the exact kernels): its answers must
    be those of screening each hand alone, combined in the hands' order (a stance passes when
    either hand does; a failing one reports its first hand's collision and reason).  Arm
    obstacle, stances all around the target: both hands take turns first, and the first hand
    is rejected by collisions where the other one passes (measured: 30 first-hand collisions,
    25 of them passed by the other hand, 5 stances failing)."""
    scene = load_scene(os.path.join(SAMPLES, "arm_obstacle.json"))
    tgt = scene.target.position
    rng = np.random.default_rng(5)
    n = 120
    d = rng.uniform(0.6, 1.3, n)
    ang = rng.uniform(-np.pi, np.pi, n)
    pos = tgt[:2] + d[:, None] * np.c_[np.cos(ang), np.sin(ang)]
    head = ang + math.pi + rng.uniform(-1.2, 1.2, n)
    both = pointing.screen(pos, head, tgt, scene)
    alone = {h: BlendedAction(pointing.clusters, hand=h).screen(pos, head, tgt, scene) for h in ("right", "left")}
    # the auto order: the hand on the target's side first (body frame +X is the left side)
    first = np.array([pointing._hand_order(pointing._to_body(tgt, pos[i], head[i] - _BODY_HEADING, scene.floor_z))[0]
                      for i in range(n)])
    assert {"right", "left"} <= set(first)
    np.testing.assert_array_equal(both.ok, alone["right"].ok | alone["left"].ok)
    for i in range(n):
        if not both.ok[i]:
            assert (both.collides[i], both.reason[i]) == (alone[first[i]].collides[i], alone[first[i]].reason[i])
    rescued = np.array([not alone[f].ok[i] and alone[f].collides[i] and both.ok[i] for i, f in enumerate(first)])
    assert rescued.sum() >= 10 and (~both.ok).sum() >= 1
