"""Blender glue: turns core data into Blender data and back.  Holds no planning logic.

``register()`` / ``unregister()`` are called by the extension's top-level
``__init__.py``.  Submodules (armature, bake, render, scene_reader) can also be
used directly from scripts and tests; the ones that read ``Scene.place`` or
``Object.place`` need :mod:`.properties` registered.
"""

from . import cli, operators, properties, ui

_modules = (properties, operators, ui, cli)


def register():
    for m in _modules:
        m.register()


def unregister():
    for m in reversed(_modules):
        m.unregister()
