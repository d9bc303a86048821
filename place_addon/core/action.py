"""Action synthesis (paper §6): pointing and touching by inverse blending of an example
cluster, with collision avoidance in blending space.

Contract
--------
Inputs
    * A cluster of example clips (``LibraryClip``, category ``action:point`` by default)
      on one skeleton.  ``meta["stroke_frame"]`` (int) is required; the gesture's first
      and last frames are read from ``meta["gesture_start_frame"]`` /
      ``meta["gesture_end_frame"]`` (``start_frame`` / ``end_frame`` are accepted too)
      and default to the clip's ends; ``meta["hand"]`` is ``"left"`` or ``"right"``
      (default ``"right"``).  A hand with no examples borrows the other hand's,
      mirrored (DESIGN §6: mirroring doubles coverage).
    * A ``placement.Stance`` (floor position xy, heading radians CCW from +X) and a
      target point in world coordinates (metres, Z up).
    * Optionally a ``scene.SceneModel``: every object's triangles are obstacles for
      the arm.

Outputs
    ``BlendedAction.synthesize(stance, target, scene=None) -> ActionResult``: the
    action clip in world space over the gesture timeline (start → stroke → end),
    the per-frame blend weights, stroke time, residual, clearance and the work
    done (see :class:`ActionResult`).  ``preferred_distance`` and ``feasible``
    implement ``placement.ActionModel``.

Method
    1. **Time alignment.**  Each example is mapped onto a common timeline by a
       piecewise-linear warp through its keys — gesture start, stroke, end of the
       stroke hold (``meta["stroke_end_frame"]`` when annotated) and gesture end —
       whose common times are the examples' median phase durations.  Each example is
       first moved so that its root's floor projection at gesture start is at the
       origin facing −Y (the canonical *body frame*); blending happens there and the
       result is placed at the stance (root from the stance, not from the examples).
    2. **Blending** ``A(w)``: per frame and joint, the normalised weighted sum of the
       examples' local quaternions, signs aligned beforehand to the per-(frame, joint)
       principal quaternion (Markley mean), so the blend is a smooth map of ``w``.
       Root translations blend linearly with ``w / Σw``.  Weights may vary per frame.
    3. **Inverse blending** at the stroke frame: Levenberg–Marquardt
       (``_levenberg_marquardt``) on the weights of the ``n_active``
       examples whose own stroke addresses the target best (the whole cluster when
       that is not enough), started from a non-negative least-squares guess.  It
       minimises the pointing-ray error ``û_ray − û_target`` (wrist → index tip
       against wrist → target; its norm is 2 sin(angle/2)) or, touching, the
       fingertip → target vector.  Bounds enter through ``w = lo + (hi − lo) σ(z)``:
       each weight in ``[-weight_margin, 1 + weight_margin]`` (0.25), ``Σw = 1``, and
       at most ``negative_budget`` (0.5) of negative weight in total — a slightly
       affine range.  Most solutions are nearly convex (median negative mass 0.02 over
       the test grid); the margin serves the corners of the built-in cluster (targets
       near the feet), and no joint turns further than the examples do (tested).  A
       small pull towards the initial guess picks, among exact solutions, the blend
       nearest to the closest examples.  Only the root → index-tip chain is evaluated
       (forward kinematics of 12 joints with rotation matrices, vectorised over
       candidate weight vectors so a finite-difference Jacobian costs one call).
       When no blend in that range addresses the target (outside coverage), the best
       *convex* blend is returned instead and its residual reported: the pose stays
       among the examples rather than being extrapolated into a broken one.
    4. **Collision avoidance in blending space** (with a scene).  Obstacle surfaces
       are sampled with small spheres ``S_i`` (``sphere_spacing`` apart, radius half
       that).  The collision potential of an arm point ``E`` is
       ``P_c = exp(-Σ_i min(d(E, S_i), ρ))``, ρ = ``clearance_goal + influence``: the
       paper's potential with distances saturated at ρ so that only nearby spheres
       push; ``collision_potential`` reports ``ln(P_c / P_c,free) = Σ_i (ρ − d_i)⁺``.
       Adjustments minimise the smooth surrogate ``Σ_i ((ρ − d_i)⁺)²`` (same zero
       set, same push direction) over seven points of the upper arm, forearm, hand
       and index finger.  The motion is first checked exactly against the mesh
       (``geometry.TriangleBVH.segments_distance`` on the arm capsules below, all
       frames in one query).  An upper arm, forearm or hand whose axis meets a surface
       on some frame (a limb going *through* an obstacle, not past it) is not avoided:
       blending space bends the arm around nearby obstacles but does not carry a limb
       back out of one within the deformation bound (81 of 84 such gestures over seeded
       stances in random rooms failed after the whole search, the rest needed 25–30 cm),
       so the action is infeasible at once.  One pass then visits the stroke hold's
       frames first (held on target, they can hardly move: when they cannot be cleared
       the pass ends before any other work), then the other
       frames at a resolution of ``resolution`` metres of fingertip travel; a frame
       that collides or is too close gets a weight change ``Δ`` found by inverse
       blending: one batched forward-kinematics call gives the Jacobian of the arm
       points with respect to the weights at that frame and at the next
       ``field_frames − 1`` frames, and Levenberg–Marquardt minimises the potential
       on that linearised kinematics with its analytic gradient (same bounds and
       negative budget).  ``Δ`` is spread to the neighbouring frames with a Hann
       window of half-width ``smooth_window_s``, faded out before the stroke hold
       (``hold_ramp_s``) so that the stroke keeps its weights; a frame inside the hold
       is adjusted with its pointing error in the objective, weighted to dominate.
       After each adjustment the frame is re-judged by the spheres and, when they
       cannot vouch for it, by the mesh (exact checks at intervals); the strength
       triples up to ``max_adjust`` times.  Finally every frame an adjustment touched
       is checked against the mesh in one batch; frames still too close get up to
       ``max_passes`` more visits.
    5. **Deformation bound.**  The largest fingertip displacement from the
       un-avoided motion must stay within ``max_deformation`` metres, the final
       clearance at least ``clearance_goal`` and the stroke error within
       ``max_stroke_error_deg``.  A frame that cannot be cleared, or a deformation past
       the bound, ends the pass at once: the result says ``feasible=False`` with the
       reason and carries the un-avoided motion, so the placement search moves on.

Arm capsules (radii in metres, slightly thicker than the rendered body so a
clearance of 2 cm is visible): upper arm 0.05, forearm 0.045, hand (wrist →
index knuckle) 0.035, index finger 0.012.  Clearance is the smallest
``distance(segment, mesh) - radius`` over these capsules and all frames;
negative values are penetration depths (a capsule crossing a surface counts as
its full radius deep).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import nnls
from scipy.spatial import ConvexHull, Delaunay, QhullError, cKDTree
from scipy.special import expit

from . import quat
from .clip import Clip
from .geometry import _rows, closest_point_on_triangle, segment_triangle_distance, segment_triangle_intersect
from .humanoid import ROLES
from .placement import ActionScreen, Feasibility, Stance

__all__ = [
    "ActionError", "ActionSettings", "ActionCluster", "BlendedAction", "ActionResult",
    "BlendSolution", "clusters_from_library", "arm_clearance", "pointing_error_deg",
]

_BODY_HEADING = -0.5 * math.pi        # canonical body frame faces −Y
_HANDS = ("right", "left")


class ActionError(ValueError):
    """The action cannot be built from this input (no cluster, missing annotations)."""


@dataclass(frozen=True)
class ActionSettings:
    """Tunable constants of inverse blending and avoidance (metres, seconds, degrees)."""

    # inverse blending
    n_active: int = 6                  # examples optimised (nearest by their own stroke error)
    weight_margin: float = 0.25        # each weight in [-m, 1 + m], Σw = 1 ...
    negative_budget: float = 0.5       # ... and at most this much negative weight in total
    weight_pull: float = 0.02          # pull towards the initial guess (residual units per weight)
    max_nfev: int = 40                 # optimiser evaluations per inverse blending
    point_tolerance_deg: float = 2.0   # a stroke error below this addresses the target
    touch_tolerance: float = 0.02      # m, same for touching
    # collision avoidance
    clearance_goal: float = 0.025      # m, wanted distance between arm capsules and the mesh
    influence: float = 0.035           # m beyond the goal where spheres still push (ρ = goal + influence)
    sphere_spacing: float = 0.04       # m between sphere centres on obstacle surfaces
    field_margin: float = 0.03         # m: spheres this far beyond ρ join one adjustment's field
    n_avoid: int = 8                   # examples whose weights avoidance may change
    field_frames: int = 2              # frames of the window whose field one adjustment sees
    field_stride: int = 2              # frames between them
    clearance_cap: float = 0.04        # m: clearances are exact up to this, larger ones reported as it
    resolution: float = 0.03           # m of fingertip travel between visited frames
    smooth_window_s: float = 0.3       # half-width of the Hann window spreading a weight change
    hold_ramp_s: float = 0.15          # changes outside the stroke hold fade to 0 over this
    max_deformation: float = 0.30      # m, largest allowed fingertip displacement
    max_stroke_error_deg: float = 3.0  # after avoidance
    max_adjust: int = 4                # adjustments per visited frame before moving on
    adjust_nfev: int = 8               # optimiser evaluations per adjustment
    max_passes: int = 2                # visits of frames still too close after the first pass
    touch_ignore: float = 0.08         # m around a touch target where contact is intended
    # cheap screen for the placement search (``BlendedAction.screen``)
    screen_margin_deg: float = 30.0    # direction this far outside the examples' strokes: out of reach
    screen_near_fraction: float = 0.8  # pointing target nearer the shoulder than this × arm length: too near
    screen_touch_margin: float = 0.10  # m a touch target may lie beyond the longest example extension
    screen_arm_axis: float = 0.05      # m from surfaces for the straight stroke arm's axis (upper-arm
    #                                    radius + clearance goal, less 2.5 cm for the straight-arm approximation)
    screen_gesture_stride: int = 3     # frames between the gesture poses checked for an arm passing through
    screen_stroke_clearance: float = 0.01  # m: the approximate stroke pose nearer the scene than this is rejected


#: Body-frame targets this close (m, per coordinate) are one inverse-blending problem: the
#: weights solved for one serve the other (their answers differ by rounding, far below the
#: optimiser's tolerance).
_SAME_TARGET_M = 1e-9


# -- arm geometry ---------------------------------------------------------------------
# Capsules as (from, to, radius) over the arm points (ActionCluster.arm_index); the
# potential's sample points as (point index a, point index b, fraction, radius).
_CAPSULES = ((0, 1, 0.05), (1, 2, 0.045), (2, 3, 0.035), (3, 4, 0.012))
_CAPSULE_NAMES = ("upper arm", "forearm", "hand", "index finger")
_RADII = np.array([r for _, _, r in _CAPSULES])
# Distance segments per stance in the screen: rest-pose capsules, stroke arm axis, stroke-pose capsules.
_SCREEN_DISTANCES = 2 * len(_CAPSULES) + 1
_POTENTIAL_POINTS = ((0, 1, 0.5, 0.05), (1, 2, 0.0, 0.045), (1, 2, 0.5, 0.045), (2, 3, 0.0, 0.04),
                     (2, 3, 0.6, 0.035), (3, 4, 0.5, 0.015), (3, 4, 1.0, 0.012))


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


# M(q) is a quadratic form of q: with the outer product qq = q qᵀ, every entry of the
# rotation matrix of q / |q| is a fixed linear combination of qq's 16 entries over |q|².
# One matmul instead of eighteen strided assignments (this is the inner loop of inverse
# blending).
_QQ_TO_MAT = np.zeros((16, 9))
for _e, _terms in enumerate((
        ((0, 0, 1), (1, 1, 1), (2, 2, -1), (3, 3, -1)),        # 00: w² + x² − y² − z²
        ((1, 2, 2), (0, 3, -2)),                                # 01: 2(xy − wz)
        ((1, 3, 2), (0, 2, 2)),                                 # 02: 2(xz + wy)
        ((1, 2, 2), (0, 3, 2)),                                 # 10: 2(xy + wz)
        ((0, 0, 1), (1, 1, -1), (2, 2, 1), (3, 3, -1)),        # 11: w² − x² + y² − z²
        ((2, 3, 2), (0, 1, -2)),                                # 12: 2(yz − wx)
        ((1, 3, 2), (0, 2, -2)),                                # 20: 2(xz − wy)
        ((2, 3, 2), (0, 1, 2)),                                 # 21: 2(yz + wx)
        ((0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, 1)))):      # 22: w² − x² − y² + z²
    for _a, _b, _c in _terms:
        _QQ_TO_MAT[4 * _a + _b, _e] += _c
del _e, _terms, _a, _b, _c


def _quat_to_mat(q):
    """Rotation matrices ``(..., 3, 3)`` of quaternions ``(..., 4)`` (w, x, y, z), any length."""
    qq = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
    n2 = qq[..., 0] + qq[..., 5] + qq[..., 10] + qq[..., 15]
    return ((qq @ _QQ_TO_MAT) / n2[..., None]).reshape(q.shape[:-1] + (3, 3))


def _azel(d):
    """Azimuth (CCW from the body's forward −Y, degrees) and elevation of body-frame directions."""
    d = np.asarray(d, float)
    return np.degrees(np.stack([np.arctan2(d[..., 0], -d[..., 1]),
                                np.arcsin(np.clip(d[..., 2], -1.0, 1.0))], axis=-1))


def pointing_error_deg(wrist, tip, target) -> np.ndarray:
    """Angle (degrees) between the ray wrist → tip and the direction wrist → target (DESIGN §5)."""
    a = _unit(np.asarray(tip, float) - np.asarray(wrist, float))
    b = _unit(np.asarray(target, float) - np.asarray(wrist, float))
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def _stance_xyh(stance):
    if isinstance(stance, Stance) or hasattr(stance, "heading"):
        xy = np.asarray(stance.position, float).reshape(2)
        return xy, float(stance.heading)
    x, y, h = (float(v) for v in stance)
    return np.array([x, y]), h


def _fd_model(rows, h=1e-6):
    """``x -> (r, J)`` from ``rows(X (N, m)) -> (N, r)``: forward differences in one batch call."""
    def model(x):
        R = rows(np.vstack([x, x + h * np.eye(len(x))]))
        return R[0], (R[1:] - R[0]).T / h
    return model


def _levenberg_marquardt(fun_jac, z0, max_nfev, ftol=1e-4, xtol=1e-10):
    """Unconstrained nonlinear least squares ``min |f(z)|²`` for ``fun_jac(z) -> (f, ∂f/∂z)``.

    Levenberg–Marquardt with Marquardt's diagonal scaling (as MINPACK) and Nielsen's damping
    update.  The problems here have at most a dozen unknowns and a few dozen residuals, so
    the iteration itself costs microseconds: written out rather than through
    ``scipy.optimize.least_squares``, whose per-evaluation bookkeeping cost several times
    the model.  One evaluation per iteration (residual and Jacobian together).  It stops
    when a step would change ``|f|²`` by less than ``ftol`` of itself (the remaining
    progress is along flat directions of the pull terms and moves no pose measurably) or
    ``z`` by less than ``xtol``.  Returns ``(z, evaluations)``.
    """
    z = np.asarray(z0, float)
    f, J = fun_jac(z)
    nfev = 1
    cost = float(f @ f)
    A, g = J.T @ J, J.T @ f
    scale = np.maximum(np.diag(A), 1e-12)
    mu, nu = 1e-3, 2.0
    eye = np.eye(len(z))
    while nfev < max_nfev and cost > 1e-30:
        try:
            h = np.linalg.solve(A + mu * (scale * eye), -g)
        except np.linalg.LinAlgError:
            break
        # MINPACK's tests: the step or the reduction the linear model promises is negligible.
        predicted = float(h @ (mu * scale * h - g))     # |f|² reduction of the damped linear model
        if predicted <= ftol * cost or float(np.linalg.norm(h)) <= xtol * (float(np.linalg.norm(z)) + xtol):
            break
        zn = z + h
        fn, Jn = fun_jac(zn)
        nfev += 1
        cost_n = float(fn @ fn)
        rho = (cost - cost_n) / predicted
        if rho > 0.0:
            converged = cost - cost_n <= ftol * cost
            z, f, J, cost = zn, fn, Jn, cost_n
            A, g = J.T @ J, J.T @ f
            scale = np.maximum(scale, np.diag(A))
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            if converged:
                break
        else:
            mu *= nu
            nu *= 2.0
    return z, nfev


def _weights_lsq(model, x0, lo, hi, pull, anchor, total, max_nfev, gauge=10.0, budget=None,
                 base=0.0):
    """Bounded nonlinear least squares over blend weights (or weight changes).

    Minimises ``|r(x)|² + pull²|x − anchor|² + gauge²(Σx − total)²`` over
    ``lo < x < hi``, where ``model(x) -> (r, ∂r/∂x)``.  With ``budget`` the weights
    ``base + x`` may hold at most that much negative weight in total (a stiff penalty
    on the excess): the per-weight box alone would let many small negative weights add
    up to a large extrapolation.  The bounds are built into the
    parameterisation ``x = lo + (hi − lo) σ(z)`` so that Levenberg–Marquardt
    (:func:`_levenberg_marquardt`) runs unconstrained.  Returns ``(x, model evaluations)``.
    """
    span = hi - lo
    u0 = np.clip((np.asarray(x0, float) - lo) / span, 1e-3, 1.0 - 1e-3)
    z0 = np.log(u0 / (1.0 - u0))
    stiff = 100.0
    pull_rows = pull * np.eye(len(span))

    def fun_jac(z):
        sig = expit(z)
        x = lo + span * sig
        dx = span * sig * (1.0 - sig)                  # ∂x/∂z
        r, J = model(x)
        f = [r, pull * (x - anchor), [gauge * (x.sum() - total)]]
        rows = [J * dx, pull_rows * dx, gauge * dx[None]]
        if budget is not None:
            neg = np.minimum(base + x, 0.0)
            e = max(0.0, -neg.sum() - budget)
            f.append([stiff * e])
            rows.append((-stiff * (neg < 0.0) * dx if e > 0.0 else np.zeros_like(dx))[None])
        return np.concatenate(f), np.vstack(rows)

    z, nfev = _levenberg_marquardt(fun_jac, z0, max_nfev)
    return lo + span * expit(z), nfev


# -- the aligned cluster ----------------------------------------------------------------

def _meta_frame(meta, keys, default):
    for k in keys:
        if k in meta and meta[k] is not None:
            return int(meta[k])
    return int(default)


def _markley_align(q):
    """Flip the signs of ``q`` (K, ..., 4) into the hemisphere of their principal quaternion."""
    M = np.einsum("k...i,k...j->...ij", q, q)
    _, vecs = np.linalg.eigh(M)
    ref = vecs[..., :, -1]
    s = np.sign(np.einsum("k...i,...i->k...", q, ref))
    s[s == 0] = 1.0
    return q * s[..., None]


class ActionCluster:
    """Time-aligned examples of one hand, in the canonical body frame.

    Attributes: ``skeleton``, ``fps``, ``hand``, ``names`` (K,), ``n_frames`` (T),
    ``stroke_frame`` (index on the common timeline), ``rotations`` (K, T, J, 4),
    ``root`` (K, T, 3), ``metas`` (K dicts), ``chain`` (joint indices root → index tip),
    ``stroke_wrist`` / ``stroke_tip`` / ``stroke_shoulder`` (K, 3) at the stroke.
    """

    def __init__(self, clips, hand: str, roles=None, mirrored: bool = False, aligned=None):
        """``aligned``: ``(rotations, root)`` of an earlier alignment of these very clips
        (``clusters_from_library``'s disk cache); when their shapes fit, the time warp is not
        run again (``reused_alignment``)."""
        clips = list(clips)
        if not clips:
            raise ActionError(f"no examples for the {hand} hand")
        skel = clips[0].clip.skeleton
        self.skeleton = skel
        self.hand = hand
        self.mirrored_from_other_hand = bool(mirrored)
        self.names = tuple(c.name for c in clips)
        self.metas = tuple(dict(c.meta) for c in clips)
        self.fps = float(clips[0].clip.fps)
        keys = []
        for c in clips:
            n = c.clip.n_frames
            if "stroke_frame" not in c.meta:
                raise ActionError(f"example {c.name!r} has no stroke_frame annotation")
            st = int(c.meta["stroke_frame"])
            s0 = _meta_frame(c.meta, ("gesture_start_frame", "start_frame"), 0)
            s1 = _meta_frame(c.meta, ("gesture_end_frame", "end_frame"), n - 1)
            # The end of the stroke hold is a fourth key when annotated (built-in library).
            se = _meta_frame(c.meta, ("stroke_end_frame",), st)
            if not 0 <= s0 <= st <= se <= s1 <= n - 1:
                raise ActionError(f"example {c.name!r}: gesture frames {s0} ≤ stroke {st} ≤ "
                                  f"{se} ≤ {s1} must lie inside its {n} frames")
            keys.append(np.array((s0, st, se, s1)) / c.clip.fps)
        keys = np.array(keys)
        # Common key frames: the examples' median phase durations, in frames of the cluster.
        spans = np.round(np.median(np.diff(keys, axis=1), axis=0) * self.fps).astype(int)
        common = np.concatenate([[0], np.cumsum(spans)])
        self.key_frames = common
        self.stroke_frame = int(common[1])
        self.stroke_end_frame = int(common[2])
        self.n_frames = int(common[-1]) + 1
        K, J = len(clips), skel.n_joints
        if (aligned is not None and np.shape(aligned[0]) == (K, self.n_frames, J, 4)
                and np.shape(aligned[1]) == (K, self.n_frames, 3)):
            self.rotations, self.root = (np.asarray(a, float) for a in aligned)
            self.reused_alignment = True
            self._setup_chain(roles)
            return
        self.reused_alignment = False
        i = np.arange(self.n_frames, dtype=float)
        rots, roots = [], []
        for c, k in zip(clips, keys):
            # Piecewise-linear time warp through the keys: common frame → example time.
            if len(np.unique(common)) == len(common):
                t = np.interp(i, common, k)
            else:                      # a zero-length phase (no hold annotated): merge its keys
                u, first = np.unique(common, return_index=True)
                t = np.interp(i, u, k[first])
            aligned = c.clip.sample(t)
            xy, h = aligned.floor_trajectory()
            yaw = _BODY_HEADING - h[0]
            shift = -quat.rotate(quat.from_yaw(yaw), np.array([xy[0, 0], xy[0, 1], 0.0]))[:2]
            canon = aligned.transformed(yaw, shift)
            rots.append(canon.rotations)
            roots.append(canon.root_translation)
        self.rotations = _markley_align(np.stack(rots))
        self.root = np.stack(roots)
        self._setup_chain(roles)

    def _setup_chain(self, roles):
        skel = self.skeleton
        side = self.hand
        names = roles or {}
        wrist_name = names.get(f"{side}_wrist", ROLES[f"{side}_wrist"])
        tip_name = names.get(f"{side}_index_tip", names.get(f"{side}_hand_tip", ROLES[f"{side}_index_tip"]))
        if not (skel.has(wrist_name) and skel.has(tip_name)):
            raise ActionError(f"skeleton has no {side} wrist/index tip ({wrist_name!r}, {tip_name!r}); "
                              "pass roles={'<side>_wrist': ..., '<side>_index_tip': ...}")
        chain = skel.chain(skel.index(tip_name))
        wrist = skel.index(wrist_name)
        if wrist not in chain or chain.index(wrist) < 3 or chain.index(wrist) == len(chain) - 1:
            raise ActionError(f"{wrist_name!r} is not an ancestor of {tip_name!r} below an elbow "
                              "and a shoulder")
        w = chain.index(wrist)
        self.chain = np.array(chain)
        # Arm points on the chain: shoulder, elbow, wrist, knuckle (first joint past the wrist), tip.
        self.arm_index = np.array([w - 2, w - 1, w, w + 1, len(chain) - 1])
        self.offsets = skel.offsets[self.chain]
        self._chain_offsets = self.offsets[1:, None, :, None]    # (C − 1, 1, 3, 1): matmul's columns
        self.chain_rotations = np.ascontiguousarray(self.rotations[:, :, self.chain])
        eye = np.eye(len(self.names))
        P = self.chain_positions(eye, np.full(len(eye), self.stroke_frame))
        self.stroke_shoulder = P[:, self.arm_index[0]]
        self.stroke_wrist = P[:, self.arm_index[2]]
        self.stroke_tip = P[:, self.arm_index[4]]
        ext = np.linalg.norm(self.stroke_tip - self.stroke_shoulder, axis=-1)
        self.reach = float(np.median(ext))
        self.reach_range = (float(ext.min()), float(ext.max()))
        self.stroke_dirs = _unit(self.stroke_tip - self.stroke_shoulder)
        self.shoulder = np.median(self.stroke_shoulder, axis=0)
        # The examples' stroke directions as (azimuth, elevation) in degrees, and their
        # convex hull: the part of the sky the cluster can interpolate.
        self.stroke_azel = _azel(self.stroke_dirs)
        try:
            self._hull = ConvexHull(self.stroke_azel)
        except (QhullError, ValueError):      # fewer than three examples, or all in a line
            self._hull = None
        # Joints the action drives: everything above the root's child on the arm chain.
        inside = np.zeros(skel.n_joints, bool)
        inside[self.chain[1]] = True
        for j in range(self.chain[1] + 1, skel.n_joints):
            inside[j] = inside[skel.parents[j]]
        self.upper_body = inside

    @property
    def n_examples(self) -> int:
        return len(self.names)

    def covers(self, target_b, mode: str = "point", margin_deg: float = 5.0):
        """A-priori coverage of a body-frame target: ``(covered, why_not)``.

        The direction from the shoulder to the target, as azimuth (CCW from the facing)
        and elevation, must lie inside the convex hull of the examples' stroke
        directions (shoulder → index tip), or at most ``margin_deg`` outside it (the
        affine margin of the weights reaches about that far).  Pointing: the target
        must also lie beyond the extended arm (``reach`` + 5 cm from the shoulder;
        nearer targets need a bent-arm gesture the examples do not show).  Touching:
        its distance from the shoulder must be within the examples' stroke extensions
        ± 3 cm.
        """
        v = np.asarray(target_b, float) - self.shoulder
        dist = float(np.linalg.norm(v))
        az, el = _azel(v / max(dist, 1e-9))
        if self._hull is not None:
            eq = self._hull.equations                     # unit normals: n·p + b ≤ 0 inside
            outside = float(np.max(eq[:, :2] @ np.array([az, el]) + eq[:, 2]))
            if outside > margin_deg:
                lo, hi = self.stroke_azel.min(axis=0), self.stroke_azel.max(axis=0)
                return False, (f"its direction (azimuth {az:.0f}°, elevation {el:.0f}°) is "
                               f"{outside:.0f}° outside the examples' strokes (azimuth "
                               f"{lo[0]:.0f}…{hi[0]:.0f}°, elevation {lo[1]:.0f}…{hi[1]:.0f}°)")
        if mode == "touch":
            lo, hi = self.reach_range
            if not lo - 0.03 <= dist <= hi + 0.03:
                return False, (f"it is {dist:.2f} m from the shoulder; the examples reach "
                               f"{lo:.2f}–{hi:.2f} m")
        elif dist < self.reach + 0.05:
            return False, (f"it is {dist:.2f} m from the shoulder, within the extended arm "
                           f"({self.reach:.2f} m)")
        return True, ""

    # -- blending ------------------------------------------------------------------
    def chain_positions(self, W, frames) -> np.ndarray:
        """Body-frame positions ``(N, C, 3)`` of the chain for weight rows ``W`` (N, K) at ``frames`` (N,)."""
        W = np.asarray(W, float)
        frames = np.asarray(frames, dtype=np.int64)
        if np.all(frames == frames[0]):
            # One frame for all rows (the stroke, or one visited frame): a plain matmul.
            q = (W @ self.chain_rotations[:, frames[0]].reshape(len(self.names), -1)).reshape(
                len(W), -1, 4)
            root = W @ self.root[:, frames[0]]
        elif not (W - W[0]).any():
            # One weight row for every frame (a motion avoidance has not changed): one weighted
            # sum (einsum, not a matmul: see blend).
            q = np.einsum("k,kncd->ncd", W[0], self.chain_rotations[:, frames])
            root = np.einsum("k,knd->nd", W[0], self.root[:, frames])
        else:
            q = np.einsum("nk,kncd->ncd", W, self.chain_rotations[:, frames])
            root = np.einsum("nk,knd->nd", W, self.root[:, frames])
        M = _quat_to_mat(q)                      # normalises: blending is q = Σ w q_k / |·|
        root /= W.sum(axis=1, keepdims=True)
        C = len(self.chain)
        # World rotations down the chain (one product per link), then every link's offset
        # rotated by its parent's in one call and the positions summed down the chain.
        Rw = np.empty((C - 1, len(W), 3, 3))
        Rw[0] = M[:, 0]
        for c in range(1, C - 1):
            np.matmul(Rw[c - 1], M[:, c], out=Rw[c])
        pos = np.empty((len(W), C, 3))
        pos[:, 0] = root
        pos[:, 1:] = (Rw @ self._chain_offsets)[..., 0].transpose(1, 0, 2)
        return np.cumsum(pos, axis=1, out=pos)

    def arm_points(self, W, frames) -> np.ndarray:
        """Shoulder, elbow, wrist, knuckle, tip ``(N, 5, 3)`` in the body frame."""
        return self.chain_positions(W, frames)[:, self.arm_index]

    def blend(self, W) -> Clip:
        """The blended motion ``A(W)`` in the body frame; ``W`` is (K,) or per frame (T, K)."""
        W = np.asarray(W, float)
        if W.ndim == 1 or not (W - W[0]).any():
            # One weight row for every frame: one weighted sum.  (einsum, not a matmul: a
            # matmul this large wakes OpenBLAS's threads, whose spinning doubled the whole
            # plan's CPU time on two cores.)
            w = W if W.ndim == 1 else W[0]
            q = np.einsum("k,ktjd->tjd", w, self.rotations)
            root = np.einsum("k,ktd->td", w, self.root) / w.sum()
        else:
            q = np.einsum("tk,ktjd->tjd", W, self.rotations)
            root = np.einsum("tk,ktd->td", W, self.root) / W.sum(axis=1, keepdims=True)
        # Normalised and continuous here: a Clip's own check would normalise again.
        q = quat.make_continuous(quat.normalize(q))
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(root))):
            raise ActionError("blend weights give a non-finite motion")
        return Clip.trusted(self.skeleton, self.fps, root, q)


def _mirror_library_clip(c):
    from .library import LibraryClip
    meta = dict(c.meta)
    meta["hand"] = "left" if meta.get("hand", "right") == "right" else "right"
    return LibraryClip(c.name + "_mirror", c.category, c.clip.mirrored(), {}, meta)


def _clusters_key(library, clips, category, roles):
    """Content key of the clusters of ``clips``: their motion and annotations, the skeleton,
    the roles and the code that aligns them."""
    import json
    from . import clip as clip_module, kinematics, prepcache, skeleton as skeleton_module
    sk = library.skeleton
    rest = sk.rest_rotations if sk.rest_rotations is not None else np.zeros(0)
    parts = [category, json.dumps(roles, sort_keys=True, default=str), tuple(sk.names), sk.parents,
             sk.offsets, rest, np.asarray(sk.forward, float),
             prepcache.source_digest(sys.modules[__name__], clip_module, quat, kinematics, skeleton_module)]
    for c in clips:
        parts += [c.name, json.dumps(c.meta, sort_keys=True, default=str), float(c.clip.fps),
                  c.clip.root_translation, c.clip.rotations]
    return prepcache.digest(*parts)


def clusters_from_library(library, category: str = "action:point", roles=None) -> dict:
    """``{"right": ActionCluster, "left": ActionCluster}`` from a library's action clips.

    A hand without examples gets the other hand's mirrored.  Raises
    :class:`ActionError` when the library has no clip of ``category``.  The time-aligned
    examples are cached on disk (``prepcache``), keyed by the clips' content and this
    module's code: aligning them is most of the action's start-up cost.
    """
    from . import prepcache
    clips = library.category(category)
    if not clips:
        raise ActionError(f"the motion library has no {category!r} examples")
    if roles is None:
        roles = dict((library.provenance or {}).get("roles", {})) or None
    by_hand = {h: [c for c in clips if c.meta.get("hand", "right") == h] for h in _HANDS}
    key = _clusters_key(library, clips, category, roles)
    cached = prepcache.load("action-clusters", key)
    out = {}
    for h in _HANDS:
        other = "left" if h == "right" else "right"
        mirrored = not by_hand[h]
        aligned = None
        if cached is not None and f"{h}_rotations" in cached and f"{h}_root" in cached:
            aligned = (cached[f"{h}_rotations"], cached[f"{h}_root"])
        src = by_hand[h] if not mirrored else [_mirror_library_clip(c) for c in by_hand[other]]
        out[h] = ActionCluster(src, h, roles, mirrored=mirrored, aligned=aligned)
    if not all(cl.reused_alignment for cl in out.values()):
        arrays = {}
        for h, cl in out.items():
            arrays[f"{h}_rotations"], arrays[f"{h}_root"] = cl.rotations, cl.root
        prepcache.save("action-clusters", key, arrays)
    return out


# -- results ---------------------------------------------------------------------------

@dataclass(frozen=True)
class BlendSolution:
    """Inverse blending at the stroke: weights over the cluster's examples and the residual."""

    hand: str
    weights: np.ndarray        # (K,), Σ = 1
    residual_deg: float        # pointing error at the stroke (degrees)
    fingertip_distance: float  # m, fingertip → target at the stroke
    residual: float            # the mode's residual: degrees (point) or metres (touch)
    within_tolerance: bool     # residual within the settings' tolerance
    covered: bool              # a-priori coverage of the target (ActionCluster.covers)
    coverage_note: str         # why not covered ("" when covered)
    nfev: int                  # model evaluations of the optimiser
    target_b: np.ndarray | None = None  # the body-frame target solved for (cluster frame)
    # (body-frame target at the stance before ``align``, inverse blending's initial guess
    # there): the guess that placed the aligned stance (None without ``align``)
    guess: tuple | None = None


@dataclass(frozen=True)
class ActionResult:
    """The synthesized action.

    ``clip``: world-space motion over the gesture timeline (frame 0 = gesture start);
    every joint is blended, ``upper_body`` (J,) marks the joints the action drives
    (the coordination stage takes those and keeps its own legs).
    ``weights`` (T, K): per-frame blend weights over ``example_names``.
    ``stroke_frame`` / ``stroke_time`` (s): the stroke on that timeline.
    ``residual_deg``: pointing error at the stroke; ``fingertip_distance`` (m);
    ``residual``: the mode's residual (degrees for pointing, metres for touching);
    ``hold_error_deg``: the largest pointing error over the stroke hold;
    ``within_tolerance``: residual within the settings' tolerance; ``covered``: the
    target is inside the cluster's a-priori coverage (``ActionCluster.covers``).
    ``min_clearance`` (m): arm capsules to the scene over all frames after avoidance
    (inf without a scene; exact up to ``ActionSettings.clearance_cap``, larger values
    reported as the cap); ``clearance_before``: the same for the motion before
    avoidance.  ``collision_potential``: ln(P_c / P_c,free) at the pose nearest to the
    obstacles after avoidance.  ``deformation`` (m): largest fingertip displacement caused by the
    avoidance.  ``adjusted_frames``: visited frames whose weights were changed;
    ``mesh_checks``: arm poses checked exactly against the mesh; ``mesh_queries``:
    calls into the BVH.  ``feasible`` with ``reason`` (empty when feasible).
    ``meta``: the dominant example's annotations useful downstream (arm swing).
    """

    clip: Clip
    hand: str
    example_names: tuple
    weights: np.ndarray
    stroke_frame: int
    stroke_time: float
    mode: str
    residual_deg: float
    fingertip_distance: float
    residual: float
    hold_error_deg: float
    within_tolerance: bool
    covered: bool
    min_clearance: float
    clearance_before: float
    deformation: float
    collision_potential: float
    adjusted_frames: int
    mesh_checks: int
    mesh_queries: int
    feasible: bool
    reason: str
    upper_body: np.ndarray
    meta: dict = field(default_factory=dict)


# -- obstacle model ----------------------------------------------------------------------

def _sample_triangles_in_box(tris, h, lo, hi):
    """The points of each triangle's barycentric grid (at most ``h`` between neighbours along
    the edges) that fall inside the box [lo, hi], in triangle order.

    Only the grid's (i, j) rectangle that can reach the box is generated: the box's corners
    projected on the triangle's plane bound it (the projection contains box ∩ plane), so a
    large floor or wall far from the arm costs nothing.  The points are the same floats as
    the whole grid's, so sampling a scene box by box gives the same spheres.
    """
    tris = tris[np.all((tris.max(axis=1) >= lo) & (tris.min(axis=1) <= hi), axis=1)]
    if not len(tris):
        return np.zeros((0, 3))
    a, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    L = np.max(np.linalg.norm(np.stack([e1, e2, e2 - e1], 1), axis=-1), axis=1)
    n = np.maximum(1, np.ceil(L / h)).astype(np.int64)
    corners = np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), -1).reshape(-1, 3)
    uv = np.einsum("tkc,tmc->tmk", np.linalg.pinv(np.stack([e1, e2], -1)), corners[None] - a[:, None])
    i0 = np.clip(np.floor(uv.min(axis=1) * n[:, None]).astype(np.int64) - 1, 0, n[:, None])
    i1 = np.clip(np.ceil(uv.max(axis=1) * n[:, None]).astype(np.int64) + 1, 0, n[:, None])
    # Degenerate (needle or point) triangles have no plane to project on: their whole grid.
    flat = np.linalg.norm(np.cross(e1, e2), axis=-1) <= 1e-12 * np.maximum(L * L, 1e-30)
    i0[flat], i1[flat] = 0, n[flat, None]
    pts = []
    for t in range(len(tris)):
        i, j = np.meshgrid(np.arange(i0[t, 0], i1[t, 0] + 1), np.arange(i0[t, 1], i1[t, 1] + 1),
                           indexing="ij")
        keep = i + j <= n[t]
        u, v = i[keep] / n[t], j[keep] / n[t]
        q = a[t] + u[:, None] * e1[t] + v[:, None] * e2[t]
        pts.append(q[np.all((q >= lo) & (q <= hi), axis=1)])
    return np.concatenate(pts)


def _packed_cells(q):
    """Integer cells (n, 3) as one int64 each, so duplicates are found by a 1-D sort
    (``np.unique(axis=0)`` sorts rows as opaque records, ~50× slower); rows as-is when a
    coordinate does not fit in 21 bits."""
    lo = q.min(axis=0) if len(q) else np.zeros(3, np.int64)
    q = q - lo
    if len(q) and q.max() >= (1 << 21):
        return np.ascontiguousarray(q).view([("", q.dtype)] * 3).ravel()
    return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]


class _Spheres:
    """The obstacle spheres of one box of blocks: their centres and a KD-tree (None: no spheres)."""

    def __init__(self, box, centres):
        self.box = box
        self.centres = centres
        self.tree = cKDTree(centres) if len(centres) else None


class _Obstacles:
    """One scene's obstacles: its BVH for exact checks and small spheres on its surfaces.

    The sphere centres sample every triangle at ``spacing``; each sphere has radius
    ``spacing / 2``.  A scene model is immutable and placement asks the same scene for many
    stances, so this is cached per (scene geometry, spacing).  The spheres are sampled lazily in
    cubic blocks (``_BLOCK`` snapping cells a side) only where an arm comes: a room's walls
    and floor hold hundreds of thousands of spheres, the arm's reach a few thousand.
    """

    _BLOCK = 48          # snapping cells (spacing / 4 each) per block side: 0.48 m at 4 cm

    def __init__(self, scene, spacing):
        # The scene's objects, not the scene: this lives in the geometry cache that every
        # ``with_task`` copy of the scene shares, whatever its task.
        self.objects = scene.objects
        self.bvh, self.owner = scene.all_bvh
        # Exact distance checks: the scene's triangles (brute force) or, for large scenes, the BVH.
        self.triangles = _scene_triangles(scene)
        self.spacing = float(spacing)
        self.radius = 0.5 * self.spacing
        self._snap = 0.25 * self.spacing
        self._blocks = {}                              # block index (3,) → its sphere centres
        self._spheres = _Spheres(None, np.zeros((0, 3)))

    def _sample_blocks(self, b0, b1):
        """Sphere centres of every block in [b0, b1] not sampled yet (``_blocks``).

        Shared edges are sampled twice; snapping to a grid of ``spacing / 4`` drops the
        duplicates, the first in triangle order kept, as for the whole scene at once.  A
        point belongs to the block of its snapping cell, so a duplicate pair never spans
        two blocks and blocks sampled apart agree with one another.
        """
        B = self._BLOCK
        grid = np.stack(np.meshgrid(*[np.arange(l, h + 1) for l, h in zip(b0, b1)], indexing="ij"),
                        -1).reshape(-1, 3)
        todo = [tuple(g) for g in grid if tuple(g) not in self._blocks]
        if not todo:
            return
        for blk in todo:
            self._blocks[blk] = np.zeros((0, 3))
        if self.triangles is None:
            return
        lo_b, hi_b = np.min(todo, axis=0), np.max(todo, axis=0)
        # The box of the snapping cells of those blocks (a cell spans its centre ± snap / 2),
        # a little wider: which block a point on the border belongs to is its cell's to say.
        lo = (lo_b * B - 0.51) * self._snap
        hi = ((hi_b + 1) * B - 0.49) * self._snap
        tris = np.concatenate([o.vertices[o.triangles] for o in self.objects])
        p = _sample_triangles_in_box(tris, self.spacing, lo, hi)
        q = np.round(p / self._snap).astype(np.int64)
        _, keep = np.unique(_packed_cells(q), return_index=True)
        keep = np.sort(keep)
        p, blk = p[keep], q[keep] // B
        # Only blocks not sampled before (the box may span some that were).
        is_todo = np.zeros(hi_b - lo_b + 1, bool)
        is_todo[tuple((np.array(todo) - lo_b).T)] = True
        inside = np.all((blk >= lo_b) & (blk <= hi_b), axis=1)
        p, blk = p[inside], blk[inside]
        wanted = is_todo[tuple((blk - lo_b).T)]
        p, blk = p[wanted], blk[wanted]
        order = np.lexsort(blk.T[::-1])                # stable: triangle order within a block
        p, blk = p[order], blk[order]
        if len(p):
            cut = np.flatnonzero(np.any(np.diff(blk, axis=0) != 0, axis=1)) + 1
            for part, b in zip(np.split(p, cut), blk[np.r_[0, cut]]):
                self._blocks[tuple(b)] = part

    def spheres_near(self, points, reach) -> _Spheres:
        """The spheres of a box holding every sphere within ``reach`` of ``points`` (n, 3).

        The box grows (to the union with what earlier queries needed) only when the
        points leave it; queries within it see exactly the spheres of the whole scene.
        """
        pts = np.asarray(points, float).reshape(-1, 3)
        if not len(pts):
            return self._spheres
        # Blocks of the centres within reach (the block of x: that of its cell round(x / snap)).
        b0 = np.floor(((pts.min(axis=0) - reach) / self._snap + 0.5) / self._BLOCK).astype(np.int64)
        b1 = np.floor(((pts.max(axis=0) + reach) / self._snap + 0.5) / self._BLOCK).astype(np.int64)
        box = self._spheres.box
        if box is not None:
            if np.all(box[0] <= b0) and np.all(b1 <= box[1]):
                return self._spheres
            b0, b1 = np.minimum(b0, box[0]), np.maximum(b1, box[1])
        self._sample_blocks(b0, b1)
        grid = np.stack(np.meshgrid(*[np.arange(l, h + 1) for l, h in zip(b0, b1)], indexing="ij"),
                        -1).reshape(-1, 3)
        self._spheres = _Spheres((b0, b1), np.concatenate([self._blocks[tuple(g)] for g in grid]))
        return self._spheres

    def nearest_object(self, point) -> str:
        p = np.asarray(point, float)
        if isinstance(self.triangles, tuple):
            # A room's few hundred triangles at once: cheaper than a walk of the BVH.
            t = self.triangles[0]
            _, d = closest_point_on_triangle(np.broadcast_to(p, (len(t), 3)), t[:, 0], t[:, 1], t[:, 2])
            owner = np.repeat(np.arange(len(self.objects)), [len(o.triangles) for o in self.objects])
            return self.objects[int(owner[int(np.argmin(d))])].name
        cl = self.bvh.closest_points(p[None])
        if cl.triangle[0] < 0:
            return "?"
        return self.objects[int(self.owner[cl.triangle[0]])].name


def _obstacles_for(scene, spacing):
    """The scene's ``_Obstacles`` at ``spacing``, cached with its geometry (shared by the
    scene's ``with_task`` copies: a tour's legs)."""
    per_scene = scene.geometry_cache.setdefault("action_obstacles", {})
    obs = per_scene.get(spacing)
    if obs is None:
        obs = per_scene[spacing] = _Obstacles(scene, spacing)
    return obs


def _capsule_segments(P):
    """Arm capsules of poses P (F, 5, 3) as segment arrays (4F, 3) ×2 and radii (4F,), capsule-major."""
    F = len(P)
    p0 = np.concatenate([P[:, a] for a, _, _ in _CAPSULES])
    p1 = np.concatenate([P[:, b] for _, b, _ in _CAPSULES])
    radii = np.repeat([r for _, _, r in _CAPSULES], F)
    return p0, p1, radii


_SMALL_SCENE = 4000  # triangles: above this, segment distances walk the scene's BVH


def _scene_triangles(scene):
    """Every object's triangles (T, 3, 3) with their boxes, cached per scene; the BVH for
    large scenes; None when the scene is empty."""
    if not len(scene.objects):
        return None
    cache = scene.geometry_cache
    if "action_screen_triangles" not in cache:
        n = sum(len(o.triangles) for o in scene.objects)
        cache["action_screen_triangles"] = scene.all_bvh[0] if n > _SMALL_SCENE else _triangle_arrays(scene)
    return cache["action_screen_triangles"]


def _triangle_arrays(scene):
    """Every object's triangles (T, 3, 3) with their boxes and planes (4, T) (unit normal and
    offset; zero for degenerate triangles), for any size of scene (cached)."""
    cache = scene.geometry_cache
    if "action_triangles" not in cache:
        t = np.concatenate([o.vertices[o.triangles] for o in scene.objects])
        normal = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        length = np.linalg.norm(normal, axis=1)
        # degenerate triangles get no plane (0 distance to it: never ruled out by it)
        normal = np.where(length[:, None] > 1e-12, normal / np.maximum(length, 1e-300)[:, None], 0.0)
        planes = np.c_[normal, -np.einsum("ij,ij->i", normal, t[:, 0])].T.copy()
        cache["action_triangles"] = (t, t.min(axis=1), t.max(axis=1), planes)
    return cache["action_triangles"]


def _triangle_boxes(scene):
    """``_triangle_arrays`` with the boxes axis-major ((3, T) each), for ``_grouped_queries`` (cached)."""
    cache = scene.geometry_cache
    if "action_triangle_boxes" not in cache:
        t, tlo, thi, planes = _triangle_arrays(scene)
        cache["action_triangle_boxes"] = (t, np.ascontiguousarray(tlo.T), np.ascontiguousarray(thi.T), planes)
    return cache["action_triangle_boxes"]


def _segments_distance_small(p0, p1, cap, tris):
    """Exact segment → scene distance, inf beyond ``cap`` (per segment).

    For the few hundred triangles of a room a box test over all (segment, triangle)
    pairs is cheaper than a tree walk; exact distances only for pairs whose boxes
    come within ``cap`` and that do not lie beyond it on one side of the triangle's plane.
    ``tris`` is ``_scene_triangles``'s answer.
    """
    if not isinstance(tris, tuple):
        return tris.segments_distance(p0, p1, cap)
    t, tlo, thi, planes = tris
    slo = np.minimum(p0, p1) - cap[:, None]
    shi = np.maximum(p0, p1) + cap[:, None]
    inside = np.flatnonzero(np.all((tlo <= shi.max(axis=0)) & (thi >= slo.min(axis=0)), axis=1))
    tlo, thi = tlo[inside], thi[inside]
    near = ((tlo[None, :, 0] <= shi[:, None, 0]) & (thi[None, :, 0] >= slo[:, None, 0])
            & (tlo[None, :, 1] <= shi[:, None, 1]) & (thi[None, :, 1] >= slo[:, None, 1])
            & (tlo[None, :, 2] <= shi[:, None, 2]) & (thi[None, :, 2] >= slo[:, None, 2]))
    si, ti = np.nonzero(near)
    si, ti = _off_plane(planes, inside[ti], p0, p1, si, cap)
    out = np.full(len(p0), np.inf)
    if si.size:
        dd = segment_triangle_distance(p0[si], p1[si], t[ti, 0], t[ti, 1], t[ti, 2])
        np.minimum.at(out, si, dd)
    out[out > cap] = np.inf
    return out


def _group_boxes(p0, p1, pad=0.0):
    """Per group the box (lo, hi) ((G, 3) each) of segments ``p0[g, i] → p1[g, i]`` (G, n, 3)
    grown by ``pad``.  Reduced over a contiguous last axis: numpy reduces a middle axis with
    three elements inside it about four times slower."""
    lo = np.ascontiguousarray((np.minimum(p0, p1) - pad).transpose(0, 2, 1)).min(axis=2)
    hi = np.ascontiguousarray((np.maximum(p0, p1) + pad).transpose(0, 2, 1)).max(axis=2)
    return lo, hi


def _expand(start, group, tri):
    """The (segment, triangle) pairs of (group, triangle) pairs: every segment of each group,
    segments ``start[g]:start[g + 1]`` belonging to group g."""
    count = start[group + 1] - start[group]
    total = int(count.sum())
    first = np.cumsum(count) - count
    seg = np.repeat(start[group] - first, count) + np.arange(total)
    return seg, np.repeat(tri, count)


def _grouped_queries(d_box, d0, d1, cap, d_start, x_box, x0, x1, x_start, tris):
    """The screen's two scene queries at once, for segments in groups that lie near one
    another (one stance's arm): per distance segment ``d0[i] → d1[i]`` its exact distance to
    the scene, inf beyond ``cap[i]``; per crossing segment whether it meets a triangle, the
    crossing segments in bundles ``x0[b, j] → x1[b, j]`` (B, m, 3) (one pose's capsules).
    Group g holds the distance segments ``d_start[g]:d_start[g + 1]``, within the box
    (``d_box[0][g]``, ``d_box[1][g]``) grown by their caps, and the crossing bundles
    ``x_start[g]:x_start[g + 1]``, within the box of ``x_box``.

    The group boxes are tested against the triangles' boxes first (a few stances meet a few
    triangles), then each segment's (bundle's) box within the pairs left, and the exact
    kernels run only on the pairs whose boxes still meet and, for distances, that do not lie
    beyond the cap on one side of the triangle's plane: the pairs left out are farther than
    the cap (or cannot cross), so the answers are those of every pair.  ``tris``:
    ``_triangle_boxes``.  Crossings come back flat (B · m,).
    """
    return _grouped_exact(d0, d1, cap, x0.reshape(-1, 3), x1.reshape(-1, 3),
                          _grouped_pairs(d_box, d0, d1, cap, d_start, x_box, x0, x1, x_start, tris), tris)


def _grouped_pairs(d_box, d0, d1, cap, d_start, x_box, x0, x1, x_start, tris):
    """The pairs ``_grouped_queries`` gives the exact kernels: (distance segment, triangle)
    pairs whose boxes meet and that are not beyond the cap on one side of the plane, and
    (crossing segment, triangle) pairs whose boxes meet, crossing segments numbered flat
    (bundle · m + j); the same arguments."""
    t, tlo, thi, planes = tris

    def near(box):
        lo, hi = box
        return np.nonzero((tlo[0] <= hi[:, 0, None]) & (thi[0] >= lo[:, 0, None]) & (tlo[1] <= hi[:, 1, None])
                          & (thi[1] >= lo[:, 1, None]) & (tlo[2] <= hi[:, 2, None]) & (thi[2] >= lo[:, 2, None]))

    none = np.zeros(0, np.intp)
    si = tj = xi = xj = none
    gi, ti = near(d_box) if len(d0) else (none, none)
    if len(gi):
        si, tj = _expand(d_start, gi, ti)
        pad = cap[:, None]
        keep = _boxes_meet((np.minimum(d0, d1) - pad).T, (np.maximum(d0, d1) + pad).T, si, tlo, thi, tj)
        si, tj = _off_plane(planes, tj[keep], d0, d1, si[keep], cap)
    gi, ti = near(x_box) if len(x0) else (none, none)
    if len(gi):
        # a pose's capsules (its bundle's box) first, then each capsule
        B, m = x0.shape[:2]
        x0, x1 = x0.reshape(-1, 3), x1.reshape(-1, 3)
        xlo, xhi = np.minimum(x0, x1).T, np.maximum(x0, x1).T       # (3, B·m), bundle-major
        blo, bhi = xlo.reshape(3, B, m)[..., 0].copy(), xhi.reshape(3, B, m)[..., 0].copy()
        for j in range(1, m):
            np.minimum(blo, xlo.reshape(3, B, m)[..., j], out=blo)
            np.maximum(bhi, xhi.reshape(3, B, m)[..., j], out=bhi)
        bi, bj = _expand(x_start, gi, ti)
        keep = _boxes_meet(blo, bhi, bi, tlo, thi, bj)
        bi, bj = bi[keep], bj[keep]
        xi, xj = (bi[:, None] * m + np.arange(m)).ravel(), np.repeat(bj, m)
        keep = _boxes_meet(xlo, xhi, xi, tlo, thi, xj)
        xi, xj = xi[keep], xj[keep]
    return si, tj, xi, xj


def _grouped_exact(d0, d1, cap, x0, x1, pairs, tris):
    """``_grouped_queries``' answers from ``_grouped_pairs``' ``pairs``: exact distances
    (inf beyond ``cap``) of segments ``d0 → d1`` (n, 3) and crossings of ``x0 → x1`` (flat)."""
    t = tris[0]
    si, tj, xi, xj = pairs
    dist = np.full(len(d0), np.inf)
    cross = np.zeros(len(x0), bool)
    if si.size:
        dd = segment_triangle_distance(_rows(d0, si), _rows(d1, si), *(_rows(t[:, v], tj) for v in range(3)))
        np.minimum.at(dist, si, dd)
        dist[dist > cap] = np.inf
    if xi.size:
        hit, _ = segment_triangle_intersect(_rows(x0, xi), _rows(x1, xi), *(_rows(t[:, v], xj) for v in range(3)))
        cross[xi[hit]] = True
    return dist, cross


def _off_plane(planes, tj, p0, p1, si, cap):
    """The pairs (segment ``si``, triangle ``tj``) left when those whose segment has both ends
    on one side of the triangle's plane, farther than the segment's cap, are taken out: such
    a segment is farther than the cap from the triangle (the margin covers the exact
    kernel's rounding).  ``planes``: ``_triangle_arrays``'."""
    side0, side1 = _plane_sides(planes, tj, p0.T, si), _plane_sides(planes, tj, p1.T, si)
    reach = np.take(cap, si) + 1e-9
    keep = ~(((side0 >= reach) & (side1 >= reach)) | ((side0 <= -reach) & (side1 <= -reach)))
    return si[keep], tj[keep]


def _plane_sides(planes, tj, points, si):
    """Signed distance of points ``si`` (of axis-major ``points`` (3, n)) to the planes of
    triangles ``tj`` (``planes``: (4, T) unit normal and offset)."""
    w = np.take(planes[:3], tj, axis=1) * np.take(points, si, axis=1)      # (3, pairs)
    return ((np.take(planes[3], tj) + w[0]) + w[1]) + w[2]


def _boxes_meet(alo, ahi, ai, blo, bhi, bj):
    """Whether box ``ai`` of (``alo``, ``ahi``) meets box ``bj`` of (``blo``, ``bhi``), per
    pair; boxes axis-major ((3, n) arrays), the three axes gathered at once."""
    return ((np.take(alo, ai, axis=1) <= np.take(bhi, bj, axis=1))
            & (np.take(ahi, ai, axis=1) >= np.take(blo, bj, axis=1))).all(axis=0)


def arm_clearance(points_world, bvh, cap: float = 0.25, skip_finger=None) -> np.ndarray:
    """Exact clearance (m) per pose of the arm capsules against ``bvh``: ``(F,)`` for (F, 5, 3).

    ``bvh``: a ``geometry.TriangleBVH``, or a scene's triangles as ``_scene_triangles``
    gives them (a brute-force box filter, faster for small scenes; the same distances).

    ``points_world`` are shoulder, elbow, wrist, index knuckle and index tip per pose.
    Values above ``cap`` are reported as ``cap``; a capsule crossing a surface gives
    minus its radius.  ``skip_finger`` (F,) bool leaves the index-finger capsule out
    for those poses (touching: the finger is meant to reach the surface).
    """
    return _capsule_clearance(points_world, bvh, cap, skip_finger).min(axis=0)


def _capsule_clearance(points_world, bvh, cap, skip_finger=None) -> np.ndarray:
    """:func:`arm_clearance` per capsule: ``(4, F)`` (upper arm, forearm, hand, finger)."""
    P = np.asarray(points_world, float)
    p0, p1, radii = _capsule_segments(P)
    d = _segments_distance_small(p0, p1, radii + cap, bvh)
    clear = np.minimum(d - radii, cap).reshape(len(_CAPSULES), len(P))
    if skip_finger is not None:
        clear[-1, np.asarray(skip_finger, bool)] = cap
    return clear


# -- the action model ---------------------------------------------------------------------

class BlendedAction:
    """Pointing (``mode="point"``) or touching (``mode="touch"``) by inverse blending.

    ``preferred_distance`` — pointing: a comfortable fixed floor distance
    (``pointing_distance``, default 1.0 m, user-overridable; the paper leaves it to the
    user or the target's size).  Touching: from arm reach — the floor distance at
    which the cluster's typical stroke fingertip (``reach_comfort`` times the median
    shoulder → index-tip length at the stroke, measured from the examples) lands on a
    target at that height straight ahead of the shoulder, never below 0.2 m.  The
    default comfort 1.0 suits clusters whose examples all point with a nearly straight
    arm (the built-in one); use less for clusters with bent-arm examples.  An explicit
    ``preferred_distance`` wins for both.

    ``hand``: ``"right"``, ``"left"`` or ``"auto"`` (the hand on the target's side; the
    other one when the first's gesture needs avoidance and the other's does not, or when
    the first is infeasible; see :meth:`synthesize`).
    """

    def __init__(self, clusters, mode: str = "point", hand: str = "auto",
                 preferred_distance: float = None, pointing_distance: float = 1.0,
                 reach_comfort: float = 1.0, settings: ActionSettings = None):
        if mode not in ("point", "touch"):
            raise ActionError(f"mode must be 'point' or 'touch', not {mode!r}")
        if hand not in ("auto",) + _HANDS:
            raise ActionError(f"hand must be 'auto', 'right' or 'left', not {hand!r}")
        if isinstance(clusters, ActionCluster):
            clusters = {clusters.hand: clusters}
        self.clusters = dict(clusters)
        if not self.clusters:
            raise ActionError("no action clusters")
        self.mode = mode
        self.hand = hand
        self._preferred = preferred_distance
        self.pointing_distance = float(pointing_distance)
        self.reach_comfort = float(reach_comfort)
        self.settings = settings if settings is not None else ActionSettings()

    @classmethod
    def from_library(cls, library, category: str = "action:point", roles=None, **kwargs):
        return cls(clusters_from_library(library, category, roles), **kwargs)

    # -- frames ----------------------------------------------------------------------
    @staticmethod
    def _frame(stance, floor_z=0.0):
        xy, heading = _stance_xyh(stance)
        yaw = heading - _BODY_HEADING
        return xy, yaw, float(floor_z)

    @staticmethod
    def _to_body(p, xy, yaw, floor_z):
        p = np.asarray(p, float)
        if p.shape == (3,):
            # One point (a target): plain floats, a numpy call on a 3-vector costs more.
            x, y, z = float(p[0]) - float(xy[0]), float(p[1]) - float(xy[1]), float(p[2]) - floor_z
            c, s = math.cos(yaw), math.sin(yaw)
            return np.array([c * x + s * y, c * y - s * x, z])
        return quat.rotate(quat.from_yaw(-yaw), p - np.array([xy[0], xy[1], floor_z]))

    def _hand_order(self, target_b):
        if self.hand != "auto":
            return [self.hand] if self.hand in self.clusters else list(self.clusters)
        first = "right" if target_b[0] <= 0.0 else "left"   # body frame: +X is the left side
        order = [first] + [h for h in _HANDS if h != first]
        return [h for h in order if h in self.clusters]

    def _hand_turns(self, tb):
        """:meth:`_hand_order` for many body-frame targets (k, 3): per rank (first hand,
        second), ``{hand: (k,) bool}`` the stances whose hand at that rank it is."""
        right_first = tb[:, 0] <= 0.0
        turns = []
        for mine, probe in ((right_first, -1.0), (~right_first, 1.0)):
            for rank, h in enumerate(self._hand_order(np.array([probe, 0.0, 0.0]))):
                if rank == len(turns):
                    turns.append({})
                turns[rank][h] = turns[rank].get(h, np.zeros(len(tb), bool)) | mine
        return turns

    # -- placement API -----------------------------------------------------------------
    def preferred_distance(self, target_xyz) -> float:
        """d_pref (m): the floor distance to stand from the target (see the class doc)."""
        if self._preferred is not None:
            return float(self._preferred)
        if self.mode == "point":
            return self.pointing_distance
        cl = self.clusters.get("right") or next(iter(self.clusters.values()))
        target_z = float(np.asarray(target_xyz, float)[2])
        sh = np.median(cl.stroke_shoulder, axis=0)        # body frame: +X left, −Y forward
        r = self.reach_comfort * cl.reach
        dz = target_z - sh[2]
        # Target straight ahead of the shoulder at a comfortable reach: forward distance from
        # the root is the shoulder's own forward offset plus the horizontal part of the reach.
        ahead = -sh[1] + math.sqrt(max(r * r - dz * dz, 0.0))
        return max(0.2, math.hypot(ahead, sh[0]))

    def feasible(self, stance, target_xyz, scene) -> Feasibility:
        """Can the action address ``target_xyz`` from ``stance`` in ``scene`` (placement API)?

        Runs :meth:`synthesize` (with avoidance).  ``residual_deg``: the stroke's pointing
        error (touching: the fingertip miss as the angle it subtends at arm's length);
        ``collides``: the motion returned still comes closer to the scene than
        ``clearance_goal``; ``reason`` says why not when ``ok`` is false.
        """
        r = self.synthesize(stance, target_xyz, scene)
        resid = r.residual_deg
        if self.mode == "touch":
            # Fingertip miss expressed as the angle it subtends at arm's length.
            resid = math.degrees(math.atan2(r.fingertip_distance, self.clusters[r.hand].reach))
        return Feasibility(ok=r.feasible, residual_deg=float(resid),
                           collides=bool(r.min_clearance < self.settings.clearance_goal),
                           reason=r.reason)

    def screen(self, positions, headings, target_xyz, scene=None) -> ActionScreen:
        """Cheap batched necessary conditions of :meth:`feasible` for many stances (placement API).

        Per stance, with the hands in :meth:`synthesize`'s order, a hand passes when

        * **reach**: the shoulder → target direction is at most ``screen_margin_deg``
          outside the examples' stroke directions (:meth:`ActionCluster.covers` measures
          the same hull with a 5° margin and is conservative: inverse blending reaches
          further) and the target is not nearer than ``screen_near_fraction`` × the arm
          length (touching: not beyond the longest extension + ``screen_touch_margin``);
        * **rest pose**: the arm capsules at the gesture's first frame keep
          ``clearance_goal`` from the scene (exact distances).  Every example starts from
          the same rest pose (within millimetres), so no blend and no avoidance can move
          the arm there;
        * **stroke arm**: the straight arm from the shoulder towards the target (arm
          length; touching: up to ``touch_ignore`` before the target) keeps its axis
          ``screen_arm_axis`` from the scene.  The stroke is held on target, so
          avoidance cannot bend it away;
        * **gesture** (an approximation of the un-avoided motion: the examples' arm points
          blended linearly with weights interpolating their stroke directions at the
          target's, ``_screen_weights``): its stroke pose keeps ``screen_stroke_clearance``
          from the scene (touching: but for the finger), and its upper arm, forearm and hand, every
          ``screen_gesture_stride`` frames, pass through no surface — the two collisions
          :meth:`synthesize` does not avoid (the hold stays on target; a limb through an
          obstacle is infeasible at once).

        All hands and stances share one distance query and one crossing query.  A
        rejection by the collision tests sets ``collides`` (the placement search then
        tries perturbed stances).  Collisions the avoidance fails on otherwise
        (sweeping close past a table edge) are left to :meth:`feasible`.
        """
        st = self.settings
        xy = np.asarray(positions, float).reshape(-1, 2)
        yaw = np.asarray(headings, float).reshape(-1) - _BODY_HEADING
        k = len(xy)
        fz = float(scene.floor_z) if scene is not None else 0.0
        c, s = np.cos(yaw), np.sin(yaw)
        d = np.asarray(target_xyz, float)[None, :3] - np.c_[xy, np.full(k, fz)]
        tb = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
        turns = self._hand_turns(tb)
        hands = [h for h in self.clusters if any(h in t and t[h].any() for t in turns)]
        reach = {h: self._screen_reach(self.clusters[h], tb) for h in hands}
        why = {h: reach[h][1] for h in hands}
        hit = {h: np.zeros(k, bool) for h in hands}
        tris = _scene_triangles(scene) if scene is not None else None
        if tris is not None:
            # Per round, one grouped query (exact distances and crossings) for the arms of the
            # (hand, stance) pairs still in reach, for each stance's first hand, then its
            # second where the first failed.  A small scene's first round takes in the second
            # hands of the stances whose first arm has pairs left for the exact kernels (the
            # others pass for sure): the second round is then left with nothing to do.
            boxes = _triangle_boxes(scene)
            small = isinstance(tris, tuple)
            settled = np.zeros(k, bool)                  # a hand earlier in the order passed
            done = {h: np.zeros(k, bool) for h in hands}  # (hand, stance) pairs already judged
            for rank, turn in enumerate(turns):
                segs, owners = self._screen_batch(
                    {h: reach[h][0] & turn[h] & ~settled & ~done[h] for h in turn}, reach, xy, c, s, fz)
                if not segs:
                    continue
                flat = self._screen_flat(segs)
                if small:
                    pairs = _grouped_pairs(*flat, boxes)
                    if rank + 1 < len(turns):
                        flat, pairs, extra = self._screen_second_hands(
                            flat, pairs, owners, turns[rank + 1], reach, xy, c, s, fz, boxes)
                        owners += extra
                    dd, cross = _grouped_exact(*flat[1:4], flat[6].reshape(-1, 3), flat[7].reshape(-1, 3), pairs, boxes)
                else:                                    # a large scene: distances by its BVH
                    d_box, d0, d1, cap, d_start, x_box, x0, x1, x_start = flat
                    dd = tris.segments_distance(d0, d1, cap)
                    cross = _grouped_queries(d_box, d0[:0], d1[:0], cap[:0], d_start, x_box, x0, x1, x_start, boxes)[1]
                at = atg = 0
                for h, live in owners:
                    done[h][live] = True
                    n = live.size
                    part = dd[at:at + n * _SCREEN_DISTANCES].reshape(n, -1)     # (stance, segment)
                    at += n * _SCREEN_DISTANCES
                    n_poses = len(self._gesture_arms(self.clusters[h])[1])
                    rest_clear = (part[:, :4] - _RADII).min(axis=1)
                    axis = part[:, 4]
                    # Touching: the finger is meant to reach the surface at the stroke.
                    stroke_clear = (part[:, 5:] - _RADII)[:, :-1 if self.mode == "touch" else None].min(axis=1)
                    through = cross[atg:atg + n * n_poses * 3].reshape(n, n_poses, 3)  # (stance, pose, capsule)
                    atg += n * n_poses * 3
                    rest_bad = rest_clear < st.clearance_goal
                    axis_bad = ~rest_bad & (axis < st.screen_arm_axis)
                    stroke_bad = ~rest_bad & ~axis_bad & (stroke_clear < st.screen_stroke_clearance)
                    through_bad = ~rest_bad & ~axis_bad & ~stroke_bad & through.reshape(n, -1).any(axis=1)
                    bad = rest_bad | axis_bad | stroke_bad | through_bad
                    settled[live[~bad]] = True
                    hit[h][live[bad]] = True
                    for j in np.flatnonzero(bad):
                        i = live[j]
                        if rest_bad[j]:
                            why[h][i] = (f"arm rest pose too close to the scene: the {h} arm starts "
                                         f"{max(rest_clear[j], -0.05) * 100:.1f} cm from it (< "
                                         f"{st.clearance_goal * 100:.1f} cm; every example starts there)")
                        elif axis_bad[j]:
                            why[h][i] = (f"pointing arm passes through the scene: the straight {h} arm "
                                         f"towards the target comes {axis[j] * 100:.1f} cm from a surface")
                        elif stroke_bad[j]:
                            why[h][i] = (f"stroke pose too close to the scene: the {h} arm points from "
                                         f"{max(stroke_clear[j], -0.05) * 100:.1f} cm of it (the stroke is "
                                         f"held on target, avoidance cannot move it away)")
                        else:
                            pose, cap = (int(v[0]) for v in np.nonzero(through[j]))
                            why[h][i] = (f"gesture passes through the scene: the {h} {_CAPSULE_NAMES[cap]} "
                                         f"goes through it at frame {self._gesture_arms(self.clusters[h])[1][pose]} "
                                         f"(avoidance bends the arm around obstacles, not out of them)")
        ok = np.zeros(k, bool)
        for turn in turns:
            for h, mine in turn.items():
                ok |= mine & reach[h][0] & ~hit[h]
        collides = np.zeros(k, bool)
        reasons = [""] * k
        for h, first in turns[0].items():       # a stance failing says why its first hand failed
            for i in np.flatnonzero(first & ~ok):
                collides[i] = hit[h][i]
                reasons[i] = why[h][i]
        return ActionScreen(ok, collides, tuple(reasons))

    def _screen_reach(self, cl, tb):
        """Reach part of ``screen`` for one hand: (passes, reason, distance from the
        shoulder, unit direction, its azimuth and elevation) per body-frame target."""
        st = self.settings
        k = len(tb)
        v = tb - cl.shoulder
        dist = np.linalg.norm(v, axis=1)
        u = v / np.maximum(dist, 1e-9)[:, None]
        why = [""] * k
        reach = np.ones(k, bool)
        azel = _azel(u)
        if cl._hull is not None:
            eq = cl._hull.equations
            outside = np.max(azel @ eq[:, :2].T + eq[:, 2], axis=1)
            for i in np.flatnonzero(outside > st.screen_margin_deg):
                why[i] = (f"target out of reach: its direction is {outside[i]:.0f}° outside the "
                          f"{cl.hand} hand's example strokes")
            reach &= outside <= st.screen_margin_deg
        lo, hi = cl.reach_range
        if self.mode == "touch":
            bad = (dist < st.screen_near_fraction * lo) | (dist > hi + st.screen_touch_margin)
        else:
            bad = dist < st.screen_near_fraction * cl.reach
        for i in np.flatnonzero(reach & bad):
            why[i] = (f"target out of reach: {dist[i]:.2f} m from the {cl.hand} shoulder "
                      f"(examples extend {lo:.2f}–{hi:.2f} m)")
        return reach & ~bad, why, dist, u, azel

    def _screen_segments(self, parts, xy, c, s, fz):
        """World segments for ``screen``, per stance (n, ·, 3): the rest-pose arm capsules,
        the straight stroke arm's axis and the capsules of the approximate stroke pose, with
        their distance caps (n, 9); then the upper arm, forearm and hand of the approximate
        gesture every ``screen_gesture_stride`` frames (pose-major) for the crossing query.

        ``parts``: per hand ``(cluster, distance from its shoulder, unit direction, its
        azimuth and elevation)`` of its stances, the hands' gestures checking the same poses;
        ``xy``, ``c``, ``s`` (cos and sin of the body yaw) of the stances of every part in turn."""
        st = self.settings
        n = len(xy)
        cc, ss = c[:, None], s[:, None]

        def world(P):  # body-frame points (n, m, 3) of each stance to world
            return np.stack([cc * P[..., 0] - ss * P[..., 1] + xy[:, 0, None],
                             ss * P[..., 0] + cc * P[..., 1] + xy[:, 1, None], P[..., 2] + fz], axis=-1)

        bodies = []
        for cl, dist, u, azel in parts:
            m = len(dist)
            length = np.full(m, cl.reach) if self.mode == "point" else np.maximum(dist - st.touch_ignore, 0.0)
            # The gesture as the examples' arm points blended linearly with weights that
            # interpolate their stroke directions: near the inverse blending's motion, without it.
            poses, _, at_stroke = self._gesture_arms(cl)
            K, F = poses.shape[:2]
            bodies.append(np.concatenate([
                np.broadcast_to(self._rest_arm(cl), (m, 5, 3)), np.broadcast_to(cl.shoulder, (m, 1, 3)),
                (cl.shoulder + u * length[:, None])[:, None],
                (self._screen_weights(cl, azel) @ poses.reshape(K, -1)).reshape(m, -1, 3)], axis=1))
        body = bodies[0] if len(bodies) == 1 else np.concatenate(bodies)
        W = world(body)                                  # rest arm (5), stroke axis (2), gesture (F·5)
        G = W[:, 7:].reshape(n, F, 5, 3)
        ends = np.array([a for a, _, _ in _CAPSULES]), np.array([b for _, b, _ in _CAPSULES])
        stroke = G[:, at_stroke]
        d0 = np.concatenate([W[:, ends[0]], W[:, 5:6], stroke[:, ends[0]]], axis=1)
        d1 = np.concatenate([W[:, ends[1]], W[:, 6:7], stroke[:, ends[1]]], axis=1)
        # The stroke pose is judged against the smaller of the two clearances: a capsule
        # farther than that from the scene cannot decide nor word a rejection, so its
        # distance need not be exact (fewer pairs reach the exact kernel).
        stroke_cap = min(st.clearance_goal, st.screen_stroke_clearance)
        caps = np.r_[_RADII + st.clearance_goal, st.screen_arm_axis, _RADII + stroke_cap]
        g0 = G[:, :, ends[0][:3]].reshape(n, -1, 3)
        g1 = G[:, :, ends[1][:3]].reshape(n, -1, 3)
        return d0, d1, np.broadcast_to(caps, (n, len(caps))), g0, g1

    def _screen_batch(self, todo, reach, xy, c, s, fz):
        """``_screen_segments`` for the stances ``todo[hand]`` ((k,) bool) of each hand:
        (segments, [(hand, stance indices)] in their order).  Both hands' arms go in one set of
        segments where their gestures check the same poses (a mirrored library)."""
        batches = {}                                     # (poses, stroke index) -> [(hand, live)]
        for h, mask in todo.items():
            live = np.flatnonzero(mask)
            if live.size:
                poses, _, at_stroke = self._gesture_arms(self.clusters[h])
                batches.setdefault((poses.shape[1], at_stroke), []).append((h, live))
        segs, owners = [], []
        for parts in batches.values():
            rows = np.concatenate([live for _, live in parts])
            segs.append(self._screen_segments(
                [(self.clusters[h], reach[h][2][live], reach[h][3][live], reach[h][4][live])
                 for h, live in parts], xy[rows], c[rows], s[rows], fz))
            owners += parts
        return segs, owners

    def _screen_second_hands(self, flat, pairs, owners, next_turn, reach, xy, c, s, fz, boxes):
        """The next round's hands of the stances a round (``flat``, ``pairs``, ``owners``) may
        reject, joined to it: a stance whose arm has no pair left for the exact kernels keeps
        every clearance and crosses nothing, so it passes and needs no other hand.  Returns the
        joined (flat, pairs) and the owners added."""
        si, tj, xi, xj = pairs
        if not (si.size or xi.size):
            return flat, pairs, []
        stances = np.concatenate([live for _, live in owners])          # per group
        at_risk = np.zeros(len(xy), bool)
        at_risk[stances[si // _SCREEN_DISTANCES]] = True
        at_risk[stances[np.searchsorted(flat[8], xi // flat[6].shape[1], side="right") - 1]] = True
        segs, extra = self._screen_batch({h: reach[h][0] & next_turn[h] & at_risk for h in next_turn},
                                         reach, xy, c, s, fz)
        if not segs:
            return flat, pairs, []
        more = self._screen_flat(segs)
        si2, tj2, xi2, xj2 = _grouped_pairs(*more, boxes)
        n_d, n_x = len(flat[1]), flat[6].shape[0] * flat[6].shape[1]
        # only the segments (d0, d1, cap, x0, x1) are joined: the boxes and starts have served
        joined = (None, *(np.concatenate([a, b]) for a, b in zip(flat[1:4], more[1:4])), None, None,
                  np.concatenate([flat[6], more[6]]), np.concatenate([flat[7], more[7]]), None)
        return joined, (np.concatenate([si, si2 + n_d]), np.concatenate([tj, tj2]),
                        np.concatenate([xi, xi2 + n_x]), np.concatenate([xj, xj2])), extra

    @staticmethod
    def _screen_flat(segs):
        """``_screen_segments``' answers ``segs`` flattened in their order, a group per stance,
        as ``_grouped_queries`` takes them: (d_box, d0, d1, cap, d_start, x_box, x0, x1, x_start)."""
        d0 = np.concatenate([g[0] for g in segs])        # (G, 9, 3)
        d1 = np.concatenate([g[1] for g in segs])
        cap = np.concatenate([g[2] for g in segs])        # (G, 9)
        x0 = [g[3] for g in segs]
        x1 = [g[4] for g in segs]
        d_box = _group_boxes(d0, d1, cap[..., None])
        x_box = [_group_boxes(a, b) for a, b in zip(x0, x1)]
        x_box = tuple(np.concatenate([box[i] for box in x_box]) for i in (0, 1))
        n_groups, per = cap.shape
        d_start = np.arange(n_groups + 1) * per
        # crossing segments as bundles of one pose's three capsules
        x_start = np.r_[0, np.cumsum(np.concatenate([np.full(len(a), a.shape[1] // 3) for a in x0]))]
        x0 = np.concatenate([a.reshape(-1, 3, 3) for a in x0])
        x1 = np.concatenate([a.reshape(-1, 3, 3) for a in x1])
        return d_box, d0.reshape(-1, 3), d1.reshape(-1, 3), cap.reshape(-1), d_start, x_box, x0, x1, x_start

    def _gesture_arms(self, cl):
        """Body-frame arm points (K, poses, 5, 3) of every example at the frames the screen
        checks (every ``screen_gesture_stride``-th outside the stroke hold, and the stroke),
        those frames, and the stroke's index among them."""
        cache = self.__dict__.setdefault("_gesture_cache", {})
        if cl.hand not in cache:
            # The hold is one pose (it stays on target): the stroke stands for it.
            fr = np.arange(0, cl.n_frames, max(1, self.settings.screen_gesture_stride))
            fr = np.union1d(fr[(fr < cl.stroke_frame) | (fr > cl.stroke_end_frame)], [cl.stroke_frame])
            K = cl.n_examples
            P = cl.arm_points(np.repeat(np.eye(K), len(fr), axis=0), np.tile(fr, K))
            cache[cl.hand] = (P.reshape(K, len(fr), 5, 3), fr, int(np.searchsorted(fr, cl.stroke_frame)))
        return cache[cl.hand]

    def _screen_weights(self, cl, p):
        """Convex weights (n, K) interpolating the examples' stroke directions at the body-frame
        directions of azimuth and elevation ``p`` (n, 2) (``_azel``): barycentric in (azimuth,
        elevation) over the Delaunay triangulation of the examples' strokes; the nearest
        example outside it."""
        cache = self.__dict__.setdefault("_delaunay", {})
        if cl.hand not in cache:
            try:
                simplices = Delaunay(cl.stroke_azel).simplices
                corners = cl.stroke_azel[simplices]                           # (S, 3, 2)
                # (S, 2, 2) inverses of the edge matrices: barycentric coordinates by hand, as
                # Delaunay.find_simplex's first call costs ~0.15 s per triangulation.
                cache[cl.hand] = (simplices, corners[:, 2], np.linalg.inv(
                    np.stack([corners[:, 0] - corners[:, 2], corners[:, 1] - corners[:, 2]], axis=2)))
            except (QhullError, ValueError, np.linalg.LinAlgError):   # too few examples, or in a line
                cache[cl.hand] = None
        W = np.zeros((len(p), cl.n_examples))
        inside = np.zeros(len(p), bool)
        if cache[cl.hand] is not None:
            simplices, origin, inv = cache[cl.hand]
            # (n, S) barycentric coordinates, the 2×2 products written out (an einsum over
            # these small axes costs ten times as much)
            dx, dy = p[:, 0, None] - origin[:, 0], p[:, 1, None] - origin[:, 1]
            b0 = inv[:, 0, 0] * dx + inv[:, 0, 1] * dy
            b1 = inv[:, 1, 0] * dx + inv[:, 1, 1] * dy
            b2 = 1.0 - (b0 + b1)
            fits = (b0 >= -1e-9) & (b1 >= -1e-9) & (b2 >= -1e-9)
            inside = fits.any(axis=1)
            rows = np.flatnonzero(inside)
            if rows.size:
                first = np.argmax(fits[rows], axis=1)
                W[rows[:, None], simplices[first]] = np.stack(
                    [b0[rows, first], b1[rows, first], b2[rows, first]], axis=1)
        out = np.flatnonzero(~inside)
        if out.size:
            W[out, np.argmin(np.linalg.norm(p[out, None] - cl.stroke_azel[None], axis=-1), axis=1)] = 1.0
        return W

    def _rest_arm(self, cl):
        """Body-frame arm points (5, 3) at the gesture's first frame (the examples' median)."""
        cache = self.__dict__.setdefault("_rest_arms", {})
        if cl.hand not in cache:
            K = cl.n_examples
            cache[cl.hand] = np.median(cl.arm_points(np.eye(K), np.zeros(K, np.int64)), axis=0)
        return cache[cl.hand]

    # -- inverse blending ----------------------------------------------------------------
    def _residual_rows(self, cl, P, target_b):
        """Stroke residual (N, 3) for chain positions P (N, C, 3)."""
        wrist = P[:, cl.arm_index[2]]
        tip = P[:, cl.arm_index[4]]
        if self.mode == "touch":
            return tip - target_b
        return _unit(tip - wrist) - _unit(target_b - wrist)

    def _example_errors(self, cl, target_b):
        if self.mode == "touch":
            return np.linalg.norm(cl.stroke_tip - target_b, axis=-1)
        return pointing_error_deg(cl.stroke_wrist, cl.stroke_tip, target_b)

    def _initial_guess(self, cl, target_b, active):
        if self.mode == "touch":
            cols = cl.stroke_tip[active].T
            rhs = target_b
        else:
            cols = (_unit(cl.stroke_tip - cl.stroke_wrist) - _unit(target_b - cl.stroke_wrist))[active].T
            rhs = np.zeros(3)
        A = np.vstack([cols, 10.0 * np.ones(len(active))])
        b = np.concatenate([rhs, [10.0]])
        w, _ = nnls(A, b)
        s = w.sum()
        if s <= 1e-9:
            w = np.zeros(len(active))
            w[0] = 1.0
        else:
            w = w / s
        return w

    def _guess_weights(self, cl, target_b):
        """Inverse blending's initial guess (K,) over the ``n_active`` nearest examples."""
        active = np.argsort(self._example_errors(cl, target_b))[:min(self.settings.n_active, cl.n_examples)]
        w = np.zeros(cl.n_examples)
        w[active] = self._initial_guess(cl, target_b, active)
        return w

    def _solve_active(self, cl, target_b, active, x0, margin=None, budget=None):
        st = self.settings
        margin = st.weight_margin if margin is None else margin
        budget = st.negative_budget if budget is None else budget
        K = cl.n_examples
        frame = cl.stroke_frame

        def rows(X):
            W = np.zeros((len(X), K))
            W[:, active] = X
            return self._residual_rows(cl, cl.chain_positions(W, np.full(len(X), frame)), target_b)

        m = len(active)
        x, nfev = _weights_lsq(_fd_model(rows), x0, np.full(m, -margin), np.full(m, 1.0 + margin),
                               st.weight_pull, x0, 1.0, st.max_nfev, budget=budget)
        w = np.zeros(K)
        w[active] = x / x.sum()
        return w, nfev

    def _evaluate(self, cl, w, target_b):
        P = cl.chain_positions(w[None], [cl.stroke_frame])[0]
        wrist, tip = P[cl.arm_index[2]], P[cl.arm_index[4]]
        err = float(pointing_error_deg(wrist, tip, target_b))
        dist = float(np.linalg.norm(tip - target_b))
        return err, dist

    def solve(self, stance, target_xyz, hand: str = None, floor_z: float = 0.0, align=None) -> BlendSolution:
        """Inverse blending at the stroke only (no scene): the weights and the residual.

        ``align``: as for :meth:`synthesize`, each hand is solved at the stance it gives.
        The solution, passed to :meth:`synthesize` as ``near``, then is that synthesis's own
        when the two stances agree (a walk that arrives where it was planned to)."""
        xy, yaw, fz = self._frame(stance, floor_z)
        target_b = self._to_body(target_xyz, xy, yaw, fz)
        hands = [hand] if hand is not None else self._hand_order(target_b)
        best = None
        for h in hands:
            cl = self.clusters[h]
            _, _, _, aligned_b, guess = self._aligned(cl, target_xyz, target_b, xy, yaw, fz, align)
            sol = replace(self._solve_body(cl, aligned_b), guess=guess)
            if sol.within_tolerance:
                return sol
            best = sol if best is None or sol.residual < best.residual else best
        return best

    def _solve_body(self, cl, target_b) -> BlendSolution:
        st = self.settings
        tol = st.point_tolerance_deg if self.mode == "point" else st.touch_tolerance
        errs = self._example_errors(cl, target_b)
        order = np.argsort(errs)
        best = None
        total = 0
        for n in (min(st.n_active, cl.n_examples), cl.n_examples):
            active = order[:n]
            x0 = self._initial_guess(cl, target_b, active)
            if best is not None:
                # Continue from the smaller problem's answer: it is inside this one's space.
                x0 = best[0][active]
            w, nf = self._solve_active(cl, target_b, active, x0)
            total += nf
            err, dist = self._evaluate(cl, w, target_b)
            res = err if self.mode == "point" else dist
            if best is None or res < best[1]:
                best = (w, res, err, dist)
            # A residual well inside the tolerance ends the search; a marginal one tries
            # the whole cluster too and keeps the better answer.
            if best[1] <= 0.5 * tol or n == cl.n_examples:
                break
        if best[1] > tol:
            # Out of reach of the examples: the affine margin would only push the joints
            # past anything the examples show.  The best convex blend keeps the pose among
            # them; its residual is what gets reported.
            active = order[:min(st.n_active, cl.n_examples)]
            w, nf = self._solve_active(cl, target_b, active, self._initial_guess(cl, target_b, active),
                                       margin=1e-3, budget=1e-3)
            total += nf
            err, dist = self._evaluate(cl, w, target_b)
            best = (w, err if self.mode == "point" else dist, err, dist)
        w, res, err, dist = best
        covered, note = cl.covers(target_b, self.mode)
        return BlendSolution(cl.hand, w, err, dist, res, bool(res <= tol), covered, note, total,
                             np.array(target_b, float))

    # -- synthesis -----------------------------------------------------------------------
    def synthesize(self, stance, target_xyz, scene=None, avoid: bool = True, checkpoint=None,
                   align=None, near: BlendSolution | None = None) -> ActionResult:
        """Inverse blending plus (with a scene and ``avoid``) collision avoidance; see the module.

        Hands (``hand="auto"``): the one on the target's side first.  When its motion comes
        too close to the scene, the other hand is tried without avoidance, and used when its
        motion is clear: an undeformed gesture of the other hand is preferred to a deformed
        one.  Only when neither is clear does avoidance run, for each hand in that order.

        ``align(cluster, weights) -> (x, y, heading)``, when given, is the stance at which to
        synthesise a hand whose stroke weights at ``stance`` are about ``weights`` (inverse
        blending's initial guess; the pipeline passes coordination's ``action_stance``: the
        alignment onto the walk's end then leaves the stroke where it was solved, for
        whichever hand is used).

        ``near``: a :meth:`solve` of this target (with the same ``align``) from a stance that
        may be this one: for its hand, when the body-frame target it solved for is this
        synthesis's to ``_SAME_TARGET_M``, its weights are used instead of solving again
        (the pipeline checks a placement with :meth:`solve` before walking there, and the
        walk arrives where it was planned to).

        ``checkpoint("action")``, when given, is called before each hand and each frame the
        avoidance adjusts: a caller cancels the synthesis by raising from it."""
        fz = float(scene.floor_z) if scene is not None else 0.0
        xy, yaw, fz = self._frame(stance, fz)
        target_b = self._to_body(target_xyz, xy, yaw, fz)
        obs = _obstacles_for(scene, self.settings.sphere_spacing) if scene is not None and len(scene.objects) \
            else None
        tries = []
        for h in self._hand_order(target_b):
            if checkpoint is not None:
                checkpoint("action")
            t = self._try_hand(self.clusters[h], target_xyz, target_b, xy, yaw, fz, align, obs, checkpoint,
                               near if near is not None and near.hand == h else None)
            needs_avoidance = avoid and not t.clear and t.sol.within_tolerance
            r = None if needs_avoidance else self._result(t, t.avoider.run(False) if t.avoider else None)
            if r is not None and r.feasible:
                return r
            tries.append((t, r))
        results = []
        for t, r in tries:
            if r is None:
                if checkpoint is not None:
                    checkpoint("action")
                r = self._result(t, t.avoider.run(True))
                if r.feasible:
                    return r
            results.append(r)
        # None feasible: the one that came closest (tolerance first, then clearance).
        return min(results, key=lambda r: (not r.within_tolerance, -min(r.min_clearance, 0.0), r.residual))

    def _aligned(self, cl, target_xyz, target_b, xy, yaw, fz, align, near=None):
        """``(xy, yaw, floor z, body-frame target, (target_b, guess))`` of the stance ``align``
        gives for hand ``cl`` (the stance itself and None without ``align``).  ``near``: a
        solution of this hand whose ``guess`` is reused when it was made for ``target_b``."""
        if align is None:
            return xy, yaw, fz, target_b, None
        # The stance depends on the weights only through the root's drift over the
        # alignment window: the initial guess predicts it within 0.1 mm.
        if near is not None and near.guess is not None and \
                float(np.max(np.abs(near.guess[0] - target_b))) <= _SAME_TARGET_M:
            w = near.guess[1]       # the same problem up to rounding: the same guess
        else:
            w = self._guess_weights(cl, target_b)
        guess = (np.array(target_b, float), w)
        xy, yaw, fz = self._frame(tuple(align(cl, w)), fz)
        return xy, yaw, fz, self._to_body(target_xyz, xy, yaw, fz), guess

    def _try_hand(self, cl, target_xyz, target_b, xy, yaw, fz, align, obs, checkpoint, near=None):
        """One hand's stroke solution (at the aligned stance) and its un-avoided motion measured;
        ``near``: this hand's :meth:`solve` from a stance that may be the same (``synthesize``)."""
        xy, yaw, fz, target_b, _ = self._aligned(cl, target_xyz, target_b, xy, yaw, fz, align, near)
        if near is not None and near.target_b is not None and \
                float(np.max(np.abs(near.target_b - target_b))) <= _SAME_TARGET_M:
            sol = near              # the same problem up to rounding: the same answer
        else:
            sol = self._solve_body(cl, target_b)
        W = np.tile(sol.weights, (cl.n_frames, 1))
        stats = dict(adjusted=0, checks=0, queries=0)
        avoider = None
        if obs is not None:
            avoider = _Avoider(self, cl, W, target_b, xy, yaw, fz, obs, stats, checkpoint)
        return _HandTry(cl, sol, target_b, xy, yaw, fz, W, stats, avoider)

    def _result(self, t, av) -> ActionResult:
        """The ActionResult of a hand's try with the avoidance outcome ``av`` (None: no scene)."""
        st, cl, sol, target_b = self.settings, t.cl, t.sol, t.target_b
        stats = t.stats
        if av is None:
            av = _AvoidOutcome(t.W, math.inf, math.inf, 0.0, 0.0, "")
        W = av.weights
        if stats["adjusted"]:
            err, dist = self._evaluate(cl, W[cl.stroke_frame], target_b)
        else:                          # the weights inverse blending gave: measured already
            err, dist = sol.residual_deg, sol.fingertip_distance
        res = err if self.mode == "point" else dist
        reason = av.reason if sol.within_tolerance else ""
        if not sol.within_tolerance:
            what = (f"pointing error {err:.1f}°" if self.mode == "point"
                    else f"fingertip {dist * 100:.1f} cm")
            why = f": {sol.coverage_note}" if sol.coverage_note else ""
            reason = (f"target outside the {cl.hand} hand's coverage{why} ({what} with the best "
                      f"blend of {cl.n_examples} examples)") + (f"; {reason}" if reason else "")
        elif not reason:
            limit = (st.max_stroke_error_deg if self.mode == "point" else 1.5 * st.touch_tolerance)
            if res > limit:
                unit = "°" if self.mode == "point" else " m"
                reason = f"avoidance left the stroke {res:.3g}{unit} off target (limit {limit:.3g}{unit})"
        hold = np.arange(cl.stroke_frame, cl.stroke_end_frame + 1)
        if not stats["adjusted"] and t.avoider is not None and t.avoider.arms0 is not None:
            Ph = t.avoider.arms0[hold]       # the motion as measured for its clearance
        else:
            Ph = cl.arm_points(W[hold], hold)
        hold_err = float(np.max(pointing_error_deg(Ph[:, 2], Ph[:, 4], target_b)))
        clip = _placed(cl.blend(W), t.yaw, t.xy, t.fz)
        dom = int(np.argmax(sol.weights))
        meta = {k: v for k, v in cl.metas[dom].items() if "swing" in k}
        meta["dominant_example"] = cl.names[dom]
        return ActionResult(
            clip=clip, hand=cl.hand, example_names=cl.names, weights=W,
            stroke_frame=cl.stroke_frame, stroke_time=cl.stroke_frame / cl.fps, mode=self.mode,
            residual_deg=err, fingertip_distance=dist, residual=res, hold_error_deg=hold_err,
            within_tolerance=sol.within_tolerance, covered=sol.covered,
            min_clearance=av.clearance, clearance_before=av.clearance_before,
            deformation=av.deformation, collision_potential=av.potential,
            adjusted_frames=stats["adjusted"], mesh_checks=stats["checks"],
            mesh_queries=stats["queries"], feasible=not reason, reason=reason,
            upper_body=cl.upper_body.copy(), meta=meta)


def _placed(clip, yaw, xy, fz):
    """``clip.transformed(yaw, xy)`` raised by ``fz``, for a clip already normalised (as
    ``ActionCluster.blend`` gives it): the root's rotation is the only one that changes."""
    q = quat.from_yaw(yaw)
    root = quat.rotate(q, clip.root_translation)
    root[:, :2] += np.asarray(xy, dtype=float)
    root[:, 2] += fz
    rots = clip.rotations.copy()
    rots[:, 0] = quat.normalize(quat.mul(q, rots[:, 0]))
    return Clip.trusted(clip.skeleton, clip.fps, root, rots)


@dataclass
class _HandTry:
    """One hand's stroke solution at its stance and the avoider holding its measured motion."""
    cl: ActionCluster
    sol: BlendSolution
    target_b: np.ndarray
    xy: np.ndarray
    yaw: float
    fz: float
    W: np.ndarray
    stats: dict
    avoider: "_Avoider"

    @property
    def clear(self) -> bool:
        """The un-avoided motion keeps the clearance goal (True without a scene)."""
        return self.avoider is None or self.avoider.clear0.min() >= self.avoider.st.clearance_goal


@dataclass
class _AvoidOutcome:
    weights: np.ndarray
    clearance_before: float
    clearance: float
    deformation: float
    potential: float
    reason: str


class _Avoider:
    """Collision avoidance in blending space for one synthesized action (module step 4)."""

    def __init__(self, action, cl, W, target_b, xy, yaw, fz, obs, stats, checkpoint=None):
        self.a, self.cl, self.st, self.obs, self.stats = action, cl, action.settings, obs, stats
        self.checkpoint = checkpoint
        self.W = W.copy()
        self.target_b = target_b
        c, s = math.cos(yaw), math.sin(yaw)
        self.R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])     # the yaw's rotation
        self.offset = np.array([xy[0], xy[1], fz])
        self.touch = action.mode == "touch"
        self.frames = np.arange(cl.n_frames)
        self.rho = self.st.clearance_goal + self.st.influence
        self.cap = max(self.st.clearance_cap, self.st.clearance_goal)
        self.skip_finger = np.zeros(cl.n_frames, bool)
        self.touched = np.zeros(cl.n_frames, bool)     # frames some adjustment has changed
        self.sphere_after = np.full(cl.n_frames, np.inf)  # their sphere distance since
        self.deformed = 0.0                            # largest fingertip displacement so far
        self.failure = ""
        self._clear0 = self._capsules0 = None          # the un-avoided motion's exact clearance
        self.arms0 = None                              # and its arm points (T, 5, 3), body frame
        self.target_w = self.world(target_b)
        if self.touch:
            # Around the stroke the finger is meant to touch: its capsule and the spheres
            # near the target are left out there.
            self.arms0 = cl.arm_points(self.W, self.frames)
            self.skip_finger = np.linalg.norm(self.arms0[:, 4] - target_b, axis=-1) < self.st.touch_ignore

    def _prepare_search(self):
        """What only the avoidance search uses (most motions are clear as they are)."""
        st, cl, W, target_b = self.st, self.cl, self.W, self.target_b
        action = self.a
        pa = np.array([p[0] for p in _POTENTIAL_POINTS])
        pb = np.array([p[1] for p in _POTENTIAL_POINTS])
        self._pa, self._pb = pa, pb
        self._pf = np.array([p[2] for p in _POTENTIAL_POINTS])[:, None]
        self._pr = np.array([p[3] for p in _POTENTIAL_POINTS])
        # Avoidance works on the examples of the solution plus the next nearest ones (by their
        # own stroke error): neighbours in the blend space, so the deformed motion stays a
        # blend of similar gestures.
        near = [int(k) for k in np.argsort(action._example_errors(cl, target_b))]
        used = [int(k) for k in np.flatnonzero(np.abs(W[cl.stroke_frame]) > 1e-6)]
        self.avoid_active = np.array((used + [k for k in near if k not in used])[
            :max(len(used), st.n_avoid)])
        H = max(1, int(round(st.smooth_window_s * cl.fps)))
        self.H = H
        self.kernel = 0.5 * (1.0 + np.cos(np.pi * np.arange(-H + 1, H) / H))   # Hann, k(0) = 1
        # 0 over the stroke hold, rising to 1 over hold_ramp_s on either side (half Hann).
        t = np.arange(cl.n_frames)
        gap = np.maximum(cl.stroke_frame - t, t - cl.stroke_end_frame).clip(min=0)
        ramp = max(1.0, st.hold_ramp_s * cl.fps)
        self.hold_mask = 0.5 * (1.0 - np.cos(np.pi * np.clip(gap / ramp, 0.0, 1.0)))

    def world(self, P):
        return P @ self.R.T + self.offset

    # -- measurements ----------------------------------------------------------------------
    def exact(self, Wrows, fr, per_capsule=False, arms=None):
        """Exact clearance per pose (``per_capsule``: (4, F) per capsule): the arm capsules
        against the scene's triangles (one query).  ``arms``: the poses' body-frame arm
        points when the caller has them."""
        fr = np.asarray(fr)
        P = self.world(self.cl.arm_points(Wrows, fr) if arms is None else arms)
        F = len(fr)
        self.stats["queries"] += 1
        self.stats["checks"] += F
        clear = _capsule_clearance(P, self.obs.triangles, self.cap, skip_finger=self.skip_finger[fr])
        return clear if per_capsule else clear.min(axis=0)

    @property
    def clear0(self):
        """Exact clearance (F,) of the un-avoided motion, measured once."""
        if self._clear0 is None:
            if self.arms0 is None:
                self.arms0 = self.cl.arm_points(self.W, self.frames)
            self._capsules0 = self.exact(self.W, self.frames, per_capsule=True, arms=self.arms0)
            self._clear0 = self._capsules0.min(axis=0)
        return self._clear0

    def passes_through(self):
        """``(capsule, frame)`` where the un-avoided upper arm, forearm or hand first passes
        through a surface (its axis meets it: clearance −radius), or None."""
        self.clear0
        radii = np.array([r for _, _, r in _CAPSULES[:3]])[:, None]
        cross = self._capsules0[:3] <= -radii + 1e-12
        if not cross.any():
            return None
        f = int(np.flatnonzero(cross.any(axis=0))[0])
        return int(np.flatnonzero(cross[:, f])[0]), f

    def potential_points(self, A):
        """World positions (N, P, 3) of the arm points the potential acts on, for arm points A."""
        return self.world(A[:, self._pa] + self._pf * (A[:, self._pb] - A[:, self._pa]))

    def usable(self, idx, sph):
        """Mask of indices into the spheres ``sph`` that count (touching: not the ones at the target)."""
        ok = idx < len(sph.centres)
        if self.touch:
            c = sph.centres[np.where(ok, idx, 0)]
            ok &= np.linalg.norm(c - self.target_w, axis=-1) >= self.st.touch_ignore
        return ok

    def sphere_distance(self, A):
        """Smallest distance (N,) between the arm's potential points and the spheres, minus radii;
        inf from ρ on (only nearer spheres decide anything)."""
        obs = self.obs
        pts = self.potential_points(A).reshape(-1, 3)
        reach = self.rho + obs.radius + float(self._pr.max())
        sph = obs.spheres_near(pts, reach)
        if sph.tree is None:
            return np.full(len(A), np.inf)
        k = 4 if self.touch else 1
        # Bounded search: a point far from every sphere would otherwise walk much of the tree.
        d, idx = sph.tree.query(pts, k=k, distance_upper_bound=reach)
        d = np.where(self.usable(idx, sph), d, np.inf).reshape(len(A), len(self._pr), k).min(axis=2)
        return (d - obs.radius - self._pr[None]).min(axis=1)

    def potential(self, A):
        """ln(P_c / P_c,free) = Σ_i (ρ − d_i)⁺ per pose (N,): the module's collision potential."""
        obs = self.obs
        pts = self.potential_points(A).reshape(-1, 3)
        owner, C = self.field_pairs(pts, self.rho + obs.radius + float(self._pr.max()))
        if not len(owner):
            return np.zeros(len(A))
        rad = np.tile(self._pr, len(A))[owner]
        d = np.linalg.norm(C - pts[owner], axis=-1) - obs.radius - rad
        per_point = np.bincount(owner, np.maximum(self.rho - d, 0.0), minlength=len(pts))
        return per_point.reshape(len(A), -1).sum(axis=1)

    def field_pairs(self, pts, reach):
        """(point index, sphere centre) of the pairs within ``reach`` of world points (n, 3)."""
        sph = self.obs.spheres_near(pts, reach)
        if sph.tree is None or not len(pts):
            return np.zeros(0, np.int64), np.zeros((0, 3))
        lists = sph.tree.query_ball_point(pts, reach)
        counts = np.array([len(l) for l in lists])
        if not counts.sum():
            return np.zeros(0, np.int64), np.zeros((0, 3))
        idx = np.concatenate([np.asarray(l, dtype=np.int64) for l in lists])
        owner = np.repeat(np.arange(len(pts)), counts)
        keep = self.usable(idx, sph)
        return owner[keep], sph.centres[idx[keep]]

    # -- one adjustment ----------------------------------------------------------------------
    def adjust(self, j, strength):
        """Inverse blending at frame j: the weight change Δ, spread by the window, lowering P_c.

        One batched forward-difference evaluation gives the Jacobian of the arm's
        potential points (and of the stroke residual) with respect to the weights;
        the collision field is then minimised on that linearised kinematics with its
        analytic gradient, so the optimiser's iterations need no forward kinematics.
        The visit loop re-evaluates the true pose and adjusts again when needed.

        The stroke hold must keep addressing the target, so when the window reaches the
        hold, the stroke residual at the hold frame nearest to j (where the spread change
        is largest) joins the objective with a weight that dominates the collision term.
        """
        a, cl, st, W = self.a, self.cl, self.st, self.W
        T, K, H = cl.n_frames, cl.n_examples, self.H
        active = self.avoid_active
        m = len(active)
        lo_i, hi_i = max(0, j - H + 1), min(T, j + H)
        idx = np.arange(lo_i, hi_i)
        kw = self.kernel[lo_i - j + H - 1: hi_i - j + H - 1]
        in_hold = cl.stroke_frame <= j <= cl.stroke_end_frame
        if not in_hold:
            # Outside the hold the change fades out before it (hold_mask), so the stroke
            # keeps the weights inverse blending gave it.
            kw = kw * self.hold_mask[idx]
        hold = j
        kh = 1.0 if in_hold else 0.0
        point_w = 100.0 * strength * (1.0 if not self.touch else 10.0)   # per rad / per m

        # Frames whose field enters the objective: j and the next few of the window, each
        # moved by its share k(i − j) of Δ, so one adjustment clears a whole contact episode.
        ahead = np.arange(j, min(T, j + H), st.field_stride)
        ahead = ahead[kw[ahead - lo_i] > 1e-6][:st.field_frames]
        if not len(ahead):
            return                      # next to the hold: nothing here may change
        ka = kw[ahead - lo_i]
        h = 1e-5
        D = np.vstack([np.zeros(K), np.zeros((m, K))])
        D[1 + np.arange(m), active] = h
        Ws = [W[i] + k_i * D for i, k_i in zip(ahead, ka)]
        Fs = [np.full(m + 1, i) for i in ahead]
        if kh > 0.0:
            Ws.append(W[hold] + kh * D)
            Fs.append(np.full(m + 1, hold))
        P = cl.chain_positions(np.vstack(Ws), np.concatenate(Fs))
        nA = len(ahead) * (m + 1)
        pts = self.potential_points(P[:nA][:, cl.arm_index]).reshape(len(ahead), m + 1, -1, 3)
        p0 = pts[:, 0].reshape(-1, 3)                                        # (F·Pn, 3)
        Jp = (pts[:, 1:] - pts[:, :1]).transpose(1, 0, 2, 3).reshape(m, -1, 3) / h
        if kh > 0.0:
            rs = a._residual_rows(cl, P[nA:], self.target_b)
            rs0, Js = rs[0], (rs[1:] - rs[0]).T / h                         # (3,), (3, m)
        # (point, sphere) pairs that can matter: within reach now or after a change of a few
        # cm (field_margin); the optimisation runs on this sparse field.
        pair_p, C = self.field_pairs(p0, self.rho + self.obs.radius + float(self._pr.max())
                                     + st.field_margin)
        rad = np.tile(self.obs.radius + self._pr, len(ahead))[pair_p]
        n_pts = len(p0)

        def model(x):
            if len(pair_p):
                p = p0 + np.einsum("m,mpc->pc", x, Jp)
                diff = p[pair_p] - C                                          # (pairs, 3)
                dist = np.sqrt(np.einsum("ic,ic->i", diff, diff))
                hsph = np.maximum(self.rho - (dist - rad), 0.0)
                r = np.sqrt(np.bincount(pair_p, hsph * hsph, minlength=n_pts))
                # ∂r_p/∂p = −Σ_i h_i u_i / r_p (u_i: unit vector from sphere i to the point)
                gi = -(hsph / np.maximum(dist, 1e-9))[:, None] * diff
                g = np.stack([np.bincount(pair_p, gi[:, c], minlength=n_pts) for c in range(3)], 1)
                g /= np.maximum(r, 1e-12)[:, None]
                J = np.einsum("pc,mpc->pm", g, Jp)
            else:
                r, J = np.zeros(n_pts), np.zeros((n_pts, m))
            r, J = strength * r, strength * J
            if kh > 0.0:
                r = np.concatenate([r, point_w * (rs0 + Js @ x)])
                J = np.vstack([J, point_w * Js])
            return r, J

        # Bounds on Δ keep every frame of the window inside the weight range.
        live = kw > 1e-9
        Wa = W[idx[live]][:, active]
        k = kw[live][:, None]
        lo = np.max((-st.weight_margin - Wa) / k, axis=0)
        hi = np.min((1.0 + st.weight_margin - Wa) / k, axis=0)
        lo, hi = np.minimum(lo, -1e-6), np.maximum(hi, 1e-6)
        # Σ Δ = 0 keeps Σw = 1; its weight grows with the collision term so it stays a constraint.
        x, _ = _weights_lsq(model, np.zeros(m), lo, hi, 0.05, np.zeros(m), 0.0, st.adjust_nfev,
                            gauge=10.0 * strength, budget=st.negative_budget, base=W[j, active])
        delta = np.zeros(K)
        delta[active] = np.clip(x - x.mean(), lo, hi)
        W[idx] += kw[:, None] * delta[None]
        self.touched[idx] = True
        # The window's frames changed: refresh their sphere distances and the fingertip
        # displacement (deformation) in one batch.
        Aw = cl.arm_points(W[idx], idx)
        self.sphere_after[idx] = self.sphere_distance(Aw)
        self.deformed = max(self.deformed, float(np.max(np.linalg.norm(Aw[:, 4] - self.tips0[idx], axis=-1))))
        self.stats["adjusted"] += 1

    def visit(self, frames, flagged):
        """Visit ``frames`` in order and adjust each that collides or is too close (step 4).

        A frame no adjustment has touched yet is judged by the last exact check
        (``flagged``).  A frame an earlier adjustment's window changed is judged by the
        spheres: when they find it clearly too close it is adjusted now, otherwise the
        exact re-check after the pass decides.  After an adjustment the mesh is checked
        only when the spheres cannot vouch for the frame.
        """
        st, cl = self.st, self.cl
        sure = st.clearance_goal + 0.5 * self.obs.spacing
        doubt = st.clearance_goal - 0.5 * self.obs.spacing
        for j in frames:
            if self.touched[j]:
                if self.sphere_after[j] >= doubt:
                    continue
            elif not flagged[j]:
                continue
            if self.checkpoint is not None:
                self.checkpoint("action")
            strength = 20.0
            cleared = False
            for _ in range(st.max_adjust):
                self.adjust(j, strength)
                if self.deformed > st.max_deformation:
                    self.failure = (f"avoiding {self.object_near(j)!r} needs more than "
                                    f"{st.max_deformation * 100:.0f} cm of hand deformation "
                                    f"(frame {j})")
                    return False
                if self.sphere_after[j] >= sure or (
                        self.exact(self.W[j][None], [j])[0] >= st.clearance_goal):
                    cleared = True
                    break
                strength *= 3.0
            if not cleared:
                # The blend space offers no way past the obstacle here: the placement search
                # should move on rather than wait for the rest of the pass.
                c = self.exact(self.W[j][None], [j])[0]
                self.failure = (f"the {cl.hand} arm cannot avoid {self.object_near(j)!r}: clearance "
                                f"{c * 100:.1f} cm < {st.clearance_goal * 100:.1f} cm at frame {j} "
                                f"after {st.max_adjust} adjustments")
                return False
        return True

    def recheck(self, clearance):
        """Exact clearance of all frames: frames no adjustment touched keep their last value."""
        out = clearance.copy()
        fr = np.flatnonzero(self.touched)
        if len(fr):
            out[fr] = self.exact(self.W[fr], fr)
        self.touched[:] = False
        return out

    # -- the pass ------------------------------------------------------------------------------
    def run(self, avoid) -> _AvoidOutcome:
        st, cl = self.st, self.cl
        frames = self.frames
        W0 = self.W.copy()
        clear0 = self.clear0
        before = float(clear0.min())
        if before >= st.clearance_goal:
            return _AvoidOutcome(self.W, before, before, 0.0, 0.0, "")
        if not avoid:
            return _AvoidOutcome(self.W, before, before, 0.0, 0.0,
                                 f"the {cl.hand} arm comes within {before * 100:.1f} cm of the scene "
                                 f"(avoidance off)")
        through = self.passes_through()
        self._prepare_search()
        if through is not None:
            # Blending space bends the arm around obstacles near it; a limb that goes through
            # one is not carried back out within the deformation bound (measured: 81 of 84
            # such gestures failed after the whole search, the rest needed 25–30 cm).
            c, f = through
            return _AvoidOutcome(W0, before, before, 0.0, 0.0,
                                 f"the {cl.hand} {_CAPSULE_NAMES[c]} passes through "
                                 f"{self.object_near(f)!r} at frame {f} (avoidance bends the arm "
                                 f"around obstacles, not out of them)")
        # Visit frames at a resolution of fingertip travel along the un-avoided motion.
        tips0 = self.arms0[:, 4]
        travel = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tips0, axis=0), axis=-1))])
        order, last = [], -np.inf
        for t in range(cl.n_frames):
            if travel[t] - last >= st.resolution or t == cl.stroke_frame:
                order.append(t)
                last = travel[t]
        # The stroke hold first: it can hardly move (it stays on target), and when it cannot be
        # cleared the pass ends before any work on the other frames.
        in_hold = [t for t in order if cl.stroke_frame <= t <= cl.stroke_end_frame]
        order = in_hold + [t for t in order if t not in in_hold]
        self.tips0 = tips0
        ok = self.visit(order, clear0 < st.clearance_goal)
        final = self.recheck(clear0) if ok else None
        for _ in range(st.max_passes):
            if not ok:
                break
            bad = np.flatnonzero(final < st.clearance_goal)
            if not len(bad):
                break
            ok = self.visit(bad, final < st.clearance_goal)
            final = self.recheck(final) if ok else None
        if not ok:
            # Infeasible: hand back the motion as it was (the placement search moves on).
            return _AvoidOutcome(W0, before, before, self.deformed, 0.0, self.failure)
        after = float(final.min())
        self.W /= self.W.sum(axis=1, keepdims=True)    # Σw = 1 exactly (blending is scale-free)
        A = cl.arm_points(self.W, frames)
        deformation = float(np.max(np.linalg.norm(A[:, 4] - tips0, axis=-1)))
        # Reported at the pose nearest to the spheres (the largest potential in practice).
        sd = self.sphere_distance(A)
        potential = float(self.potential(A[[int(np.argmin(sd))]])[0]) if sd.min() < self.rho else 0.0
        reason = ""
        if after < st.clearance_goal:
            bad = int(np.argmin(final))
            reason = (f"the {cl.hand} arm cannot avoid {self.object_near(bad)!r}: clearance "
                      f"{after * 100:.1f} cm < {st.clearance_goal * 100:.1f} cm at frame {bad}")
        elif deformation > st.max_deformation:
            reason = (f"avoiding {self.object_near(int(np.argmin(clear0)), W0)!r} needs "
                      f"{deformation * 100:.0f} cm of hand deformation (bound "
                      f"{st.max_deformation * 100:.0f} cm)")
        return _AvoidOutcome(self.W, before, after, deformation, potential, reason)

    def object_near(self, frame, W=None):
        """Name of the scene object nearest to the arm's hand at ``frame``."""
        W = self.W if W is None else W
        return self.obs.nearest_object(self.world(self.cl.arm_points(W[frame][None], [frame])[0, 2]))
