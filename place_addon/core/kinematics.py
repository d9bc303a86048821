"""Forward kinematics and its inverse (local rotations from world rotations).

Contract
--------
``fk(skeleton, root_translation (T,3), rotations (T,J,4))`` returns world
positions ``(T,J,3)`` and world rotations ``(T,J,4)``:

    world_rot[j] = world_rot[parent] * rotations[j]
    world_pos[j] = world_pos[parent] + world_rot[parent] ⊗ offsets[j]
    world_pos[root] = root_translation,  world_rot[root] = rotations[root]

``fk_joints(skeleton, root_translation, rotations, joints)`` is the same for the given
joints and their ancestors only (other entries NaN): a hand or a head is a chain of
about eight joints, far cheaper than the whole body when only it is needed.
``fk_positions(skeleton, root_translation, rotations, joints)`` is only the world
positions ``(T, len(joints), 3)`` of the given joints, in their order (the same numbers).

The loop runs over tree depths (about ten), every step vectorised over frames and the
joints of that depth.  numpy's per-call cost dominates at the clip lengths planning
uses (tens to hundreds of frames), so a depth is one quaternion product done as a
gather of 4 × 4 left-multiplication matrices, a product and a sum (~5 calls), and the
offsets are rotated and accumulated afterwards for all joints at once; above
``_LARGE_T`` frames a component-wise loop is faster.  Both agree with the plain
per-joint definition above to rounding (~1e-15, ``tests/core/test_kinematics.py``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import quat

__all__ = ["fk", "fk_joints", "fk_positions", "local_from_world", "depth_groups", "fk_levels_componentwise"]


@lru_cache(maxsize=64)
def _levels_cached(parents: tuple) -> tuple:
    return tuple(_levels(np.array(parents)))


@lru_cache(maxsize=256)
def _levels_of_cached(parents: tuple, joints: tuple) -> tuple:
    """``_levels`` restricted to ``joints`` (which hold all their ancestors)."""
    keep = np.array(joints)
    groups = (g[np.isin(g, keep)] for g in _levels_cached(parents))
    return tuple(g for g in groups if len(g))


def depth_groups(skeleton, joints) -> tuple:
    """``joints`` (which hold all their ancestors, the root among them) grouped by tree depth
    below the root: index arrays, every joint's parent in an earlier group or the root."""
    return _levels_of_cached(tuple(skeleton.parents.tolist()), tuple(int(j) for j in joints))


def _levels(parents: np.ndarray) -> list:
    """Joint indices grouped by depth: every joint's parent is in an earlier group."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return [np.flatnonzero(depth == d) for d in range(1, int(depth.max()) + 1)]


# Hamilton product a * b, component k = Σ_j SIGN[k, j] a[PERM[k, j]] b[j]: the left-multiplication
# matrix of a gathered from a's components, so one depth level is a gather, two products and a sum.
_PERM = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_SIGN = np.array([[1, -1, -1, -1], [1, 1, -1, 1], [1, 1, 1, -1], [1, -1, 1, 1]], float)[:, :, None, None]
# From this many frames on the component-wise loop (``_fk_tree_soa``) is as fast: the gathered
# 4 × 4 matrices are 16 times the data (crossover measured with bench/bench_fk.py).
_LARGE_T = 300


@lru_cache(maxsize=256)
def _tree_plan(parents: tuple):
    """Joints in depth order (every level a contiguous slice) for ``_fk_tree``: the order, its
    inverse, the parents in that order, and per level ``(lo, hi, parent slots, gather index)``."""
    parents = np.array(parents)
    depth = np.zeros(len(parents), dtype=np.int64)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    order = np.argsort(depth, kind="stable")
    slot = np.empty_like(order)
    slot[order] = np.arange(len(order))
    par = np.concatenate([[-1], slot[parents[order[1:]]]])
    d = depth[order]
    levels = []
    for k in range(1, int(d.max()) + 1):
        lo, hi = int(np.searchsorted(d, k)), int(np.searchsorted(d, k, "right"))
        levels.append((lo, hi, par[lo:hi], (_PERM[:, :, None], par[lo:hi][None, None, :])))
    return order, slot, par, tuple(levels)


def _fk_tree(parents, offsets, root_translation, rotations, with_rotations=True):
    """FK of a tree whose joint 0 is the root and whose parents come first; without
    ``with_rotations`` the world rotations returned are None (not laid out again)."""
    T = rotations.shape[0]
    if T >= _LARGE_T:
        return _fk_tree_soa(parents, offsets, root_translation, rotations)
    order, slot, par, levels = _tree_plan(tuple(parents.tolist()))
    J = len(order)
    # Component-major (4, J, T) in depth order: every operation streams over whole levels.
    Q = np.ascontiguousarray(rotations[:, order].transpose(2, 1, 0))
    for lo, hi, _, gather in levels:
        Q[:, lo:hi] = (Q[gather] * _SIGN * Q[None, :, lo:hi]).sum(axis=1)
    # Every offset rotated by its parent's world rotation (v + w t + u × t, t = 2 u × v), then
    # positions accumulated level by level.
    aw, ax, ay, az = Q[:, par[1:]]
    vx, vy, vz = offsets[order[1:]].T[:, :, None]
    tx = 2.0 * (ay * vz - az * vy)
    ty = 2.0 * (az * vx - ax * vz)
    tz = 2.0 * (ax * vy - ay * vx)
    P = np.empty((3, J, T))
    P[0, 1:] = vx + aw * tx + (ay * tz - az * ty)
    P[1, 1:] = vy + aw * ty + (az * tx - ax * tz)
    P[2, 1:] = vz + aw * tz + (ax * ty - ay * tx)
    P[:, 0] = root_translation.T
    for lo, hi, p, _ in levels:
        P[:, lo:hi] += P[:, p]
    return (np.ascontiguousarray(P[:, slot].transpose(2, 1, 0)),
            np.ascontiguousarray(Q[:, slot].transpose(2, 1, 0)) if with_rotations else None)


def fk(skeleton, root_translation: np.ndarray, rotations: np.ndarray):
    root_translation = np.asarray(root_translation, dtype=float)
    rotations = np.asarray(rotations, dtype=float)
    J = rotations.shape[1]
    if J != skeleton.n_joints:
        raise ValueError(f"rotations have {J} joints, skeleton has {skeleton.n_joints}")
    return _fk_tree(skeleton.parents, skeleton.offsets, root_translation, rotations)


def _fk_tree_soa(parents, offsets, root_translation, rotations):
    """:func:`_fk_tree` for many frames: component-wise arithmetic, ~80 calls per depth."""
    T, J = rotations.shape[:2]
    # Structure-of-arrays, joint-major: each quaternion component and each
    # coordinate is a contiguous (J, T) block, so the arithmetic streams through
    # memory and the parent gathers are row copies.
    qw, qx, qy, qz = np.ascontiguousarray(rotations.transpose(2, 1, 0))
    px, py, pz = (np.empty((J, T)) for _ in range(3))
    px[0], py[0], pz[0] = root_translation.T
    ox, oy, oz = offsets.T[:, :, None]
    for idx in _levels_cached(tuple(parents.tolist())):
        par = parents[idx]
        aw, ax, ay, az = qw[par], qx[par], qy[par], qz[par]
        bw, bx, by, bz = qw[idx], qx[idx], qy[idx], qz[idx]
        vx, vy, vz = ox[idx], oy[idx], oz[idx]
        # Offset rotated by the parent's world rotation: v + w t + u × t, t = 2 u × v.
        tx = 2.0 * (ay * vz - az * vy)
        ty = 2.0 * (az * vx - ax * vz)
        tz = 2.0 * (ax * vy - ay * vx)
        px[idx] = px[par] + vx + aw * tx + (ay * tz - az * ty)
        py[idx] = py[par] + vy + aw * ty + (az * tx - ax * tz)
        pz[idx] = pz[par] + vz + aw * tz + (ax * ty - ay * tx)
        qw[idx] = aw * bw - ax * bx - ay * by - az * bz
        qx[idx] = aw * bx + ax * bw + ay * bz - az * by
        qy[idx] = aw * by - ax * bz + ay * bw + az * bx
        qz[idx] = aw * bz + ax * by - ay * bx + az * bw
    pos = np.stack([px.T, py.T, pz.T], axis=-1)
    rot = np.stack([qw.T, qx.T, qy.T, qz.T], axis=-1)
    return pos, rot


@lru_cache(maxsize=256)
def _subtree(parents: tuple, joints: tuple):
    """``joints`` and their ancestors (sorted: parents first in a sorted skeleton) and their
    parents as slots in that list: the tree ``fk_joints`` computes."""
    need = set()
    for j in joints:
        while j >= 0 and j not in need:
            need.add(j)
            j = parents[j]
    idx = np.array(sorted(need))
    slot = {int(j): k for k, j in enumerate(idx)}
    return idx, np.array([-1] + [slot[parents[j]] for j in idx[1:]])


def fk_joints(skeleton, root_translation: np.ndarray, rotations: np.ndarray, joints):
    """:func:`fk` for ``joints`` (indices) and their ancestors; every other entry is NaN."""
    root_translation = np.asarray(root_translation, dtype=float)
    rotations = np.asarray(rotations, dtype=float)
    T, J = rotations.shape[:2]
    idx, sub_parents = _subtree(tuple(skeleton.parents.tolist()), tuple(int(j) for j in joints))
    P, Q = _fk_tree(sub_parents, skeleton.offsets[idx], root_translation, rotations[:, idx])
    pos = np.full((T, J, 3), np.nan)
    rot = np.full((T, J, 4), np.nan)
    pos[:, idx], rot[:, idx] = P, Q
    return pos, rot


def fk_positions(skeleton, root_translation: np.ndarray, rotations: np.ndarray, joints) -> np.ndarray:
    """World positions (T, len(joints), 3) of ``joints`` (indices), in their order: the
    positions :func:`fk_joints` gives them, without laying out the rest."""
    joints = [int(j) for j in joints]
    idx, sub_parents = _subtree(tuple(skeleton.parents.tolist()), tuple(joints))
    P, _ = _fk_tree(sub_parents, skeleton.offsets[idx], np.asarray(root_translation, dtype=float),
                    np.asarray(rotations, dtype=float)[:, idx], with_rotations=False)
    return P[:, np.searchsorted(idx, joints)]


# quat.mul's order of terms: component c of a * b is Σ_k SIGN[c, k] a_k b_PERM[c, k], summed in
# turn over k (x − y is x + (−y) exactly, so the signs change no bit).
_MUL_PERM = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_MUL_SIGN = np.array([[1, -1, -1, -1], [1, 1, 1, -1], [1, -1, 1, 1], [1, 1, -1, 1]], float)[:, :, None, None]


def fk_levels_componentwise(skeleton, P: np.ndarray, Q: np.ndarray, R: np.ndarray, levels) -> None:
    """Forward kinematics in place over ``levels`` (joint index arrays, every parent in an
    earlier level or already set) on component-major arrays: world positions ``P`` (3, J, T),
    world rotations ``Q`` (4, J, T), local rotations ``R`` (4, J, T).

    Each level is, to the bit, ``Q[j] = quat.mul(Q[parent], R[j])`` and
    ``P[j] = P[parent] + quat.rotate(Q[parent], offset[j])`` (the same products summed in
    the same order), so callers that did those per level get identical numbers with far
    fewer numpy calls: the cost of the short arrays planning uses is per call.  The
    rotations go level by level; the offsets are rotated for all levels at once after them
    (a joint's rotated offset needs only its parent's world rotation), so a level's
    positions are one sum.  (Gathering every level's local rotations at once is slower from
    a few hundred frames on: the gathered block outgrows the cache.)
    """
    plan = _componentwise_plan(skeleton, levels)
    if plan is None:
        return
    joints, parents, spans, v, v1, v2 = plan
    for lo, hi, gather in spans:
        A = Q[:, parents[lo:hi]]                                     # (4, n, T)
        B = R[gather] * _MUL_SIGN                                    # (4, 4, n, T)
        Q[:, joints[lo:hi]] = ((A[0] * B[:, 0] + A[1] * B[:, 1]) + A[2] * B[:, 2]) + A[3] * B[:, 3]
    # quat.rotate: v + w t + u × t with t = 2 u × v, the cross products by component shifts.
    A = Q[:, parents]
    w, u1, u2 = A[0], A[[2, 3, 1]], A[[3, 1, 2]]
    t = 2.0 * (u1 * v2 - u2 * v1)
    rotated = (v + w * t) + (u1 * t[[2, 0, 1]] - u2 * t[[1, 2, 0]])
    for lo, hi, _ in spans:
        P[:, joints[lo:hi]] = P[:, parents[lo:hi]] + rotated[:, lo:hi]


def _componentwise_plan(skeleton, levels):
    """For :func:`fk_levels_componentwise`: the levels' joints one after another, their
    parents, per level its span in them and the gather index of ``R[gather]`` (its local
    rotations' components in quat.mul's order), and the offsets (3, N, 1) with their two
    component shifts; cached on the skeleton (None without joints)."""
    cache = skeleton.__dict__.setdefault("_componentwise_plans", {})
    key = tuple(tuple(int(j) for j in js) for js in levels)
    if key not in cache:
        joints = np.array([j for js in key for j in js], dtype=np.int64)
        plan = None
        if len(joints):
            spans, lo = [], 0
            for js in key:
                if js:
                    spans.append((lo, lo + len(js), (_MUL_PERM[:, :, None], np.array(js, np.int64)[None, None])))
                lo += len(js)
            v = skeleton.offsets[joints].T[:, :, None]
            plan = (joints, skeleton.parents[joints], spans, v, v[[1, 2, 0]], v[[2, 0, 1]])
        cache[key] = plan
    return cache[key]


def local_from_world(skeleton, world_rotations: np.ndarray) -> np.ndarray:
    """Local rotations ``(T,J,4)`` whose FK gives ``world_rotations``."""
    world_rotations = np.asarray(world_rotations, dtype=float)
    local = np.empty_like(world_rotations)
    local[:, 0] = world_rotations[:, 0]
    par = skeleton.parents[1:]
    local[:, 1:] = quat.mul(quat.inv(world_rotations[:, par]), world_rotations[:, 1:])
    return quat.normalize(local)
