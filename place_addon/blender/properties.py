"""Settings stored in the .blend file: the task (scene level) and scene roles (per object).

Contract
--------
* ``Scene.place`` (:class:`PLACE_SceneSettings`): demonstrator armature, target
  (object, optionally a point on it), observer (object, optionally an eye point
  on it), motion library (built-in, a library file or a BVH folder), action type
  and preferred distance, ranking weights and the body's clearance radius, whether to
  bake a gaze-target empty, and the bone mapping used when the demonstrator is the
  user's own rig (retargeting).  Several observers: ``observers`` holds the others
  (:class:`PLACE_ObserverItem`: object, importance, optional eye point) beside the main
  ``observer`` and its ``observer_importance``; ``urgency`` trades comfort for a
  shorter walk (0 comfort … 1 emergency; README "Beyond the paper").
  Objects are held by ``PointerProperty`` to the ID, which survives undo, renames
  and save/reload; nothing holds Python references to bpy structs.
* ``Object.place`` and ``Collection.place`` (:class:`PLACE_RoleSettings`): the
  object's role in the scene.  ``AUTO`` inherits from the innermost collection
  with a role that is not ``AUTO`` (the bulk shortcut: put the furniture in a
  collection, set its role once), else the defaults below.
* :func:`role_values` turns a role into the SCENE.json fields (DESIGN §4):

  =========  =====  ============  =======
  role       walk   sight         support
  =========  =====  ============  =======
  OBSTACLE   block  opacity       false
  SUPPORT    block  opacity       true
  OCCLUDER   free   opacity       false
  IGNORE     (not part of the scene)
  =========  =====  ============  =======

  Defaults for ``AUTO`` everywhere: a visible mesh is an ``OBSTACLE`` at
  opacity 1; the floor (a flat object at floor height) and the demonstrator
  with everything parented to it are ignored; the support is found by
  :mod:`.scene_reader` (the object right under the target).

No ``from __future__ import annotations``: Blender reads the annotations as objects.
"""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       FloatVectorProperty, IntProperty, PointerProperty, StringProperty)

__all__ = ["PLACE_RoleSettings", "PLACE_ObserverItem", "PLACE_SceneSettings", "ROLE_ITEMS",
           "role_values", "register", "unregister"]

ROLE_ITEMS = (
    ('AUTO', "Automatic", "Inherit from the collection; otherwise a visible mesh blocks walking "
                          "and sight, the floor and the demonstrator are ignored"),
    ('OBSTACLE', "Obstacle", "Blocks walking and sight (with the given opacity)"),
    ('SUPPORT', "Supporting Surface", "A table or counter: blocks walking and sight, and its edge "
                                      "closest to the target defines the placement frame"),
    ('OCCLUDER', "Visual Occluder", "Blocks sight with the given opacity; can be walked through"),
    ('IGNORE', "Ignored", "Not part of the planning scene"),
)


def role_values(role: str, opacity: float):
    """SCENE.json ``(walk, sight, support)`` for an explicit role; None for ``IGNORE``."""
    if role == 'IGNORE':
        return None
    if role == 'OCCLUDER':
        return "free", float(opacity), False
    if role in ('OBSTACLE', 'SUPPORT'):
        return "block", float(opacity), role == 'SUPPORT'
    raise ValueError(f"role {role!r} has no fixed values")


class PLACE_RoleSettings(bpy.types.PropertyGroup):
    role: EnumProperty(name="Role", items=ROLE_ITEMS, default='AUTO',
                       description="What this object is to the planner")
    opacity: FloatProperty(name="Opacity", default=1.0, min=0.0, max=1.0, subtype='FACTOR',
                           description="How much of the view this object blocks: 0 transparent, "
                                       "1 opaque (a house plant is about 0.5)")


def _is_armature(self, obj):
    return obj.type == 'ARMATURE'


_IMPORTANCE_HELP = ("Relative weight of this observer when the placement is ranked over several "
                    "observers (visibility and neck comfort)")
_EYE_POINT_HELP = ("Give the observer's eye in its local space; otherwise a mesh's eye is 10 cm "
                   "below its top and other objects' eye is their origin")


class PLACE_ObserverItem(bpy.types.PropertyGroup):
    """One more observer besides the main one (SCENE.json ``observers``)."""

    object: PointerProperty(name="Observer", type=bpy.types.Object,
                            description="Another person, camera or empty watching")
    importance: FloatProperty(name="Importance", default=1.0, min=0.01, soft_max=10.0,
                              description=_IMPORTANCE_HELP)
    use_eye_offset: BoolProperty(name="Eye Point", default=False,
                                 description=_EYE_POINT_HELP)
    eye_offset: FloatVectorProperty(name="Eye Offset", size=3, subtype='TRANSLATION',
                                    unit='LENGTH', default=(0.0, 0.0, 1.6),
                                    description="The eye in this observer's local space")


#: How a demonstration finds the bones of an armature that is not PLACE's own (retargeting).
MAPPING_ITEMS = [
    ('AUTO', "Automatic", "Recognise a preset, else find the body from bone names and topology"),
    ('mixamo', "Mixamo", "mixamorig: bone names"),
    ('rigify_def', "Rigify Deform", "Rigify's DEF- deform bones"),
    ('rigify_fk', "Rigify FK Controls", "Rigify control rig: FK controls (set the limbs to FK)"),
    ('mpfb', "MakeHuman / MPFB", "MakeHuman / MPFB default skeleton"),
    ('cmu_bvh', "CMU BVH Import", "A CMU take imported with File > Import > BVH"),
    ('TEXT', "Text (JSON)", "The mapping in a Text data-block: {\"bones\": {library joint: bone}}"),
]


class PLACE_SceneSettings(bpy.types.PropertyGroup):
    armature: PointerProperty(name="Demonstrator", type=bpy.types.Object, poll=_is_armature,
                              description="The armature that walks and points; it starts where "
                                          "the object is, facing its −Y axis")
    target: PointerProperty(name="Target", type=bpy.types.Object,
                            description="The object to point at")
    use_target_point: BoolProperty(name="Point on Target", default=False,
                                   description="Address a point given in the target's local "
                                               "space instead of the centre of its bounding box")
    target_point: FloatVectorProperty(name="Target Point", size=3, subtype='TRANSLATION',
                                      unit='LENGTH', description="Point on the target, target's "
                                                                 "local space")
    observer: PointerProperty(name="Observer", type=bpy.types.Object,
                              description="Who watches: a person, a camera or an empty")
    use_eye_offset: BoolProperty(name="Eye Point", default=False,
                                 description=_EYE_POINT_HELP)
    eye_offset: FloatVectorProperty(name="Eye Offset", size=3, subtype='TRANSLATION',
                                    unit='LENGTH', default=(0.0, 0.0, 1.6),
                                    description="Observer's eye in the observer's local space")
    observer_importance: FloatProperty(name="Importance", default=1.0, min=0.01, soft_max=10.0,
                                       description=_IMPORTANCE_HELP)
    observers: CollectionProperty(name="More Observers", type=PLACE_ObserverItem,
                                  description="Further observers: the placement keeps every one "
                                              "in view and the gaze addresses each one")
    observers_index: IntProperty(name="Active Observer", default=0, min=0)
    library_source: EnumProperty(
        name="Library", default='BUILTIN',
        items=(('BUILTIN', "Built-in", "The motion library that ships with the extension"),
               ('FILE', "Library File", "A motion library file (.npz) written by the importer"),
               ('BVH', "BVH Folder", "Import a folder of BVH takes into a library (cached)")))
    library_path: StringProperty(name="Library File", subtype='FILE_PATH',
                                 options={'PATH_SUPPORTS_BLEND_RELATIVE'},
                                 description="Motion library (.npz)")
    bvh_folder: StringProperty(name="BVH Folder", subtype='DIR_PATH',
                               options={'PATH_SUPPORTS_BLEND_RELATIVE'},
                               description="Folder of BVH takes to import as a motion library")
    action_type: EnumProperty(
        name="Action", default='POINT',
        items=(('POINT', "Point", "Point at the target"),
               ('TOUCH', "Touch", "Touch the target with the index finger")))
    preferred_distance: FloatProperty(
        name="Preferred Distance", default=0.0, min=0.0, soft_max=3.0, unit='LENGTH',
        description="Floor distance from the target to stand at; 0 lets the action decide "
                    "(1 m for pointing, arm's reach for touching)")
    weight_visibility: FloatProperty(name="Visibility", default=4.0, min=0.0, soft_max=10.0,
                                     description="Ranking weight of mutual visibility")
    weight_neck: FloatProperty(name="Neck", default=1.0, min=0.0, soft_max=10.0,
                               description="Ranking weight of the head rotation for eye contact")
    weight_action: FloatProperty(name="Distance", default=1.0, min=0.0, soft_max=10.0,
                                 description="Ranking weight of the deviation from the preferred "
                                             "distance (per metre)")
    weight_path: FloatProperty(name="Path", default=0.0, min=0.0, soft_max=2.0,
                               description="Ranking weight of the walking distance (per metre)")
    urgency: FloatProperty(name="Urgency", default=0.0, min=0.0, max=1.0, subtype='FACTOR',
                           description="0: the most comfortable demonstration; 1: an emergency, "
                                       "the shortest walk to a valid placement even with the "
                                       "head turned far to the observer")
    clearance: FloatProperty(name="Clearance Radius", default=0.25, min=0.1, soft_max=0.6,
                             unit='LENGTH', description="Radius of the body's footprint kept "
                                                        "clear of walking obstacles (at least the "
                                                        "character's own); the planner adds a few "
                                                        "centimetres of tracking margin where the "
                                                        "room allows")
    floor_z: FloatProperty(name="Floor Height", default=0.0, unit='LENGTH',
                           description="Height of the floor the demonstrator walks on")
    follow_animation: BoolProperty(
        name="Follow Animation", default=False,
        description="Sample the target's and the observer's animation over the scene's frame range: "
                    "the demonstrator re-plans its placement while it walks, for where they will be "
                    "at the stroke")
    stroke_marker: StringProperty(
        name="Stroke Marker", default="",
        description="Timeline marker (e.g. a word of a speech track) the stroke lands on: the walk "
                    "is sped up or slowed (0.8–1.25×) and the departure delayed; empty: as soon as "
                    "the walk allows")
    gaze_empty: BoolProperty(name="Gaze Target Empty", default=False,
                             description="Also bake an Empty that follows the point the eyes "
                                         "fixate (for constraints, or to see the gaze)")
    preview_rejected: BoolProperty(name="Show Rejected", default=True,
                                   description="Also show the rejected placements in the preview")
    exhaustive: BoolProperty(name="Exhaustive Search", default=True,
                             description="Test every orientation; off: stop after the first few "
                                         "valid placements (faster)")
    # Bookkeeping of what Plan and Bake made, so Clear and re-planning remove only that.
    bone_mapping: EnumProperty(name="Bone Mapping", items=MAPPING_ITEMS, default='AUTO',
                               description="How the library's joints find the bones of an armature "
                                           "that is not PLACE's own (the bake is retargeted)")
    bone_mapping_text: PointerProperty(name="Mapping Text", type=bpy.types.Text,
                                       description="Text data-block holding the bone mapping as JSON")
    baked_markers: StringProperty(options={'HIDDEN'}, default="[]")
    last_report: StringProperty(name="Last Result", options={'HIDDEN'})


_classes = (PLACE_RoleSettings, PLACE_ObserverItem, PLACE_SceneSettings)


def register():
    for c in _classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.place = PointerProperty(type=PLACE_SceneSettings)
    bpy.types.Object.place = PointerProperty(type=PLACE_RoleSettings)
    bpy.types.Collection.place = PointerProperty(type=PLACE_RoleSettings)


def unregister():
    del bpy.types.Collection.place
    del bpy.types.Object.place
    del bpy.types.Scene.place
    for c in reversed(_classes):
        bpy.utils.unregister_class(c)
