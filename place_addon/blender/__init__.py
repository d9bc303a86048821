"""Blender glue: turns core data into Blender data and back.  Holds no planning logic.

``register()`` / ``unregister()`` are called by the extension's top-level
``__init__.py``.  Submodules (armature, bake, render) can also be used directly
from scripts and tests without registering anything.
"""

from . import operators

_modules = (operators,)


def register():
    for m in _modules:
        m.register()


def unregister():
    for m in reversed(_modules):
        m.unregister()
