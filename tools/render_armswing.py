"""Workbench contact sheets of the narrow-passage sample scene's gap crossing, with the arms
tucked in (``locomotion.armswing``) and without, seen from above.

    python tools/render_armswing.py OUT_PREFIX [--gap 0.6] [--tiles 4] [--view X Y Z]

Writes ``OUT_PREFIX_tucked.png`` and ``OUT_PREFIX_plain.png``: the same frames (the root
from 0.5 m before the wall's middle to 0.3 m past it), the divider walls in brick red.
Runs on the bpy module (no Blender GUI needed).  For looking at results, not for tests.
"""

import argparse
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from place_addon.blender.armature import create_armature  # noqa: E402
from place_addon.blender.bake import bake_clip  # noqa: E402
from place_addon.blender.render import render_contact_sheet  # noqa: E402
from place_addon.core import humanoid  # noqa: E402
from place_addon.core.library import load_library  # noqa: E402
from place_addon.core.locomotion import synthesis  # noqa: E402
from place_addon.core.locomotion.path import GridClearance  # noqa: E402
from place_addon.core.locomotion.pieces import LocomotionSet, leg_chains  # noqa: E402
from place_addon.core.navigation import nav_grid_for_scene, plan_path, straighten_narrow_passages  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402
from place_addon.core.scene_builders import narrow_passage_scene  # noqa: E402

LIBRARY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                       "place_addon", "data", "builtin_library.npz")


def walk(gap, tuck):
    lib = load_library(LIBRARY)
    locoset = LocomotionSet.from_library(lib, leg_chains(lib.skeleton, ("LeftFoot", "RightFoot")))
    scene = scene_from_dict(narrow_passage_scene(gap=gap))
    radius = humanoid.body_radius(lib.skeleton) + 0.03
    grid = nav_grid_for_scene(scene, body_radius=radius)
    start, goal = (2.0, 1.0, math.pi / 2), (4.5, 4.6, math.pi / 2)
    path = straighten_narrow_passages(grid, plan_path(grid, start[:2], goal[:2]))
    real = synthesis.tuck_arms
    if not tuck:
        synthesis.tuck_arms = lambda clip, ls, field, slack: clip
    try:
        res = synthesis.synthesize(locoset, path.points, start, goal, GridClearance(grid), radius)
    finally:
        synthesis.tuck_arms = real
    return scene, res.clip


def add_walls(scene_data, collection):
    for o in scene_data.objects:
        if o.walk != "block" or not o.name.startswith("divider"):
            continue
        mesh = bpy.data.meshes.new(o.name)
        mesh.from_pydata([tuple(v) for v in o.vertices], [], [tuple(int(i) for i in t) for t in o.triangles])
        mat = bpy.data.materials.new(o.name)
        mat.diffuse_color = (0.7, 0.25, 0.2, 1.0)
        mesh.materials.append(mat)
        obj = bpy.data.objects.new(o.name, mesh)
        collection.objects.link(obj)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_prefix")
    ap.add_argument("--gap", type=float, default=0.6)
    ap.add_argument("--tiles", type=int, default=4)
    ap.add_argument("--view", type=float, nargs=3, default=(0.0, -0.25, 1.0),
                    help="direction from the character towards the camera (default: from above)")
    args = ap.parse_args()
    frames = None
    for label, tuck in (("tucked", True), ("plain", False)):
        scene_data, clip = walk(args.gap, tuck)
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = int(round(clip.fps)), 1.0
        add_walls(scene_data, scene.collection)
        obj = create_armature(bpy.context, clip.skeleton, "demonstrator")
        _, _, strip = bake_clip(obj, clip, "walk", scene=scene)
        if frames is None:
            y = clip.root_translation[:, 1]
            inside = np.flatnonzero((y > 2.5) & (y < 3.3))
            frames = np.linspace(inside[0], inside[-1], args.tiles).round().astype(int)
        out = f"{args.out_prefix}_{label}.png"
        render_contact_sheet(obj, [int(strip.frame_start) + f for f in frames], out, scene=scene,
                             columns=args.tiles, view=args.view, trail=True)
        print(f"wrote {out}: frames {', '.join(map(str, frames))}")


if __name__ == "__main__":
    main()
