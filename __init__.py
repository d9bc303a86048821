"""PLACE for Blender — Blender's entry point: register() and unregister(), nothing else.

The planner lives in ``place_addon.core`` (no bpy); the Blender glue in
``place_addon.blender``.  Imports are relative so the extension works under
whatever package name Blender installs it as (``bl_ext.<repo>.place_demonstrator``).
"""

from .place_addon import blender as _blender


def register():
    _blender.register()


def unregister():
    _blender.unregister()
