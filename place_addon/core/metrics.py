"""Quality metrics of a demonstration (DESIGN §5), computed from the motion itself.

Contract
--------
Every function reads world-space joint data (a ``Clip`` or its FK arrays) and scene
geometry, never the planner's internal numbers, so the same definitions serve the
pipeline, the tests and the benchmarks.

``body_capsules(skeleton)``      bones as (parent, child, radius) capsules
``clearance(pos, scene, caps)``  smallest capsule distance to walking obstacles (m),
                                 negative = penetration; exact up to ``cap``
``foot_skate(pos, fps, idx, floor_offsets, floor_z)``  per-contact skate (m), see
                                 ``analysis.foot_contacts`` for the thresholds
``pointing_error_deg(wrist, tip, target)`` wrist → tip ray vs wrist → target
``gaze_error_deg(eye_pos, eye_rot, forward, observer)`` eye forward vs eye → observer
``arrival_error(root_xy, heading, goal_xy, goal_heading)`` (m, deg)
"""

from __future__ import annotations

import math
import weakref

import numpy as np

from . import quat
from .analysis import foot_contacts
from .analysis import foot_skate as _skate_runs
from .geometry import TriangleBVH

__all__ = ["body_capsules", "walk_obstacle_bvh", "clearance", "foot_skate", "pointing_error_deg",
           "gaze_error_deg", "arrival_error", "CLEARANCE_CAP"]

CLEARANCE_CAP = 0.1   # m: clearances are exact up to this; larger ones are reported as it

# Radii (m) by the child joint's name (without the Left/Right prefix).  The arm values are
# the action module's capsules; torso and legs are those of a slim adult.
_RADII = {
    "Spine": 0.12, "Spine1": 0.12, "Spine2": 0.12, "Neck": 0.09, "Head": 0.06, "HeadTop_End": 0.09,
    "Shoulder": 0.06, "Arm": 0.05, "ForeArm": 0.05, "Hand": 0.045, "HandIndex1": 0.035,
    "HandIndex2": 0.012, "HandIndex3": 0.012, "HandIndexTip": 0.012,
    "UpLeg": 0.08, "Leg": 0.065, "Foot": 0.05, "ToeBase": 0.04, "Toe_End": 0.03,
}
_SKIP = ("Eye",)
_DEFAULT_RADIUS = 0.04

_BVH_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _base(name: str) -> str:
    for p in ("Left", "Right"):
        if name.startswith(p):
            return name[len(p):]
    return name


def body_capsules(skeleton):
    """``(parents (B,), children (B,), radii (B,))`` of the body's bone capsules."""
    par, chi, rad = [], [], []
    for j in range(1, skeleton.n_joints):
        b = _base(skeleton.names[j])
        if b in _SKIP:
            continue
        par.append(int(skeleton.parents[j]))
        chi.append(j)
        rad.append(_RADII.get(b, _DEFAULT_RADIUS))
    return np.array(par), np.array(chi), np.array(rad)


def walk_obstacle_bvh(scene):
    """BVH over the triangles of ``walk == "block"`` objects (cached per scene), or None."""
    if scene in _BVH_CACHE:
        return _BVH_CACHE[scene]
    objs = [o for o in scene.objects if o.walk == "block" and len(o.triangles)]
    bvh = None
    if objs:
        verts, tris, off = [], [], 0
        for o in objs:
            verts.append(o.vertices)
            tris.append(o.triangles + off)
            off += len(o.vertices)
        bvh = TriangleBVH(np.concatenate(verts), np.concatenate(tris))
    _BVH_CACHE[scene] = bvh
    return bvh


def clearance(positions, scene, capsules, cap: float = CLEARANCE_CAP, stride: int = 1):
    """``(min clearance, frame, bone child index)`` of body capsules vs walking obstacles.

    ``positions`` (T, J, 3) world joints; every ``stride``-th frame plus the last is checked.
    """
    bvh = walk_obstacle_bvh(scene)
    if bvh is None:
        return math.inf, -1, -1
    par, chi, rad = capsules
    T = positions.shape[0]
    frames = np.unique(np.r_[np.arange(0, T, max(1, int(stride))), T - 1])
    p0 = positions[frames][:, par].reshape(-1, 3)
    p1 = positions[frames][:, chi].reshape(-1, 3)
    r = np.tile(rad, len(frames))
    d = bvh.segments_distance(p0, p1, cap + float(rad.max())) - r
    d = np.where(np.isfinite(d), d, cap)
    k = int(np.argmin(d))
    return float(min(d[k], cap)), int(frames[k // len(rad)]), int(chi[k % len(rad)])


def foot_skate(positions, fps, joint_idx, floor_offsets, floor_z: float = 0.0):
    """Per-contact skate (m) of the given foot joints: see ``analysis.foot_skate``."""
    p = positions[:, joint_idx]
    contacts = foot_contacts(p, fps, floor_offsets, floor_z)
    return _skate_runs(p, contacts)


def pointing_error_deg(wrist, tip, target) -> float:
    a = np.asarray(tip, float) - np.asarray(wrist, float)
    b = np.asarray(target, float) - np.asarray(wrist, float)
    c = np.dot(a, b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12)
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def gaze_error_deg(eye_pos, eye_rot, forward, observer) -> float:
    f = quat.rotate(np.asarray(eye_rot, float), np.asarray(forward, float))
    return pointing_error_deg(eye_pos, np.asarray(eye_pos, float) + f, observer)


def arrival_error(root_xy, heading, goal_xy, goal_heading):
    """``(distance m, |heading difference| degrees)``."""
    d = float(np.linalg.norm(np.asarray(root_xy, float)[:2] - np.asarray(goal_xy, float)[:2]))
    h = math.degrees(abs(math.atan2(math.sin(heading - goal_heading), math.cos(heading - goal_heading))))
    return d, h
