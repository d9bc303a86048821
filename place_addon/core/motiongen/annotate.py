"""Annotations and measurements of generated clips (stage 4 of the generator).

Contract
--------
Pure functions of a clip (and, where the generator knows it, its plan):

* ``gait_phase(touchdowns, T)`` — ``(T,)`` in [0, 1): 0 at each left
  touchdown, 0.5 at each right touchdown, linear in between; extrapolated
  with the nearest step interval before the first and after the last
  touchdown, and held once the body stops.
* ``root_xyh(clip)`` — ``(T, 3)``: the root's floor position and unwrapped
  heading, exactly :meth:`Clip.floor_trajectory`.
* ``arm_swing(clip, a, b)`` — per arm, +1 if the wrist moves forward along the
  body's facing between frames ``a`` and ``b``, −1 if back (paper §7's S).
* ``cyclic_mismatch(clip)`` — largest distance (m) between a joint in the first
  and in the last frame, each expressed in its own root floor frame.
* ``mirror_meta(meta)`` — the metadata of the mirror image (signed angles
  negated, left/right names swapped, lateral coordinates negated).
"""

from __future__ import annotations

import numpy as np

from ..library_quality import body_frame

__all__ = ["gait_phase", "root_xyh", "arm_swing", "cyclic_mismatch", "mirror_meta", "body_frame_positions"]


def gait_phase(touchdowns, T: int) -> np.ndarray:
    td = sorted((int(f), int(foot)) for f, foot in touchdowns)
    if not td:
        return np.zeros(T)
    frames = np.array([f for f, _ in td], float)
    values = np.array([0.0 if foot == 0 else 0.5 for _, foot in td])
    # Unwrap: each touchdown adds half a cycle (feet alternate).
    values = values[0] + 0.5 * np.arange(len(td))
    if len(td) > 1:
        first_rate = 0.5 / (frames[1] - frames[0])
        last_rate = 0.5 / (frames[-1] - frames[-2])
    else:
        first_rate = last_rate = 0.5 / 15.0
    t = np.arange(T, dtype=float)
    ph = np.interp(t, frames, values)
    before = t < frames[0]
    ph[before] = values[0] - (frames[0] - t[before]) * first_rate
    after = t > frames[-1]
    # After the last touchdown the phase runs on until the next half cycle, then holds.
    ph[after] = np.minimum(values[-1] + (t[after] - frames[-1]) * last_rate, values[-1] + 0.5 - 1e-6)
    return np.mod(ph, 1.0)


def root_xyh(clip) -> np.ndarray:
    xy, h = clip.floor_trajectory()
    return np.concatenate([xy, h[:, None]], -1)


def body_frame_positions(clip) -> np.ndarray:
    """Joint positions ``(T, J, 3)`` relative to the root's floor point, rotated to face −Y."""
    return body_frame(clip)


def arm_swing(clip, a: int, b: int, wrists=("LeftHand", "RightHand")) -> dict:
    rel = body_frame_positions(clip)
    out = {}
    for side, name in zip(("left", "right"), wrists):
        j = clip.skeleton.index(name)
        forward = -(rel[b, j, 1] - rel[a, j, 1])       # body forward is −Y
        out[side] = 1 if forward >= 0.0 else -1
    return out


def cyclic_mismatch(clip) -> float:
    rel = body_frame_positions(clip)
    return float(np.max(np.linalg.norm(rel[-1] - rel[0], axis=-1)))


_SIGNED = ("direction_deg", "relative_heading_deg", "turn_deg", "azimuth_deg", "measured_turn_deg",
           "measured_direction_deg", "measured_relative_heading_deg")
_SIDES = ("lead_foot", "end_foot", "start_foot", "turn_foot", "hand")


def _swap(side: str) -> str:
    return {"left": "right", "right": "left"}.get(side, side)


def mirror_meta(meta: dict) -> dict:
    out = {}
    for key, value in meta.items():
        if key in _SIGNED:
            out[key] = -value
        elif key in _SIDES:
            out[key] = _swap(value)
        elif key in ("displacement", "target"):
            out[key] = [-value[0]] + list(value[1:])
        elif isinstance(value, dict) and set(value) <= {"left", "right"}:
            out[key] = {_swap(k): v for k, v in value.items()}
        else:
            out[key] = value
    return out
