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
Standing height
    Where a skeleton's rest pose does not stand on the floor (BVH rest poses
    often hang from the hips), a foot joint's floor offset is estimated from
    the motion: the ``STAND_PERCENTILE`` percentile of its height over frames
    where it moves slower than ``CONTACT_SPEED``.
Gait phase
    0 at every left-foot strike (contact onset), 0.5 at every right-foot
    strike, linear in time in between; NaN before the first and after the last
    strike (no gait cycle is defined there).
Arm swing
    A hand's forward velocity relative to the root, in the root's heading frame
    (m/s): positive while the hand swings forward.  ``ARM_SWING_SPEED`` is the
    speed below which an arm counts as still.
Cyclic mismatch
    Mean distance over joints between the first and last pose of a clip, each
    expressed in its own root-heading frame (root's floor projection at the
    origin, heading along +X, heights kept): how far a cycle is from looping.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CONTACT_HEIGHT", "CONTACT_SPEED", "MIN_CONTACT_FRAMES_S",
    "joint_speeds", "foot_contacts", "contact_runs", "column_runs", "foot_skate", "angular_acceleration",
    "STAND_PERCENTILE", "ARM_SWING_SPEED", "standing_heights", "contact_onsets", "gait_phase",
    "phase_from_strikes", "root_speed", "arm_swing", "last_swing_sign", "first_swing_sign", "heading_frame",
    "cyclic_mismatch",
]

CONTACT_HEIGHT = 0.06       # m above the floor (ankle heights differ per skeleton: pass floor offsets)
CONTACT_SPEED = 0.25        # m/s horizontal
MIN_CONTACT_FRAMES_S = 0.05  # s
STAND_PERCENTILE = 10.0     # low, not the minimum: one glitchy frame must not set the floor offset
ARM_SWING_SPEED = 0.10      # m/s forward hand speed relative to the root; slower is "still"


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


def column_runs(mask: np.ndarray):
    """The runs of every column of a ``(T, K)`` boolean mask at once: ``(column, start,
    stop)`` arrays, column by column and in time order within a column (as
    :func:`contact_runs` of each column in turn)."""
    K = mask.shape[1]
    m = np.zeros((K, mask.shape[0] + 2), bool)
    m[:, 1:-1] = mask.T
    k, edges = np.nonzero(m[:, 1:] != m[:, :-1])
    return k[0::2], edges[0::2], edges[1::2]


def _run_frames(starts, stops):
    """Frame of every element of the runs ``[start, stop)``, run after run, and the offset
    of each run's first element."""
    lengths = stops - starts
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return np.arange(int(lengths.sum())) - np.repeat(offsets - starts, lengths), offsets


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
    k, a, b = column_runs(mask)
    short = b - a < min_len
    if short.any():
        frames, _ = _run_frames(a[short], b[short])
        mask[frames, np.repeat(k[short], (b - a)[short])] = False
    return mask


def foot_skate(positions: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """Skate per contact run (m): max horizontal drift from the run's first frame.

    Returns a flat array with one value per contact run over all feet (foot by foot, runs
    in time order).
    """
    k, a, b = column_runs(np.asarray(contacts, bool))
    if not len(k):
        return np.zeros(0)
    frames, offsets = _run_frames(a, b)
    foot = np.repeat(k, b - a)
    xy = positions[frames, foot, :2] - positions[np.repeat(a, b - a), foot, :2]
    return np.maximum.reduceat(np.linalg.norm(xy, axis=-1), offsets)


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


def _smooth(x: np.ndarray, frames: int) -> np.ndarray:
    """Centred moving average along axis 0 with edge values repeated (``frames`` odd or 1)."""
    from scipy.ndimage import uniform_filter1d
    if frames <= 1 or x.shape[0] < 2:
        return np.array(x, dtype=float)
    return uniform_filter1d(np.asarray(x, dtype=float), size=int(frames), axis=0, mode="nearest")


def standing_heights(positions: np.ndarray, fps: float, floor_z: float = 0.0,
                     speed: float = CONTACT_SPEED, percentile: float = STAND_PERCENTILE) -> np.ndarray:
    """Floor offsets ``(K,)`` of foot joints ``(T, K, 3)`` estimated from the motion (see contract).

    A joint that is never slow gets the same percentile over all frames.
    """
    positions = np.asarray(positions, dtype=float)
    z = positions[..., 2] - floor_z
    slow = joint_speeds(positions, fps) <= speed
    out = np.empty(positions.shape[1])
    for k in range(positions.shape[1]):
        zk = z[slow[:, k], k] if np.count_nonzero(slow[:, k]) >= 3 else z[:, k]
        out[k] = np.percentile(zk, percentile)
    return out


def contact_onsets(mask: np.ndarray) -> np.ndarray:
    """Frames where a 1-D contact mask switches on (foot strikes); frame 0 counts if in contact."""
    return np.array([a for a, _ in contact_runs(mask)], dtype=np.int64)


def gait_phase(contacts: np.ndarray) -> np.ndarray:
    """Gait phase ``(T,)`` from contacts ``(T, 2)`` [left, right] (see contract).

    Strikes at frame 0 are not strikes (the foot was already down), so a clip
    starting in double support begins its phase at its first real strike.
    Two strikes of the same foot in a row advance the phase by a whole cycle.
    """
    contacts = np.asarray(contacts, bool)
    events = sorted((int(f), side) for side in (0, 1) for f in contact_onsets(contacts[:, side])
                    if f > 0)
    return phase_from_strikes(contacts.shape[0], [f for f, _ in events], [s for _, s in events])


def phase_from_strikes(n_frames: int, frames, feet) -> np.ndarray:
    """Gait phase ``(n_frames,)`` from strike frames and their feet (0 left, 1 right), in time order."""
    T = int(n_frames)
    events = list(zip((int(f) for f in frames), (int(s) for s in feet)))
    phase = np.full(T, np.nan)
    if not events:
        return phase
    frames, values = [], []
    c = 0.0 if events[0][1] == 0 else 0.5
    prev = None
    for f, side in events:
        if prev is not None:
            c += 0.5 if side != prev else 1.0
        frames.append(f)
        values.append(c)
        prev = side
    frames = np.array(frames, float)
    inside = (np.arange(T) >= frames[0]) & (np.arange(T) <= frames[-1])
    phase[inside] = np.mod(np.interp(np.arange(T)[inside], frames, values), 1.0)
    return phase


def root_speed(root_xy: np.ndarray, fps: float, smooth_s: float = 0.25) -> np.ndarray:
    """Horizontal root speed ``(T,)`` (m/s), moving average over ``smooth_s`` seconds."""
    root_xy = np.asarray(root_xy, dtype=float)[:, :2]
    if root_xy.shape[0] < 2:
        return np.zeros(root_xy.shape[0])
    v = np.linalg.norm(np.gradient(root_xy, axis=0), axis=-1) * fps
    return _smooth(v, max(1, int(round(smooth_s * fps)) | 1))


def heading_frame(points: np.ndarray, root_xy: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Points ``(T, K, 3)`` in each frame's root-heading frame: root floor projection at the
    origin, heading (CCW from +X) along +X, heights unchanged."""
    points = np.asarray(points, dtype=float)
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    dx = points[..., 0] - root_xy[:, None, 0]
    dy = points[..., 1] - root_xy[:, None, 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, points[..., 2]], axis=-1)


def arm_swing(hand_positions: np.ndarray, root_positions: np.ndarray, heading: np.ndarray,
              fps: float, smooth_s: float = 0.1) -> np.ndarray:
    """Forward velocity ``(T, K)`` of hands ``(T, K, 3)`` relative to the root, in the heading frame."""
    local = heading_frame(hand_positions, np.asarray(root_positions)[:, :2], heading)
    if local.shape[0] < 2:
        return np.zeros(local.shape[:2])
    v = np.gradient(local[..., 0], axis=0) * fps
    return _smooth(v, max(1, int(round(smooth_s * fps)) | 1))


def last_swing_sign(velocity: np.ndarray, min_speed: float = ARM_SWING_SPEED):
    """``(sign, frame)`` of the last frame whose |velocity| ≥ ``min_speed`` (``(0, -1)`` if none):
    +1 when the last noticeable swing went forward, −1 backward."""
    idx = np.flatnonzero(np.abs(np.asarray(velocity)) >= min_speed)
    if idx.size == 0:
        return 0, -1
    return int(np.sign(velocity[idx[-1]])), int(idx[-1])


def first_swing_sign(velocity: np.ndarray, min_speed: float = ARM_SWING_SPEED):
    """``(sign, frame)`` of the first noticeable swing (see :func:`last_swing_sign`)."""
    idx = np.flatnonzero(np.abs(np.asarray(velocity)) >= min_speed)
    if idx.size == 0:
        return 0, -1
    return int(np.sign(velocity[idx[0]])), int(idx[0])


def cyclic_mismatch(positions: np.ndarray, root_xy: np.ndarray, heading: np.ndarray) -> float:
    """Mean joint distance (m) between the first and last pose in their root-heading frames."""
    positions = np.asarray(positions, dtype=float)
    ends = np.array([0, positions.shape[0] - 1])
    local = heading_frame(positions[ends], np.asarray(root_xy)[ends, :2], np.asarray(heading)[ends])
    return float(np.mean(np.linalg.norm(local[1] - local[0], axis=-1)))
