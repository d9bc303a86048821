"""Quality metrics of a demonstration (DESIGN §5), computed from the motion itself.

Contract
--------
Every function reads world-space joint data (a ``Clip`` or its FK arrays) and scene
geometry, never the planner's internal numbers, so the same definitions serve the
pipeline, the tests and the benchmarks.

``body_capsules(skeleton)``      bones as (parent, child, radius) capsules
``clearance(pos, scene, caps)``  smallest capsule distance to walking obstacles (m) over
                                 every frame, negative = penetration; exact up to ``cap``
``foot_skate(pos, fps, idx, floor_offsets, floor_z)``  per-contact skate (m), see
                                 ``analysis.foot_contacts`` for the thresholds
``junction_skates(pos, fps, idx, floor_offsets, frames, window, floor_z)``  per frame, the
                                 largest skate (m) of the contacts overlapping ``frame ± window``
                                 (tour joins)
``pointing_error_deg(wrist, tip, target)`` wrist → tip ray vs wrist → target
``gaze_error_deg(eye_pos, eye_rot, forward, observer)`` eye forward vs eye → observer
``arrival_error(root_xy, heading, goal_xy, goal_heading)`` (m, deg)
"""

from __future__ import annotations

import math

import numpy as np

from . import quat
from .analysis import column_runs, foot_contacts
from .analysis import foot_skate as _skate_runs
from .geometry import segment_triangle_distance

__all__ = ["body_capsules", "clearance", "foot_skate", "junction_skates", "pointing_error_deg",
           "gaze_error_deg", "arrival_error", "CLEARANCE_CAP"]

CLEARANCE_CAP = 0.1   # m: clearances are exact up to this; larger ones are reported as it
_FIRST_EXACT = 64     # candidates whose exact clearance is computed before the rest are bounded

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


def _walk_triangles(scene):
    """``(a, b, c, lo, hi)`` of the walking obstacles' triangles (cached with the scene's
    geometry): corners (n, 3) and boxes as coordinate planes (3, n), or None when there are none."""
    cache = scene.geometry_cache
    if "metrics_walk_triangles" in cache:
        return cache["metrics_walk_triangles"]
    objs = [o for o in scene.objects if o.walk == "block" and len(o.triangles)]
    out = None
    if objs:
        a, b, c = (np.concatenate([np.take(o.vertices, o.triangles[:, k], axis=0) for o in objs])
                   for k in range(3))
        lo = np.ascontiguousarray(np.minimum(np.minimum(a, b), c).T)
        hi = np.ascontiguousarray(np.maximum(np.maximum(a, b), c).T)
        out = (a, b, c, lo, hi)
    cache["metrics_walk_triangles"] = out
    return out


# Boxes are kept as coordinate planes (3, ...): numpy compares and reduces whole planes far
# faster than a trailing axis of length 3.
def _boxes_meet(lo_a, hi_a, lo_b, hi_b):
    """Overlap of boxes given by (3, ...) corner planes, broadcast over the trailing axes."""
    out = (lo_a[0] <= hi_b[0]) & (hi_a[0] >= lo_b[0])
    for ax in (1, 2):
        out &= (lo_a[ax] <= hi_b[ax]) & (hi_a[ax] >= lo_b[ax])
    return out


def _box_gap(lo_a, hi_a, lo_b, hi_b):
    """Euclidean distance between boxes given by (3, n) corner planes (0 where they meet)."""
    out = np.zeros(lo_a.shape[1])
    for ax in range(3):
        g = np.maximum(np.maximum(lo_b[ax] - hi_a[ax], lo_a[ax] - hi_b[ax]), 0.0)
        out += g * g
    return np.sqrt(out)


def clearance(positions, scene, capsules, cap: float = CLEARANCE_CAP, stride: int = 1,
              block: int = 8):
    """``(min clearance, frame, bone child index)`` of body capsules vs walking obstacles.

    ``positions`` (T, J, 3) world joints; every ``stride``-th frame plus the last is checked
    (``stride`` 1: every frame).  When nothing comes within ``cap`` the answer is
    ``(cap, -1, -1)``; with no walking obstacles ``(inf, -1, -1)``.

    Exact, and cheap because bodies are mostly far from obstacles: a capsule within
    ``cap`` of a triangle has its box, grown by radius + ``cap``, overlapping the
    triangle's box, and so has the box it sweeps over ``block`` consecutive frames.
    Swept boxes are tested against every triangle box at once; only the frames of the
    overlapping (block, capsule, triangle) triples get the per-frame box test; the
    distance between the capsule's and the triangle's boxes bounds the clearance from
    below, and the exact segment–triangle distance is computed for the lowest bounds first,
    then only where the bound is not above the smallest distance found.
    """
    tris = _walk_triangles(scene)
    if tris is None:
        return math.inf, -1, -1
    ta, tb, tc, tlo, thi = tris
    par, chi, rad = capsules
    T = positions.shape[0]
    frames = np.unique(np.r_[np.arange(0, T, max(1, int(stride))), T - 1])
    F, B = len(frames), len(par)
    # Capsule boxes as planes (3, F, B), the frames padded to whole blocks with the last one.
    nb = -(-F // block)
    p = positions if F == T else positions[frames]
    pad = np.repeat(p[-1:], nb * block - F, axis=0)
    q0, q1 = (np.ascontiguousarray(np.take(np.concatenate([p, pad]), j, axis=1).transpose(2, 0, 1))
              for j in (par, chi))
    box_lo, box_hi = np.minimum(q0, q1), np.maximum(q0, q1)
    grow = np.asarray(rad, float) + cap
    seg_lo, seg_hi = box_lo - grow, box_hi + grow
    # Only triangles near the whole motion matter.
    lo_all, hi_all = seg_lo.reshape(3, -1).min(axis=1), seg_hi.reshape(3, -1).max(axis=1)
    near = np.flatnonzero(_boxes_meet(lo_all[:, None], hi_all[:, None], tlo, thi))
    if not near.size:
        return cap, -1, -1
    tlo, thi = tlo[:, near], thi[:, near]
    # Boxes each capsule sweeps over a block of frames (3, nb, B), and the whole body's.
    blo = seg_lo.reshape(3, nb, block, B).min(axis=2)
    bhi = seg_hi.reshape(3, nb, block, B).max(axis=2)
    kb, kt = np.nonzero(_boxes_meet(blo.min(axis=2)[:, :, None], bhi.max(axis=2)[:, :, None],
                                    tlo[:, None], thi[:, None]))
    if kb.size == 0:
        return cap, -1, -1
    # The capsules of those (block, triangle) pairs, then each triple's frames.
    kp, kc = np.nonzero(_boxes_meet(np.take(blo, kb, axis=1), np.take(bhi, kb, axis=1),
                                    np.take(tlo, kt, axis=1)[:, :, None], np.take(thi, kt, axis=1)[:, :, None]))
    if kp.size == 0:
        return cap, -1, -1
    kb, kt = kb[kp], kt[kp]
    f = (kb[:, None] * block + np.arange(block)).ravel()
    c = np.repeat(kc, block)
    t = np.repeat(kt, block)
    ok = f < F
    f, c, t = f[ok], c[ok], t[ok]
    fc = f * B + c                                     # (frame, capsule) on the flat planes
    ok = _boxes_meet(np.take(seg_lo.reshape(3, -1), fc, axis=1), np.take(seg_hi.reshape(3, -1), fc, axis=1),
                     np.take(tlo, t, axis=1), np.take(thi, t, axis=1))
    f, c, t, fc = f[ok], c[ok], t[ok], fc[ok]
    # A lower bound of each candidate's clearance: the distance between the capsule's box and
    # the triangle's box, less the radius.  Only candidates it puts below the cap can matter.
    lb = _box_gap(np.take(box_lo.reshape(3, -1), fc, axis=1), np.take(box_hi.reshape(3, -1), fc, axis=1),
                  np.take(tlo, t, axis=1), np.take(thi, t, axis=1)) - rad[c]
    ok = lb < cap + 1e-9
    f, c, t, lb = f[ok], c[ok], t[ok], lb[ok]
    if f.size == 0:
        return cap, -1, -1
    d = np.full(f.size, np.inf)

    def exact(k):
        g = near[t[k]]
        at = frames[f[k]]
        d[k] = segment_triangle_distance(positions[at, par[c[k]]], positions[at, chi[c[k]]],
                                         ta[g], tb[g], tc[g]) - rad[c[k]]

    if f.size <= 2 * _FIRST_EXACT:
        exact(np.arange(f.size))
    else:
        # The exact distance costs far more than the bound: first the candidates with the
        # lowest bounds, then only those whose bound does not rule them out.
        first = np.argpartition(lb, _FIRST_EXACT)[:_FIRST_EXACT]
        exact(first)
        rest = np.flatnonzero((lb <= d[first].min() + 1e-9) & np.isinf(d))
        if rest.size:
            exact(rest)
    k = int(np.argmin(d))       # ties: the first candidate, as with every distance computed
    if d[k] >= cap:
        return cap, -1, -1
    return float(d[k]), int(frames[f[k]]), int(chi[c[k]])


def foot_skate(positions, fps, joint_idx, floor_offsets, floor_z: float = 0.0, contacts=None):
    """Per-contact skate (m) of the given foot joints: see ``analysis.foot_skate``.
    ``contacts``: their contact mask (``foot_contacts``) when the caller has it."""
    p = positions[:, joint_idx]
    if contacts is None:
        contacts = foot_contacts(p, fps, floor_offsets, floor_z)
    return _skate_runs(p, contacts)


def junction_skates(positions, fps, joint_idx, floor_offsets, frames, window: int,
                    floor_z: float = 0.0, contacts=None):
    """``[(largest skate m, contacts), ...]``, one per frame of ``frames``, over the foot
    contacts that overlap ``frame - window .. frame + window``: where two clips are joined
    the feet must stay planted.  ``contacts`` counts the runs measured (0: no foot on the
    floor there).  The contacts are found once for all the frames (the argument
    ``contacts``: the joints' contact mask, ``foot_contacts``, when the caller has it)."""
    p = positions[:, joint_idx]
    if contacts is None:
        contacts = foot_contacts(p, fps, floor_offsets, floor_z)
    runs = [(k, a, b) for k, a, b in zip(*column_runs(contacts))]
    out = []
    for frame in frames:
        lo, hi = frame - window, frame + window + 1
        worst, n = 0.0, 0
        for k, a, b in runs:
            if a < hi and b > lo:
                xy = p[a:b, k, :2]
                worst = max(worst, float(np.max(np.linalg.norm(xy - xy[0], axis=-1))))
                n += 1
        out.append((worst, n))
    return out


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
