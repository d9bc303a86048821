"""Triangle-mesh queries in numpy: ray casts, closest points, sphere/capsule overlap.

Contract
--------
Inputs are plain arrays in world units (metres). Nothing here knows about scenes,
objects or Blender; ``scene.py`` and ``navigation.py`` map triangle indices back to
objects.

``TriangleBVH(vertices (n,3), triangles (m,3) int, leaf_size=8)``
    Built once per mesh. A linear BVH: triangles are sorted along a Morton curve of
    their centroids, cut into leaves of ``leaf_size`` consecutive triangles, and the
    node boxes of a complete binary tree are reduced level by level. Build cost is
    one sort plus O(m) array work. Every query below walks the tree breadth first
    for the whole batch at once (one numpy pass per tree level), so a batch of k
    queries costs O(depth) numpy calls, not O(k) Python calls. Triangle indices in
    all results refer to the caller's ``triangles`` array (original order).

    ``segment_hits(p0, p1)`` -> ``SegmentHits(segment, triangle, t)``
        Every intersection of segment i (p0[i] -> p1[i]) with a triangle, ``t`` in
        [0, 1] along the segment. Used for visibility through partial occluders.
    ``ray_first_hit(origins, directions, max_distance=inf)`` -> ``RayHit``
        Nearest hit per ray. ``directions`` need not be unit length: they are
        normalised, so ``distance`` is in metres from the origin.
    ``closest_points(points, max_distance=inf)`` -> ``Closest``
        Nearest point on the mesh per query point; ``distance`` is inf and
        ``triangle`` is -1 where nothing lies within ``max_distance``.
    ``segments_distance(p0, p1, max_distance)`` -> (k,) array
        Smallest distance from each segment to the mesh, inf where it exceeds the
        (finite) ``max_distance``. A capsule of radius r overlaps the mesh iff this
        is <= r.
    ``spheres_overlap(centers, radii)`` / ``capsules_overlap(p0, p1, radii)`` -> bool (k,)

``clip_to_slab_2d(triangles (k,3,3), zlo, zhi)`` -> (j,3,2)
    The parts of triangles between two horizontal planes, projected to the floor, as
    fan triangles (a part reduced to a point or segment stays as a degenerate one).

Elementwise building blocks (broadcast over leading axes, brute-force reference
for the tests and usable on their own):
    ``closest_point_on_segment``, ``closest_point_on_triangle``,
    ``segment_segment_distance``, ``segment_triangle_intersect``,
    ``segment_triangle_distance``, ``triangle_areas``.

Degenerate (zero-area) triangles are accepted everywhere: their distance is the
distance to their edges and rays never hit them. The navigation module relies on
this, because vertical walls project to zero-area triangles on the floor.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "TriangleBVH",
    "SegmentHits",
    "RayHit",
    "Closest",
    "closest_point_on_segment",
    "closest_point_on_triangle",
    "segment_segment_distance",
    "segment_triangle_intersect",
    "segment_triangle_distance",
    "triangle_areas",
    "clip_to_slab_2d",
]

_TINY = 1e-300
_START_LEVEL = 4      # tree walks of small batches start at the 16 boxes of this level ...
_START_PAIRS = 4096   # ... or higher, so that the first pass tests at most this many pairs


# numpy reduces a trailing axis of length 3 several times slower than it adds three
# strided components, and gathers rows with ``np.take`` several times faster than with
# fancy indexing: the kernels below do both by hand.
def _dot(a, b):
    """Dot product over the last axis (points in 2-D or 3-D)."""
    out = a[..., 0] * b[..., 0]
    for i in range(1, np.shape(a)[-1]):
        out += a[..., i] * b[..., i]
    return out


def _norm(a):
    return np.sqrt(_dot(a, a))


def _rows(a, idx):
    """``a[idx]`` for an index array, gathered along the first axis."""
    return np.take(a, idx, axis=0)


def _cross(a, b):
    # np.cross pays a large per-call overhead; the triangle kernels call it often
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def triangle_areas(a, b, c):
    """Area of triangles (a, b, c), elementwise."""
    return 0.5 * _norm(_cross(b - a, c - a))


def closest_point_on_segment(p, a, b):
    """Closest point to p on segment ab and its parameter t in [0, 1]."""
    ab = b - a
    den = _dot(ab, ab)
    t = np.where(den > 0.0, _dot(p - a, ab) / np.where(den > 0.0, den, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return a + ab * t[..., None], t


def closest_point_on_triangle(p, a, b, c):
    """Closest point to p on triangle abc (filled), and the distance.

    Robust for degenerate triangles: the interior projection is used only when
    the triangle has area; otherwise the answer comes from the three edges.
    """
    p, a, b, c = np.broadcast_arrays(p, a, b, c)
    best, _ = closest_point_on_segment(p, a, b)
    best_d2 = _dot(p - best, p - best)
    for u, v in ((b, c), (c, a)):
        q, _ = closest_point_on_segment(p, u, v)
        d2 = _dot(p - q, p - q)
        closer = d2 < best_d2
        best = np.where(closer[..., None], q, best)
        best_d2 = np.where(closer, d2, best_d2)
    n = _cross(b - a, c - a)
    nn = _dot(n, n)
    scale = _dot(b - a, b - a) * _dot(c - a, c - a)
    nondeg = nn > 1e-14 * scale
    proj = p - n * (_dot(p - a, n) / np.where(nondeg, nn, 1.0))[..., None]
    inside = (
        nondeg
        & (_dot(_cross(b - a, proj - a), n) >= 0.0)
        & (_dot(_cross(c - b, proj - b), n) >= 0.0)
        & (_dot(_cross(a - c, proj - c), n) >= 0.0)
    )
    best = np.where(inside[..., None], proj, best)
    return best, _norm(p - best)


def segment_segment_distance(p0, p1, q0, q1):
    """Smallest distance between segments p0p1 and q0q1 (Ericson 5.1.9), elementwise."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    s, t = _closest_parameters(_dot(d1, d1), _dot(d2, d2), _dot(d2, r), _dot(d1, r), _dot(d1, d2))
    diff = (p0 + d1 * s[..., None]) - (q0 + d2 * t[..., None])
    return _norm(diff)


def _closest_parameters(a, e, f, c, b):
    """The parameters ``(s, t)`` in [0, 1] of the closest points of two segments from their
    dot products (Ericson 5.1.9: a = d1·d1, e = d2·d2, f = d2·r, c = d1·r, b = d1·d2)."""
    eps = 1e-18
    a_ok = a > eps
    e_ok = e > eps
    a_s = np.where(a_ok, a, 1.0)
    e_s = np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    par_ok = denom > 1e-12 * a * e
    s = np.where(par_ok, np.clip((b * f - c * e) / np.where(par_ok, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / e_s
    s = np.where(t < 0.0, np.clip(-c / a_s, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a_s, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # degenerate segments collapse to points
    s = np.where(~a_ok, 0.0, np.where(~e_ok, np.clip(-c / a_s, 0.0, 1.0), s))
    t = np.where(~e_ok, 0.0, np.where(~a_ok, np.clip(f / e_s, 0.0, 1.0), t))
    return s, t


def segment_triangle_intersect(p0, p1, a, b, c):
    """Möller–Trumbore for segments: (hit, t) with t in [0, 1] along p0 -> p1.

    Segments parallel to the triangle's plane (including coplanar ones) and
    degenerate triangles never hit.
    """
    if (isinstance(p0, np.ndarray) and p0.ndim == 2 and len(p0) <= _BATCHED_PAIRS
            and all(isinstance(v, np.ndarray) and v.shape == p0.shape for v in (p1, a, b, c))):
        # the batches of the scene tree and the action's screen: rows, in fewer numpy calls
        a = a.T
        return _segment_triangle_intersect_rows(p0.T, p1.T, a, b.T - a, c.T - a)
    return _moller_trumbore(p1 - p0, b - a, c - a, p0 - a, _dot, _cross)


def _moller_trumbore(d, e1, e2, s, dot, cross):
    """(hit, t) of segments ``d`` from ``s`` (relative to the corner) against the triangles of
    edges ``e1``, ``e2``, with ``dot``/``cross`` of the points' layout (elementwise or rows)."""
    h = cross(d, e2)
    det = dot(e1, h)
    ok = np.abs(det) > 1e-12 * (np.sqrt(dot(e1, e1)) * np.sqrt(dot(e2, e2)) * np.sqrt(dot(d, d)))
    inv = 1.0 / np.where(ok, det, 1.0)
    u = dot(s, h) * inv
    q = cross(s, e1)
    v = dot(d, q) * inv
    t = dot(e2, q) * inv
    hit = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t >= 0.0) & (t <= 1.0)
    return hit, np.where(hit, t, np.inf)


_BATCHED_PAIRS = 2048          # pairs up to which segment_triangle_distance stacks its queries


def segment_triangle_distance(p0, p1, a, b, c):
    """Smallest distance between segment p0p1 and the filled triangle abc (points (..., 3),
    broadcast): the least of both ends against the triangle and the segment against its
    three edges, 0 where it crosses.  Up to ``_BATCHED_PAIRS`` pairs the ends are measured
    in one call and the edges in one (the same values): the action and the scene tree ask
    about a few dozen pairs at a time, where numpy's cost per call, not the arithmetic,
    counts; beyond that, copying the stacked inputs would cost more than it saves."""
    # Broadcasting (and reshaping) only when needed: at a few dozen pairs they cost a third.
    if not all(isinstance(v, np.ndarray) and v.shape == p0.shape for v in (p0, p1, a, b, c)):
        p0, p1, a, b, c = np.broadcast_arrays(p0, p1, a, b, c)
    shape = p0.shape[:-1]
    if p0.size > 3 * _BATCHED_PAIRS:
        d = np.minimum(closest_point_on_triangle(p0, a, b, c)[1], closest_point_on_triangle(p1, a, b, c)[1])
        for u, v in ((a, b), (b, c), (c, a)):
            d = np.minimum(d, segment_segment_distance(p0, p1, u, v))
        return np.where(segment_triangle_intersect(p0, p1, a, b, c)[0], 0.0, d)
    if p0.ndim != 2:
        p0, p1, a, b, c = (np.reshape(v, (-1, 3)) for v in (p0, p1, a, b, c))
    d = _segment_triangle_distance_rows(p0.T, p1.T, a.T, b.T, c.T)
    return d if d.shape == shape else d.reshape(shape)


# Component-major kernels for small batches: points as (3, n) rows, so a dot product is one
# product and two row sums and a cross product four row gathers and three operations.  Each
# value is computed with the same operations in the same order as the elementwise building
# blocks above (the same bits), in about half the numpy calls.
_NEXT, _PREV = [1, 2, 0], [2, 0, 1]


def _rdot(u, v):
    w = u * v
    return (w[0] + w[1]) + w[2]


def _rcross(u, v):
    return u[_NEXT] * v[_PREV] - u[_PREV] * v[_NEXT]


def _rclosest_on_segment_d2(p, a, ab, den, den_ok, den_safe):
    """Squared distance from points ``p`` to segments ``a`` + t ``ab`` (``den`` = |ab|²)."""
    t = np.clip(np.where(den_ok, _rdot(p - a, ab) / den_safe, 0.0), 0.0, 1.0)
    q = p - (a + ab * t)
    return _rdot(q, q)


def _segment_triangle_distance_rows(p0, p1, a, b, c):
    """:func:`segment_triangle_distance` of (3, k) rows: the least of both ends against the
    filled triangle (``closest_point_on_triangle``), the segment against the three edges
    (``segment_segment_distance``), 0 where it crosses (``segment_triangle_intersect``)."""
    k = p0.shape[1]
    # -- both ends against the triangle, stacked (3, 2k) --------------------------------
    P = np.concatenate([p0, p1], axis=1)
    A, B, C = (np.concatenate([v, v], axis=1) for v in (a, b, c))
    ab, bc, ca = B - A, C - B, A - C
    d2 = None
    for u, uv in ((A, ab), (B, bc), (C, ca)):
        den = _rdot(uv, uv)
        ok = den > 0.0
        e2 = _rclosest_on_segment_d2(P, u, uv, den, ok, np.where(ok, den, 1.0))
        d2 = e2 if d2 is None else np.where(e2 < d2, e2, d2)
    ac = C - A
    n = _rcross(ab, ac)
    nn = _rdot(n, n)
    nondeg = nn > 1e-14 * (_rdot(ab, ab) * _rdot(ac, ac))
    proj = P - n * (_rdot(P - A, n) / np.where(nondeg, nn, 1.0))
    inside = (nondeg & (_rdot(_rcross(ab, proj - A), n) >= 0.0) & (_rdot(_rcross(bc, proj - B), n) >= 0.0)
              & (_rdot(_rcross(ca, proj - C), n) >= 0.0))
    off = P - proj
    ends = np.sqrt(np.where(inside, _rdot(off, off), d2))
    # -- the segment against the three edges, stacked (3, 3k) (Ericson 5.1.9) ------------
    Q0 = np.concatenate([a, b, c], axis=1)
    d2v = np.concatenate([b, c, a], axis=1) - Q0
    S0 = np.concatenate([p0, p0, p0], axis=1)
    d1v = np.concatenate([p1, p1, p1], axis=1) - S0
    r = S0 - Q0
    s, t = _closest_parameters(_rdot(d1v, d1v), _rdot(d2v, d2v), _rdot(d2v, r), _rdot(d1v, r), _rdot(d1v, d2v))
    diff = (S0 + d1v * s) - (Q0 + d2v * t)
    edges = np.sqrt(_rdot(diff, diff))
    d = np.minimum(np.minimum(ends[:k], ends[k:]),
                   np.minimum(np.minimum(edges[:k], edges[k:2 * k]), edges[2 * k:]))
    hit, _ = _segment_triangle_intersect_rows(p0, p1, a, ab[:, :k], ac[:, :k])
    return np.where(hit, 0.0, d)


def _segment_triangle_intersect_rows(p0, p1, a, e1, e2):
    """:func:`segment_triangle_intersect` of (3, k) rows, the triangles given by corner ``a``
    and edges ``e1`` = b - a, ``e2`` = c - a."""
    return _moller_trumbore(p1 - p0, e1, e2, p0 - a, _rdot, _rcross)


def clip_to_slab_2d(tris: np.ndarray, zlo: float, zhi: float) -> np.ndarray:
    """Clip triangles (k,3,3) to zlo <= z <= zhi and project: fan triangles (j,3,2).

    Triangles wholly inside the slab are projected as they are. Each of the others is
    walked in order around the triangle: a vertex when it is inside the slab, then the
    edge's crossings of the two planes sorted along the edge. That gives at most 9
    ordered slots per triangle, compacted and fanned.
    """
    tris = np.asarray(tris, dtype=np.float64).reshape(-1, 3, 3)
    z0, z1, z2 = tris[:, 0, 2], tris[:, 1, 2], tris[:, 2, 2]
    zmin, zmax = np.minimum(np.minimum(z0, z1), z2), np.maximum(np.maximum(z0, z1), z2)
    whole = (zmin >= zlo) & (zmax <= zhi)
    cut = ~whole & (zmax >= zlo) & (zmin <= zhi)
    out = [_rows(tris, np.flatnonzero(whole))[:, :, :2]]
    tris = _rows(tris, np.flatnonzero(cut))
    k = len(tris)
    slots = np.zeros((k, 9, 2))
    valid = np.zeros((k, 9), dtype=bool)
    for e in range(3):
        p = tris[:, e]
        q = tris[:, (e + 1) % 3]
        zp, zq = p[:, 2], q[:, 2]
        slots[:, 3 * e] = p[:, :2]
        valid[:, 3 * e] = (zp >= zlo) & (zp <= zhi)
        dz = zq - zp
        safe = np.where(np.abs(dz) > 0.0, dz, 1.0)
        ts = np.stack([(zlo - zp) / safe, (zhi - zp) / safe], axis=1)
        ok = (np.abs(dz) > 0.0)[:, None] & (ts > 0.0) & (ts < 1.0)
        ts_sorted = np.where(ok, ts, np.inf)
        order = np.argsort(ts_sorted, axis=1)
        ts_o = np.take_along_axis(ts_sorted, order, axis=1)
        ok_o = np.take_along_axis(ok, order, axis=1)
        for j in range(2):
            t = np.where(ok_o[:, j], ts_o[:, j], 0.0)
            slots[:, 3 * e + 1 + j] = p[:, :2] + (q[:, :2] - p[:, :2]) * t[:, None]
            valid[:, 3 * e + 1 + j] = ok_o[:, j]
    order = np.argsort(~valid, axis=1, kind="stable")
    slots = np.take_along_axis(slots, order[:, :, None], axis=1)
    count = valid.sum(axis=1)
    for i in range(1, 8):
        m = count >= i + 2
        if not m.any():
            break
        out.append(np.stack([slots[m, 0], slots[m, i], slots[m, i + 1]], axis=1))
    # a polygon reduced to a point or segment still blocks: keep it as a degenerate triangle
    thin = (count >= 1) & (count <= 2)
    if thin.any():
        t = slots[thin]
        last = np.where(count[thin] == 2, 1, 0)
        out.append(np.stack([t[:, 0], t[np.arange(len(t)), last], t[np.arange(len(t)), last]], axis=1))
    return np.concatenate(out)


@dataclass(frozen=True)
class SegmentHits:
    """All segment/triangle intersections: parallel arrays, one row per hit."""

    segment: np.ndarray  # (h,) int, index of the query segment
    triangle: np.ndarray  # (h,) int, index into the caller's triangles
    t: np.ndarray  # (h,) float in [0, 1] along the segment


@dataclass(frozen=True)
class RayHit:
    hit: np.ndarray  # (k,) bool
    distance: np.ndarray  # (k,) metres along the normalised ray, inf where no hit
    triangle: np.ndarray  # (k,) int, -1 where no hit
    point: np.ndarray  # (k, 3), nan where no hit


@dataclass(frozen=True)
class Closest:
    distance: np.ndarray  # (k,) inf where nothing within max_distance
    point: np.ndarray  # (k, 3), nan where nothing within max_distance
    triangle: np.ndarray  # (k,) int, -1 where nothing within max_distance


def _split_long(a, b, c, src, fraction):
    """Bisect triangles longer than ``fraction`` of the mesh diagonal and 4x the median.

    Big triangles (walls, floors) would otherwise inflate the boxes of every leaf
    they share with small ones. ``src`` maps each piece to its original triangle.
    """
    lo = np.minimum(np.minimum(a, b), c).min(axis=0)
    hi = np.maximum(np.maximum(a, b), c).max(axis=0)
    e0 = np.sqrt(np.max([np.sum((b - a) ** 2, 1), np.sum((c - b) ** 2, 1), np.sum((a - c) ** 2, 1)], axis=0))
    # only outliers are split: many pieces of a wall cost more than they save
    limit = max(fraction * float(np.linalg.norm(hi - lo)), 4.0 * float(np.median(e0)))
    if not limit > 0.0:
        return a, b, c, src
    done = []
    for _ in range(24):
        e = np.stack([np.sum((b - a) ** 2, 1), np.sum((c - b) ** 2, 1), np.sum((a - c) ** 2, 1)], axis=1)
        longest = e.argmax(axis=1)
        big = e.max(axis=1) > limit * limit
        done.append((a[~big], b[~big], c[~big], src[~big]))
        if not big.any():
            break
        a, b, c, src, longest = a[big], b[big], c[big], src[big], longest[big]
        # rotate so that the longest edge is (a, b), then split it at its midpoint
        r1 = longest == 1
        r2 = longest == 2
        a, b, c = (np.where(r1[:, None], b, np.where(r2[:, None], c, a)),
                   np.where(r1[:, None], c, np.where(r2[:, None], a, b)),
                   np.where(r1[:, None], a, np.where(r2[:, None], b, c)))
        mid = (a + b) * 0.5
        a, b, c, src = np.concatenate([a, mid]), np.concatenate([mid, b]), np.concatenate([c, c]), np.concatenate([src, src])
    else:
        done.append((a, b, c, src))
    return tuple(np.concatenate([d[i] for d in done]) for i in range(4))


def _build_order(v, f):
    """Triangle order of the BVH's leaves: size classes first, Morton order within.

    Large triangles (walls, floors) get leaves of their own instead of inflating the
    boxes of small ones. The order only decides the tree's quality, never a result, so
    it is computed in float32.
    """
    v32 = v.astype(np.float32)
    a, b, c = (_rows(v32, f[:, k]) for k in range(3))
    lo = np.minimum(a, b)
    np.minimum(lo, c, out=lo)
    hi = np.maximum(a, b)
    np.maximum(hi, c, out=hi)
    cen = lo + hi                                   # twice the box centre
    hi -= lo                                        # the box's extent
    ext2 = _dot(hi, hi)
    ref2 = max(float(np.median(ext2)), 1e-24)
    # classes of 4x extent (16x squared): 1, 4, 16, 64+ times the median
    size_class = np.clip(np.log2(np.maximum(ext2 / ref2, 1.0)) * 0.25, 0, 3).astype(np.int64)
    code = np.zeros(len(f), dtype=np.int64)
    for axis in range(3):
        x = cen[:, axis]
        x0, x1 = float(x.min()), float(x.max())
        scale = 1023.0 / (x1 - x0) if x1 > x0 else 0.0
        q = np.minimum(((x - x0) * np.float32(scale)).astype(np.int64), 1023)
        code |= _spread10(q) << axis
    return np.argsort((size_class << 30) | code, kind="stable")


def _spread10(x):
    """The low 10 bits of x moved to every third bit (one axis of a 30-bit Morton code)."""
    x = x & 0x3FF
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    x = (x | (x << 2)) & 0x09249249
    return x


def _as_points(x, name):
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (k, 3), got {np.shape(x)}")
    return arr


def _per_query(values, k):
    arr = np.asarray(values, dtype=np.float64)
    return np.broadcast_to(arr, (k,)).copy() if arr.ndim == 0 else arr.reshape(k)


def _slab(o, inv, lo, hi):
    """Segment o + t*d, t in [0, 1], against boxes; all arrays axis-major (3, n)."""
    t1 = (lo - o) * inv
    t2 = (hi - o) * inv
    a = np.minimum(t1, t2)
    b = np.maximum(t1, t2)
    tmin = np.maximum(np.maximum(a[0], a[1]), a[2])
    tmax = np.minimum(np.minimum(b[0], b[1]), b[2])
    return (tmax >= np.maximum(tmin, 0.0)) & (tmin <= 1.0)


class TriangleBVH:
    """Bounding-volume hierarchy over a triangle soup. See the module contract."""

    def __init__(self, vertices, triangles, leaf_size: int = 8, split_fraction: float = 0.0):
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if leaf_size < 1:
            raise ValueError("leaf_size must be >= 1")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("triangle index out of range")
        self.leaf_size = int(leaf_size)
        m = len(f)
        self.n_triangles = m
        if m == 0:
            self.order = np.zeros(0, dtype=np.int64)
            self.a = self.b = self.c = np.zeros((0, 3))
            self._tlo = self._thi = np.zeros((0, 3))
            self.depth = 0
            self._lo = [np.full((3, 1), np.nan)]
            self._hi = [np.full((3, 1), np.nan)]
            self.bounds = (np.full(3, np.nan), np.full(3, np.nan))
            return
        if split_fraction:
            a, b, c, src = _split_long(_rows(v, f[:, 0]), _rows(v, f[:, 1]), _rows(v, f[:, 2]),
                                       np.arange(m), split_fraction)
            v, f = np.concatenate([a, b, c]), np.arange(3 * len(a)).reshape(3, -1).T
        else:
            src = None
        m = len(f)
        order = _build_order(v, f)
        # order maps sorted (possibly split) triangles to the caller's indices
        self.order = order if src is None else src[order]
        self._n_pieces = m
        fs = _rows(f, order)
        self.a, self.b, self.c = (_rows(v, fs[:, k]) for k in range(3))
        tlo = np.minimum(self.a, self.b)
        np.minimum(tlo, self.c, out=tlo)
        thi = np.maximum(self.a, self.b)
        np.maximum(thi, self.c, out=thi)
        # boxes are stored axis-major (3, n): per-axis rows keep the kernels 1-D
        self._tlo, self._thi = np.ascontiguousarray(tlo.T), np.ascontiguousarray(thi.T)
        n_leaf = -(-m // self.leaf_size)
        depth = int(np.ceil(np.log2(n_leaf))) if n_leaf > 1 else 0
        starts = np.arange(n_leaf) * self.leaf_size
        leaf_lo = np.full((3, 1 << depth), np.nan)
        leaf_hi = np.full((3, 1 << depth), np.nan)
        leaf_lo[:, :n_leaf] = np.minimum.reduceat(self._tlo, starts, axis=1)
        leaf_hi[:, :n_leaf] = np.maximum.reduceat(self._thi, starts, axis=1)
        los, his = [leaf_lo], [leaf_hi]
        for _ in range(depth):
            # fmin/fmax ignore the NaN boxes of empty padding nodes
            los.append(np.fmin(los[-1][:, 0::2], los[-1][:, 1::2]))
            his.append(np.fmax(his[-1][:, 0::2], his[-1][:, 1::2]))
        self._lo, self._hi = los[::-1], his[::-1]
        self.depth = depth
        self.bounds = (self._lo[0][:, 0].copy(), self._hi[0][:, 0].copy())

    @cached_property
    def _centroids(self) -> cKDTree:
        """Nearest centroids give a tight starting bound for closest-point queries; built
        on the first such query (ray casts and segment checks never need it)."""
        return cKDTree((self.a + self.b + self.c) / 3.0)

    def _corners(self, tri):
        """Corners (a, b, c) of sorted triangles ``tri`` (any index shape)."""
        return _rows(self.a, tri), _rows(self.b, tri), _rows(self.c, tri)

    # -- traversal -------------------------------------------------------------
    def _candidates(self, k, box_test, prune=None):
        """(query, sorted-triangle) pairs whose leaf boxes pass ``box_test``.

        ``box_test(q, lo, hi) -> bool mask`` gets boxes as (3, n) arrays and must be
        False for NaN boxes.
        ``prune(q, lo, hi, keep)`` may tighten per-query bounds and return a new mask.
        """
        if self.n_triangles == 0 or k == 0:
            e = np.zeros(0, dtype=np.int64)
            return e, e
        # The top levels prune little (a handful of boxes around most of the mesh) but each
        # costs a pass, which dominates for small batches: a batch starts as deep as keeps
        # its first pass within _START_PAIRS pairs (level _START_LEVEL at most). A box
        # passes only if its parent does, so the pairs found are the same.
        first = min(self.depth, _START_LEVEL, max(int(np.log2(max(_START_PAIRS / k, 1.0))), 0))
        n0 = 1 << first
        q = np.repeat(np.arange(k, dtype=np.int64), n0)
        node = np.tile(np.arange(n0, dtype=np.int64), k)
        for level in range(first, self.depth + 1):
            lo = np.take(self._lo[level], node, axis=1)
            hi = np.take(self._hi[level], node, axis=1)
            keep = box_test(q, lo, hi)
            if prune is not None:
                keep = prune(q, lo, hi, keep)
            q, node = q[keep], node[keep]
            if level < self.depth:
                q = np.repeat(q, 2)
                node = np.repeat(node * 2, 2)
                node[1::2] += 1
        first = node * self.leaf_size
        count = np.minimum(first + self.leaf_size, self._n_pieces) - first
        qq = np.repeat(q, count)
        offs = np.arange(qq.size) - np.repeat(np.cumsum(count) - count, count)
        tri = np.repeat(first, count) + offs
        # the same test on each triangle's own box is cheap and culls most pairs
        keep = box_test(qq, np.take(self._tlo, tri, axis=1), np.take(self._thi, tri, axis=1))
        return qq[keep], tri[keep]

    # -- queries ---------------------------------------------------------------
    def segment_hits(self, p0, p1) -> SegmentHits:
        p0 = _as_points(p0, "p0")
        p1 = _as_points(p1, "p1")
        k = len(p0)
        d = p1 - p0
        inv = (1.0 / np.where(np.abs(d) < _TINY, _TINY, d)).T.copy()
        o = p0.T.copy()

        def box_test(q, lo, hi):
            return _slab(np.take(o, q, axis=1), np.take(inv, q, axis=1), lo, hi)

        with np.errstate(over="ignore", invalid="ignore"):
            qq, tri = self._candidates(k, box_test)
        return self._exact_hits(p0, p1, qq, tri)

    def _exact_hits(self, p0, p1, seg, tri) -> SegmentHits:
        """Exact tests of the candidate (segment, piece) pairs, as hits of the original triangles."""
        hit, t = segment_triangle_intersect(_rows(p0, seg), _rows(p1, seg), *self._corners(tri))
        seg, orig, t = seg[hit], self.order[tri[hit]], t[hit]
        if seg.size and self._n_pieces != self.n_triangles:
            # a hit on an edge shared by split pieces is one hit of the original triangle
            _, first = np.unique(seg * self.n_triangles + orig, return_index=True)
            seg, orig, t = seg[first], orig[first], t[first]
        return SegmentHits(segment=seg, triangle=orig, t=t)

    def bundle_hits(self, axis0, axis1, pad, p0, p1, bundle) -> SegmentHits:
        """``segment_hits(p0, p1)``, traversing the tree once per bundle of segments.

        Segment i belongs to bundle ``bundle[i]`` and must stay within ``pad[bundle[i]]``
        of that bundle's axis ``axis0 -> axis1`` at equal parameters (true of a bundle of
        rays from an eye to the points of a disc of radius pad around a target). A
        segment crossing a box then has its axis crossing the box grown by pad, so the
        tree is walked with the axes against grown boxes, and only the leaf triangles
        are tested per segment. Same hits as ``segment_hits``, in another order.
        """
        a0 = _as_points(axis0, "axis0")
        a1 = _as_points(axis1, "axis1")
        p0 = _as_points(p0, "p0")
        p1 = _as_points(p1, "p1")
        owner = np.asarray(bundle, dtype=np.int64).reshape(-1)
        grow = _per_query(pad, len(a0))
        d = a1 - a0
        inv = (1.0 / np.where(np.abs(d) < _TINY, _TINY, d)).T.copy()
        o = a0.T.copy()

        def box_test(q, lo, hi):
            g = np.take(grow, q)
            return _slab(np.take(o, q, axis=1), np.take(inv, q, axis=1), lo - g, hi + g)

        with np.errstate(over="ignore", invalid="ignore"):
            qb, tri = self._candidates(len(a0), box_test)
        # every (bundle, triangle) pair to every segment of the bundle
        by_bundle = np.argsort(owner, kind="stable")
        count = np.bincount(owner, minlength=len(a0))
        first = np.cumsum(count) - count
        n = count[qb]
        pair = np.repeat(np.arange(qb.size), n)
        seg = by_bundle[np.repeat(first[qb], n) + np.arange(pair.size) - np.repeat(np.cumsum(n) - n, n)]
        return self._exact_hits(p0, p1, seg, tri[pair])

    def ray_first_hit(self, origins, directions, max_distance=np.inf) -> RayHit:
        o = _as_points(origins, "origins")
        d = _as_points(directions, "directions")
        k = len(o)
        norm = _norm(d)
        if np.any(norm <= 0.0):
            raise ValueError("directions: zero-length direction")
        d = d / norm[:, None]
        reach = _per_query(max_distance, k)
        if self.n_triangles:
            lo, hi = self.bounds
            far = _norm(o - (lo + hi) * 0.5) + float(_norm(hi - lo)) + 1.0
            reach = np.minimum(reach, far)
        else:
            reach = np.minimum(reach, 1.0)
        hits = self.segment_hits(o, o + d * reach[:, None])
        dist = np.full(k, np.inf)
        tri = np.full(k, -1, dtype=np.int64)
        if hits.segment.size:
            order = np.lexsort((hits.t, hits.segment))
            seg = hits.segment[order]
            first = np.r_[True, seg[1:] != seg[:-1]]
            s = seg[first]
            dist[s] = hits.t[order][first] * reach[s]
            tri[s] = hits.triangle[order][first]
        hit = tri >= 0
        point = np.where(hit[:, None], o + d * np.where(hit, dist, 0.0)[:, None], np.nan)
        return RayHit(hit=hit, distance=dist, triangle=tri, point=point)

    def closest_points(self, points, max_distance=np.inf) -> Closest:
        p = _as_points(points, "points")
        k = len(p)
        ub2 = _per_query(max_distance, k) ** 2
        if self.n_triangles and k:
            nk = min(4, self.n_triangles)
            _, near = self._centroids.query(p, k=nk)
            near = near.reshape(k, nk)
            _, dn = closest_point_on_triangle(p[:, None, :], *self._corners(near))
            ub2 = np.minimum(ub2, dn.min(axis=1) ** 2 * (1.0 + 1e-9) + 1e-18)

        pt = p.T.copy()

        def gap2(q, lo, hi):
            x = np.take(pt, q, axis=1)
            g = np.maximum(np.maximum(lo - x, x - hi), 0.0)
            return g[0] * g[0] + g[1] * g[1] + g[2] * g[2]

        def box_test(q, lo, hi):
            return gap2(q, lo, hi) <= ub2[q]

        def prune(q, lo, hi, keep):
            # every non-empty box holds a triangle no farther than its farthest corner
            x = np.take(pt, q, axis=1)
            far = np.maximum(np.abs(x - lo), np.abs(x - hi))
            far2 = far[0] * far[0] + far[1] * far[1] + far[2] * far[2]
            ok = keep & np.isfinite(far2)
            np.minimum.at(ub2, q[ok], far2[ok])
            return keep & (gap2(q, lo, hi) <= ub2[q])

        with np.errstate(invalid="ignore"):
            qq, tri = self._candidates(k, box_test, prune)
        cp, dd = closest_point_on_triangle(_rows(p, qq), *self._corners(tri))
        dist = np.full(k, np.inf)
        best_tri = np.full(k, -1, dtype=np.int64)
        point = np.full((k, 3), np.nan)
        lim = _per_query(max_distance, k)
        if qq.size:
            order = np.lexsort((dd, qq))
            qs = qq[order]
            first = np.r_[True, qs[1:] != qs[:-1]]
            sel = order[first]
            within = dd[sel] <= lim[qq[sel]]
            sel = sel[within]
            dist[qq[sel]] = dd[sel]
            best_tri[qq[sel]] = self.order[tri[sel]]
            point[qq[sel]] = cp[sel]
        return Closest(distance=dist, point=point, triangle=best_tri)

    def segments_distance(self, p0, p1, max_distance) -> np.ndarray:
        p0 = _as_points(p0, "p0")
        p1 = _as_points(p1, "p1")
        k = len(p0)
        lim = _per_query(max_distance, k)
        if not np.all(np.isfinite(lim)):
            raise ValueError("segments_distance needs a finite max_distance")
        slo = (np.minimum(p0, p1) - lim[:, None]).T.copy()
        shi = (np.maximum(p0, p1) + lim[:, None]).T.copy()
        d = p1 - p0
        inv = (1.0 / np.where(np.abs(d) < _TINY, _TINY, d)).T.copy()
        o = p0.T.copy()

        def box_test(q, lo, hi):
            # cheap AABB overlap first, then the segment against the box grown by lim
            ok = (lo <= np.take(shi, q, axis=1)) & (hi >= np.take(slo, q, axis=1))
            ok = ok[0] & ok[1] & ok[2]
            g = np.take(lim, q)
            return ok & _slab(np.take(o, q, axis=1), np.take(inv, q, axis=1), lo - g, hi + g)

        with np.errstate(over="ignore", invalid="ignore"):
            qq, tri = self._candidates(k, box_test)
        out = np.full(k, np.inf)
        if qq.size:
            dd = segment_triangle_distance(_rows(p0, qq), _rows(p1, qq), *self._corners(tri))
            np.minimum.at(out, qq, dd)
        out[out > lim] = np.inf
        return out

    def spheres_overlap(self, centers, radii) -> np.ndarray:
        c = _as_points(centers, "centers")
        r = _per_query(radii, len(c))
        return self.closest_points(c, max_distance=r).distance <= r

    def capsules_overlap(self, p0, p1, radii) -> np.ndarray:
        p0 = _as_points(p0, "p0")
        r = _per_query(radii, len(p0))
        return self.segments_distance(p0, p1, r) <= r
