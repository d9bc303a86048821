"""Timing to speech: the stroke lands at a requested time (beyond the paper, §9).

Contract
--------
``time_demonstration(planner, demo, stroke_time, floor_z=0.0) -> Demonstration``

Input: a planned :class:`pipeline.Demonstration` (time 0 = departure) and the time (s)
at which its first stroke should land.  Output: the same demonstration retimed so the
first step's stroke is shown on the frame nearest to ``stroke_time`` (within half a
frame), or as close as the walk allows:

* **walking speed** — the walk up to the action start is time-warped: played back at a
  constant rate ``speed`` (``SPEED_RANGE``: 0.8–1.25×, the range in which a walk still
  reads as the same walk) that returns smoothly (smoothstep over ``RAMP_S`` of the
  original motion) to 1× at the action start, so the gesture, the gaze and everything
  after the action start keep their own timing and their exact frames;
* **departure** — when even the slowest walk strokes too early, the demonstrator first
  waits at its start pose for ``idle_s``: the library's idle clip plays on the upper body
  (spine, arms, head), legs and root stand still, and the idle ends exactly on the
  departure's first pose;
* a request earlier than the fastest walk allows gives the earliest stroke (a whole
  frame) and says so (``status`` ``"earliest"``, a warning on the demonstration).

``demo.metrics["stroke_timing"]``: ``requested``, ``achieved`` (s), ``earliest`` and
``latest_walking`` (latest stroke without waiting), ``speed``, ``idle_s``, ``status``
(``"on_time"``, ``"earliest"`` or ``"waits"``) and ``frame``.  Timelines, gaze events,
stroke frames and frame ranges of every step are mapped onto the new clock; the foot
skate and the whole-motion duration are measured again on the retimed motion (the warp
only resamples the motion between its own frames, so contacts stay where they were).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import metrics as M, quat
from .locomotion.footfix import plant_feet

__all__ = ["SPEED_RANGE", "RAMP_S", "TimeWarp", "WarpPlan", "solve_warp", "time_demonstration"]

SPEED_RANGE = (0.8, 1.25)     # playback rate of the walk (1 = as synthesised)
RAMP_S = 0.5                  # s of motion over which the rate returns to 1 before the action


class TimeWarp:
    """Output time ↔ motion time: ``idle_s`` of waiting, then the motion up to ``warp_end``
    played at ``speed`` (easing back to 1× over its last ``RAMP_S``), then 1×."""

    def __init__(self, warp_end: float, speed: float, idle_s: float = 0.0, samples: int = 2001):
        self.warp_end, self.speed, self.idle_s = float(warp_end), float(speed), float(idle_s)
        ramp = min(RAMP_S, self.warp_end)
        self._u = np.linspace(0.0, self.warp_end, samples)
        x = np.clip((self._u - (self.warp_end - ramp)) / max(ramp, 1e-9), 0.0, 1.0)
        rate = speed + (1.0 - speed) * x * x * (3.0 - 2.0 * x)
        du = np.diff(self._u)
        inv = 1.0 / rate
        self._t = np.concatenate([[0.0], np.cumsum(0.5 * (inv[1:] + inv[:-1]) * du)])
        self.warped_duration = float(self._t[-1])

    def output_time(self, u):
        """Output time of motion time ``u`` (s)."""
        u = np.asarray(u, float)
        inside = np.interp(np.minimum(u, self.warp_end), self._u, self._t)
        return self.idle_s + inside + np.maximum(u - self.warp_end, 0.0)

    def motion_time(self, t):
        """Motion time shown at output time ``t`` (s); negative during the wait."""
        t = np.asarray(t, float) - self.idle_s
        inside = np.interp(np.clip(t, 0.0, self.warped_duration), self._t, self._u)
        return np.where(t < 0.0, t, np.where(t > self.warped_duration,
                                             self.warp_end + t - self.warped_duration, inside))


def _stroke_at(warp_end, after, speed):
    return TimeWarp(warp_end, speed).warped_duration + after


def _solve_speed(warp_end, after, wanted):
    """The rate whose warped stroke time is ``wanted`` (bisection; monotone in the rate)."""
    lo, hi = SPEED_RANGE
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if _stroke_at(warp_end, after, mid) > wanted:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _idle_upper_body(planner, first_pose_clip, n_frames):
    """``n_frames`` of waiting that end on ``first_pose_clip``'s pose: the library's idle
    clip on the upper body (offset so its last frame is that pose), legs and root held."""
    skel = planner.skeleton
    fps = first_pose_clip.fps
    rots = np.repeat(first_pose_clip.rotations[:1], n_frames, axis=0)
    root = np.repeat(first_pose_clip.root_translation[:1], n_frames, axis=0)
    idles = planner.library.category("idle") if "idle" in planner.library.categories() else ()
    if idles and n_frames > 1:
        idle = idles[0].clip
        if abs(idle.fps - fps) > 1e-9:
            idle = idle.resample(fps)
        # Ping-pong through the idle clip backwards from its end so any wait is covered.
        k = np.arange(n_frames)[::-1]
        period = max(1, 2 * (idle.n_frames - 1))
        k = k % period
        k = np.where(k < idle.n_frames, idle.n_frames - 1 - k, k - (idle.n_frames - 1))
        src = idle.rotations[k]
        offset = quat.mul(first_pose_clip.rotations[0], quat.inv(idle.rotations[-1]))
        upper = np.ones(skel.n_joints, bool)
        upper[0] = False
        for hip, _, _ in planner.legs:
            stack = [skel.index(hip)]
            while stack:
                j = stack.pop()
                upper[j] = False
                stack.extend(int(c) for c in skel.children(j))
        rots[:, upper] = quat.mul(np.broadcast_to(offset[upper], src[:, upper].shape), src[:, upper])
    return first_pose_clip.replace(root_translation=root, rotations=quat.normalize(rots))


@dataclass(frozen=True)
class WarpPlan:
    warp: TimeWarp
    shift: int              # frames the stroke (and everything after the warp) moves by
    status: str             # "on_time", "earliest" or "waits"
    earliest: float         # s, on a whole frame
    latest: float           # s, latest stroke without waiting
    fps: float

    def at(self, t: float) -> float:
        """Output time of motion time ``t`` (s)."""
        w = self.warp
        return float(w.output_time(t)) if t <= w.warp_end + 1e-9 else float(t) + self.shift / self.fps


def solve_warp(action_start: float, stroke_frame: int, fps: float, stroke_time: float) -> WarpPlan:
    """The retiming that puts the stroke (frame ``stroke_frame`` of the motion) at
    ``stroke_time``: walking speed first, then a wait (see the module contract)."""
    stroke = stroke_frame / fps
    warp_end = min(float(action_start), stroke)
    after = stroke - warp_end
    earliest = math.ceil(_stroke_at(warp_end, after, SPEED_RANGE[1]) * fps - 1e-6) / fps
    latest = _stroke_at(warp_end, after, SPEED_RANGE[0])
    wanted = round(float(stroke_time) * fps) / fps
    idle = 0.0
    if wanted <= earliest:
        status, target = ("on_time" if abs(wanted - earliest) < 0.5 / fps else "earliest"), earliest
        speed = _solve_speed(warp_end, after, target)
    elif wanted <= latest:
        status, target = "on_time", wanted
        speed = _solve_speed(warp_end, after, target)
    else:
        status, target, speed = "waits", wanted, SPEED_RANGE[0]
        idle = wanted - latest
    return WarpPlan(TimeWarp(warp_end, speed, idle), int(round((target - stroke) * fps)), status, earliest,
                    latest, fps)


def time_demonstration(planner, demo, stroke_time: float, floor_z: float = 0.0, target_motion=None):
    """See the module contract (``target_motion``: the moving target's ``moving.Track``)."""
    if demo.clip is None or not demo.steps:
        return demo
    clip = demo.clip
    fps = clip.fps
    first = demo.steps[0]
    plan = solve_warp(first.timeline["action_start"], int(first.metrics["stroke_frame"]), fps, stroke_time)
    warp, shift, status = plan.warp, plan.shift, plan.status
    speed, idle, earliest, latest = warp.speed, warp.idle_s, plan.earliest, plan.latest
    # Whole frames after the stroke's shift keep the action's own frames exactly.
    n_out = clip.n_frames + shift
    t_out = np.arange(n_out) / fps
    u = warp.motion_time(t_out)
    after_warp = t_out >= warp.idle_s + warp.warped_duration
    u[after_warp] = (np.arange(n_out)[after_warp] - shift) / fps
    moving = clip.sample(np.maximum(u, 0.0))
    n_idle = int(np.sum(u < 0.0))
    if n_idle:
        waiting = _idle_upper_body(planner, clip[0], n_idle + 1)
        moving = moving.replace(
            root_translation=np.concatenate([waiting.root_translation[:-1], moving.root_translation[n_idle:]]),
            rotations=np.concatenate([waiting.rotations[:-1], moving.rotations[n_idle:]]))
    # A slower walk lingers longer near touchdown and lift-off, where the contact test (a
    # speed threshold) now sees the foot planted: plant the feet again on the retimed motion.
    ankles = planner.skeleton.indices([planner.roles["left_ankle"], planner.roles["right_ankle"]])
    contacts = planner._contacts(moving.root_translation, moving.rotations, moving.fps, ankles)
    moving = plant_feet(moving, planner.legs, contacts)

    at = plan.at
    steps = []
    for s in demo.steps:
        tl = dict(s.timeline)
        for key, v in s.timeline.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and key in _EVENT_KEYS:
                tl[key] = at(float(v))
        tl["gaze"] = [{"kind": g["kind"], "start": at(g["start"]), "end": at(g["end"])} for g in s.timeline["gaze"]]
        m = dict(s.metrics)
        m["stroke_frame"] = int(round(at(s.metrics["stroke_frame"] / fps) * fps))
        first_frame = 0 if s is first else int(round(at(s.first_frame / fps) * fps))
        # (the leg's positions as planned no longer describe the retimed motion)
        steps.append(replace(s, timeline=tl, metrics=m, first_frame=first_frame,
                             last_frame=int(round(at(s.last_frame / fps) * fps)), positions=None))
    pos, _ = moving.fk()
    sk = M.foot_skate(pos, fps, planner.foot_joints, planner.foot_offsets, floor_z)
    achieved = steps[0].metrics["stroke_frame"] / fps
    timing = {"requested": float(stroke_time), "achieved": achieved, "earliest": earliest,
              "latest_walking": latest, "speed": speed, "idle_s": idle, "status": status,
              "frame": steps[0].metrics["stroke_frame"]}
    metrics = dict(demo.metrics)
    metrics.update(foot_skate_cm_mean=float(np.mean(sk) * 100.0) if len(sk) else 0.0,
                   foot_skate_cm_max=float(np.max(sk) * 100.0) if len(sk) else 0.0,
                   duration_s=moving.duration, frames=moving.n_frames, stroke_timing=timing)
    if "moving" in metrics:
        from .moving import retimed_metrics
        metrics["moving"] = retimed_metrics(planner, moving, steps[0], metrics["moving"], at, target_motion)
    warnings = tuple(demo.warnings)
    if status == "earliest":
        warnings += (f"stroke requested at {stroke_time:.3f} s; the earliest the walk allows "
                     f"(at {SPEED_RANGE[1]:.2f}× speed) is {earliest:.3f} s",)
    return replace(demo, clip=moving, steps=tuple(steps), metrics=metrics, warnings=warnings)


_EVENT_KEYS = ("departure", "departure_end", "arrival", "locomotion_end", "action_start", "stroke", "stroke_end",
               "action_end", "end")
