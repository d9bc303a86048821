"""Footstep plans for each locomotion category of paper §5 (stage 1, continued).

Every plan starts standing at the origin facing −Y (heading −π/2), feet
``STANCE_WIDTH`` apart, and ends standing: clips that start or end while
walking (departures end, arrivals start, walk cycles both) are *cut* from a
longer rest-to-rest plan at a touchdown, with at least four steady steps of
walking on the cut side so the body is in its periodic state there.  Each
builder returns ``(plan, cut)`` where ``cut = (first_frame, last_frame)``
inclusive, plus a ``meta`` dict of the planned figures.

Step sequences (why they look like people, paper §5 and Fig. 10):

* departures turn sharply on the first steps: the foot on the side of the turn
  opens first, turning steps carry at most ``MAX_TURN_PER_STEP`` and are short;
  step lengths then ramp up over three steps to the steady stride;
* arrivals walk steadily, then shorten the steps while turning towards the
  final heading and close with the trailing foot beside the leading one;
* short-range clips are 2–4 steps that split the displacement and the turn
  evenly, leading with the foot on the side they move or turn to.
"""

from __future__ import annotations

import math

import numpy as np

from .steps import (LEFT, MAX_TURN_PER_STEP, RIGHT, STANCE_WIDTH, WALK_WIDTH, Footstep, Gait, GaitPlan,
                    heading_vectors, walk_steps)

__all__ = ["REST_HEADING", "start_pose", "pose_sequence", "departure_plan", "arrival_plan",
           "cycle_plan", "short_range_plan", "idle_plan"]

#: Heading of the built-in character at rest (faces −Y).
REST_HEADING = -0.5 * math.pi
#: Step-length ramp from standing (share of the steady step length).
RAMP = (0.5, 0.78, 0.93)
FIRST_LIFT_S = 0.45       # standing time before the first foot leaves the floor
REST_AFTER_S = 0.9        # standing time after the last landing (the body settles)


def start_pose(width: float = STANCE_WIDTH):
    """``((x, y, yaw) left, (x, y, yaw) right)`` standing at the origin facing −Y."""
    _, left = heading_vectors(REST_HEADING)
    l = 0.5 * width * left
    return ((float(l[0]), float(l[1]), REST_HEADING), (float(-l[0]), float(-l[1]), REST_HEADING))


def pose_sequence(advances, turns, start_xy=(0.0, 0.0), start_yaw: float = REST_HEADING):
    """Body floor poses after each step: step ``i`` turns by ``turns[i]`` and advances ``advances[i]``
    along the mean of its old and new heading.  Returns ``(centers (N,2), yaws (N,))``."""
    c = np.array(start_xy, float)
    yaw = float(start_yaw)
    centers, yaws = [], []
    for adv, turn in zip(advances, turns):
        mid = yaw + 0.5 * turn
        yaw += turn
        c = c + adv * heading_vectors(mid)[0]
        centers.append(c.copy())
        yaws.append(yaw)
    return np.array(centers), np.array(yaws)


def _closing_step(last: Footstep, gait: Gait, width: float = STANCE_WIDTH, frames=None) -> Footstep:
    """The trailing foot comes beside ``last`` (the leading foot), same heading, feet ``width`` apart."""
    _, left = heading_vectors(last.yaw)
    side = -1.0 if last.foot == LEFT else 1.0      # the other foot's side
    p = last.xy + side * width * left
    land = last.land + (gait.step_frames if frames is None else frames)
    return Footstep(1 - last.foot, float(p[0]), float(p[1]), float(last.yaw), land - gait.swing_frames, land)


def _plan(steps, gait: Gait, rest_after: float = REST_AFTER_S) -> GaitPlan:
    n = steps[-1].land + int(round(rest_after * gait.fps)) + 1
    plan = GaitPlan(gait.fps, n, start_pose(), tuple(steps))
    plan.validate()
    return plan


def _turn_split(total: float):
    """Number of steps and heading change per step for a turn of ``total`` rad."""
    k = max(1, int(math.ceil(abs(total) / MAX_TURN_PER_STEP - 1e-9)))
    return k, total / k


def _turn_shortening(turn: float) -> float:
    """Turning steps are shorter: 1 for a straight step, 0.35 at the largest turn per step."""
    return 1.0 - 0.65 * min(1.0, abs(turn) / MAX_TURN_PER_STEP)


def departure_plan(direction: float, gait: Gait, step_length: float):
    """From rest to steady walking towards ``direction`` (rad, CCW, relative to the initial facing).

    The cut ends at the touchdown three steps after the last turning step and
    two steps after the step-length ramp, so the clip ends in the steady walk.
    """
    k, per = _turn_split(direction) if abs(direction) > 1e-9 else (0, 0.0)
    n_keep = max(k + 3, len(RAMP) + 2)
    n_steps = n_keep + 5
    turns = [per if i < k else 0.0 for i in range(n_steps)]
    advances = []
    for i in range(n_steps):
        ramp = RAMP[i] if i < len(RAMP) else 1.0
        advances.append(step_length * ramp * _turn_shortening(turns[i]))
    centers, yaws = pose_sequence(advances, turns)
    first = LEFT if direction >= 0 else RIGHT
    lift0 = int(round(FIRST_LIFT_S * gait.fps))
    steps = walk_steps(centers, yaws, first, lift0 + gait.swing_frames, gait, WALK_WIDTH)
    steps.append(_closing_step(steps[-1], gait))
    plan = _plan(steps, gait)
    cut = (0, steps[n_keep - 1].land)
    meta = {"direction_deg": math.degrees(direction), "turning_steps": k, "lead_foot": _foot(first),
            "end_foot": _foot(steps[n_keep - 1].foot)}
    return plan, cut, meta


def arrival_plan(final_heading: float, gait: Gait, step_length: float):
    """From steady walking to rest, ending turned by ``final_heading`` (rad, CCW) from the walking direction.

    The cut starts at a touchdown of the steady walk; the foot on the side of
    the turn makes the first turning step.
    """
    k, per = _turn_split(final_heading) if abs(final_heading) > 1e-9 else (0, 0.0)
    n_ramp = len(RAMP) + 5                   # steady steps before the cut and after it
    turn_foot = LEFT if final_heading >= 0 else RIGHT
    slow = [0.85, 0.65, 0.5, 0.4]
    n_final = max(k, 2)
    # Parity: the first turning step (index n_ramp + 1) must be made by turn_foot.
    first = turn_foot if (n_ramp + 1) % 2 == 0 else 1 - turn_foot
    turns, advances = [], []
    for i in range(n_ramp + 1):
        turns.append(0.0)
        advances.append(step_length * (RAMP[i] if i < len(RAMP) else 1.0))
    for j in range(n_final):
        turn = per if j < k else 0.0
        turns.append(turn)
        advances.append(step_length * slow[min(j, len(slow) - 1)] * _turn_shortening(turn))
    centers, yaws = pose_sequence(advances, turns)
    lift0 = int(round(FIRST_LIFT_S * gait.fps))
    steps = walk_steps(centers, yaws, first, lift0 + gait.swing_frames, gait, WALK_WIDTH)
    steps.append(_closing_step(steps[-1], gait))
    plan = _plan(steps, gait)
    start_step = steps[n_ramp - 2]            # two steady steps before the turn begins
    cut = (start_step.land, plan.n_frames - 1)
    meta = {"relative_heading_deg": math.degrees(final_heading), "turning_steps": k,
            "start_foot": _foot(start_step.foot), "turn_foot": _foot(turn_foot)}
    return plan, cut, meta


def cycle_plan(turn_per_cycle: float, gait: Gait, step_length: float):
    """A steady walk turning ``turn_per_cycle`` rad per two steps; the cut is one cycle
    from a left touchdown to the next left touchdown, eight steps from either end."""
    per = 0.5 * turn_per_cycle
    n_steps = 20
    turns = [per] * n_steps
    advances = [step_length * (RAMP[i] if i < len(RAMP) else 1.0) for i in range(n_steps)]
    centers, yaws = pose_sequence(advances, turns)
    lift0 = int(round(FIRST_LIFT_S * gait.fps))
    steps = walk_steps(centers, yaws, LEFT, lift0 + gait.swing_frames, gait, WALK_WIDTH)
    steps.append(_closing_step(steps[-1], gait))
    plan = _plan(steps, gait)
    i0 = 8                                   # steps[8] is a left step (even index)
    cut = (steps[i0].land, steps[i0 + 2].land)
    meta = {"turn_deg": math.degrees(turn_per_cycle), "start_foot": "left"}
    return plan, cut, meta


def short_range_plan(displacement: float, direction: float, turn: float, gait: Gait):
    """2–4 steps from rest to rest: move ``displacement`` m towards ``direction`` and turn by ``turn``
    (both rad, CCW, relative to the initial facing)."""
    # At most 60° of body turn per step: a foot then never turns more than 60° past the other.
    k_turn = int(math.ceil(abs(turn) / math.radians(60.0) - 1e-9))
    n = int(np.clip(max(math.ceil(displacement / 0.55 - 1e-9) + 1, k_turn + 1, 2), 2, 4))
    fwd0, left0 = heading_vectors(REST_HEADING)
    target = displacement * heading_vectors(REST_HEADING + direction)[0]
    lateral = float(np.dot(target, left0))
    if abs(lateral) > 0.1:
        first = LEFT if lateral > 0 else RIGHT
    else:
        first = LEFT if turn >= 0 else RIGHT
    centers, yaws = [], []
    for i in range(1, n + 1):
        s = min(1.0, i / (n - 1))
        centers.append(s * target)
        yaws.append(REST_HEADING + s * turn)
    lift0 = int(round(FIRST_LIFT_S * gait.fps))
    steps = walk_steps(centers, yaws, first, lift0 + gait.swing_frames, gait, STANCE_WIDTH)
    plan = _plan(steps, gait)
    meta = {"displacement": [float(target[0]), float(target[1])], "distance": float(displacement),
            "direction_deg": math.degrees(direction), "turn_deg": math.degrees(turn), "steps": n,
            "lead_foot": _foot(first)}
    return plan, (0, plan.n_frames - 1), meta


def idle_plan(duration: float, fps: float) -> GaitPlan:
    """Standing still for ``duration`` seconds (the weight shift is a body style)."""
    return GaitPlan(fps, int(round(duration * fps)) + 1, start_pose(), ())


def _foot(f: int) -> str:
    return "left" if f == LEFT else "right"
