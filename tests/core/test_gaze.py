"""Gaze model (paper §8): Δt(φ), event timeline, declining durations, head limit, eye contact."""
import math

import numpy as np
import pytest

from place_addon.core import humanoid, quat
from place_addon.core.gaze import (GazeOptions, GazeTimeline, HeadLimit, apply_gaze, delta_t,
                                   gaze_durations, plan_gaze)
from place_addon.core.library import load_library
from place_addon.core.pipeline import BUILTIN_LIBRARY


def test_delta_t_is_the_saccade_lead_inside_the_field_of_view_and_grows_outside():
    o = GazeOptions()
    phis = np.linspace(0.0, 180.0, 91)
    d = np.array([delta_t(p, o) for p in phis])
    assert np.all(np.diff(d) <= 1e-12)                      # larger head rotation, earlier shift
    assert np.all(d[phis <= o.fov_deg] == pytest.approx(-o.saccade_s))
    out = phis > o.fov_deg
    assert np.all(d[out] < -o.saccade_s)
    assert delta_t(90.0, o) == pytest.approx(-o.saccade_s - (90.0 - o.fov_deg) / o.head_speed_deg_s)
    assert delta_t(-90.0, o) == delta_t(90.0, o)            # symmetric in the turn direction


def test_events_are_ordered_and_durations_decline_over_repetitions():
    tl = GazeTimeline(start=0.0, action_start=4.0, stroke=4.7, end=9.0, head_rotation_deg=70.0)
    prev = None
    for k in range(5):
        p = plan_gaze(tl, k)
        ev = p.events
        assert [e.kind for e in ev[:3]] == ["floor", "target", "observer"]
        assert ev[0].start == 0.0 and ev[-1].end == pytest.approx(9.0)
        for a, b in zip(ev, ev[1:]):
            assert a.end == pytest.approx(b.start) and a.kind != b.kind
        assert ev[1].start == pytest.approx(4.0)
        assert ev[2].start == pytest.approx(4.7 + p.delta_t) and ev[2].start < 4.7
        if prev is not None:
            assert p.observer_s <= prev.observer_s and p.target_s <= prev.target_s
            assert (p.observer_s < prev.observer_s) or p.observer_s == GazeOptions().min_observer_s
        prev = p
    o0, _ = gaze_durations(0)
    o3, _ = gaze_durations(3)
    assert o3 < o0


@pytest.fixture(scope="module")
def standing():
    lib = load_library(BUILTIN_LIBRARY)
    c = lib.category("idle")[0].clip[:120]
    return c


@pytest.mark.parametrize("observer_deg", [-100.0, -40.0, 10.0, 75.0, 130.0])
def test_eye_contact_at_the_stroke_with_the_head_within_its_limit(standing, observer_deg):
    rng = np.random.default_rng(int(observer_deg) + 500)
    clip = standing
    skel = clip.skeleton
    xy, h = clip.floor_trajectory()
    body = float(h[60])
    # Placement frame +Z: the body heading rotated by a little; the observer 2.5 m away.
    z_heading = body + rng.uniform(-0.2, 0.2)
    obs_h = body + math.radians(observer_deg)
    observer = np.r_[xy[60] + 2.5 * np.array([math.cos(obs_h), math.sin(obs_h)]), rng.uniform(1.1, 1.7)]
    target = np.r_[xy[60] + 0.9 * np.array([math.cos(body), math.sin(body)]), 0.8]
    phi = math.radians(0.6 * observer_deg)                  # model limit smaller than needed
    fps = clip.fps
    tl = GazeTimeline(0.0, 1.0, 60 / fps, clip.duration, abs(0.6 * observer_deg))
    plan = plan_gaze(tl, 0)
    res = apply_gaze(clip, plan, target, observer, humanoid.roles(), humanoid.role_forward_axes(),
                     HeadLimit(z_heading, phi), walk_end=1.0)
    out = res.clip
    pos, rot = out.fk()
    f = 60
    for eye in ("LeftEye", "RightEye"):
        j = skel.index(eye)
        g = quat.rotate(rot[f, j], np.array([0.0, -1.0, 0.0]))
        want = observer - pos[f, j]
        err = math.degrees(math.acos(np.clip(np.dot(g, want) / np.linalg.norm(want), -1, 1)))
        assert err < 2.0, (eye, err)
    head = skel.index("Head")
    hf = quat.rotate(rot[f, head], np.array([0.0, -1.0, 0.0]))
    yaw = math.degrees(math.atan2(math.sin(math.atan2(hf[1], hf[0]) - z_heading),
                                  math.cos(math.atan2(hf[1], hf[0]) - z_heading)))
    assert abs(yaw) <= abs(math.degrees(phi)) + 0.5
    assert res.head_yaw_from_z_deg[f] == pytest.approx(yaw, abs=1e-6)
    # Only the neck, head and eyes changed (quaternion components compared up to sign: arccos
    # in quat.angle resolves no better than ~2e-8 rad near 0, so it cannot tell unchanged).
    step = np.minimum(np.abs(out.rotations - clip.rotations), np.abs(out.rotations + clip.rotations))
    changed = np.flatnonzero(step.max(axis=(0, 2)) > 1e-12)
    assert set(skel.names[j] for j in changed) <= {"Neck", "Head", "LeftEye", "RightEye"}
    # Smooth: no jump in head orientation between frames beyond a fast head turn.
    step = np.degrees(quat.angle(rot[1:, head], rot[:-1, head]))
    assert step.max() < 400.0 / fps


def test_gaze_with_the_callers_fk_is_the_same_and_returns_the_new_clips_fk(standing):
    # The pipeline hands apply_gaze the clip's FK and measures the result from GazeResult.world.
    clip = standing
    xy, h = clip.floor_trajectory()
    target = np.r_[xy[60] + [0.9, 0.0], 0.8]
    observers = np.array([[xy[60, 0] + 2.0, xy[60, 1] + 1.0, 1.6], [xy[60, 0] + 1.0, xy[60, 1] - 2.0, 1.5]])
    plan = plan_gaze(GazeTimeline(0.0, 1.0, 2.0, clip.duration, 50.0, (1, 0)), 0)
    kw = dict(limit=HeadLimit(float(h[60]), math.radians(40.0)), walk_end=1.0)
    own = apply_gaze(clip, plan, target, observers, humanoid.roles(), humanoid.role_forward_axes(), **kw)
    given = apply_gaze(clip, plan, target, observers, humanoid.roles(), humanoid.role_forward_axes(),
                       world=clip.fk(), **kw)
    # Handed over (the pipeline's way), the caller's arrays become the result's FK, uncopied.
    handed = clip.fk()
    in_place = apply_gaze(clip, plan, target, observers, humanoid.roles(), humanoid.role_forward_axes(),
                          world=handed, world_in_place=True, **kw)
    assert in_place.world[0] is handed[0] and in_place.world[1] is handed[1]
    for res in (given, in_place):
        np.testing.assert_array_equal(own.clip.rotations, res.clip.rotations)
    for res in (own, given, in_place):
        pos, rot = res.clip.fk()
        np.testing.assert_allclose(res.world[0], pos, atol=1e-12)
        assert np.max(quat.angle(res.world[1], rot)) < 1e-6
    # A slice of frames: the others keep the input's pose and FK.
    part = apply_gaze(clip, plan, target, observers, humanoid.roles(), humanoid.role_forward_axes(),
                      frames=slice(20, 100), **kw)
    pos, _ = clip.fk()
    np.testing.assert_allclose(part.clip.rotations[:20], clip.rotations[:20], atol=1e-12)
    np.testing.assert_allclose(part.world[0][100:], pos[100:], atol=1e-12)
    np.testing.assert_allclose(part.world[0], part.clip.fk()[0], atol=1e-12)
