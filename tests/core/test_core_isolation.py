"""Core runs in a plain Python process: no bpy, no mathutils, only numpy and scipy."""

import os
import pkgutil
import subprocess
import sys

import place_addon.core as core

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# A meta-path finder that makes bpy and mathutils unimportable, as in a Python
# that has never seen Blender; then every core module is imported.
PROBE = r"""
import importlib, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('bpy', 'mathutils', 'bmesh', 'gpu', 'bl_math'):
            raise ImportError(f'{name} is blocked: core must not need it')
sys.meta_path.insert(0, Block())
for mod in sys.argv[1:]:
    importlib.import_module(mod)
leaked = sorted(m for m in sys.modules if m.split('.')[0] in ('bpy', 'mathutils'))
assert not leaked, leaked
print(len(sys.argv) - 1)
"""


def core_modules():
    return sorted(m.name for m in pkgutil.walk_packages(core.__path__, prefix="place_addon.core.")
                  if not m.name.rsplit(".", 1)[-1].startswith("_"))


def test_every_core_module_imports_without_bpy_or_mathutils():
    modules = core_modules()
    assert "place_addon.core.bvh" in modules and "place_addon.core.clip" in modules
    result = subprocess.run([sys.executable, "-c", PROBE, *modules], cwd=REPO,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str(len(modules))
