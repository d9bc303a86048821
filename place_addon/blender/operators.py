"""Operators: F3-searchable (``PLACE:`` labels), undoable, reporting their result.

Each ``execute`` is synchronous and usable from scripts; the work itself is in
:mod:`.planning`.  A :class:`.planning.PlaceError` becomes one ERROR report and
``{'CANCELLED'}`` — raised before anything in the file changed, so no undo step
is pushed and the file is as it was.  Find Placement and Plan and Bake, invoked
from the interface, run their stages from a timer and can be cancelled with Esc
(:class:`_StagedOperator`).  In an interactive session, opening a file (and enabling
the extension) starts loading the scene's motion library in the background
(:func:`.planning.prepare_in_background`).

No ``from __future__ import annotations`` here: Blender reads property
annotations as objects, and postponed (string) annotations register nothing.
"""

import json
import math
import os

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..core.bvh import BVHError, read_bvh
from . import planning
from .armature import create_armature
from .bake import bake_clip
from .properties import ROLE_ITEMS

__all__ = ["PLACE_OT_import_bvh_demonstrator", "PLACE_OT_add_demonstrator",
           "PLACE_OT_find_placement", "PLACE_OT_plan_and_bake", "PLACE_OT_save_bone_mapping",
           "PLACE_OT_clear", "PLACE_OT_set_role", "PLACE_OT_import_scene_json",
           "PLACE_OT_import_library_from_actions", "classes", "register", "unregister"]


class _Progress:
    """``wm.progress_begin/update/end`` around a block; a callable that takes the step."""

    def __init__(self, context, total):
        self.wm = context.window_manager
        self.total = total

    def __enter__(self):
        if self.wm is not None:
            self.wm.progress_begin(0, self.total)
        return self

    def __call__(self, i):
        if self.wm is not None:
            self.wm.progress_update(i)

    def __exit__(self, *exc):
        if self.wm is not None:
            self.wm.progress_end()
        return False


class PLACE_OT_import_bvh_demonstrator(bpy.types.Operator, ImportHelper):
    """Import a BVH file as a PLACE demonstrator: an armature with a simple body and the motion baked on an NLA track"""

    bl_idname = "place.import_bvh_demonstrator"
    bl_label = "PLACE: Import BVH as Demonstrator"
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


class PLACE_OT_add_demonstrator(bpy.types.Operator):
    """Add the character of the chosen motion library, with a visible body, at the 3D cursor"""

    bl_idname = "place.add_demonstrator"
    bl_label = "PLACE: Add Demonstrator"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Name", default="Demonstrator")

    def execute(self, context):
        try:
            obj = planning.add_demonstrator(context, self.name)
        except planning.PlaceError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        for o in context.view_layer.objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({'INFO'}, f"added demonstrator {obj.name!r} ({len(obj.data.bones)} bones)")
        return {'FINISHED'}


class _StagedOperator:
    """Runs a :class:`.planning.PlanJob`: ``execute`` at once (scripts, the CLI);
    ``invoke`` (a click, F3) from a timer — stage names in the status bar, the progress
    cursor, the interface live, Esc cancels and leaves the file unchanged."""

    bake = True

    def execute(self, context):
        job = planning.PlanJob(bake=self.bake)
        try:
            with _Progress(context, len(job.stages)) as progress:
                result = job.run(context, progress)
        except planning.PlaceError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        return self._finish(context, job, result)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:    # no event loop for a modal operator
            return self.execute(context)
        self._runner = planning.JobRunner(planning.PlanJob(bake=self.bake, verify_unchanged=True))
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.02, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, len(self._runner.job.stages))
        self._show(context)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        job = self._runner.job
        if event.type == 'ESC' and event.value == 'PRESS':
            self._runner.cancel()
            self._end(context)
            self.report({'INFO'}, f"{self.bl_label[7:]} cancelled at {job.label.lower()}; "
                                  f"nothing was changed")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            more = self._runner.tick(context)
        except planning.PlanCancelled:
            self._end(context)
            return {'CANCELLED'}
        except planning.PlaceError as exc:
            self._end(context)
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        except Exception:
            self._end(context)
            raise
        if more:
            self._show(context)
            return {'RUNNING_MODAL'}
        self._end(context)
        return self._finish(context, job, job.result)

    def _show(self, context):
        job = self._runner.job
        context.window_manager.progress_update(job.index)
        if context.workspace is not None:
            context.workspace.status_text_set(
                f"{self.bl_label}: {job.label}… ({job.index + 1}/{len(job.stages)}, Esc to cancel)")

    def _end(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)


class PLACE_OT_find_placement(_StagedOperator, bpy.types.Operator):
    """Find where the demonstrator should stand and show the ranked candidates in the viewport (animation is not touched)"""

    bl_idname = "place.find_placement"
    bl_label = "PLACE: Find Placement"
    bl_options = {'REGISTER', 'UNDO'}
    bake = False

    def _finish(self, context, job, run):
        planning.show_preview(context, run, context.scene.place.preview_rejected)
        res = run.result
        for m in run.messages:
            self.report({'WARNING'}, m)
        if not res.ok:
            msg = res.failure_summary()
            context.scene.place.last_report = msg
            self.report({'WARNING'}, msg + " (shown in red in the viewport)")
            return {'FINISHED'}
        b = res.best
        msg = (f"best placement ({b.position[0]:.2f}, {b.position[1]:.2f}) m facing "
               f"{math.degrees(b.heading):.0f}°, cost {b.cost:.3f}; {len(res.candidates)} valid, "
               f"{len(res.rejected)} rejected ({run.seconds * 1000:.0f} ms)")
        context.scene.place.last_report = msg
        self.report({'INFO'}, msg)
        return {'FINISHED'}


class PLACE_OT_plan_and_bake(_StagedOperator, bpy.types.Operator):
    """Plan the walk, the pointing gesture and the gaze, and bake them onto the demonstrator's own NLA track (replacing an earlier PLACE bake only)"""

    bl_idname = "place.plan_and_bake"
    bl_label = "PLACE: Plan and Bake"
    bl_options = {'REGISTER', 'UNDO'}

    def _finish(self, context, job, out):
        if out.warning:
            self.report({'WARNING'}, out.warning)
        self.report({'INFO'}, out.summary())
        return {'FINISHED'}


class PLACE_OT_save_bone_mapping(bpy.types.Operator):
    """Write the demonstrator's bone mapping (the chosen preset or the automatic guess) into a Text data-block to edit; the panel then uses that text"""

    bl_idname = "place.save_bone_mapping"
    bl_label = "PLACE: Save Bone Mapping"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        from ..core.retarget import RetargetError
        from .retarget import mapping_from_settings, store_mapping
        s = context.scene.place
        if s.armature is None or s.armature.type != 'ARMATURE':
            self.report({'ERROR'}, "no demonstrator: choose an armature in the PLACE panel")
            return {'CANCELLED'}
        try:
            mapping = mapping_from_settings(s.armature, s)
        except RetargetError as exc:
            self.report({'ERROR'}, f"bone mapping: {exc}")
            return {'CANCELLED'}
        text = store_mapping(mapping, f"PLACE mapping {s.armature.name}")
        s.bone_mapping, s.bone_mapping_text = 'TEXT', text
        self.report({'INFO'}, f"bone mapping ({mapping.name}, {len(mapping.pairs)} bones) written to "
                              f"text {text.name!r}; edit it there")
        return {'FINISHED'}


class PLACE_OT_clear(bpy.types.Operator):
    """Remove what PLACE created in this scene: the placement preview, the planned NLA tracks and actions, the gaze empties, the event markers"""

    bl_idname = "place.clear"
    bl_label = "PLACE: Clear"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        counts = planning.clear(context)
        context.scene.place.last_report = ""
        self.report({'INFO'}, f"removed {counts['preview']} preview objects, {counts['tracks']} "
                              f"tracks, {counts['actions']} actions, {counts['empties']} gaze empties, "
                              f"{counts['markers']} markers")
        return {'FINISHED'}


class PLACE_OT_add_observer(bpy.types.Operator):
    """Add another observer: the placement keeps every observer in view and the gaze addresses each one (the active object, if it is not yet an observer)"""

    bl_idname = "place.add_observer"
    bl_label = "PLACE: Add Observer"
    bl_options = {'REGISTER', 'UNDO'}

    def execute(self, context):
        s = context.scene.place
        item = s.observers.add()
        obj = context.active_object
        used = {s.observer, s.target, s.armature} | {i.object for i in s.observers}
        if obj is not None and obj not in used:
            item.object = obj
        s.observers_index = len(s.observers) - 1
        self.report({'INFO'}, f"observer {len(s.observers) + 1}: "
                              f"{item.object.name if item.object else 'choose who watches'}")
        return {'FINISHED'}


class PLACE_OT_remove_observer(bpy.types.Operator):
    """Remove the active entry of More Observers"""

    bl_idname = "place.remove_observer"
    bl_label = "PLACE: Remove Observer"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return len(context.scene.place.observers) > 0

    def execute(self, context):
        s = context.scene.place
        i = min(s.observers_index, len(s.observers) - 1)
        s.observers.remove(i)
        s.observers_index = max(0, min(i, len(s.observers) - 1))
        return {'FINISHED'}


class PLACE_OT_set_role(bpy.types.Operator):
    """Set the PLACE scene role of the selected objects, or of the active collection (its objects inherit it)"""

    bl_idname = "place.set_role"
    bl_label = "PLACE: Set Scene Role"
    bl_options = {'REGISTER', 'UNDO'}

    role: EnumProperty(name="Role", items=ROLE_ITEMS, default='OBSTACLE')
    opacity: FloatProperty(name="Opacity", default=1.0, min=0.0, max=1.0, subtype='FACTOR')
    target: EnumProperty(name="Apply To", default='SELECTED',
                         items=(('SELECTED', "Selected Objects", "The selected objects"),
                                ('COLLECTION', "Active Collection",
                                 "The active collection: its objects with an Automatic role inherit it")))

    def execute(self, context):
        if self.target == 'COLLECTION':
            coll = context.collection
            if coll is None or coll == context.scene.collection:
                self.report({'ERROR'}, "no active collection (the scene collection has no role)")
                return {'CANCELLED'}
            owners = [coll]
        else:
            owners = list(context.selected_objects)
            if not owners:
                self.report({'ERROR'}, "no objects selected")
                return {'CANCELLED'}
        for idb in owners:
            idb.place.role = self.role
            idb.place.opacity = self.opacity
        label = dict((k, n) for k, n, _ in ROLE_ITEMS)[self.role]
        what = f"collection {owners[0].name!r}" if self.target == 'COLLECTION' else f"{len(owners)} objects"
        self.report({'INFO'}, f"{what}: {label}" + (f", opacity {self.opacity:.2f}"
                                                    if self.role not in ('AUTO', 'IGNORE') else ""))
        return {'FINISHED'}


class PLACE_OT_import_scene_json(bpy.types.Operator, ImportHelper):
    """Import a PLACE SCENE.json file: meshes with their roles, target, observer and demonstrator"""

    bl_idname = "place.import_scene_json"
    bl_label = "PLACE: Import Scene JSON"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={'HIDDEN'})
    demonstrator: BoolProperty(name="Demonstrator", default=True,
                               description="Add the built-in character at the scene's start pose")

    def execute(self, context):
        from ..core.scene import scene_from_dict
        from .scene_build import build_scene
        try:
            with open(self.filepath, encoding="utf-8") as fh:
                data = json.load(fh)
            scene_from_dict(data)              # refuse what the planner would refuse
        except (OSError, ValueError) as exc:   # JSONDecodeError and SceneError are ValueErrors
            self.report({'ERROR'}, f"{os.path.basename(self.filepath)}: {exc}")
            return {'CANCELLED'}
        if context.mode != 'OBJECT':
            bpy.ops.object.mode_set(mode='OBJECT')
        name = os.path.splitext(os.path.basename(self.filepath))[0]
        built = build_scene(data, context, collection_name=name, demonstrator=self.demonstrator)
        self.report({'INFO'}, f"{name}: {len(built['objects'])} objects")
        return {'FINISHED'}


class PLACE_OT_import_library_from_actions(bpy.types.Operator, ExportHelper):
    """Turn the active armature's Actions into a PLACE motion library file (departures, arrivals, walk cycles, idle, short-range stepping)"""

    bl_idname = "place.import_library_from_actions"
    bl_label = "PLACE: Import Motion Library from Actions"
    bl_options = {'REGISTER', 'UNDO'}

    filename_ext = ".npz"
    filter_glob: StringProperty(default="*.npz", options={'HIDDEN'})
    source: EnumProperty(
        name="Actions", default='ALL',
        items=[('ALL', "All", "Every Action in the file that animates the armature's bones"),
               ('ACTIVE', "Active", "The armature's active Action only")])

    @classmethod
    def poll(cls, context):
        return context.active_object is not None and context.active_object.type == 'ARMATURE'

    def execute(self, context):
        from ..core.importer import MotionImportError
        from ..core.library import LibraryError
        from .library_import import armature_actions, import_actions
        obj = context.active_object
        if self.source == 'ACTIVE':
            active = obj.animation_data.action if obj.animation_data else None
            actions = [active] if active is not None else []
        else:
            actions = armature_actions(obj)
        lines = []
        try:
            result = import_actions(obj, actions, out_path=self.filepath, report=lines.append,
                                    scene=context.scene)
        except (MotionImportError, LibraryError, OSError) as exc:
            for line in lines:
                print(line)
            self.report({'ERROR'}, f"{obj.name}: {exc}; no library written")
            return {'CANCELLED'}
        for line in lines:              # the per-take report, in the console / Info editor
            print(line)
        counts = ", ".join(f"{v} {k}" for k, v in sorted(result.counts().items()))
        self.report({'INFO'}, f"{os.path.basename(result.written)}: {counts} from "
                              f"{len(actions)} action(s)" + (f"; {len(result.errors)} problem(s), see "
                                                             "the console" if result.errors else ""))
        return {'FINISHED'}


def _menu_import(self, context):
    self.layout.operator(PLACE_OT_import_bvh_demonstrator.bl_idname, text="PLACE Demonstrator (.bvh)")
    self.layout.operator(PLACE_OT_import_scene_json.bl_idname, text="PLACE Scene (.json)")


classes = (PLACE_OT_import_bvh_demonstrator, PLACE_OT_add_demonstrator, PLACE_OT_find_placement,
           PLACE_OT_plan_and_bake, PLACE_OT_save_bone_mapping, PLACE_OT_clear, PLACE_OT_add_observer,
           PLACE_OT_remove_observer, PLACE_OT_set_role,
           PLACE_OT_import_scene_json, PLACE_OT_import_library_from_actions)


@bpy.app.handlers.persistent
def _prepare_planner(*_):
    """Load the scene's motion library while the user looks at the file (interactive sessions
    only: a background run plans at once and gains nothing)."""
    if bpy.context.scene is not None:
        planning.prepare_in_background(bpy.context.scene.place)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    bpy.types.TOPBAR_MT_file_import.append(_menu_import)
    if not bpy.app.background:
        # Not in background runs: there a timer never fires, and one left registered
        # hung bpy 4.5's exit.
        bpy.app.handlers.load_post.append(_prepare_planner)
        # The file open when the extension is enabled: once Blender's start-up has finished.
        bpy.app.timers.register(_prepare_planner, first_interval=1.0)


def unregister():
    if bpy.app.timers.is_registered(_prepare_planner):
        bpy.app.timers.unregister(_prepare_planner)
    if _prepare_planner in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_prepare_planner)
    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
