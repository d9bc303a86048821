"""Blender scene -> SCENE.json dict -> core SceneModel.

Contract
--------
``read_scene(context, settings=None, depsgraph=None) -> SceneRead``

* Geometry comes from the evaluated dependency graph (``depsgraph.object_instances``):
  modifiers and geometry nodes applied, world transforms baked into the vertices,
  collection instances expanded (an instance is named ``<instancer>/<object>``).
* Only what the view layer shows is read: objects in excluded collections or
  disabled in viewports never reach the depsgraph, objects hidden in the view
  layer are skipped here (instances follow their instancer's visibility).
* Roles: see :mod:`.properties`.  Ignored automatically: the demonstrator armature,
  objects parented to it or deformed by it, the preview objects of this extension,
  and floor-level objects (top within ``FLOOR_TOLERANCE`` of the floor: they
  cannot block a step or a line of sight).  With no explicit supporting surface,
  the object right under the target (its bounding box holds the target's floor
  position, its top is the highest one below the target and at most 1 m below)
  becomes the support.
* Objects with a transform that is not finite or has zero scale are skipped and
  listed in ``SceneRead.skipped`` with the reason; the same fault on the target,
  the observer or the demonstrator is a :class:`SceneReadError`.
* Task (when ``settings`` — ``Scene.place`` — is given and set): target position
  (the point on it, else the centre of its evaluated bounding box), observer eye
  (the eye point, else 10 cm below the top of a mesh's bounding box, else the
  origin), demonstrator start (armature origin on the floor, heading of its −Y
  axis), action type and preferred distance.  With more observers in the panel
  (``settings.observers``) the task has ``observers`` instead of ``observer``: the
  main one first, then the others, each with its importance and eye found the same way.

``SceneRead.data`` is exactly what ``core.scene.scene_from_dict`` takes (numpy
arrays for vertices and triangles); ``SceneRead.model()`` validates it and
``SceneRead.fingerprint()`` hashes it (geometry and task apart) for caching.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core.scene import SceneModel, scene_from_dict
from .properties import role_values

__all__ = ["SceneReadError", "SceneRead", "read_scene", "PREVIEW_PROPERTY", "FLOOR_TOLERANCE",
           "demonstrator_pose", "object_bounds"]

PREVIEW_PROPERTY = "place_preview"    # custom property on everything the preview creates
FLOOR_TOLERANCE = 0.01                # metres
EYE_BELOW_TOP = 0.10                  # metres: eye of an observer mesh below its top
_GEOMETRY_TYPES = {'MESH', 'CURVE', 'SURFACE', 'FONT', 'META'}
_ITEMWISE_TRIANGLES = 2000            # below this, loop triangles are read item by item (faster)


class SceneReadError(ValueError):
    """The Blender scene cannot be turned into a planning scene; one line says why."""


@dataclass
class SceneRead:
    data: dict
    roles: dict = field(default_factory=dict)        # object name -> role that decided it
    skipped: list = field(default_factory=list)      # (name, reason)
    timings_ms: dict = field(default_factory=dict)

    def model(self) -> SceneModel:
        return scene_from_dict(self.data)

    def fingerprint(self) -> tuple:
        """``(geometry, task)`` hashes of ``data``: equal exactly when a new read would give
        the same planning scene (vertices bit for bit, triangles, names, roles, floor;
        target, observer, demonstrator start and action)."""
        g = hashlib.blake2b(repr(float(self.data["floor_z"])).encode(), digest_size=16)
        for o in self.data["objects"]:
            g.update(repr((o["name"], o["walk"], float(o["sight"]), bool(o["support"]),
                           o["vertices"].shape, o["triangles"].shape)).encode())
            g.update(np.ascontiguousarray(o["vertices"], np.float64).tobytes())
            g.update(np.ascontiguousarray(o["triangles"], np.int64).tobytes())
        task = {k: v for k, v in self.data.items() if k not in ("objects", "floor_z")}
        t = hashlib.blake2b(json.dumps(task, sort_keys=True).encode(), digest_size=16)
        return g.hexdigest(), t.hexdigest()


def _bad_transform(m: np.ndarray) -> str:
    if not np.all(np.isfinite(m)):
        return "transform is not finite (NaN or infinite)"
    if abs(np.linalg.det(m[:3, :3])) < 1e-12:
        return "transform has zero scale"
    return ""


def _matrix(mat) -> np.ndarray:
    return np.array(mat, dtype=np.float64)


def _world(obj, depsgraph=None) -> np.ndarray:
    """Evaluated world matrix: the original's may be stale until the depsgraph flushes it."""
    depsgraph = depsgraph if depsgraph is not None else bpy.context.evaluated_depsgraph_get()
    return _matrix(obj.evaluated_get(depsgraph).matrix_world)


def _checked_world(obj, role: str, depsgraph=None) -> np.ndarray:
    """:func:`_world` of a task object, refused (naming its role) when not a usable transform."""
    m = _world(obj, depsgraph)
    why = _bad_transform(m)
    if why:
        raise SceneReadError(f"{role} {obj.name!r}: {why}")
    return m


def _collection_parents(scene) -> dict:
    """Collection name -> parent collection (None for the scene collection's children)."""
    parents = {}
    stack = [scene.collection]
    while stack:
        coll = stack.pop()
        for child in coll.children:
            parents.setdefault(child.name, None if coll == scene.collection else coll)
            stack.append(child)
    return parents


def _explicit_role(idb):
    settings = getattr(idb, "place", None)
    if settings is None or settings.role == 'AUTO':
        return None
    return settings.role, settings.opacity


def _collection_role(obj, coll_parents):
    """Role of the innermost collection above ``obj`` that has one."""
    for coll in obj.users_collection:
        c = coll
        while c is not None:
            r = _explicit_role(c)
            if r is not None:
                return r
            c = coll_parents.get(c.name)
    return None


def _descends_from(obj, ancestor) -> bool:
    p = obj
    while p is not None:
        if p == ancestor:
            return True
        p = p.parent
    return False


def _deformed_by(obj, armature) -> bool:
    return any(m.type == 'ARMATURE' and m.object == armature for m in getattr(obj, "modifiers", ()))


def _mesh_arrays(ob_eval, depsgraph):
    """World-independent vertices (n,3) and triangles (m,3) of an evaluated object."""
    mesh = ob_eval.to_mesh(preserve_all_data_layers=False, depsgraph=depsgraph)
    try:
        mesh.calc_loop_triangles()
        nv = len(mesh.vertices)
        v = np.empty(3 * nv, dtype=np.float32)
        _read_attribute(mesh, "position", "vector", 3, v, mesh.vertices, "co")
        v = v.reshape(nv, 3)
        t = loop_triangles(mesh, v)
    finally:
        ob_eval.to_mesh_clear()
    return v.astype(np.float64), t.astype(np.int64)


def _read_attribute(mesh, name, prop, width, out, items, item_prop):
    """Fill ``out`` from a mesh attribute (one flat copy), or item by item from ``items``
    where a Blender version stores it otherwise."""
    attr = mesh.attributes.get(name)
    if attr is not None and len(attr.data) * width == out.size:
        attr.data.foreach_get(prop, out)
    else:
        items.foreach_get(item_prop, out)


def loop_triangles(mesh, positions) -> np.ndarray:
    """(m, 3) vertex indices of ``mesh``'s loop triangles, exactly as Blender lists them
    (``calc_loop_triangles`` must have run).

    Reading ``loop_triangles`` item by item costs ~0.3 µs a triangle; the face of each
    triangle and the face corners are flat arrays Blender hands over at once. A triangle
    face is its three corners; a quad is cut as Blender cuts it (corners 0-2, unless
    that diagonal lies outside the quad: ``is_quad_flip_v3_first_third_fast``, in single
    precision, then 1-3). A mesh with a larger face, or too small for the array work to
    pay off, is read item by item.
    """
    nt = len(mesh.loop_triangles)
    if nt < _ITEMWISE_TRIANGLES:
        return _itemwise_loop_triangles(mesh, nt)
    face = np.empty(nt, dtype=np.int32)
    mesh.loop_triangle_polygons.foreach_get("value", face)
    corner_vert = np.empty(len(mesh.loops), dtype=np.int32)
    _read_attribute(mesh, ".corner_vert", "value", 1, corner_vert, mesh.loops, "vertex_index")
    per_face = np.bincount(face, minlength=len(mesh.polygons))
    size = per_face + 2
    if size.max() > 4 or size.sum() != len(corner_vert):
        return _itemwise_loop_triangles(mesh, nt)
    start = (np.cumsum(size) - size)[face]                   # each triangle's first face corner
    second = np.arange(nt) - (np.cumsum(per_face) - per_face)[face] == 1   # a quad's 2nd triangle
    pick = np.where(second[:, None], [0, 2, 3], [0, 1, 2])
    quad = np.flatnonzero(size[face] == 4)
    if quad.size:
        v = [positions[corner_vert[start[quad] + k]].astype(np.float32) for k in range(4)]
        d12, d13, d14 = v[1] - v[0], v[2] - v[0], v[3] - v[0]
        a, b = _cross32(d12, d13), _cross32(d14, d13)
        flip = a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2] > 0.0
        pick[quad[flip]] = np.where(second[quad[flip], None], [1, 2, 3], [0, 1, 3])
    return corner_vert[start[:, None] + pick]


def _itemwise_loop_triangles(mesh, nt):
    t = np.empty(3 * nt, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", t)
    return t.reshape(nt, 3)


def _cross32(a, b):
    """Row-wise cross product, term by term as Blender's ``cross_v3_v3v3`` (float32 in,
    float32 out)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def object_bounds(obj, depsgraph=None):
    """World bounding box ``(lo, hi)`` of an object's evaluated geometry (its origin otherwise)."""
    depsgraph = depsgraph if depsgraph is not None else bpy.context.evaluated_depsgraph_get()
    ob_eval = obj.evaluated_get(depsgraph)
    m = _matrix(ob_eval.matrix_world)
    if obj.type in _GEOMETRY_TYPES:
        v, _ = _mesh_arrays(ob_eval, depsgraph)
        if len(v):
            w = v @ m[:3, :3].T + m[:3, 3]
            return w.min(axis=0), w.max(axis=0)
    p = m[:3, 3]
    return p.copy(), p.copy()


def demonstrator_pose(armature_obj, depsgraph=None):
    """``(xy, heading_rad, matrix_world)`` of a demonstrator armature: its origin and its −Y axis
    (its +Z axis when −Y is vertical: a Y-up import)."""
    m = _checked_world(armature_obj, "demonstrator", depsgraph)
    fwd = -m[:3, 1]
    if math.hypot(fwd[0], fwd[1]) < 1e-6:
        # A Y-up import (FBX, e.g. Mixamo: rotated 90° about X) faces along its local +Z.
        fwd = m[:3, 2]
    if math.hypot(fwd[0], fwd[1]) < 1e-6:
        raise SceneReadError(f"demonstrator {armature_obj.name!r}: its −Y axis points straight up "
                             f"or down, so it has no heading on the floor")
    return m[:2, 3].copy(), math.atan2(fwd[1], fwd[0]), m


def read_scene(context=None, settings=None, depsgraph=None) -> SceneRead:
    """Read the visible scene of ``context`` (see the module contract)."""
    t0 = time.perf_counter()
    context = context if context is not None else bpy.context
    scene = context.scene
    view_layer = context.view_layer
    depsgraph = depsgraph if depsgraph is not None else context.evaluated_depsgraph_get()
    floor_z = float(settings.floor_z) if settings is not None else 0.0
    demo = settings.armature if settings is not None else None
    target_obj = settings.target if settings is not None else None
    coll_parents = _collection_parents(scene)

    objects, roles, skipped = [], {}, []
    auto = []                      # indices of objects whose role is the automatic default
    names = set()
    target_arrays = None
    cache = {}
    for inst in depsgraph.object_instances:
        ob_eval = inst.object
        orig = ob_eval.original
        if orig.type not in _GEOMETRY_TYPES:
            continue
        instancer = inst.parent.original if inst.is_instance and inst.parent is not None else None
        owner = instancer if instancer is not None else orig
        if not owner.visible_get(view_layer=view_layer):
            continue
        if orig.get(PREVIEW_PROPERTY) or owner.get(PREVIEW_PROPERTY):
            continue
        if demo is not None and any(_descends_from(o, demo) or _deformed_by(o, demo)
                                    for o in (orig, owner)):
            continue
        name = orig.name_full if instancer is None else f"{instancer.name_full}/{orig.name_full}"
        m = _matrix(inst.matrix_world)
        why = _bad_transform(m)
        if why:
            if orig == target_obj:
                raise SceneReadError(f"target {orig.name!r}: {why}")
            skipped.append((name, why))
            continue
        role = _explicit_role(orig)
        if role is None and instancer is not None:
            role = _explicit_role(instancer) or _collection_role(instancer, coll_parents)
        if role is None:
            role = _collection_role(orig, coll_parents)
        if role is not None and role[0] == 'IGNORE':
            skipped.append((name, "role: ignored"))
            continue
        key = ob_eval.original.name_full if not inst.is_instance else (ob_eval.name_full, "instance")
        if key not in cache:
            cache[key] = _mesh_arrays(ob_eval, depsgraph)
        v, tris = cache[key]
        if len(tris) == 0:
            continue
        w = v @ m[:3, :3].T + m[:3, 3]
        if orig == target_obj and instancer is None:
            target_arrays = w
        if role is None and w[:, 2].max() <= floor_z + FLOOR_TOLERANCE:
            skipped.append((name, "floor-level object ignored"))
            continue
        base, k = name, 2
        while name in names:
            name, k = f"{base}#{k}", k + 1
        names.add(name)
        if role is None:
            walk, sight, support = "block", 1.0, False
            auto.append(len(objects))
            roles[name] = 'AUTO'
        else:
            walk, sight, support = role_values(*role)
            roles[name] = role[0]
        objects.append({"name": name, "vertices": w, "triangles": tris, "walk": walk,
                        "sight": sight, "support": support, "_orig": orig.name_full})
    t_geom = time.perf_counter()

    data = {"floor_z": floor_z, "objects": objects}
    if settings is not None:
        _add_task(data, settings, depsgraph, target_arrays)
        _add_timing(data, settings, scene, depsgraph)
    if "target" in data and not any(o["support"] for o in objects):
        _auto_support(data, auto, target_obj)
    for o in objects:
        del o["_orig"]
    t_end = time.perf_counter()
    return SceneRead(data, roles, skipped, {"geometry": (t_geom - t0) * 1e3,
                                            "task": (t_end - t_geom) * 1e3})


def _auto_support(data, auto, target_obj):
    t = np.asarray(data["target"]["position"])
    best, best_top = None, -math.inf
    for i in auto:
        o = data["objects"][i]
        if target_obj is not None and o["_orig"] == target_obj.name_full:
            continue
        lo, hi = o["vertices"].min(axis=0), o["vertices"].max(axis=0)
        inside = lo[0] <= t[0] <= hi[0] and lo[1] <= t[1] <= hi[1]
        if inside and t[2] - 1.0 <= hi[2] <= t[2] + FLOOR_TOLERANCE and hi[2] > best_top:
            best, best_top = o, hi[2]
    if best is not None:
        best["support"] = True


def _add_task(data, settings, depsgraph, target_arrays):
    target = settings.target
    if target is not None:
        m = _checked_world(target, "target", depsgraph)
        if settings.use_target_point:
            p = m[:3, :3] @ np.asarray(settings.target_point) + m[:3, 3]
        elif target_arrays is not None:
            p = (target_arrays.min(axis=0) + target_arrays.max(axis=0)) / 2
        else:
            lo, hi = object_bounds(target, depsgraph)
            p = (lo + hi) / 2
        data["target"] = {"name": _task_name(target, data), "position": [float(x) for x in p]}
    observer = settings.observer
    if observer is not None:
        eye = _observer_eye(observer, settings.use_eye_offset, settings.eye_offset, "observer", depsgraph)
        data["observer"] = {"name": _task_name(observer, data), "eye": [float(x) for x in eye]}
        more = [item for item in settings.observers if item.object is not None]
        if more:
            main = dict(data.pop("observer"), importance=float(settings.observer_importance))
            data["observers"] = [main] + [
                {"name": _task_name(item.object, data), "importance": float(item.importance),
                 "eye": [float(x) for x in _observer_eye(item.object, item.use_eye_offset, item.eye_offset,
                                                         "observer", depsgraph)]}
                for item in more]
    if settings.armature is not None:
        xy, heading, _ = demonstrator_pose(settings.armature, depsgraph)
        data["demonstrator"] = {"position": [float(xy[0]), float(xy[1])],
                                "heading_deg": math.degrees(heading)}
    action = {"type": settings.action_type.lower()}
    if settings.preferred_distance > 0.0:
        action["preferred_distance"] = float(settings.preferred_distance)
    data["action"] = action


def _observer_eye(obj, use_offset, offset, role, depsgraph):
    """The eye point: ``offset`` in the object's space, else 10 cm below a mesh's top, else
    the object's origin."""
    m = _checked_world(obj, role, depsgraph)
    if use_offset:
        return m[:3, :3] @ np.asarray(offset) + m[:3, 3]
    if obj.type in _GEOMETRY_TYPES:
        lo, hi = object_bounds(obj, depsgraph)
        return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2] - EYE_BELOW_TOP])
    return m[:3, 3]


def _add_timing(data, settings, scene, depsgraph):
    """Issue 11: the stroke marker's time and, with Follow Animation, the target's and the
    observer's task points sampled over the frame range (each point moves rigidly with its
    object), as SCENE.json's ``stroke_time`` and ``motion`` fields."""
    from .motion_sampling import marker_stroke_time, sample_motion
    if getattr(settings, "stroke_marker", ""):
        try:
            data["stroke_time"] = marker_stroke_time(scene, settings.stroke_marker)
        except ValueError as exc:
            raise SceneReadError(str(exc)) from None
    if not getattr(settings, "follow_animation", False):
        return
    for key, obj, point in (("target", settings.target, "position"), ("observer", settings.observer, "eye")):
        if obj is None or key not in data:
            continue
        m = _world(obj, depsgraph)
        local = np.linalg.solve(m, np.append(np.asarray(data[key][point], float), 1.0))
        motion = sample_motion(scene, obj, lambda w, local=local: (w @ local)[:3])
        if motion is not None:
            data[key]["motion"] = motion


def _task_name(obj, data):
    # The scene object's own entry if it is in the scene, so placement excludes it from sight.
    for o in data["objects"]:
        if o["_orig"] == obj.name_full and "/" not in o["name"]:
            return o["name"]
    return obj.name_full
