"""Timing to speech: the stroke lands on the requested frame, or the earliest one, or after a wait."""
import json
import os
from dataclasses import replace

import numpy as np
import pytest

from place_addon.core import metrics as M
from place_addon.core.pipeline import PlanInputError, plan, planner_for, task_from_dict
from place_addon.core.scene import scene_from_dict
from place_addon.core.timing import SPEED_RANGE, TimeWarp

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LIVING = os.path.join(ROOT, "sample_scenes", "living_room.json")


def _jumps(clip):
    """Largest frame-to-frame change of the root's floor speed (m/s) and of any joint's
    angular velocity (rad/s) over the whole motion (the locomotion issue's join metrics,
    taken everywhere)."""
    from place_addon.core import quat
    speed = np.linalg.norm(np.diff(clip.root_translation[:, :2], axis=0), axis=1) * clip.fps
    q = quat.make_continuous(clip.rotations, axis=0)
    omega = quat.log(quat.mul(quat.inv(q[:-1]), q[1:])) * clip.fps
    return float(np.max(np.abs(np.diff(speed)))), float(np.max(np.linalg.norm(np.diff(omega, axis=0), axis=-1)))


@pytest.fixture(scope="module")
def living():
    with open(LIVING) as fh:
        data = json.load(fh)
    sc = scene_from_dict(data)
    task = task_from_dict(data, sc)
    return sc, task, plan(sc, task)


def _retimed(living, t):
    sc, task, natural = living
    return plan(sc, replace(task, stroke_time=t))


def _stroke_pose_frame(natural, demo):
    """The frame of ``demo`` showing the natural plan's stroke pose (joint positions within
    1 mm), found on the motion itself; and the pose difference at the frames beside it."""
    f0 = natural.steps[0].metrics["stroke_frame"]
    ref, _ = natural.clip[f0].fk()
    pos, _ = demo.clip.fk()
    diff = np.max(np.linalg.norm(pos - ref, axis=-1), axis=-1)
    return int(np.argmin(diff)), float(np.min(diff))


@pytest.mark.parametrize("requested", [3.6, 4.0, 4.2])
def test_a_reachable_time_lands_within_one_frame(living, requested):
    sc, task, natural = living
    d = _retimed(living, requested)
    fps = d.clip.fps
    st = d.metrics["stroke_timing"]
    assert st["status"] == "on_time" and st["idle_s"] == 0.0
    assert SPEED_RANGE[0] <= st["speed"] <= SPEED_RANGE[1]
    # On the event timeline and on the motion: the stroke pose is shown on the requested frame.
    assert abs(d.steps[0].timeline["stroke"] - requested) <= 1.0 / fps
    frame, err = _stroke_pose_frame(natural, d)
    assert err < 1e-3 and abs(frame / fps - requested) <= 1.0 / fps
    assert frame == d.steps[0].metrics["stroke_frame"] == round(requested * fps)
    # The gesture is untouched: pointing and gaze errors as planned.
    m = d.steps[0].metrics
    assert m["pointing_error_deg"] == pytest.approx(natural.steps[0].metrics["pointing_error_deg"], abs=1e-6)
    pos, _ = d.clip.fk()
    skel = d.clip.skeleton
    hand = m["hand"]
    w, tip = skel.index(d.roles[f"{hand}_wrist"]), skel.index(d.roles[f"{hand}_index_tip"])
    assert M.pointing_error_deg(pos[frame, w], pos[frame, tip], sc.target.position) <= 2.0


def test_an_early_time_reports_the_earliest_and_strokes_then(living):
    sc, task, natural = living
    d = _retimed(living, 0.5)
    st = d.metrics["stroke_timing"]
    fps = d.clip.fps
    assert st["status"] == "earliest"
    assert st["earliest"] < natural.steps[0].timeline["stroke"]     # faster than the natural walk
    assert st["speed"] == pytest.approx(SPEED_RANGE[1], abs=0.02)
    assert abs(d.steps[0].timeline["stroke"] - st["earliest"]) <= 1.0 / fps
    frame, err = _stroke_pose_frame(natural, d)
    assert err < 1e-3 and frame == round(st["earliest"] * fps)
    assert any("earliest" in w for w in d.warnings)


def test_a_late_time_waits_at_the_start_then_walks_at_the_slowest_speed(living):
    sc, task, natural = living
    d = _retimed(living, 7.0)
    st = d.metrics["stroke_timing"]
    fps = d.clip.fps
    assert st["status"] == "waits" and st["speed"] == SPEED_RANGE[0]
    assert st["idle_s"] == pytest.approx(7.0 - st["latest_walking"], abs=1e-9)
    frame, err = _stroke_pose_frame(natural, d)
    assert err < 1e-3 and frame == round(7.0 * fps)
    assert abs(d.steps[0].timeline["stroke"] - 7.0) <= 1.0 / fps
    # Waiting: the root and both feet stay where they start, the upper body idles.
    n = int(st["idle_s"] * fps)
    pos, _ = d.clip.fk()
    skel = d.clip.skeleton
    feet = skel.indices([d.roles["left_ankle"], d.roles["right_ankle"]])
    assert np.max(np.linalg.norm(pos[:n, 0, :2] - pos[0, 0, :2], axis=-1)) < 1e-6
    assert np.max(np.linalg.norm(pos[:n, feet] - pos[0, feet], axis=-1)) < 1e-3
    head = skel.index(d.roles["head"])
    assert np.ptp(pos[:n, head], axis=0).max() > 2e-3            # not a frozen pose
    assert d.steps[0].timeline["departure"] == pytest.approx(st["idle_s"], abs=1e-9)


@pytest.mark.parametrize("requested", [0.5, 3.8, 4.2, 7.0])
def test_foot_skate_and_continuity_hold_after_retiming(living, requested):
    sc, task, natural = living
    d = _retimed(living, requested)
    # Foot skate per contact (DESIGN §5): mean ≤ 1 cm, worst contact ≤ 2 cm (the natural plan:
    # about 0.4 / 1.3 cm on this scene).
    assert d.metrics["foot_skate_cm_mean"] <= 1.0
    assert d.metrics["foot_skate_cm_max"] <= 2.0
    # Continuity: retiming at 1.25× at most scales accelerations by 1.25²; the rate eases back
    # to 1 smoothly, so no frame-to-frame jump exceeds the natural motion's by more than that.
    js0, jw0 = _jumps(natural.clip)
    js, jw = _jumps(d.clip)
    assert js <= SPEED_RANGE[1] ** 2 * js0 + 0.05
    assert jw <= SPEED_RANGE[1] ** 2 * jw0 + 0.5


def test_time_warp_round_trips_and_eases_back_to_natural_speed():
    w = TimeWarp(3.0, 0.8, idle_s=0.5)
    u = np.linspace(0.0, 4.0, 41)
    assert np.allclose(w.motion_time(w.output_time(u)), u, atol=1e-6)
    dt = 1e-3
    rate = lambda t: float((w.motion_time(t + dt) - w.motion_time(t - dt)) / (2 * dt))  # noqa: E731
    assert rate(1.0) == pytest.approx(0.8, abs=1e-3)
    assert rate(float(w.output_time(3.0)) + 0.2) == pytest.approx(1.0, abs=1e-3)
    assert float(w.motion_time(0.2)) < 0.0                          # still waiting


@pytest.mark.parametrize("patch, message", [
    ({"stroke_time": "soon"}, "stroke_time: expected a finite number"),
    ({"stroke_time": -1.0}, "stroke_time: must not be negative"),
    ({"stroke_frame": 90}, "fps: missing"),
    ({"stroke_frame": 90, "fps": 0}, "fps: must be positive"),
    ({"stroke_frame": 90, "fps": 30, "stroke_time": 3.0}, "not both"),
])
def test_bad_stroke_time_is_one_clear_error(patch, message):
    with open(LIVING) as fh:
        data = json.load(fh)
    data.update(patch)
    with pytest.raises(PlanInputError, match=message):
        task_from_dict(data, scene_from_dict(data))


def test_stroke_frame_reads_with_the_scene_fps():
    with open(LIVING) as fh:
        data = json.load(fh)
    data.update(stroke_frame=96, fps=24)
    assert task_from_dict(data, scene_from_dict(data)).stroke_time == pytest.approx(4.0)


def test_cli_stroke_time_flag_overrides_the_scene(tmp_path):
    from place_addon.core.cli import main
    with open(LIVING) as fh:
        data = json.load(fh)
    data["stroke_time"] = 9.0
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(data))
    out = tmp_path / "result.json"
    assert main([str(scene), "--out", str(out), "--stroke-time", "4.0"]) == 0
    res = json.loads(out.read_text())
    assert res["metrics"]["stroke_timing"]["requested"] == 4.0
    assert abs(res["timeline"]["stroke"] - 4.0) <= 1 / 30
    assert main([str(scene), "--out", str(tmp_path / "r2.json"), "--stroke-time", "-2"]) == 2
    assert not (tmp_path / "r2.json").exists()
