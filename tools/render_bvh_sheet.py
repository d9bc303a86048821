"""Render a Workbench contact sheet of a BVH file baked onto a PLACE armature.

    python tools/render_bvh_sheet.py FILE.bvh OUT.png [--tiles 8] [--columns 4] [--fps 30]
                                     [--view X Y Z] [--tile-height 360]

Runs on the bpy module (no Blender GUI needed).  For looking at results, not for tests.
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from place_addon.blender.armature import create_armature  # noqa: E402
from place_addon.blender.bake import bake_clip  # noqa: E402
from place_addon.blender.render import render_contact_sheet  # noqa: E402
from place_addon.core.bvh import read_bvh  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bvh")
    ap.add_argument("out")
    ap.add_argument("--tiles", type=int, default=8)
    ap.add_argument("--columns", type=int, default=4)
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--view", type=float, nargs=3, default=None,
                    help="direction from the character towards the camera (default: side view)")
    ap.add_argument("--tile-height", type=int, default=360)
    args = ap.parse_args()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = args.fps, 1.0
    clip = read_bvh(args.bvh)
    name = os.path.splitext(os.path.basename(args.bvh))[0]
    obj = create_armature(bpy.context, clip.skeleton, name)
    _, _, strip = bake_clip(obj, clip, name, scene=scene)
    frames = np.linspace(strip.frame_start, strip.frame_end, args.tiles).round().astype(int)
    render_contact_sheet(obj, frames, args.out, scene=scene, columns=args.columns,
                         tile_height=args.tile_height, view=args.view)
    print(f"wrote {args.out}: frames {', '.join(map(str, frames))}")


if __name__ == "__main__":
    main()
