"""Moving targets and observers: placement re-planned during the approach (beyond the paper, §9).

Contract
--------
``Track`` — an object's position over time from samples ``(t, position)``: linear between
samples, held before the first and after the last.  ``Track.predict(now, when)`` is what
the demonstrator can know at time ``now``: the position then, moving on at the velocity
seen over the last ``VELOCITY_WINDOW_S`` for at most ``HORIZON_S`` (a constant-velocity
guess goes wrong further ahead; samples after ``now`` are not looked at).

``tracks_from_dict(data) -> (target Track | None, observer Track | None)`` reads
``"motion": [{"t": seconds, "position": [x, y, z]}, ...]`` of SCENE.json's ``target`` and
``observer`` (for the observer the positions are its eye point).  Samples need strictly
increasing finite times; errors name the sample.

``plan_moving(planner, scene, task, action, options, timings, checkpoint) -> Demonstration``
1. At time 0 the placement is planned for where the target (and the observer) will be at
   the expected stroke time (predicted as above); the expected stroke time is the plan's
   own (or the task's ``stroke_time``), so the first plan is repeated once with the
   prediction for its own stroke time.
2. Every ``REPLAN_EVERY_S`` of walk, at the touchdown that ends a walk step
   (``locomotion.replan.cut_after``, while at least ``MIN_REMAINING_M`` of path remain), the
   prediction for the expected stroke time is made again from what has been seen; when
   it moved more than ``MOVE_TOL_M`` from the one planned for, the placement search runs
   from the walker's pose at that touchdown and the walk continues onto the new path
   (``locomotion.replan.resume``: no new departure).  A re-plan that finds no demonstration
   within the bounds is dropped and the walk goes on to the previous placement.
3. The action, gaze and metrics are those of the last plan (placement, pointing and eye
   contact for the target and observer predicted at the stroke).  Only that plan's action,
   coordination and gaze are solved: a plan is followed from the moment its walk arrives,
   with the timeline it is expected to have (``pipeline.PendingLeg``; the stroke differs
   from it only when coordination shortens an arm swing, or when the other hand is
   synthesised and its cluster has another stroke frame), and a re-plan superseded at a
   later touchdown is never finished.  When finishing the last plan drops it, settles on
   another candidate's walk or changes its stroke time, the checks are followed again with
   that known (the plans already made are reused).  A superseded re-plan is therefore
   taken on its walk alone: one whose action would have missed its bounds is not dropped.
With a ``stroke_time`` the demonstration is retimed afterwards (``timing``); the
re-plans then predict for the requested stroke time and see the target at the time the
retimed demonstration shows each re-plan's touchdown.

``demo.metrics["moving"]``: ``first_plan`` (``placement`` x, y, heading°, ``path``,
``predicted`` target), ``replans`` (per re-plan check: ``time``, ``frame``, ``predicted``
target, ``moved_m``, ``replanned``, then ``placement`` and ``path``, or the ``reason`` it was dropped),
``target_at_stroke`` (the track's actual position at the stroke), ``prediction_error_m``,
``pointing_error_deg`` against the actual position at the stroke frame, and the join
metrics of the final motion at the re-plan cuts (``quality.measure``): ``root_speed_jump``,
``angular_velocity_jump`` at the cuts and ``*_inside`` elsewhere, ``splices`` (pose
difference absorbed at each cut), ``skate_cm``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np

from . import metrics as M
from .locomotion import quality, replan
from .scene import Demonstrator, Observer, Target
from .timing import solve_warp

__all__ = ["Track", "tracks_from_dict", "plan_moving", "REPLAN_EVERY_S", "MIN_REMAINING_M", "MOVE_TOL_M"]

REPLAN_EVERY_S = 1.0        # s of walk between re-plan checks (at the next step touchdown)
MIN_REMAINING_M = 2.5       # m of path that must remain for a re-plan (steps, transition, arrival)
MOVE_TOL_M = 0.05           # a prediction closer than this to the planned one keeps the plan
VELOCITY_WINDOW_S = 0.5     # s of observed motion the velocity is estimated over
HORIZON_S = 1.5             # s at most that the observed velocity is carried forward


class TrackError(ValueError):
    """Motion samples that cannot be read; the message names the sample."""


@dataclass(frozen=True)
class Track:
    times: np.ndarray       # (n,) strictly increasing, s
    points: np.ndarray      # (n, 3)

    def at(self, t: float) -> np.ndarray:
        return np.array([np.interp(float(t), self.times, self.points[:, i]) for i in range(3)])

    def velocity(self, now: float) -> np.ndarray:
        """Mean velocity over the last ``VELOCITY_WINDOW_S`` before ``now`` (zero before the
        track has two samples)."""
        a = max(float(self.times[0]), now - VELOCITY_WINDOW_S)
        if now - a < 1e-6:
            return np.zeros(3)
        return (self.at(now) - self.at(a)) / (now - a)

    def predict(self, now: float, when: float) -> np.ndarray:
        return self.at(now) + self.velocity(now) * min(HORIZON_S, max(0.0, float(when) - now))


def _track(samples, where):
    if not isinstance(samples, list) or len(samples) < 1:
        raise TrackError(f"{where}: expected a non-empty list of {{t, position}} samples")
    times, points = [], []
    for i, s in enumerate(samples):
        w = f"{where}[{i}]"
        if not isinstance(s, dict):
            raise TrackError(f"{w}: expected an object with t and position")
        for key in ("t", "position"):
            if key not in s:
                raise TrackError(f"{w}.{key}: missing")
        t = s["t"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(float(t)):
            raise TrackError(f"{w}.t: expected a finite number, got {t!r}")
        p = s["position"]
        if not isinstance(p, list) or len(p) != 3 or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)) for x in p):
            raise TrackError(f"{w}.position: expected three finite numbers")
        if times and float(t) <= times[-1]:
            raise TrackError(f"{w}.t: times must increase ({t} after {times[-1]})")
        times.append(float(t))
        points.append([float(x) for x in p])
    return Track(np.array(times), np.array(points))


def tracks_from_dict(data: dict):
    out = []
    for key in ("target", "observer"):
        obj = data.get(key)
        motion = obj.get("motion") if isinstance(obj, dict) else None
        out.append(None if motion is None else _track(motion, f"{key}.motion"))
    for i, t in enumerate(data.get("targets") or []):
        if isinstance(t, dict) and t.get("motion") is not None:
            raise TrackError(f"targets[{i}].motion: moving targets are planned for a single target only")
    return tuple(out)


def plan_moving(planner, scene, task, action, opt, timings, cp):
    from .pipeline import Demonstration        # the pipeline imports this module lazily
    t_all = time.perf_counter()
    target0 = task.targets[0]
    t_track, o_track = task.target_motion, task.observer_motion
    walks = {}

    def remember(walk):
        walks[id(walk.result)] = walk
        return walk.result

    def fresh(points, start, goal, clearance, need):
        return remember(replan.begin(planner.locoset, points, start, goal, clearance, need))

    def predicted(now, when):
        tgt = t_track.predict(now, when) if t_track is not None else target0.position
        eye = o_track.predict(now, when) if o_track is not None else scene.observer.eye
        return tgt, eye

    def leg(now, start, when, walker):
        """A :class:`~.pipeline.PendingLeg` (planned up to its walk) and its scene."""
        tgt, eye = predicted(now, when)
        target = Target(target0.name, tgt)
        leg_scene = scene.with_task(target=target, observer=Observer(scene.observer.name, eye),
                                    demonstrator=Demonstrator(np.array(start[:2]), start[2]))
        return planner._walk_leg(scene, leg_scene, action, target, start, 0, opt, timings, cp,
                                 walk=walker), leg_scene

    def seen_at(step, now, fps):
        """When the demonstration shows motion time ``now``: later once retimed to a stroke time."""
        if task.stroke_time is None:
            return now
        return solve_warp(step.timeline["action_start"], int(step.metrics["stroke_frame"]), fps,
                          task.stroke_time).at(now)

    def as_planned(pending):
        """The Step a plan is taken as: the solved one once finished (None: no demonstration),
        else the pending leg with its expected timeline."""
        return pending.finished[0] if pending.finished is not None else pending

    start0 = (float(scene.demonstrator.position[0]), float(scene.demonstrator.position[1]),
              float(scene.demonstrator.heading))
    when = task.stroke_time if task.stroke_time is not None else 0.0
    first = leg(0.0, start0, when, fresh)
    if first[0].walked is not None and task.stroke_time is None and max(
            float(np.linalg.norm(p - q)) for p, q in zip(predicted(0.0, first[0].timeline["stroke"]),
                                                          predicted(0.0, 0.0))) > MOVE_TOL_M:
        # The first plan's own stroke time: plan again for where the target will be then.
        step = first[0].finish()[0]
        if step is not None:
            again = leg(0.0, start0, step.timeline["stroke"], fresh)
            done = again[0].finish()[0]
            if done is not None and (done.ok or not step.ok):
                first = again

    def pose_of(step):
        return [float(step.placement.position[0]), float(step.placement.position[1]),
                math.degrees(step.placement.heading)]

    def path_of(step):
        return [[float(x), float(y)] for x, y in np.asarray(step.path.points)[:, :2]]

    replans = {}        # (walk, step cut at, predicted target, eye) -> (PendingLeg, scene) of that re-plan

    def follow():
        """The re-plan checks along the walk from the first plan: ``(plan, its pending leg and
        scene, checks)``.  A plan not yet finished is taken as its walk arrived with the
        expected timeline; a finished one as it was solved (dropped without a demonstration
        within the bounds)."""
        pending, leg_scene = first
        step = as_planned(pending)
        checks = []
        now = 0.0
        while True:
            walk = walks.get(id(step.locomotion))
            cut = replan.cut_after(walk, now + REPLAN_EVERY_S, MIN_REMAINING_M) if walk else None
            if cut is None:
                return step, (pending, leg_scene), checks
            fps = walk.result.clip.fps
            frame = walk.result.segments[cut][3]
            now = frame / fps
            when = task.stroke_time if task.stroke_time is not None else step.timeline["stroke"]
            tgt, eye = predicted(seen_at(step, now, fps), when)
            moved = max(float(np.linalg.norm(tgt - step.target.position)),
                        float(np.linalg.norm(eye - leg_scene.observer.eye)))
            check = {"time": now, "frame": int(frame), "predicted": tgt.tolist(), "moved_m": moved,
                     "replanned": False}
            checks.append(check)
            if moved <= MOVE_TOL_M:
                continue
            key = (id(walk.result), cut, tgt.tobytes(), eye.tobytes())
            if key not in replans:
                here = walk.pieces[cut].end()

                def resume(points, start, goal, clearance, need, walk=walk, cut=cut):
                    return remember(replan.resume(planner.locoset, walk, cut, points, goal, clearance, need))

                replans[key] = leg(seen_at(step, now, fps), here, when, resume)
            new = replans[key]
            planned = as_planned(new[0])
            if planned is None or (planned is not new[0] and not planned.ok):
                done = new[0].finished
                check["reason"] = done[2] if planned is None else "; ".join(
                    a.reason for a in planned.attempts if not a.ok)[:300]
                continue
            step, (pending, leg_scene) = planned, new
            check.update(replanned=True, placement=pose_of(step), path=path_of(step))

    # Only the plan the walk ends with is shown: its action, coordination and gaze are solved
    # (a re-plan superseded at a later touchdown never needs them).  When solving them drops it
    # (no demonstration within the bounds) or settles on another candidate's walk, or its
    # timeline is not the one expected, the checks are followed again with what is now known.
    while True:
        if as_planned(first[0]) is None:
            timings["total"] = (time.perf_counter() - t_all) * 1e3
            return Demonstration(False, first[0].finish()[2], None, (), {}, timings, planner.roles,
                                 planner.forward, tuple(scene.warnings))
        step, (pending, leg_scene), checks = follow()
        if pending.finished is not None:
            break
        pending.finish()
    step, clip, _ = pending.finished
    first_step = as_planned(first[0])
    first_plan = {"placement": pose_of(first_step), "path": path_of(first_step),
                  "predicted": first_step.target.position.tolist()}
    steps = (step,)
    overall = planner._overall_metrics(leg_scene, clip, steps, opt)
    overall["moving"] = _moving_metrics(planner, clip, step, walks.get(id(step.locomotion)), checks, t_track)
    overall["moving"]["first_plan"] = first_plan
    timings["total"] = (time.perf_counter() - t_all) * 1e3
    reason = "" if step.ok else next(a.reason for a in step.attempts if a.rank == step.rank)
    return Demonstration(step.ok, reason, clip, steps, overall, timings, planner.roles, planner.forward,
                         tuple(scene.warnings))


def _moving_metrics(planner, clip, step, walk, checks, t_track):
    out = {"replans": checks, "planned_target": step.target.position.tolist(),
           "splices": list(walk.splices) if walk else []}
    # ``clip`` is the step's own (not joined, not retimed): its positions are the clip's FK.
    return _measure(planner, clip, step, out, t_track, step.positions)


def _measure(planner, clip, step, out, track, positions=None):
    """The moving figures that read the motion: target at the stroke, pointing error
    against it, join metrics at the re-plan cuts (the final motion, gaze and action in).
    ``positions``: the FK of ``clip`` (world joint positions) when the caller has it."""
    fps = clip.fps
    fs = int(step.metrics["stroke_frame"])
    out = dict(out)
    if track is not None:
        actual = track.at(fs / fps)
        pos = positions[fs:fs + 1] if positions is not None else clip[fs].fk()[0]
        hand = step.metrics["hand"]
        skel = planner.skeleton
        w = skel.index(planner.roles[f"{hand}_wrist"])
        tip = skel.index(planner.roles.get(f"{hand}_index_tip", planner.roles[f"{hand}_wrist"]))
        out.update(target_at_stroke=actual.tolist(),
                   prediction_error_m=float(np.linalg.norm(actual - step.target.position)),
                   pointing_error_deg=M.pointing_error_deg(pos[0, w], pos[0, tip], actual))
    cuts = [s["frame"] for s in out["splices"]]
    bounds = [0] + cuts + [clip.n_frames]
    segs = [("walk", "", a, b - 1) for a, b in zip(bounds[:-1], bounds[1:])]
    m = quality.measure(SimpleNamespace(clip=clip, segments=segs, mode="regular"), planner.locoset,
                        (0.0, 0.0, 0.0), foot_joints=[planner.skeleton.names[j] for j in planner.foot_joints],
                        floor_offsets=planner.foot_offsets, positions=positions)
    for key in ("root_speed_jump", "root_speed_jump_inside", "angular_velocity_jump",
                "angular_velocity_jump_inside", "skate_cm", "skate_max_cm"):
        out[key] = m[key]
    return out


def retimed_metrics(planner, clip, step, moving: dict, at, track=None) -> dict:
    """``moving`` metrics on a retimed demonstration (``timing``): re-plan times and frames
    mapped by ``at`` (motion time → output time), the figures measured again."""
    fps = clip.fps
    out = dict(moving)
    out["replans"] = [dict(c, time=at(c["time"]), frame=int(round(at(c["time"]) * fps))) for c in moving["replans"]]
    out["splices"] = [dict(s, frame=int(round(at(s["frame"] / fps) * fps)),
                           prefix_changed_from=int(round(at(s["prefix_changed_from"] / fps) * fps)),
                           step_first=int(round(at(s["step_first"] / fps) * fps)))
                      for s in moving["splices"]]
    return _measure(planner, clip, step, out, track)
