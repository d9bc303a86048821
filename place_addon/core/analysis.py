"""Motion measurements shared by the library, synthesis, tests and benchmarks (DESIGN §5).

Contract
--------
Every function takes a :class:`~place_addon.core.clip.Clip` (or its FK arrays)
and returns plain numpy values; none edits its input.  Thresholds are named
module constants so that every caller measures the same thing.

Foot contact
    A foot joint is in contact on a frame when it is low and slow:
    height above the floor ≤ ``CONTACT_HEIGHT`` and horizontal speed ≤
    ``CONTACT_SPEED``.  Runs shorter than ``MIN_CONTACT_FRAMES_S`` seconds are
    dropped as noise.
Foot skate
    For each contact run, the horizontal distance the joint travels from the
    start to every frame of the run, the maximum taken (metres).  Averaged per
    contact by callers that report one number.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CONTACT_HEIGHT", "CONTACT_SPEED", "MIN_CONTACT_FRAMES_S",
    "joint_speeds", "foot_contacts", "contact_runs", "foot_skate", "angular_acceleration",
]

CONTACT_HEIGHT = 0.06       # m above the floor (ankle heights differ per skeleton: pass floor offsets)
CONTACT_SPEED = 0.25        # m/s horizontal
MIN_CONTACT_FRAMES_S = 0.05  # s


def joint_speeds(positions: np.ndarray, fps: float, horizontal: bool = True) -> np.ndarray:
    """Speed ``(T, K)`` of joint positions ``(T, K, 3)``, central differences, m/s."""
    p = positions[..., :2] if horizontal else positions
    if p.shape[0] < 2:
        return np.zeros(p.shape[:2])
    v = np.gradient(p, axis=0) * fps
    return np.linalg.norm(v, axis=-1)


def contact_runs(mask: np.ndarray):
    """``[(start, stop), ...]`` half-open frame ranges where a 1-D boolean mask is true."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def foot_contacts(positions: np.ndarray, fps: float, floor_offsets, floor_z: float = 0.0,
                  height: float = CONTACT_HEIGHT, speed: float = CONTACT_SPEED) -> np.ndarray:
    """Contact mask ``(T, K)`` for foot joint positions ``(T, K, 3)``.

    ``floor_offsets[k]`` is joint k's height when the foot stands flat (an
    ankle is ~8 cm above the floor, a toe ~2 cm), so one threshold serves both.
    """
    positions = np.asarray(positions, dtype=float)
    rel = positions[..., 2] - floor_z - np.asarray(floor_offsets, dtype=float)[None]
    mask = (rel <= height) & (joint_speeds(positions, fps) <= speed)
    min_len = max(1, int(round(MIN_CONTACT_FRAMES_S * fps)))
    for k in range(mask.shape[1]):
        for a, b in contact_runs(mask[:, k]):
            if b - a < min_len:
                mask[a:b, k] = False
    return mask


def foot_skate(positions: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """Skate per contact run (m): max horizontal drift from the run's first frame.

    Returns a flat array with one value per contact run over all feet.
    """
    out = []
    for k in range(contacts.shape[1]):
        for a, b in contact_runs(contacts[:, k]):
            xy = positions[a:b, k, :2]
            out.append(float(np.max(np.linalg.norm(xy - xy[0], axis=-1))))
    return np.array(out)


def angular_acceleration(local_rotations: np.ndarray, fps: float) -> np.ndarray:
    """Magnitude of joint angular acceleration ``(T-2, J)`` in rad/s², from local rotations."""
    from . import quat
    q = quat.make_continuous(local_rotations, axis=0)
    if q.shape[0] < 3:
        return np.zeros((0, q.shape[1]))
    # Relative rotation between consecutive frames as an angular velocity vector.
    dq = quat.mul(quat.inv(q[:-1]), q[1:])
    omega = quat.log(dq) * fps
    return np.linalg.norm(np.diff(omega, axis=0), axis=-1) * fps
