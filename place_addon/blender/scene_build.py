"""SCENE.json dict -> Blender objects: the inverse of :mod:`.scene_reader`.

``build_scene(data, context=None, collection_name="PLACE Scene", demonstrator=True) -> dict``

* Every scene object becomes a mesh object in a new collection, its origin at the
  centre of its footprint on its lowest point (so it can be moved like furniture),
  its vertices local to that origin; ``walk``/``sight``/``support`` become the
  object's role (:func:`.properties.role_values` inverted).
* The target is the object of that name (else an empty at the point) with the
  exact point stored as the target point; the observer is an empty at the eye.
  ``observers``: the first is the panel's observer, the others its More Observers, each an
  empty at its eye with its importance.
* With ``demonstrator`` the built-in character is created at the start pose.
* ``Scene.place`` is filled in so that ``read_scene`` gives back the same scene.

Returns ``{"collection", "objects" (name -> object), "target", "observer", "observers",
"armature"}`` (``observers``: every observer's empty, the main one first).
Needs the extension's properties registered.
"""

from __future__ import annotations

import math

import bpy
import numpy as np
from mathutils import Matrix, Vector

__all__ = ["build_scene", "role_of", "add_demonstrator"]


def role_of(obj_data):
    walk = obj_data.get("walk", "block")
    support = bool(obj_data.get("support", False))
    if support and walk != "block":
        raise ValueError(f"object {obj_data['name']!r}: a support must block walking")
    return 'SUPPORT' if support else ('OBSTACLE' if walk == "block" else 'OCCLUDER')


def _mesh_object(name, vertices, triangles, collection):
    v = np.asarray(vertices, dtype=np.float64)
    origin = np.array([(v[:, 0].min() + v[:, 0].max()) / 2, (v[:, 1].min() + v[:, 1].max()) / 2,
                       v[:, 2].min()])
    local = v - origin
    tris = np.asarray(triangles, dtype=np.int64)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(local))
    mesh.vertices.foreach_set("co", local.astype(np.float32).ravel())
    mesh.loops.add(3 * len(tris))
    mesh.loops.foreach_set("vertex_index", tris.astype(np.int32).ravel())
    mesh.polygons.add(len(tris))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(tris), 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(len(tris), 3, dtype=np.int32))
    mesh.update()
    mesh.validate()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = Vector(origin)
    collection.objects.link(obj)
    return obj


def _material(name, colour):
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = colour
    return mat


_ROLE_COLOURS = {'SUPPORT': (0.55, 0.38, 0.24, 1.0), 'OBSTACLE': (0.62, 0.62, 0.60, 1.0),
                 'OCCLUDER': (0.75, 0.75, 0.70, 1.0)}


def add_demonstrator(context, name="Demonstrator", position=(0.0, 0.0), heading=-math.pi / 2,
                     floor_z=0.0, collection=None):
    """The built-in character at ``position`` facing ``heading`` (radians CCW from +X)."""
    from ..core.humanoid import humanoid_skeleton
    from .armature import create_armature
    obj = create_armature(collection if collection is not None else context, humanoid_skeleton(),
                          name, body=True)
    # Rest pose faces -Y, i.e. heading -90 degrees: rotate by the difference.
    obj.matrix_world = Matrix.Translation((position[0], position[1], floor_z)) @ \
        Matrix.Rotation(heading + math.pi / 2, 4, 'Z')
    return obj


def build_scene(data, context=None, collection_name="PLACE Scene", demonstrator=True):
    context = context if context is not None else bpy.context
    scene = context.scene
    coll = bpy.data.collections.new(collection_name)
    scene.collection.children.link(coll)
    objects = {}
    for o in data["objects"]:
        obj = _mesh_object(o["name"], o["vertices"], o["triangles"], coll)
        role = role_of(o)
        obj.place.role = role
        obj.place.opacity = float(o.get("sight", 1.0))
        tint = _ROLE_COLOURS[role]
        if role == 'OCCLUDER' and obj.place.opacity == 0.0:
            tint = (0.35, 0.30, 0.45, 1.0)       # a rug
        if obj.place.opacity < 1.0 and obj.place.opacity > 0.0:
            tint = (0.25, 0.55, 0.25, 1.0)       # foliage
        obj.data.materials.append(_material(f"PLACE_scene_{role.lower()}_{tint[1]:.2f}", tint))
        objects[o["name"]] = obj
    settings = scene.place
    settings.floor_z = float(data.get("floor_z", 0.0))
    result = {"collection": coll, "objects": objects, "target": None, "observer": None,
              "observers": [], "armature": None}
    t = data.get("target")
    if t is not None:
        p = Vector(t["position"])
        obj = objects.get(t.get("name"))
        if obj is None:
            obj = bpy.data.objects.new(t.get("name", "target"), None)
            obj.empty_display_type = 'SPHERE'
            obj.empty_display_size = 0.03
            obj.location = p
            coll.objects.link(obj)
        context.view_layer.update()             # matrix_world of new objects is stale until then
        settings.target = obj
        settings.use_target_point = True
        settings.target_point = obj.matrix_world.inverted() @ p
        result["target"] = obj
    group = data.get("observers") or ([data["observer"]] if data.get("observer") is not None else [])
    settings.observers.clear()
    for i, o in enumerate(group):
        obj = bpy.data.objects.new(o.get("name", f"observer{i}" if i else "observer"), None)
        obj.empty_display_type = 'SPHERE'
        obj.empty_display_size = 0.1
        obj.location = Vector(o["eye"])
        coll.objects.link(obj)
        if i == 0:
            settings.observer = obj
            settings.use_eye_offset = False
            settings.observer_importance = float(o.get("importance", 1.0))
            result["observer"] = obj
        else:
            item = settings.observers.add()
            item.object = obj
            item.importance = float(o.get("importance", 1.0))
            item.use_eye_offset = False
        result["observers"].append(obj)
    a = data.get("action") or {}
    settings.action_type = 'TOUCH' if a.get("type") == "touch" else 'POINT'
    settings.preferred_distance = float(a.get("preferred_distance", 0.0))
    d = data.get("demonstrator")
    if d is not None and demonstrator:
        arm = add_demonstrator(context, "Demonstrator", d["position"],
                               math.radians(float(d.get("heading_deg", 0.0))), settings.floor_z, coll)
        settings.armature = arm
        result["armature"] = arm
    return result
