"""Analytical two-bone IK for legs (and arms), vectorised over frames.

Contract
--------
``solve_two_bone(clip, chain, targets, ...) -> Clip`` moves the end joint of a
three-joint chain (hip → knee → ankle) onto per-frame world targets by
rotating the upper and lower bone only:

* the knee stays in the plane spanned by the hip→target line and the knee's
  original position, so the knee points where it pointed before (no flips);
* bone lengths are the skeleton's, so targets out of reach are approached as
  closely as a nearly straight leg allows (``max_extension`` of full length);
* the end joint's world rotation is preserved (or set to ``end_rotations``)
  so a planted foot keeps its orientation on the floor;
* ``weights`` (T,) in [0, 1] blend between the input (0) and the solution (1)
  in target space, so contacts can be faded in and out without pops.

The chain's joints may have joints between them (a rig's twist segments:
thigh → thigh.001 → shin); those keep their local rotations and are carried
rigidly, so "upper bone" means everything from the first joint to the second.

Nothing else in the clip changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quat
from .clip import Clip
from .kinematics import fk

__all__ = ["solve_two_bone", "solve_two_bone_fk", "solve_chains_fk"]


def solve_two_bone(clip: Clip, chain, targets: np.ndarray, weights=None, end_rotations=None,
                   max_extension: float = 0.999) -> Clip:
    """Return a copy of ``clip`` whose chain end reaches ``targets`` (T, 3) in world space."""
    pos, rot = fk(clip.skeleton, clip.root_translation, clip.rotations)
    rots = solve_two_bone_fk(clip.skeleton, clip.rotations, pos, rot, chain, targets, weights,
                             end_rotations, max_extension)
    return clip.replace(rotations=rots)


def solve_two_bone_fk(skel, rotations, pos, rot, chain, targets, weights=None, end_rotations=None,
                      max_extension: float = 0.999) -> np.ndarray:
    """:func:`solve_two_bone` on precomputed FK ``pos``/``rot``; returns new local rotations.

    Only the chain's three joints change, so several disjoint chains (two
    legs) can be solved from one FK pass (:func:`solve_chains_fk` does them at once).
    """
    targets = np.asarray(targets, dtype=float)[:, None]
    weights = None if weights is None else np.asarray(weights, dtype=float)[:, None]
    end_rotations = None if end_rotations is None else np.asarray(end_rotations, dtype=float)[:, None]
    return solve_chains_fk(skel, rotations, pos, rot, [chain], targets, weights, end_rotations,
                           max_extension)


@dataclass(frozen=True)
class _ChainConstants:
    """What ``solve_chains_fk`` needs of the skeleton for some chains, checked once."""
    idx: np.ndarray            # (C, 3) joint indices
    shared: bool               # some joint belongs to two chains
    l1: np.ndarray             # (C,) upper and lower bone lengths (joints between are rigid)
    l2: np.ndarray
    fwd_in_upper: np.ndarray   # (C, 3) the character's rest forward in each upper bone's frame
    b_under_a: bool            # every middle joint's parent is its chain's first joint
    c_under_b: bool


def _chain_constants(skel, chains: tuple) -> _ChainConstants:
    cache = skel.__dict__.setdefault("_two_bone_chains", {})
    const = cache.get(chains)
    if const is None:
        idx = np.array(chains, dtype=np.int64).reshape(-1, 3)
        for a, b, c in idx:
            if not (a in skel.chain(b)[:-1] and b in skel.chain(c)[:-1]):
                raise ValueError(f"{[skel.names[a], skel.names[b], skel.names[c]]} is not a parent chain")
        a, b, c = idx.T
        rest_pos, rest_rot = skel.rest_world()
        fwd_world_rest = quat.rotate(rest_rot[0], skel.forward)
        const = _ChainConstants(
            idx=idx, shared=len(set(idx.ravel().tolist())) != idx.size,
            l1=np.array([np.linalg.norm(rest_pos[j] - rest_pos[i]) for i, j in zip(a, b)]),
            l2=np.array([np.linalg.norm(rest_pos[k] - rest_pos[j]) for j, k in zip(b, c)]),
            fwd_in_upper=quat.rotate(quat.inv(rest_rot[a]), fwd_world_rest),
            b_under_a=bool(np.array_equal(skel.parents[b], a)),
            c_under_b=bool(np.array_equal(skel.parents[c], b)))
        cache[chains] = const
    return const


def solve_chains_fk(skel, rotations, pos, rot, chains, targets, weights=None, end_rotations=None,
                    max_extension: float = 0.999) -> np.ndarray:
    """:func:`solve_two_bone_fk` of several disjoint chains (C of them) in one vectorised
    pass, the same result as solving them one after the other: ``targets`` (T, C, 3),
    ``weights`` (T, C), ``end_rotations`` (T, C, 4)."""
    chains_key = tuple(tuple(skel.index(j) if isinstance(j, str) else int(j) for j in chain)
                       for chain in chains)
    const = _chain_constants(skel, chains_key)
    idx = const.idx
    if const.shared:
        # Chains sharing a joint (a rig whose legs start at the hips): one after the other,
        # the later one's rotation of a shared joint kept, as solving them in turn gives.
        for k, chain in enumerate(chains):
            rotations = solve_chains_fk(
                skel, rotations, pos, rot, [chain], targets[:, k:k + 1],
                None if weights is None else weights[:, k:k + 1],
                None if end_rotations is None else end_rotations[:, k:k + 1], max_extension)
        return rotations
    a, b, c = idx.T
    T = rotations.shape[0]
    # Component-major throughout ((T, C) arrays per component): the arithmetic of the
    # quat helpers and np.linalg.norm term by term in their order (the same values bit for
    # bit), as long runs instead of loops over trailing axes of 3 and 4.
    H, K, A = _components(pos[:, a]), _components(pos[:, b]), _components(pos[:, c])
    Ra, Rb, Rc = _components(rot[:, a]), _components(rot[:, b]), _components(rot[:, c])
    targets = _components(np.asarray(targets, dtype=float))
    w = np.ones((T, len(idx))) if weights is None else np.clip(np.asarray(weights, dtype=float), 0.0, 1.0)
    goal = [Ak + w * (tk - Ak) for Ak, tk in zip(A, targets)]

    l1, l2 = const.l1, const.l2
    to_goal = _sub(goal, H)
    dist = _norm(to_goal)
    dist = np.clip(dist, abs(l1 - l2) + 1e-6, (l1 + l2) * max_extension)
    u = _unit(to_goal)
    # Knee direction: the current knee's offset from the hip→goal line.
    kh = _sub(K, H)
    along = _dot(kh, u)
    pole = [pk - uk * along for pk, uk in zip(kh, u)]
    # A straight leg has no pole; fall back on the character's forward direction
    # carried by the upper bone (knees bend forward), so the solution stays continuous.
    rest_pole = _rotate(Ra, tuple(const.fwd_in_upper.T))
    along = _dot(rest_pole, u)
    rest_pole = [pk - uk * along for pk, uk in zip(rest_pole, u)]
    weak = _norm(pole) < 1e-4
    pole = [np.where(weak, rk, pk) for rk, pk in zip(rest_pole, pole)]
    p = _unit(pole)
    cos_h = np.clip((l1 * l1 + dist * dist - l2 * l2) / (2.0 * l1 * dist), -1.0, 1.0)
    sin_h = np.sqrt(1.0 - cos_h * cos_h)
    K_new = [Hk + l1 * (cos_h * uk + sin_h * pk) for Hk, uk, pk in zip(H, u, p)]
    A_new = [Hk + uk * dist for Hk, uk in zip(H, u)]

    d_upper = _between(kh, _sub(K_new, H))
    W_upper = _mul(d_upper, Ra)
    lower_dir = _rotate(d_upper, _sub(A, K))
    d_lower = _between(lower_dir, _sub(A_new, K_new))
    W_lower = _mul(d_lower, _mul(d_upper, Rb))
    W_end = Rc if end_rotations is None else _components(quat.normalize(end_rotations))

    parent_a = skel.parents[a]
    W_parent = _components(rot[:, parent_a]) if np.all(parent_a >= 0) else \
        _components(np.where((parent_a >= 0)[:, None], rot[:, np.maximum(parent_a, 0)], quat.identity(len(a))))
    rots = np.array(rotations, dtype=float, copy=True)
    # New world rotations of the direct parents of b and c (a and b themselves in a plain chain).
    W_parent_b = W_upper if const.b_under_a else _mul(d_upper, _components(rot[:, skel.parents[b]]))
    W_parent_c = W_lower if const.c_under_b else \
        _mul(d_lower, _mul(d_upper, _components(rot[:, skel.parents[c]])))
    for joints, parent, world in ((a, W_parent, W_upper), (b, W_parent_b, W_lower), (c, W_parent_c, W_end)):
        rots[:, joints] = np.stack(_continuous(_mul(_inv(parent), world)), -1)
    return rots


# -- component-major helpers: lists of (T, C) arrays, one per component -----------------------
def _components(v):
    return [np.ascontiguousarray(v[..., k]) for k in range(v.shape[-1])]


def _sub(p, q):
    return [pk - qk for pk, qk in zip(p, q)]


def _dot(p, q):
    """``np.sum(p * q, axis=-1)`` (the same order of terms)."""
    d = p[0] * q[0]
    for pk, qk in zip(p[1:], q[1:]):
        d = d + pk * qk
    return d


def _norm(v):
    """``np.linalg.norm(v, axis=-1)``."""
    return np.sqrt(_dot(v, v))


def _unit(v, eps=1e-12):
    n = np.maximum(_norm(v), eps)
    return [vk / n for vk in v]


def _inv(q):
    """:func:`quat.inv` (the sign change is exact)."""
    return [q[0], -q[1], -q[2], -q[3]]


def _mul(a, b):
    """:func:`quat.mul` (its terms, in its order)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return [aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw]


def _continuous(q):
    """:func:`quat.make_continuous` along time (axis 0) of each chain's joint."""
    if len(q[0]) < 2:
        return q
    flips = np.cumprod(np.where(_dot([qk[1:] for qk in q], [qk[:-1] for qk in q]) < 0.0, -1.0, 1.0), axis=0)
    for qk in q:
        qk[1:] *= flips
    return q


def _rotate(q, v):
    """:func:`quat.rotate` of vectors ``v`` (components, arrays or per-chain (C,) values)."""
    w, x, y, z = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return [vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx)]


def _between(u, v):
    """:func:`quat.between` (the antiparallel case by quat.between itself)."""
    u0, u1, u2 = un = _unit(u)
    v0, v1, v2 = vn = _unit(v)
    d = _dot(un, vn)
    if np.any(d < -1.0 + 1e-9):
        return _components(quat.between(np.stack(u, -1), np.stack(v, -1)))
    q = [1.0 + d, u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0]
    n = np.maximum(np.sqrt(_dot(q, q)), 1e-12)
    return [qk / n for qk in q]
