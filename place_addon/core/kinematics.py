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

The loop runs over tree depths (about ten) and every step is vectorised over
frames and the joints of that depth, which keeps a 1247-frame CMU take in a few
milliseconds.  ``fk_joints`` of up to ``_SMALL_T`` frames does each depth as two matrix
products instead (numpy's per-call cost dominates there); it agrees with ``fk`` to
rounding (~1e-15).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from . import quat

__all__ = ["fk", "fk_joints", "local_from_world", "depth_groups"]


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


# Few frames: numpy's per-call overhead dominates, so each depth is two matrix products on
# quaternion outer products (12 calls) instead of ~80 component-wise operations.
# Hamilton product a * b = (a_i b_j, 16 terms) @ _MUL; rotation of an offset v by unit a =
# (a_i a_j) @ _QQ_TO_MAT · v (the rotation matrix as a quadratic form of a).
_SMALL_T = 48
_MUL = np.zeros((16, 4))
for _i, _j, _k, _s in ((0, 0, 0, 1), (1, 1, 0, -1), (2, 2, 0, -1), (3, 3, 0, -1),
                       (0, 1, 1, 1), (1, 0, 1, 1), (2, 3, 1, 1), (3, 2, 1, -1),
                       (0, 2, 2, 1), (1, 3, 2, -1), (2, 0, 2, 1), (3, 1, 2, 1),
                       (0, 3, 3, 1), (1, 2, 3, 1), (2, 1, 3, -1), (3, 0, 3, 1)):
    _MUL[4 * _i + _j, _k] = _s
_QQ_TO_MAT = np.zeros((16, 9))
for _e, _terms in enumerate((
        ((0, 0, 1), (1, 1, 1), (2, 2, -1), (3, 3, -1)), ((1, 2, 2), (0, 3, -2)), ((1, 3, 2), (0, 2, 2)),
        ((1, 2, 2), (0, 3, 2)), ((0, 0, 1), (1, 1, -1), (2, 2, 1), (3, 3, -1)), ((2, 3, 2), (0, 1, -2)),
        ((1, 3, 2), (0, 2, -2)), ((2, 3, 2), (0, 1, 2)), ((0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, 1)))):
    for _a, _b, _c in _terms:
        _QQ_TO_MAT[4 * _a + _b, _e] += _c
del _i, _j, _k, _s, _e, _terms, _a, _b, _c


def _fk_few_frames(skeleton, root_translation, rotations, groups):
    """FK over ``groups`` (joint index arrays, parents in earlier groups) for a few frames:
    world positions (J, T, 3) and rotations (J, T, 4), joint-major; other joints unset."""
    T, J = rotations.shape[:2]
    parents = skeleton.parents
    # G[j] maps the outer product a_i a_j of a parent rotation to its child's rotated offset.
    G = np.einsum("src,jc->jsr", _QQ_TO_MAT.reshape(16, 3, 3), skeleton.offsets)
    B = rotations.transpose(1, 0, 2)
    Q = np.empty((J, T, 4))
    P = np.empty((J, T, 3))
    Q[0] = B[0]
    P[0] = root_translation
    for idx in groups:
        par = parents[idx]
        a = Q[par]
        n = len(idx)
        P[idx] = P[par] + (a[..., :, None] * a[..., None, :]).reshape(n, T, 16) @ G[idx]
        Q[idx] = (a[..., :, None] * B[idx][..., None, :]).reshape(n, T, 16) @ _MUL
    return P, Q


def fk(skeleton, root_translation: np.ndarray, rotations: np.ndarray):
    root_translation = np.asarray(root_translation, dtype=float)
    rotations = np.asarray(rotations, dtype=float)
    J = rotations.shape[1]
    if J != skeleton.n_joints:
        raise ValueError(f"rotations have {J} joints, skeleton has {skeleton.n_joints}")
    return _fk_tree(skeleton.parents, skeleton.offsets, root_translation, rotations)


def _fk_tree(parents, offsets, root_translation, rotations):
    """FK of a tree whose joint 0 is the root and whose parents come first."""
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


def fk_joints(skeleton, root_translation: np.ndarray, rotations: np.ndarray, joints):
    """:func:`fk` for ``joints`` (indices) and their ancestors; every other entry is NaN."""
    root_translation = np.asarray(root_translation, dtype=float)
    rotations = np.asarray(rotations, dtype=float)
    T, J = rotations.shape[:2]
    parents = skeleton.parents
    need = set()
    for j in joints:
        j = int(j)
        while j >= 0 and j not in need:
            need.add(j)
            j = int(parents[j])
    idx = np.array(sorted(need))          # parents come first in a sorted skeleton
    if T <= _SMALL_T:
        P, Q = _fk_few_frames(skeleton, root_translation, rotations,
                              _levels_of_cached(tuple(parents.tolist()), tuple(idx.tolist())))
        pos = np.full((T, J, 3), np.nan)
        rot = np.full((T, J, 4), np.nan)
        pos[:, idx] = P[idx].transpose(1, 0, 2)
        rot[:, idx] = Q[idx].transpose(1, 0, 2)
        return pos, rot
    # The chains alone form a tree (the root first, parents before children): FK it as one.
    slot = {int(j): k for k, j in enumerate(idx)}
    sub_parents = np.array([-1] + [slot[int(parents[j])] for j in idx[1:]])
    P, Q = _fk_tree(sub_parents, skeleton.offsets[idx], root_translation, rotations[:, idx])
    pos = np.full((T, J, 3), np.nan)
    rot = np.full((T, J, 4), np.nan)
    pos[:, idx], rot[:, idx] = P, Q
    return pos, rot


def local_from_world(skeleton, world_rotations: np.ndarray) -> np.ndarray:
    """Local rotations ``(T,J,4)`` whose FK gives ``world_rotations``."""
    world_rotations = np.asarray(world_rotations, dtype=float)
    local = np.empty_like(world_rotations)
    local[:, 0] = world_rotations[:, 0]
    par = skeleton.parents[1:]
    local[:, 1:] = quat.mul(quat.inv(world_rotations[:, par]), world_rotations[:, 1:])
    return quat.normalize(local)
