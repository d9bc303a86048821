"""Clip deformation M(r, h) of paper §5: bend the root's floor path and offset its heading.

Contract
--------
``deform(clip, r, h)`` returns a clip whose root floor trajectory is the
original one, re-integrated with every frame's floor displacement rotated by
a progressive angle ``r·s_i`` and whose heading is offset by ``h·s_i``, where
``s_i`` rises from 0 at the first frame to 1 at the last (proportional to the
distance travelled, so standing phases are not bent).  Frame 0 is unchanged.
The height of the root and every joint's local rotation below the root are
kept; the root rotation gains the yaw offset.  Zero values return the clip.

* ``r`` (rad) turns the direction of travel: the path bends, ending ``r``
  to the left (positive) or right of where it went.
* ``h`` (rad) turns the body: the final heading is offset by ``h``.

Bounds (enforced; :class:`DeformationError` beyond them): a small rotation
spread over a clip is invisible, a large one makes the character drift
sideways relative to where it faces.  ``MAX_BEND`` and ``MAX_TURN`` bound ``r``
and ``h`` for a clip; ``MAX_SLIP`` bounds ``|r − h|``, the angle between the
direction of travel and the facing that the deformation introduces.  Feet are
restored afterwards by leg IK (:mod:`.footfix`).
"""

from __future__ import annotations

import math

import numpy as np

from .. import quat
from ..clip import Clip

__all__ = ["MAX_BEND", "MAX_TURN", "MAX_SLIP", "DeformationError", "deform", "within_bounds",
           "progress", "progress_xy"]

MAX_BEND = math.radians(25.0)
MAX_TURN = math.radians(25.0)
MAX_SLIP = math.radians(12.0)


class DeformationError(ValueError):
    """Requested deformation exceeds the bounds that keep the motion natural."""


def within_bounds(r: float, h: float, scale: float = 1.0) -> bool:
    return (abs(r) <= MAX_BEND * scale + 1e-12 and abs(h) <= MAX_TURN * scale + 1e-12
            and abs(r - h) <= MAX_SLIP * scale + 1e-12)


def progress(clip: Clip) -> np.ndarray:
    """``s_i`` in [0, 1]: the fraction of the root's floor travel reached at frame ``i``.

    A clip that does not travel (turning on the spot) progresses with time instead.
    """
    return progress_xy(clip.root_translation[:, :2])


def progress_xy(xy: np.ndarray) -> np.ndarray:
    """:func:`progress` of a root floor track ``xy`` (T, 2)."""
    step = np.linalg.norm(np.diff(xy, axis=0), axis=-1)
    total = float(step.sum())
    if len(xy) < 2:
        return np.zeros(len(xy))
    if total < 1e-3:
        return np.linspace(0.0, 1.0, len(xy))
    return np.concatenate([[0.0], np.cumsum(step) / total])


def deform(clip: Clip, r: float, h: float, check: bool = True) -> Clip:
    if check and not within_bounds(r, h):
        raise DeformationError(
            f"deformation r={math.degrees(r):.1f}°, h={math.degrees(h):.1f}° exceeds the bounds "
            f"(|r| ≤ {math.degrees(MAX_BEND):.0f}°, |h| ≤ {math.degrees(MAX_TURN):.0f}°, "
            f"|r−h| ≤ {math.degrees(MAX_SLIP):.0f}°)")
    if r == 0.0 and h == 0.0:
        return clip
    s = progress(clip)
    root = clip.root_translation.copy()
    d = np.diff(clip.root_translation[:, :2], axis=0)
    # Rotate each displacement by the bend reached at its midpoint: second-order accurate.
    a = r * 0.5 * (s[1:] + s[:-1])
    c, sn = np.cos(a), np.sin(a)
    d_rot = np.stack([c * d[:, 0] - sn * d[:, 1], sn * d[:, 0] + c * d[:, 1]], axis=-1)
    root[1:, :2] = root[0, :2] + np.cumsum(d_rot, axis=0)
    rots = clip.rotations.copy()
    rots[:, 0] = quat.mul(quat.from_yaw(h * s), rots[:, 0])
    return clip.replace(root_translation=root, rotations=rots)
