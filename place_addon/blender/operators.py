"""Operators of the glue layer (the sidebar panel comes with the UI issue).

No ``from __future__ import annotations`` here: Blender reads property
annotations as objects, and postponed (string) annotations register nothing.
"""

import os

import bpy
from bpy.props import BoolProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..core.bvh import BVHError, read_bvh
from .armature import create_armature
from .bake import bake_clip

__all__ = ["PLACE_OT_import_bvh_demonstrator", "register", "unregister"]


class PLACE_OT_import_bvh_demonstrator(bpy.types.Operator, ImportHelper):
    """Import a BVH file as a PLACE demonstrator: an armature with a simple body and the motion baked on an NLA track"""

    bl_idname = "place.import_bvh_demonstrator"
    bl_label = "Import BVH as Demonstrator"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={'HIDDEN'})
    scale: FloatProperty(
        name="Scale", default=0.0, min=0.0, soft_max=1.0, precision=6,
        description="File units to metres; 0 recognises CMU files and guesses the unit otherwise")
    body: BoolProperty(name="Body", default=True, description="Add a simple body mesh to the armature")
    track_name: StringProperty(name="NLA Track", default="PLACE",
                               description="Name of the NLA track that receives the motion")

    def execute(self, context):
        try:
            clip = read_bvh(self.filepath, scale=self.scale if self.scale > 0.0 else "auto")
        except BVHError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        name = os.path.splitext(os.path.basename(self.filepath))[0]
        if context.mode != 'OBJECT':
            bpy.ops.object.mode_set(mode='OBJECT')
        obj = create_armature(context, clip.skeleton, name, body=self.body)
        action, track, strip = bake_clip(obj, clip, name, track_name=self.track_name,
                                         scene=context.scene)
        for o in context.view_layer.objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({'INFO'}, f"{name}: {len(clip.skeleton)} joints, {clip.n_frames} frames at "
                              f"{clip.fps:g} fps baked to track {track.name!r} "
                              f"(frames {strip.frame_start:g}–{strip.frame_end:g})")
        return {'FINISHED'}


def _menu_import(self, context):
    self.layout.operator(PLACE_OT_import_bvh_demonstrator.bl_idname, text="PLACE Demonstrator (.bvh)")


def register():
    bpy.utils.register_class(PLACE_OT_import_bvh_demonstrator)
    bpy.types.TOPBAR_MT_file_import.append(_menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
    bpy.utils.unregister_class(PLACE_OT_import_bvh_demonstrator)
