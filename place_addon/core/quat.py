"""Quaternion helpers as pure array functions.

Glossary
--------
q        quaternion array ``[..., 4]`` in **w, x, y, z** order (mathutils order).
v        vector array ``[..., 3]``.
R        rotation matrices ``[..., 3, 3]``.

Every function broadcasts over leading axes, so a whole clip ``(T, J, 4)`` is
processed in one call.  Unit quaternions are assumed unless a function says
otherwise.  scipy's ``Rotation`` does the conversions it already does well
(Euler angles with any order, matrices); the rest is a few lines of numpy.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "identity", "normalize", "mul", "inv", "rotate", "slerp", "make_continuous",
    "from_axis_angle", "to_axis_angle", "from_matrix", "to_matrix", "from_euler",
    "to_euler", "from_scipy", "to_scipy", "between", "angle", "from_yaw", "yaw_of",
    "log", "exp",
]


def identity(shape=()) -> np.ndarray:
    """Identity quaternions of the given leading shape."""
    shape = (shape,) if isinstance(shape, (int, np.integer)) else tuple(shape)
    q = np.zeros(shape + (4,))
    q[..., 0] = 1.0
    return q


def normalize(q: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.size < 256 or q.shape[-1] != 4:
        # np.linalg.norm(q, axis=-1) without its argument handling (the same sum, in the same order).
        return q / np.maximum(np.sqrt(np.add.reduce(q * q, axis=-1, keepdims=True)), eps)
    # A whole clip: the same sum and quotients per component, as long runs (a reduction over
    # a trailing axis of 4, and a quotient broadcast over it, run as many 4-element loops).
    f = q.reshape(-1, 4)
    w, x, y, z = f[:, 0], f[:, 1], f[:, 2], f[:, 3]
    n = w * w
    n += x * x
    n += y * y
    n += z * z
    n = np.maximum(np.sqrt(n, out=n), eps, out=n)
    out = np.empty(f.shape)
    for k in range(4):
        np.divide(f[:, k], n, out=out[:, k])
    return out.reshape(q.shape)


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    shape = a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape)
    if a.shape == b.shape or a.ndim == 1 or b.ndim == 1:
        # As (N, 4): each component is one strided run instead of many short inner loops.
        a, b = a.reshape(-1, 4), b.reshape(-1, 4)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out.reshape(shape)


def inv(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion (its conjugate)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` by unit quaternions ``q``."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        shape = q.shape[:-1] + (3,)
    elif q.shape[:-1] == v.shape[:-1]:
        shape = v.shape
    else:
        shape = np.broadcast_shapes(q.shape[:-1] + (3,), v.shape)
    if q.shape[:-1] == v.shape[:-1] or v.ndim == 1:
        # As (N, ·): each component is one strided run instead of many short inner loops.
        q, v = q.reshape(-1, 4), v.reshape(-1, 3) if v.ndim > 1 else v
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    # v + 2w (u × v) + 2 u × (u × v), written out: np.cross is slow on small trailing axes.
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    out = np.empty(np.broadcast_shapes(q.shape[:-1] + (3,), v.shape))
    out[..., 0] = vx + w * tx + (y * tz - z * ty)
    out[..., 1] = vy + w * ty + (z * tx - x * tz)
    out[..., 2] = vz + w * tz + (x * ty - y * tx)
    return out.reshape(shape)


def slerp(a: np.ndarray, b: np.ndarray, t) -> np.ndarray:
    """Spherical interpolation from ``a`` (t=0) to ``b`` (t=1), shortest arc."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    t = np.asarray(t, dtype=float)
    if a.shape == b.shape and a.size >= 256 and np.broadcast_shapes(t.shape, a.shape[:-1]) == a.shape[:-1]:
        return _slerp_runs(a, b, t)
    t = t[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0.0, -b, b)
    wa, wb = _slerp_weights(np.abs(d), t)
    return normalize(wa * a + wb * b)


def _slerp_weights(d, t):
    """The two ends' weights at ``t`` for the ends' absolute dot products ``d``; linear where
    the ends (nearly) coincide."""
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-6
    safe_s = np.where(near, 1.0, s)
    return (np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe_s),
            np.where(near, t, np.sin(t * theta) / safe_s))


def _dot4(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row dot products of (N, 4) arrays, summed in the order ``np.sum(a * b, axis=-1)`` sums."""
    d = a[:, 0] * b[:, 0]
    d += a[:, 1] * b[:, 1]
    d += a[:, 2] * b[:, 2]
    d += a[:, 3] * b[:, 3]
    return d


def _slerp_runs(a, b, t):
    """:func:`slerp` of many quaternions, ``a`` and ``b`` of one shape: the same arithmetic
    per component, as long runs (reductions and products over a trailing axis of 4 run as
    many 4-element loops)."""
    A, B = a.reshape(-1, 4), b.reshape(-1, 4)
    t = np.broadcast_to(t, a.shape[:-1]).reshape(-1)
    d = _dot4(A, B)
    flip = d < 0.0
    wa, wb = _slerp_weights(np.abs(d), t)
    out = np.empty(A.shape)
    for k in range(4):
        out[:, k] = wa * A[:, k] + wb * np.where(flip, -B[:, k], B[:, k])
    return normalize(out.reshape(a.shape))


def make_continuous(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions stay in one hemisphere."""
    q = np.array(q, dtype=float, copy=True)
    q = np.moveaxis(q, axis, 0)
    if q.shape[0] > 1:
        if q.size >= 256:
            d = _dot4(q[1:].reshape(-1, 4), q[:-1].reshape(-1, 4)).reshape(q[1:].shape[:-1])
        else:
            d = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumprod(np.where(d < 0.0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return np.moveaxis(q, 0, axis)


def from_axis_angle(axis: np.ndarray, angle_rad) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    half = 0.5 * np.asarray(angle_rad, dtype=float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def to_axis_angle(q: np.ndarray):
    """Return ``(axis [...,3], angle [...])`` with angle in [0, π]."""
    q = normalize(q)
    q = np.where(q[..., :1] < 0.0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    axis = q[..., 1:] / np.maximum(s, 1e-12)[..., None]
    axis = np.where((s < 1e-12)[..., None], np.array([1.0, 0.0, 0.0]), axis)
    return axis, angle


def log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of unit quaternions, shortest arc."""
    axis, ang = to_axis_angle(q)
    return axis * ang[..., None]


def exp(rotvec: np.ndarray) -> np.ndarray:
    rotvec = np.asarray(rotvec, dtype=float)
    ang = np.linalg.norm(rotvec, axis=-1)
    return from_axis_angle(np.where((ang < 1e-12)[..., None], [1.0, 0.0, 0.0], rotvec), ang)


def from_scipy(r: Rotation) -> np.ndarray:
    # scipy's default order is x, y, z, w; roll instead of relying on the
    # newer ``scalar_first`` keyword so older scipy builds work too.
    return np.roll(r.as_quat(), 1, axis=-1)


def to_scipy(q: np.ndarray) -> Rotation:
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(np.roll(q.reshape(-1, 4), -1, axis=-1))


def from_matrix(R: np.ndarray) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    lead = R.shape[:-2]
    return from_scipy(Rotation.from_matrix(R.reshape(-1, 3, 3))).reshape(lead + (4,))


def to_matrix(q: np.ndarray) -> np.ndarray:
    q = normalize(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def from_euler(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler rotation: ``order='ZYX'`` means R = Rz · Ry · Rx (BVH convention)."""
    angles_rad = np.asarray(angles_rad, dtype=float)
    lead = angles_rad.shape[:-1]
    r = Rotation.from_euler(order.upper(), angles_rad.reshape(-1, 3))
    return from_scipy(r).reshape(lead + (4,))


def to_euler(q: np.ndarray, order: str) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    lead = q.shape[:-1]
    return to_scipy(q).as_euler(order.upper()).reshape(lead + (3,))


def between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Shortest-arc rotation taking direction ``u`` onto direction ``v``."""
    u = np.asarray(u, dtype=float)
    v = np.asarray(v, dtype=float)
    u = u / np.maximum(np.sqrt(np.add.reduce(u * u, axis=-1, keepdims=True)), 1e-12)
    v = v / np.maximum(np.sqrt(np.add.reduce(v * v, axis=-1, keepdims=True)), 1e-12)
    d = np.add.reduce(u * v, axis=-1, keepdims=True)
    q = np.empty(d.shape[:-1] + (4,))
    q[..., :1] = 1.0 + d
    # u × v written out (np.cross's arithmetic, without its axis handling).
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    q[..., 1] = u1 * v2 - u2 * v1
    q[..., 2] = u2 * v0 - u0 * v2
    q[..., 3] = u0 * v1 - u1 * v0
    # Antiparallel: any axis orthogonal to u.
    anti = (d[..., 0] < -1.0 + 1e-9)
    if np.any(anti):
        ortho = np.cross(u, np.array([1.0, 0.0, 0.0]))
        small = np.linalg.norm(ortho, axis=-1) < 1e-6
        ortho = np.where(small[..., None], np.cross(u, np.array([0.0, 1.0, 0.0])), ortho)
        q = np.where(anti[..., None], np.concatenate([np.zeros_like(d), ortho], -1), q)
    return normalize(q)


def angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in radians of the rotation taking ``a`` to ``b``."""
    d = np.abs(np.sum(normalize(a) * normalize(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def from_yaw(yaw_rad) -> np.ndarray:
    """Rotation about world +Z by ``yaw_rad`` (counter-clockwise seen from above)."""
    yaw = np.asarray(yaw_rad, dtype=float)
    out = np.zeros(yaw.shape + (4,))
    out[..., 0] = np.cos(0.5 * yaw)
    out[..., 3] = np.sin(0.5 * yaw)
    return out


def yaw_of(q: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Heading (CCW from +X, radians) of the local ``forward`` axis rotated by ``q``, projected on the floor."""
    q = np.asarray(q, dtype=float)
    vx, vy, vz = (float(c) for c in np.asarray(forward, dtype=float))
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # The floor components of :func:`rotate` (the same arithmetic), the vertical one unneeded.
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return np.arctan2(vy + w * ty + (z * tx - x * tz), vx + w * tx + (y * tz - z * ty))
