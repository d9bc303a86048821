"""Scene model: validated geometry with roles, and the queries the planners ask of it.

Contract
--------
Input: a SCENE.json dict (DESIGN §4), or the same structure produced by the Blender
glue (vertex/triangle lists or numpy arrays are both accepted)::

    {"floor_z": 0.0,
     "objects": [{"name", "vertices" (n,3), "triangles" (m,3),
                  "walk": "block"|"free", "sight": 0..1, "support": bool}, ...],
     "target":   {"name", "position": [x, y, z]},          # optional
     "observer": {"name", "eye": [x, y, z]},               # optional
     "observers": [{"name", "eye": [x, y, z], "importance": w}, ...],  # or several
     "demonstrator": {"position": [x, y], "heading_deg"},  # optional
     "action": {"type", "preferred_distance", ...}}        # optional, kept as given

``scene_from_dict(data) -> SceneModel`` validates everything and raises a single
``SceneError`` (a ValueError) whose message starts with the offending field, e.g.
``objects[3].triangles[7]: index 12 out of range (object has 9 vertices)``.
Defaults: floor_z 0, walk "block", sight 1, support false, heading_deg 0.
``observers`` (beyond DESIGN §4, instead of ``observer``): 1 to ``MAX_OBSERVERS``
people watching, each with an ``importance`` > 0 (default 1; relative weights) and a
unique name; ``SceneModel.observers`` holds them in file order and
``SceneModel.observer`` is the most important (the first on a tie), so code that
knows one observer sees the main one. ``observer_group`` is every observer either way.
Zero-area triangles (repeated indices or collinear vertices) are **dropped**, and
each drop is listed in ``SceneModel.warnings``; they cannot block walking or sight.

Output: ``SceneModel`` (frozen). Derived acceleration structures are built lazily,
once per model, and cached on it:

- ``all_bvh``: ``(TriangleBVH, owner)``, one BVH over every object's triangles and
  the owning object of each; the sight, containment and clearance queries share it.
- ``walk_obstacles_2d(step_height, height)``: floor footprint (k,3,2) of the parts of
  ``walk == "block"`` meshes between ``floor_z + step_height`` and ``floor_z + height``:
  every triangle is clipped to that slab and projected to the floor. A table top at
  0.75 m blocks, a 1 cm rug does not, a lamp hanging at 2.2 m does not.
- ``transmission(p0, p1)`` and ``visibility(eyes, targets, ...)``: rays against the
  real triangles of objects with ``sight > 0``; along one ray the transmitted
  fraction is the product of ``1 - sight`` over the distinct objects it crosses.
  A ray bundle (centre + ring on a small disc) gives the visible fraction.
- ``support_edge(point)``: the horizontal surface of a ``support`` object under the
  point and its boundary edge closest to it (for the placement frame, DESIGN §3).
- ``objects_containing(points)``: names of closed meshes that enclose each point
  (ray parity, majority of three directions; open meshes never contain anything).

Coordinates are Blender world: metres, Z up. Headings are radians CCW from +X
inside core; ``heading_deg`` in the file uses the same convention in degrees.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from numbers import Integral, Real

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .geometry import TriangleBVH, clip_to_slab_2d, closest_point_on_segment, segment_segment_distance

__all__ = [
    "SceneError",
    "SceneObject",
    "Target",
    "Observer",
    "MAX_OBSERVERS",
    "Demonstrator",
    "SupportEdge",
    "Occluders",
    "SceneModel",
    "scene_from_dict",
    "load_scene",
]

WALK_VALUES = ("block", "free")
# Largest floor extent (m) of a scene: the navigation grid (5 cm cells) of a 100 m square
# already takes ~2.5 GB, so larger spans are refused with a message, not a MemoryError.
MAX_FLOOR_EXTENT = 100.0


class SceneError(ValueError):
    """Invalid scene input. The message names the offending field first."""


# --------------------------------------------------------------------------- model


@dataclass(frozen=True, eq=False)
class SceneObject:
    name: str
    vertices: np.ndarray  # (n, 3) float64
    triangles: np.ndarray  # (m, 3) int64, degenerate ones already removed
    walk: str = "block"
    sight: float = 1.0
    support: bool = False

    @cached_property
    def closed(self) -> bool:
        """True when every edge (after welding equal vertices) has an even count."""
        if len(self.triangles) == 0:
            return False
        f = _welded(self.vertices)[self.triangles]
        lo = np.minimum(f, np.roll(f, -1, axis=1)).reshape(-1)
        hi = np.maximum(f, np.roll(f, -1, axis=1)).reshape(-1)
        edges = np.sort(lo * (int(f.max()) + 1) + hi)
        # every edge has an even count exactly when the sorted edges come in equal pairs
        return bool(len(edges) % 2 == 0 and np.array_equal(edges[0::2], edges[1::2]))


@dataclass(frozen=True)
class Target:
    name: str
    position: np.ndarray  # (3,)


@dataclass(frozen=True)
class Observer:
    name: str
    eye: np.ndarray  # (3,)
    importance: float = 1.0  # relative weight among several observers


#: Most observers a scene may have: the gaze order is a brute-force search over their
#: permutations (8! = 40320).
MAX_OBSERVERS = 8


@dataclass(frozen=True)
class Demonstrator:
    position: np.ndarray  # (2,) floor xy
    heading: float  # radians, CCW from +X


@dataclass(frozen=True)
class SupportEdge:
    """Boundary edge of the supporting surface closest to a point (floor xy)."""

    object_name: str
    height: float  # z of the surface
    a: np.ndarray  # (2,) edge endpoints
    b: np.ndarray
    inward_normal: np.ndarray  # (2,) unit, from the edge into the surface
    distance: float  # horizontal distance from the point to the edge


@dataclass(frozen=True)
class Occluders:
    """Capsules that block sight for one query each (e.g. the demonstrator's body).

    Capsule c blocks only the rays of query ``owner[c]``; ``opacity`` as ``sight``.
    """

    p0: np.ndarray  # (c, 3)
    p1: np.ndarray  # (c, 3)
    radius: np.ndarray  # (c,)
    owner: np.ndarray  # (c,) int
    opacity: np.ndarray  # (c,)


@dataclass(frozen=True, eq=False)
class SceneModel:
    floor_z: float
    objects: tuple
    target: Target | None = None
    observer: Observer | None = None
    demonstrator: Demonstrator | None = None
    action: dict = field(default_factory=dict)
    warnings: tuple = ()
    observers: tuple = ()  # every Observer when the scene has several (``observer`` is the main one)

    @property
    def observer_group(self) -> tuple:
        """Every observer: ``observers`` when given, else ``(observer,)`` (or ``()``)."""
        if self.observers:
            return self.observers
        return (self.observer,) if self.observer is not None else ()

    # -- derived models ------------------------------------------------------
    def with_task(self, **changes) -> "SceneModel":
        """The same geometry with other task fields (``target``, ``observer``,
        ``demonstrator``, ``action``), sharing this model's geometry caches: a tour plans
        every leg on one scene without rebuilding BVHs or footprints."""
        allowed = {"target", "observer", "observers", "demonstrator", "action"}
        bad = set(changes) - allowed
        if bad:
            raise TypeError(f"with_task: only {sorted(allowed)} may change, not {sorted(bad)}")
        if "observer" in changes and "observers" not in changes:
            changes["observers"] = ()  # one observer given: it replaces the group
        new = replace(self, **changes)
        new.__dict__["geometry_cache"] = self.geometry_cache
        for key in ("_soup", "all_bvh", "_object_boxes", "_opacity"):
            if key in self.__dict__:
                new.__dict__[key] = self.__dict__[key]
        return new

    @cached_property
    def geometry_cache(self) -> dict:
        """Structures other modules derive from the geometry alone, under their own keys:
        every ``with_task`` copy shares this one dict, so each leg of a tour reuses them."""
        return {}

    # -- lookup --------------------------------------------------------------
    def object_index(self, name: str) -> int:
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        return -1

    @cached_property
    def _soup(self):
        verts, tris, owner = [], [], []
        offset = 0
        for i, o in enumerate(self.objects):
            verts.append(o.vertices)
            tris.append(o.triangles + offset)
            owner.append(np.full(len(o.triangles), i, dtype=np.int64))
            offset += len(o.vertices)
        if not verts:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
        return np.concatenate(verts), np.concatenate(tris), np.concatenate(owner)

    @cached_property
    def all_bvh(self):
        """(TriangleBVH, owner object index per triangle) over every object's triangles.

        The one acceleration structure of the scene: sight (which drops the hits on
        objects with ``sight == 0`` by their owner), containment and the action's
        clearance checks all ask it.
        """
        v, f, owner = self._soup
        return TriangleBVH(v, f), owner

    @cached_property
    def _object_boxes(self):
        """(lo, hi) (n_objects, 3) bounding boxes of the objects' vertices (NaN when empty)."""
        lo = np.full((len(self.objects), 3), np.nan)
        hi = np.full((len(self.objects), 3), np.nan)
        for i, o in enumerate(self.objects):
            if len(o.vertices):
                for axis in range(3):      # one axis at a time: far faster than axis=0
                    x = o.vertices[:, axis]
                    lo[i, axis], hi[i, axis] = x.min(), x.max()
        return lo, hi

    @cached_property
    def _opacity(self):
        return np.array([o.sight for o in self.objects], dtype=np.float64)

    def bounds_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """Floor-plane bounding box of all geometry and task points."""
        lo, hi = self._object_boxes
        has = ~np.isnan(lo[:, 0])
        pts = [lo[has, :2], hi[has, :2]]
        if self.target is not None:
            pts.append(self.target.position[None, :2])
        for o in self.observer_group:
            pts.append(o.eye[None, :2])
        if self.demonstrator is not None:
            pts.append(self.demonstrator.position[None, :])
        allp = np.concatenate(pts)
        if not len(allp):
            return np.zeros(2), np.zeros(2)
        return allp.min(axis=0), allp.max(axis=0)

    # -- walking -------------------------------------------------------------
    def walk_obstacles_2d(self, step_height: float = 0.05, height: float = 1.8) -> np.ndarray:
        """Floor footprint (k, 3, 2) of blocking geometry within the walking slab."""
        key = (float(step_height), float(height))
        cache = self.geometry_cache.setdefault("walk_obstacles_2d", {})
        if key not in cache:
            tris = [np.take(o.vertices, o.triangles, axis=0) for o in self.objects
                    if o.walk == "block" and len(o.triangles)]
            soup = np.concatenate(tris) if tris else np.zeros((0, 3, 3))
            cache[key] = clip_to_slab_2d(soup, self.floor_z + step_height, self.floor_z + height)
        return cache[key]

    # -- sight ---------------------------------------------------------------
    def _excluded_mask(self, exclude) -> np.ndarray:
        mask = np.zeros(len(self.objects), dtype=bool)
        for name in exclude or ():
            i = self.object_index(name)
            if i >= 0:
                mask[i] = True
        return mask

    def transmission(self, p0, p1, exclude=(), end_margin: float = 0.02) -> np.ndarray:
        """Transmitted fraction along each segment p0[i] -> p1[i], in [0, 1].

        Hits closer than ``end_margin`` metres to either end are ignored so that a
        target resting on a table, or an eye inside a head mesh, is not self-occluded.
        Objects named in ``exclude`` are transparent.
        """
        p0 = np.atleast_2d(np.asarray(p0, dtype=np.float64))
        p1 = np.atleast_2d(np.asarray(p1, dtype=np.float64))
        return self._transmission_of(self.all_bvh[0].segment_hits(p0, p1), p0, p1, exclude, end_margin)

    def _transmission_of(self, hits, p0, p1, exclude, end_margin) -> np.ndarray:
        """``transmission`` of segments p0 -> p1 whose hits with ``all_bvh`` are ``hits``."""
        k = len(p0)
        owner = self.all_bvh[1]
        out = np.ones(k)
        if hits.segment.size == 0:
            return out
        length = np.linalg.norm(p1 - p0, axis=1)
        margin = end_margin / np.maximum(length, 1e-12)
        seg = hits.segment
        obj = owner[hits.triangle]
        blocks = (self._opacity > 0.0) & ~self._excluded_mask(exclude)
        ok = (hits.t > margin[seg]) & (hits.t < 1.0 - margin[seg]) & blocks[obj]
        seg, obj = seg[ok], obj[ok]
        if seg.size == 0:
            return out
        # each object attenuates once per ray, however many of its faces are crossed
        pair = np.unique(seg * len(self.objects) + obj)
        seg, obj = pair // len(self.objects), pair % len(self.objects)
        with np.errstate(divide="ignore"):
            logt = np.zeros(k)
            np.add.at(logt, seg, np.log1p(-np.minimum(self._opacity[obj], 1.0)))
        return np.exp(logt)

    def visibility(
        self,
        eyes,
        targets,
        target_radius: float = 0.0,
        eye_radius: float = 0.0,
        n_rays: int = 7,
        exclude=(),
        occluders: Occluders | None = None,
        end_margin: float = 0.02,
        scene_rays: bool = True,
        per_ray: bool = False,
    ) -> np.ndarray:
        """Visible fraction from eyes[i] to targets[i] over a bundle of n_rays rays.

        The bundle is the centre ray plus ``n_rays - 1`` rays whose ends lie on rings
        of the given radii (numbers, or one per query) around the target and the eye,
        perpendicular to the line of sight. Each ray contributes its transmission (see ``transmission``), and
        capsules in ``occluders`` attenuate the rays of their owner query.
        ``scene_rays=False`` skips the scene geometry (occluders only); ``per_ray``
        returns the (k, n_rays) transmissions instead of their mean.
        """
        eyes = np.atleast_2d(np.asarray(eyes, dtype=np.float64))
        targets = np.atleast_2d(np.asarray(targets, dtype=np.float64))
        k = len(eyes)
        if k == 0:
            return np.zeros(0)
        n_rays = max(int(n_rays), 1)
        eye_radius = _per_query(eye_radius, k)
        target_radius = _per_query(target_radius, k)
        p0, p1 = _ray_bundle(eyes, targets, eye_radius, target_radius, n_rays)
        if not scene_rays:
            trans = np.ones(len(p0))
        elif n_rays == 1:
            trans = self.transmission(p0, p1, exclude=exclude, end_margin=end_margin)
        else:
            # every ray of a bundle stays within the larger radius of the centre ray: the
            # tree is walked once per bundle
            hits = self.all_bvh[0].bundle_hits(eyes, targets, np.maximum(eye_radius, target_radius) * (1.0 + 1e-9),
                                               p0, p1, np.repeat(np.arange(k), n_rays))
            trans = self._transmission_of(hits, p0, p1, exclude, end_margin)
        if occluders is not None and len(occluders.owner):
            c = len(occluders.owner)
            ray = (occluders.owner[:, None] * n_rays + np.arange(n_rays)[None, :]).reshape(-1)
            cap = np.repeat(np.arange(c), n_rays)
            d = segment_segment_distance(p0[ray], p1[ray], occluders.p0[cap], occluders.p1[cap])
            blocked = d <= occluders.radius[cap]
            with np.errstate(divide="ignore"):
                logt = np.zeros(len(trans))
                np.add.at(logt, ray[blocked], np.log1p(-np.minimum(occluders.opacity[cap[blocked]], 1.0)))
            trans = trans * np.exp(logt)
        trans = trans.reshape(k, n_rays)
        return trans if per_ray else trans.mean(axis=1)

    # -- support and containment ----------------------------------------------
    def support_edge(self, point, max_drop: float = 1.0) -> SupportEdge | None:
        """Supporting horizontal surface under ``point`` and its closest boundary edge.

        Looks straight down (at most ``max_drop`` metres) for the first near-horizontal
        face of an object with ``support`` set. None when there is none.
        """
        p = np.asarray(point, dtype=np.float64).reshape(3)
        cache = self.geometry_cache.setdefault("support_edge", {})
        key = (tuple(p.tolist()), float(max_drop))
        if key in cache:
            return cache[key]
        best = None
        for o in self.objects:
            if not o.support or len(o.triangles) == 0:
                continue
            edge = _support_edge_of(o, p, max_drop)
            if edge is not None and (best is None or edge[0] < best[0]):
                best = edge
        cache[key] = None if best is None else best[1]
        return cache[key]

    def objects_containing(self, points, exclude=()) -> list[list[str]]:
        """Names of closed meshes enclosing each point (ray parity, 2 of 3 votes)."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        # only an object whose box holds a point can enclose it: the (costly) closedness
        # test runs on those alone
        lo, hi = self._object_boxes
        holds = np.all((lo[:, None, :] <= pts[None]) & (pts[None] <= hi[:, None, :]), axis=2).any(axis=1)
        closed = holds & ~self._excluded_mask(exclude)
        closed[closed] = [self.objects[i].closed for i in np.flatnonzero(closed)]
        result = [[] for _ in range(len(pts))]
        if not closed.any():
            return result
        bvh, owner = self.all_bvh
        lo, hi = bvh.bounds
        reach = float(np.linalg.norm(hi - lo)) + float(np.max(np.linalg.norm(pts - (lo + hi) / 2, axis=1))) + 1.0
        dirs = np.array([[0.8017, 0.5345, 0.2673], [-0.4851, 0.7276, -0.4851], [0.1826, -0.9129, 0.3651]])
        n_obj = len(self.objects)
        k = len(pts)
        starts = np.tile(pts, (len(dirs), 1))
        ends = starts + np.repeat(dirs, k, axis=0) * reach
        hits = bvh.segment_hits(starts, ends)
        counts = np.zeros((len(dirs) * k, n_obj), dtype=np.int64)
        np.add.at(counts, (hits.segment, owner[hits.triangle]), 1)
        votes = (counts % 2).reshape(len(dirs), k, n_obj).sum(axis=0)
        inside = (votes >= 2) & closed[None, :]
        for i, j in zip(*np.nonzero(inside)):
            result[i].append(self.objects[j].name)
        return result


# --------------------------------------------------------------------------- helpers


def _welded(vertices: np.ndarray) -> np.ndarray:
    """Per vertex, the index of its group of equal vertices (rounded to a micrometre).

    ``np.unique(axis=0)`` compares rows as opaque records and takes ~1 s for 100k
    vertices; ranking each coordinate apart and combining the three ranks into one
    integer key (rows of equal ranks are equal rows) keeps it to 1-D sorts.
    """
    q = np.round(vertices, 6)
    if len(q) > (1 << 21):            # the key below would overflow int64
        return np.unique(q, axis=0, return_inverse=True)[1].reshape(-1)
    key = np.zeros(len(q), dtype=np.int64)
    for axis in range(3):
        values, rank = np.unique(q[:, axis], return_inverse=True)
        key = key * len(values) + rank.reshape(-1)      # < n**3 <= 2**63
    return np.unique(key, return_inverse=True)[1].reshape(-1)


def _per_query(values, k) -> np.ndarray:
    """A scalar or (k,) array as a (k,) float array."""
    arr = np.asarray(values, dtype=np.float64)
    return np.full(k, float(arr)) if arr.ndim == 0 else arr.reshape(k)


def _cross_rows(a, b):
    """``np.cross`` of (k, 3) rows, the same products and differences (the same bits)
    without its axis bookkeeping, which costs more than the arithmetic at a few hundred rows."""
    a0, a1, a2, b0, b1, b2 = a[:, 0], a[:, 1], a[:, 2], b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def _ray_bundle(eyes, targets, eye_radius, target_radius, n_rays):
    """Centre ray plus a ring of ``n_rays - 1`` per query; radii are (k,) arrays."""
    k = len(eyes)
    u = targets - eyes
    u = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    helper = np.where(np.abs(u[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    e1 = _cross_rows(u, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = _cross_rows(u, e1)
    ang = 2.0 * np.pi * np.arange(n_rays - 1) / max(n_rays - 1, 1)
    ring = np.concatenate([np.zeros((1, 2)), np.stack([np.cos(ang), np.sin(ang)], axis=1)])  # (n, 2)
    off = ring[None, :, 0:1] * e1[:, None, :] + ring[None, :, 1:2] * e2[:, None, :]  # (k, n, 3)
    p0 = (eyes[:, None, :] + eye_radius[:, None, None] * off).reshape(k * n_rays, 3)
    p1 = (targets[:, None, :] + target_radius[:, None, None] * off).reshape(k * n_rays, 3)
    return p0, p1


def _support_edge_of(o: SceneObject, p: np.ndarray, max_drop: float):
    a, b, c = (o.vertices[o.triangles[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    flat = np.abs(n[:, 2]) > 0.9
    if not flat.any():
        return None
    bvh = TriangleBVH(o.vertices, o.triangles[flat])
    start = p + np.array([0.0, 0.0, 1e-6])
    hits = bvh.segment_hits(start[None], (start - np.array([0.0, 0.0, max_drop + 1e-6]))[None])
    if hits.segment.size == 0:
        return None
    flat_idx = np.nonzero(flat)[0]
    hit_tri = flat_idx[hits.triangle[np.argmin(hits.t)]]
    drop = float(hits.t.min() * (max_drop + 1e-6))
    z_top = float(p[2] - drop + 1e-6)
    # the surface: flat faces at the same height connected to the hit face
    weld = _welded(o.vertices)
    f = weld[o.triangles]
    level = flat & np.all(np.abs(o.vertices[o.triangles][:, :, 2] - z_top) < 0.02, axis=1)
    level[hit_tri] = True
    idx = np.nonzero(level)[0]
    fe = f[idx]
    edges = np.concatenate([fe[:, [0, 1]], fe[:, [1, 2]], fe[:, [2, 0]]])
    owner = np.tile(np.arange(len(idx)), 3)
    third = np.concatenate([fe[:, 2], fe[:, 0], fe[:, 1]])
    key = np.sort(edges, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    # connected component of the hit face over shared interior edges
    order = np.argsort(inv, kind="stable")
    grp = inv[order]
    same = grp[1:] == grp[:-1]
    ga, gb = owner[order][:-1][same], owner[order][1:][same]
    adj = coo_matrix((np.ones(len(ga)), (ga, gb)), shape=(len(idx), len(idx)))
    _, lab = connected_components(adj, directed=False)
    hit_local = int(np.nonzero(idx == hit_tri)[0][0])
    boundary = (counts[inv] == 1) & (lab[owner] == lab[hit_local])
    if not boundary.any():
        return None
    wv = np.zeros((weld.max() + 1, 3))
    wv[weld.reshape(-1)] = o.vertices
    ea = wv[edges[boundary, 0], :2]
    eb = wv[edges[boundary, 1], :2]
    ec = wv[third[boundary], :2]
    pt = np.broadcast_to(p[:2], ea.shape)
    cp, _ = closest_point_on_segment(pt, ea, eb)
    dist = np.linalg.norm(cp - pt, axis=1)
    j = int(np.argmin(dist))
    d = eb[j] - ea[j]
    nrm = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-12)
    if np.dot(nrm, ec[j] - ea[j]) < 0.0:
        nrm = -nrm
    edge = SupportEdge(
        object_name=o.name,
        height=z_top,
        a=ea[j].copy(),
        b=eb[j].copy(),
        inward_normal=nrm,
        distance=float(dist[j]),
    )
    return drop, edge


# --------------------------------------------------------------------------- parsing


def _type_name(v) -> str:
    return "null" if v is None else type(v).__name__


def _is_number(v) -> bool:
    return isinstance(v, (Real, np.floating, np.integer)) and not isinstance(v, (bool, np.bool_))


def _number(v, where: str, lo: float | None = None, hi: float | None = None) -> float:
    if not _is_number(v):
        raise SceneError(f"{where}: expected a number, got {_type_name(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise SceneError(f"{where}: not finite ({x})")
    if lo is not None and x < lo:
        raise SceneError(f"{where}: {x} is below the minimum {lo}")
    if hi is not None and x > hi:
        raise SceneError(f"{where}: {x} is above the maximum {hi}")
    return x


def _point(v, where: str, sizes=(3,)) -> np.ndarray:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, (list, tuple)) or len(v) not in sizes:
        want = " or ".join(str(s) for s in sizes)
        raise SceneError(f"{where}: expected a list of {want} numbers, got {_type_name(v)}")
    return np.array([_number(x, f"{where}[{i}]") for i, x in enumerate(v)], dtype=np.float64)


def _locate_bad_rows(value, where: str, width: int, integer: bool, first: int = 0):
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise SceneError(f"{where}: expected a list, got {_type_name(value)}")
    for i, row in enumerate(value[first:], start=first):
        if isinstance(row, np.ndarray):
            row = row.tolist()
        if not isinstance(row, (list, tuple)) or len(row) != width:
            what = "integers" if integer else "numbers"
            got = f"a list of length {len(row)}" if isinstance(row, (list, tuple)) else _type_name(row)
            raise SceneError(f"{where}[{i}]: expected a list of {width} {what}, got {got}")
        for j, x in enumerate(row):
            if integer:
                if not isinstance(x, (Integral, np.integer)) or isinstance(x, (bool, np.bool_)):
                    raise SceneError(f"{where}[{i}][{j}]: expected an integer index, got {_type_name(x)}")
            else:
                _number(x, f"{where}[{i}][{j}]")
    raise SceneError(f"{where}: malformed array")


def _array(value, where: str, width: int, integer: bool) -> np.ndarray:
    arr = None
    if isinstance(value, np.ndarray):
        arr = value
    elif isinstance(value, (list, tuple)):
        try:
            arr = np.array(value)
        except (ValueError, TypeError):
            arr = None
    else:
        raise SceneError(f"{where}: expected a list, got {_type_name(value)}")
    if arr is not None and arr.size == 0:
        return np.zeros((0, width), dtype=np.int64 if integer else np.float64)
    kinds = "iu" if integer else "iuf"
    if arr is None or arr.dtype.kind not in kinds or arr.ndim != 2 or arr.shape[1] != width:
        _locate_bad_rows(value, where, width, integer)
    if isinstance(value, (list, tuple)) and arr.dtype.kind == "f":
        # numpy silently turns True into 1.0; bools are a wrong type here
        for i, row in enumerate(value):
            if any(isinstance(x, bool) for x in row):
                _locate_bad_rows(value, where, width, integer, first=i)
    if integer:
        return arr.astype(np.int64)
    arr = arr.astype(np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise SceneError(f"{where}[{i}][{j}]: not finite ({arr[i, j]})")
    return arr


def _object(d, i: int, warnings: list) -> SceneObject:
    where = f"objects[{i}]"
    if not isinstance(d, dict):
        raise SceneError(f"{where}: expected an object, got {_type_name(d)}")
    name = d.get("name")
    if not isinstance(name, str) or not name:
        raise SceneError(f"{where}.name: expected a non-empty string, got {_type_name(name)}")
    for key in ("vertices", "triangles"):
        if key not in d:
            raise SceneError(f"{where}.{key}: missing")
    v = _array(d["vertices"], f"{where}.vertices", 3, integer=False)
    f = _array(d["triangles"], f"{where}.triangles", 3, integer=True)
    if f.size:
        bad = (f < 0) | (f >= len(v))
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise SceneError(f"{where}.triangles[{r}]: index {f[r, c]} out of range (object has {len(v)} vertices)")
    walk = d.get("walk", "block")
    if walk not in WALK_VALUES:
        raise SceneError(f"{where}.walk: expected 'block' or 'free', got {walk!r}")
    sight = _number(d.get("sight", 1.0), f"{where}.sight", 0.0, 1.0)
    support = d.get("support", False)
    if not isinstance(support, (bool, np.bool_)):
        raise SceneError(f"{where}.support: expected true or false, got {_type_name(support)}")
    if f.size:
        degenerate = _zero_area(v, f)
        for r in np.nonzero(degenerate)[0][:20]:
            warnings.append(f"{where}.triangles[{r}]: zero-area triangle dropped")
        extra = int(degenerate.sum()) - 20
        if extra > 0:
            warnings.append(f"{where}.triangles: {extra} more zero-area triangles dropped")
        f = f[~degenerate]
    return SceneObject(name=name, vertices=v, triangles=f, walk=walk, sight=sight, support=bool(support))


def _zero_area(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Triangles whose area is zero relative to their longest edge (repeated or collinear
    corners). Coordinate by coordinate: numpy's cross products and reductions over a
    trailing axis of length 3 cost several times more."""
    x, y, z = np.ascontiguousarray(v.T)
    i, j, k = np.ascontiguousarray(f.T)
    ax, bx, cx = x[i], x[j], x[k]
    ay, by, cy = y[i], y[j], y[k]
    az, bz, cz = z[i], z[j], z[k]
    ux, uy, uz = bx - ax, by - ay, bz - az
    wx, wy, wz = cx - ax, cy - ay, cz - az
    nx, ny, nz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    area2 = np.sqrt(nx * nx + ny * ny + nz * nz)
    scale = np.maximum(np.maximum(ux * ux + uy * uy + uz * uz, wx * wx + wy * wy + wz * wz),
                       (cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2)
    return area2 <= 1e-10 * np.maximum(scale, 1e-300)


def _named_point(t, key: str, point: str):
    """``(name, point)`` of a ``{"name": ..., <point>: [x, y, z]}`` entry, validated."""
    if not isinstance(t, dict):
        raise SceneError(f"{key}: expected an object, got {_type_name(t)}")
    if point not in t:
        raise SceneError(f"{key}.{point}: missing")
    name = t.get("name", key)
    if not isinstance(name, str):
        raise SceneError(f"{key}.name: expected a string, got {_type_name(name)}")
    return name, _point(t[point], f"{key}.{point}")


def _observers(group) -> tuple:
    """The ``observers`` list, validated (``()`` when absent)."""
    if group is None:
        return ()
    if not isinstance(group, (list, tuple)) or not group:
        raise SceneError(f"observers: expected a non-empty list of {{name, eye, importance}}, got {_type_name(group)}")
    if len(group) > MAX_OBSERVERS:
        raise SceneError(f"observers: {len(group)} observers, at most {MAX_OBSERVERS} are supported")
    out, seen = [], {}
    for i, o in enumerate(group):
        where = f"observers[{i}]"
        if not isinstance(o, dict):
            raise SceneError(f"{where}: expected an object, got {_type_name(o)}")
        if "name" not in o:
            o = {**o, "name": f"observer{i}"}
        name, eye = _named_point(o, where, "eye")
        if name in seen:
            raise SceneError(f"{where}.name: duplicate name {name!r} (also observers[{seen[name]}])")
        seen[name] = i
        importance = _number(o.get("importance", 1.0), f"{where}.importance", 0.0, None)
        if importance <= 0.0:
            raise SceneError(f"{where}.importance: must be greater than 0, got {importance:g}")
        out.append(Observer(name=name, eye=eye, importance=importance))
    return tuple(out)


def scene_from_dict(data) -> SceneModel:
    """Validate a SCENE.json structure and build the SceneModel (see module contract)."""
    if not isinstance(data, dict):
        raise SceneError(f"scene: expected a JSON object, got {_type_name(data)}")
    floor_z = _number(data.get("floor_z", 0.0), "floor_z")
    objs = data.get("objects")
    if objs is None:
        raise SceneError("objects: missing")
    if not isinstance(objs, (list, tuple)):
        raise SceneError(f"objects: expected a list, got {_type_name(objs)}")
    warnings: list[str] = []
    objects = []
    seen = {}
    for i, d in enumerate(objs):
        o = _object(d, i, warnings)
        if o.name in seen:
            raise SceneError(f"objects[{i}].name: duplicate name {o.name!r} (also objects[{seen[o.name]}])")
        seen[o.name] = i
        objects.append(o)

    target = observer = demo = None
    if data.get("target") is not None:
        name, position = _named_point(data["target"], "target", "position")
        target = Target(name=name, position=position)
    if data.get("observer") is not None:
        if data.get("observers") is not None:
            raise SceneError("observers: give either 'observer' or 'observers', not both")
        name, eye = _named_point(data["observer"], "observer", "eye")
        observer = Observer(name=name, eye=eye)
    observers = _observers(data.get("observers"))
    if observers:
        observer = max(observers, key=lambda o: o.importance)  # max keeps the first on a tie
    if data.get("demonstrator") is not None:
        t = data["demonstrator"]
        if not isinstance(t, dict):
            raise SceneError(f"demonstrator: expected an object, got {_type_name(t)}")
        if "position" not in t:
            raise SceneError("demonstrator.position: missing")
        pos = _point(t["position"], "demonstrator.position", sizes=(2, 3))[:2]
        heading = math.radians(_number(t.get("heading_deg", 0.0), "demonstrator.heading_deg"))
        demo = Demonstrator(position=pos, heading=heading)
    action = data.get("action", {})
    if action is None:
        action = {}
    if not isinstance(action, dict):
        raise SceneError(f"action: expected an object, got {_type_name(action)}")
    if "preferred_distance" in action:
        _number(action["preferred_distance"], "action.preferred_distance", 1e-6, None)
    model = SceneModel(
        floor_z=floor_z,
        objects=tuple(objects),
        target=target,
        observer=observer,
        demonstrator=demo,
        action=dict(action),
        warnings=tuple(warnings),
        observers=observers,
    )
    _check_extent(model)
    return model


def _check_extent(model: SceneModel) -> None:
    lo, hi = model.bounds_xy()
    span = hi - lo
    if not np.max(span) > MAX_FLOOR_EXTENT:
        return
    # Name what lies farthest from the middle of everything: the likely stray object or point.
    items = [(f"object {o.name!r} reaches", o.vertices[:, :2]) for o in model.objects if len(o.vertices)]
    points = [("target", model.target and model.target.position)]
    points += [(f"observer {o.name!r}" if model.observers else "observer", o.eye) for o in model.observer_group]
    points.append(("demonstrator", model.demonstrator and model.demonstrator.position))
    for label, point in points:
        if point is not None:
            items.append((f"the {label} is at", np.asarray(point, dtype=float)[None, :2]))
    centre = np.median([pts.mean(axis=0) for _, pts in items], axis=0)
    label, pts = max(items, key=lambda it: np.max(np.abs(it[1] - centre)))
    x, y = pts[np.argmax(np.max(np.abs(pts - centre), axis=1))]
    raise SceneError(f"spans {span[0]:.4g} x {span[1]:.4g} m on the floor, more than the "
                     f"{MAX_FLOOR_EXTENT:g} m supported; {label} ({x:.4g}, {y:.4g}) "
                     f"(move it, or ignore it for planning)")


def load_scene(path) -> SceneModel:
    """Read SCENE.json from ``path``; unreadable or invalid files raise SceneError."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except OSError as exc:
        raise SceneError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise SceneError(f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    return scene_from_dict(data)
