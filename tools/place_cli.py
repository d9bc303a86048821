"""Run the extension's headless command on the bpy module, as Blender's ``-c`` would.

    python tools/place_cli.py FILE.blend [place arguments ...]

is ``blender -b FILE.blend -c place [place arguments ...]`` for machines with the
``bpy`` module but no Blender executable: it opens the file, registers the
extension from this source tree and calls the registered command's function.
The exit status is the command's.
"""
import os
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import bpy  # noqa: E402

from place_addon import blender as place_blender  # noqa: E402
from place_addon.blender import cli  # noqa: E402


def main(argv):
    if not argv or not argv[0].endswith(".blend"):
        print("usage: python tools/place_cli.py FILE.blend [--target NAME --observer NAME ...]",
              file=sys.stderr)
        return 2
    if not os.path.isfile(argv[0]):
        print(f"place: {argv[0]}: no such file", file=sys.stderr)
        return 2
    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(argv[0]))
    place_blender.register()
    try:
        return cli.run(argv[1:])
    finally:
        place_blender.unregister()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
