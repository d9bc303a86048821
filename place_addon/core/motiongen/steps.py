"""Footstep plans: where and when each foot lands (stage 1 of the generator).

Contract
--------
A :class:`GaitPlan` lists both feet's planted poses at frame 0 and then the
steps in time order.  A step moves one foot: it lifts off at frame ``lift``
(the toe leaves the floor), swings and lands flat at frame ``land`` on the
ankle floor position ``(x, y)`` with heading ``yaw``.  Headings are radians,
counter-clockwise from +X, of the foot's forward direction (the built-in
character faces −Y at rest, heading −π/2).  Frames are integers at the plan's
``fps`` so touchdowns fall exactly on frames.  Headings are *unwrapped*: a
foot turns by the difference between its old and new heading, so ``+π`` and
``−π`` are different turns.  Touchdowns on whole frames mean walk cycles can be cut from
contact to contact without resampling.

Invariants checked by :meth:`GaitPlan.validate`: a foot lifts only after it
landed, lands after it lifted, and the two feet never fly at once (walking,
not running).  Everything else (pelvis, legs, arms) is derived from the plan.

The plan builders here write the step sequences people use: sharp turns are
split into steps of at most ``MAX_TURN_PER_STEP`` so the feet never point
more than that apart; the step on the side of the turn opens first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "LEFT", "RIGHT", "STANCE_WIDTH", "WALK_WIDTH", "MAX_TURN_PER_STEP", "Footstep", "GaitPlan",
    "Gait", "heading_vectors", "walk_steps",
]

LEFT, RIGHT = 0, 1
#: Lateral distance between the ankles when standing still (m).
STANCE_WIDTH = 0.18
#: Lateral distance between the ankles while walking (m); people walk on a narrower base.
WALK_WIDTH = 0.14
#: Largest heading change one step carries (rad): feet never point further apart than this.
MAX_TURN_PER_STEP = math.radians(80.0)


def heading_vectors(yaw):
    """Forward and left unit vectors ``(…, 2)`` of headings ``yaw`` (CCW from +X)."""
    yaw = np.asarray(yaw, dtype=float)
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    left = np.stack([-np.sin(yaw), np.cos(yaw)], -1)
    return fwd, left


@dataclass(frozen=True)
class Footstep:
    foot: int       # LEFT or RIGHT
    x: float        # ankle floor position at landing (m)
    y: float
    yaw: float      # foot heading at landing (rad)
    lift: int       # frame the toe leaves the floor
    land: int       # frame the foot is planted again

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])


@dataclass(frozen=True)
class Gait:
    """Timing of a walking gait: frames per step and the share of each step spent on two feet."""
    step_frames: int = 16            # 30 fps: 16 frames = 112.5 steps/min
    double_support: float = 0.24     # of a step: ~12 % of the stride on each double support
    fps: float = 30.0

    @property
    def swing_frames(self) -> int:
        return self.step_frames - max(1, int(round(self.double_support * self.step_frames)))

    @property
    def cadence(self) -> float:
        """Steps per minute."""
        return 60.0 * self.fps / self.step_frames


@dataclass(frozen=True)
class GaitPlan:
    fps: float
    n_frames: int
    start: tuple                     # ((x, y, yaw) left, (x, y, yaw) right), planted at frame 0
    steps: tuple = field(default_factory=tuple)

    def validate(self) -> None:
        last_land = [0, 0]
        last_lift = [None, None]
        flying = []
        for k, s in enumerate(self.steps):
            if s.foot not in (LEFT, RIGHT):
                raise ValueError(f"step {k}: foot must be LEFT or RIGHT")
            if not (last_land[s.foot] <= s.lift < s.land < self.n_frames):
                raise ValueError(f"step {k}: lift {s.lift} / land {s.land} out of order "
                                 f"(foot landed at {last_land[s.foot]}, plan has {self.n_frames} frames)")
            last_land[s.foot] = s.land
            last_lift[s.foot] = s.lift
            flying.append((s.lift, s.land))
        flying.sort()
        for (a0, b0), (a1, b1) in zip(flying, flying[1:]):
            if a1 < b0:
                raise ValueError(f"both feet in the air between frames {a1} and {b0}")

    def touchdowns(self):
        """``[(frame, foot), ...]`` of every landing, in time order."""
        return [(s.land, s.foot) for s in self.steps]


def walk_steps(centers, yaws, first_foot: int, t_first_land: int, gait: Gait,
               width: float = WALK_WIDTH, widths=None):
    """Footsteps placing alternate feet beside a sequence of body poses.

    ``centers[i]`` (2,) and ``yaws[i]`` are the body's floor position and
    heading when step ``i`` lands; the foot goes ``width/2`` to that side.
    Step ``i`` lands at ``t_first_land + i * step_frames`` and lifts
    ``swing_frames`` before.  Returns a list of :class:`Footstep`.
    """
    out = []
    foot = first_foot
    for i, (c, yaw) in enumerate(zip(centers, yaws)):
        w = width if widths is None else widths[i]
        _, left = heading_vectors(yaw)
        side = 1.0 if foot == LEFT else -1.0
        p = np.asarray(c, float) + side * 0.5 * w * left
        land = t_first_land + i * gait.step_frames
        out.append(Footstep(foot, float(p[0]), float(p[1]), float(yaw), land - gait.swing_frames, land))
        foot = 1 - foot
    return out
