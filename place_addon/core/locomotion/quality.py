"""Locomotion quality measurements (DESIGN §5), shared by tests and benchmarks.

Contract
--------
``measure(result, locoset, goal, scene=None, path=None) -> dict`` of plain
floats for one synthesised locomotion:

* ``arrival_cm`` / ``arrival_deg`` — root floor projection and heading at the
  last frame against the goal pose.
* ``skate_cm`` — foot skate per contact (median over contacts), contacts found
  by :func:`analysis.foot_contacts` on the ankles and toes with the rest-pose
  floor offsets, not by the synthesis' own annotation.
* ``clearance_m`` — smallest distance between the body's capsules and the
  walking obstacles over the motion (negative: penetration), when the scene is
  given; the capsules and the measure are :mod:`place_addon.core.metrics`'
  (one definition for every report).
* ``root_speed_jump`` / ``angular_velocity_jump`` — the largest change between
  consecutive frames at clip boundaries of the root's speed (m/s) and of any
  joint's angular velocity (rad/s), beside the same figure inside clips
  (``*_inside``) so a reader can see whether joins stand out.
* ``path_deviation_cm`` — largest distance of the root's floor projection from
  the path during walk and transition steps (departure and arrival clips have
  shapes of their own).
* ``corridor_excess_cm`` — with a clearance field and the body radius the path was
  planned for: per walk/transition frame, the root's distance from the path minus
  the free margin at the nearest path point (its clearance minus the body radius),
  the largest over the frames.  ≤ 0 means the body never left the corridor the
  planner verified; ``corridor_margin_cm`` is the margin at that frame.
* ``corridor_disk_excess_cm`` — the same corridor read as the planner's verification
  covers it: every path point ``q`` certifies the disk of radius ``clearance(q) −
  body_radius`` around it as room for the root (clearance is 1-Lipschitz), and a frame
  is inside when some such disk holds it.  This is the nearest-point figure relaxed
  only where the nearest point is not the one with room, on the open side of a corner
  that hugs an obstacle; it never admits a point closer than the body radius to an
  obstacle.  Largest over the walk/transition frames; ≤ 0 ok.
* ``corridor_free_excess_cm`` — the corridor as the planner's clearance field certifies
  it for a turning body: a root ``p`` is inside when the body there is clear by itself
  (``clearance(p) ≥ body_radius``) and ``p`` lies in some path point's obstacle-free disk
  (``|p − q| < clearance(q)``), so it is joined to the path through free space.  Where the
  path hugs an obstacle at a sharp corner the disks above shrink to the tracking margin
  (a few cm), narrower than any walking body rounds a corner; this one holds the open
  side of the corner, and nothing closer to an obstacle than the body radius.
  ``max(body_radius − clearance(p), min_q |p − q| − clearance(q))``, largest over the
  walk/transition frames; ≤ 0 ok.
* ``arm_corridor_excess_cm`` — the same disks for the arms, which swing wider than the
  body radius: the body the planner verified (a disk of ``body_radius`` around a root
  inside the corridor) stays inside the union of the disks of radius ``clearance(q)``,
  and an arm capsule (upper arm to the finger tips, sampled at its ends and middle,
  :func:`~.armswing.arm_chains`) is inside when some such disk holds it with its
  radius: ``min_q |p − q| − clearance(q) + radius``.  Largest over the walk/transition
  frames and both arms (≤ 0 ok); ``arm_corridor_joint`` names the capsule's child joint.
"""

from __future__ import annotations

import math

import numpy as np

from .. import metrics, quat
from ..analysis import foot_contacts, foot_skate
from .armswing import arm_chains
from .path import PathCurve

__all__ = ["measure", "corridor_disk_excess", "corridor_free_excess", "arm_corridor_excess"]

DISK_SPACING = 0.02         # m between the path points whose certified disks are tested


def corridor_disk_excess(curve, clearance, body_radius, points) -> np.ndarray:
    """Per point (N, 2): distance to the nearest certified disk's rim, negative inside
    (min over path samples q of |p − q| − (clearance(q) − body_radius))."""
    s = np.append(np.arange(0.0, curve.length, DISK_SPACING), curve.length)
    q = curve.point_at(s)
    room = clearance(q) - body_radius
    p = np.asarray(points, dtype=float)[:, :2]
    out = np.empty(len(p))
    for a in range(0, len(p), 256):           # bounded memory on long paths
        d = np.linalg.norm(p[a:a + 256, None] - q[None], axis=-1)
        out[a:a + 256] = np.min(d - room[None], axis=1)
    return out


def corridor_free_excess(curve, clearance, body_radius, points) -> np.ndarray:
    """Per root point (N, 2): how far outside the free corridor (see the module contract),
    negative inside: ``max(body_radius − clearance(p), corridor_disk_excess(…, 0, p))``."""
    p = np.asarray(points, dtype=float)[:, :2]
    return np.maximum(body_radius - clearance(p), corridor_disk_excess(curve, clearance, 0.0, p))


def arm_corridor_excess(curve, clearance, skeleton, positions):
    """``(excess (T,), child joint index (T,))``: per frame of world joint ``positions``
    (T, J, 3) the arms' largest distance outside the certified disks (see the module
    contract); zeros and −1 for a skeleton without arms."""
    T = len(positions)
    arms = arm_chains(skeleton)
    if not arms:
        return np.zeros(T), np.full(T, -1)
    excess, joints = [], []
    for arm in arms:
        a, b = positions[:, arm.parents, :2], positions[:, arm.children, :2]
        points = np.concatenate([a, b, 0.5 * (a + b)], axis=1)                 # (T, 3B, 2)
        outside = corridor_disk_excess(curve, clearance, 0.0, points.reshape(-1, 2))
        excess.append(outside.reshape(T, -1) + np.tile(arm.radii, 3)[None])
        joints.append(np.tile(arm.children, 3))
    excess, joints = np.concatenate(excess, axis=1), np.concatenate(joints)
    k = np.argmax(excess, axis=1)
    return excess[np.arange(T), k], joints[k]


def _boundary_jumps(clip, boundaries):
    xy = clip.root_translation[:, :2]
    speed = np.linalg.norm(np.diff(xy, axis=0), axis=1) * clip.fps          # (T-1,)
    q = quat.make_continuous(clip.rotations, axis=0)
    omega = quat.log(quat.mul(quat.inv(q[:-1]), q[1:])) * clip.fps           # (T-1, J, 3)
    d_speed = np.abs(np.diff(speed))                                        # change at frame i+1
    d_omega = np.max(np.linalg.norm(np.diff(omega, axis=0), axis=-1), axis=-1)
    at = np.zeros(len(d_speed), bool)
    for b in boundaries:
        for i in (b - 2, b - 1, b):
            if 0 <= i < len(at):
                at[i] = True
    inside = ~at
    pick = lambda a, m: float(a[m].max()) if np.any(m) else 0.0
    return pick(d_speed, at), pick(d_speed, inside), pick(d_omega, at), pick(d_omega, inside)


def measure(result, locoset, goal, scene=None, path=None, foot_joints=None,
            floor_offsets=None, clearance=None, body_radius=None, positions=None) -> dict:
    """``positions``: the world joint positions of ``result.clip`` (its FK) when the caller
    has them already."""
    clip = result.clip
    skel = clip.skeleton
    pos = clip.fk()[0] if positions is None else positions
    out = {"frames": clip.n_frames, "duration_s": clip.duration, "mode": result.mode}
    xy, heading = clip.floor_trajectory()
    out["arrival_cm"] = 100.0 * math.hypot(xy[-1, 0] - goal[0], xy[-1, 1] - goal[1])
    out["arrival_deg"] = abs(math.degrees((heading[-1] - goal[2] + math.pi) % (2 * math.pi) - math.pi))

    if foot_joints is None:
        foot_joints = [leg[2] for leg in locoset.legs]
    fi = skel.indices(foot_joints)
    if floor_offsets is None:
        rest, _ = skel.rest_world()
        floor_offsets = rest[fi, 2]
    contacts = foot_contacts(pos[:, fi], clip.fps, floor_offsets)
    skate = foot_skate(pos[:, fi], contacts)
    out["skate_cm"] = float(np.median(skate) * 100.0) if len(skate) else 0.0
    out["skate_max_cm"] = float(np.max(skate) * 100.0) if len(skate) else 0.0
    out["contacts"] = int(len(skate))
    out["lowest_foot_cm"] = float(np.min(pos[:, fi, 2] - np.asarray(floor_offsets)[None]) * 100.0)

    if scene is not None:
        value, frame, joint = metrics.clearance(pos, scene, metrics.body_capsules(skel), stride=2)
        out["clearance_m"] = value
        out["clearance_joint"] = skel.names[joint] if joint >= 0 else ""

    boundaries = [seg[2] for seg in result.segments[1:]]
    js, jsi, jw, jwi = _boundary_jumps(clip, boundaries)
    out.update(root_speed_jump=js, root_speed_jump_inside=jsi,
               angular_velocity_jump=jw, angular_velocity_jump_inside=jwi)

    if path is not None and len(path) > 1:
        curve = PathCurve(path)
        walking = np.zeros(clip.n_frames, bool)
        for kind, _, a, b in result.segments:
            if kind in ("walk", "transition"):
                walking[a:b + 1] = True
        s, dev = curve.project(xy[walking]) if walking.any() else (np.zeros(0), np.zeros(0))
        out["path_deviation_cm"] = float(np.max(dev)) * 100.0 if len(dev) else 0.0
        if clearance is not None and body_radius is not None and len(dev):
            margin = clearance(curve.point_at(s)) - body_radius
            k = int(np.argmax(dev - margin))
            out["corridor_excess_cm"] = float(dev[k] - margin[k]) * 100.0
            out["corridor_margin_cm"] = float(margin[k]) * 100.0
            out["corridor_disk_excess_cm"] = 100.0 * float(np.max(
                corridor_disk_excess(curve, clearance, body_radius, xy[walking])))
            out["corridor_free_excess_cm"] = 100.0 * float(np.max(
                corridor_free_excess(curve, clearance, body_radius, xy[walking])))
            arm, joint = arm_corridor_excess(curve, clearance, skel, pos[walking])
            if np.any(joint >= 0):
                k = int(np.argmax(arm))
                out["arm_corridor_excess_cm"] = 100.0 * float(arm[k])
                out["arm_corridor_joint"] = skel.names[joint[k]]
    return out
