"""The "PLACE" tab in the 3D viewport's sidebar: task, library, ranking, scene roles, run.

Panels only draw settings stored in ``Scene.place`` / ``Object.place`` /
``Collection.place`` and call the operators of :mod:`.operators`.

No ``from __future__ import annotations`` here (Blender reads class annotations).
"""

import bpy

from .planning import PREVIEW_COLLECTION
from .retarget import is_own_armature

__all__ = ["classes", "register", "unregister"]


class _PlacePanel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "PLACE"


class PLACE_PT_task(_PlacePanel, bpy.types.Panel):
    bl_idname = "PLACE_PT_task"
    bl_label = "Demonstration"

    def draw(self, context):
        layout = self.layout
        s = context.scene.place
        layout.use_property_split = True
        layout.use_property_decorate = False
        row = layout.row(align=True)
        row.prop(s, "armature")
        row.operator("place.add_demonstrator", text="", icon='ADD')
        if s.armature is not None and not is_own_armature(s.armature):
            # The user's own rig: the bake is retargeted through a bone mapping.
            row = layout.row(align=True)
            row.prop(s, "bone_mapping")
            row.operator("place.save_bone_mapping", text="", icon='TEXT')
            if s.bone_mapping == 'TEXT':
                layout.prop(s, "bone_mapping_text")
        layout.prop(s, "target")
        if s.target is not None:
            layout.prop(s, "use_target_point")
            if s.use_target_point:
                layout.prop(s, "target_point")
        layout.prop(s, "observer")
        if s.observer is not None:
            layout.prop(s, "use_eye_offset")
            if s.use_eye_offset:
                layout.prop(s, "eye_offset")
            if len(s.observers):
                layout.prop(s, "observer_importance")
            _draw_more_observers(layout, s)
        layout.separator()
        layout.prop(s, "action_type")
        layout.prop(s, "preferred_distance")
        layout.prop_search(s, "stroke_marker", context.scene, "timeline_markers", icon='MARKER')
        layout.prop(s, "follow_animation")
        layout.prop(s, "gaze_empty")


class PLACE_UL_observers(bpy.types.UIList):
    """More Observers: each entry's object and importance."""

    bl_idname = "PLACE_UL_observers"

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0):
        row = layout.row(align=True)
        row.prop(item, "object", text="", emboss=True)
        row.prop(item, "importance", text="")


def _draw_more_observers(layout, s):
    col = layout.column()
    col.label(text="More Observers")
    row = col.row()
    row.template_list("PLACE_UL_observers", "", s, "observers", s, "observers_index", rows=2)
    buttons = row.column(align=True)
    buttons.operator("place.add_observer", text="", icon='ADD')
    buttons.operator("place.remove_observer", text="", icon='REMOVE')
    if 0 <= s.observers_index < len(s.observers):
        item = s.observers[s.observers_index]
        col.prop(item, "use_eye_offset")
        if item.use_eye_offset:
            col.prop(item, "eye_offset")


class PLACE_PT_library(_PlacePanel, bpy.types.Panel):
    bl_idname = "PLACE_PT_library"
    bl_label = "Motion Library"
    bl_parent_id = "PLACE_PT_task"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        s = context.scene.place
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(s, "library_source")
        if s.library_source == 'FILE':
            layout.prop(s, "library_path")
        elif s.library_source == 'BVH':
            layout.prop(s, "bvh_folder")


class PLACE_PT_ranking(_PlacePanel, bpy.types.Panel):
    bl_idname = "PLACE_PT_ranking"
    bl_label = "Placement Ranking"
    bl_parent_id = "PLACE_PT_task"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        s = context.scene.place
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column(align=True, heading="Weights")
        for name in ("weight_visibility", "weight_neck", "weight_action", "weight_path"):
            col.prop(s, name)
        layout.prop(s, "urgency")
        layout.prop(s, "clearance")
        layout.prop(s, "floor_z")
        layout.prop(s, "exhaustive")
        layout.prop(s, "preview_rejected")


class PLACE_PT_roles(_PlacePanel, bpy.types.Panel):
    bl_idname = "PLACE_PT_roles"
    bl_label = "Scene Roles"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        obj = context.active_object
        if obj is not None:
            layout.label(text=obj.name, icon='OBJECT_DATA')
            layout.prop(obj.place, "role")
            if obj.place.role not in ('AUTO', 'IGNORE'):
                layout.prop(obj.place, "opacity")
        coll = context.collection
        if coll is not None and coll != context.scene.collection:
            layout.label(text=coll.name, icon='OUTLINER_COLLECTION')
            layout.prop(coll.place, "role", text="Role (inherited)")
            if coll.place.role not in ('AUTO', 'IGNORE'):
                layout.prop(coll.place, "opacity")
        row = layout.row(align=True)
        op = row.operator("place.set_role", text="Selected: Obstacle")
        op.role, op.target = 'OBSTACLE', 'SELECTED'
        op = row.operator("place.set_role", text="Ignore")
        op.role, op.target = 'IGNORE', 'SELECTED'


class PLACE_PT_run(_PlacePanel, bpy.types.Panel):
    bl_idname = "PLACE_PT_run"
    bl_label = "Plan"

    def draw(self, context):
        layout = self.layout
        s = context.scene.place
        col = layout.column(align=True)
        col.operator("place.find_placement", icon='VIEWZOOM')
        col.operator("place.plan_and_bake", icon='ARMATURE_DATA')
        col.operator("place.clear", icon='TRASH')
        if s.last_report:
            box = layout.box()
            for part in s.last_report.split("; ")[:4]:
                box.label(text=part)
        obj = context.active_object
        if obj is not None and obj.get("place_preview"):
            box = layout.box()
            box.label(text=obj.name, icon='INFO')
            for key in ("place_reason", "place_detail", "place_rank", "place_cost",
                        "place_visibility_observer", "place_neck_deg"):
                if key in obj:
                    v = obj[key]
                    box.label(text=f"{key[6:]}: {v:.3f}" if isinstance(v, float) else f"{key[6:]}: {v}")
        elif bpy.data.collections.get(PREVIEW_COLLECTION) is not None:
            layout.label(text="Select a preview marker to see its ranking", icon='INFO')


classes = (PLACE_PT_task, PLACE_PT_library, PLACE_PT_ranking, PLACE_PT_roles, PLACE_PT_run)
lists = (PLACE_UL_observers,)      # registered before the panels that draw them


def register():
    for c in lists + classes:
        bpy.utils.register_class(c)


def unregister():
    for c in reversed(lists + classes):
        bpy.utils.unregister_class(c)
