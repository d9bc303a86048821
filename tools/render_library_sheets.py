"""Render a Workbench contact sheet per category of a motion library (default: the built-in one).

    python tools/render_library_sheets.py OUT_DIR [--library FILE] [--tiles 6]

One PNG per category, for the clips :func:`builtin_library.contact_sheet_selection`
picks (evenly spread originals plus one mirror image), each clip a row of frames.
Runs on the bpy module; for looking at the motion, not for tests.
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
from place_addon.core.builtin_library import DEFAULT_PATH, contact_sheet_selection  # noqa: E402
from place_addon.core.library import load_library  # noqa: E402


def stack_rows(paths, out):
    """Stack PNGs vertically (padding narrower rows) with Blender's image API."""
    rows = []
    for p in paths:
        img = bpy.data.images.load(p)
        w, h = img.size
        px = np.array(img.pixels[:], dtype=np.float32).reshape(h, w, 4)
        rows.append(px)
        bpy.data.images.remove(img)
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=1.0) for r in rows]
    sheet = np.concatenate(rows[::-1], axis=0)   # Blender images start at the bottom row
    img = bpy.data.images.new("sheet", width, sheet.shape[0], alpha=True)
    img.pixels.foreach_set(sheet.ravel())
    img.filepath_raw = out
    img.file_format = "PNG"
    img.save()
    bpy.data.images.remove(img)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--library", default=DEFAULT_PATH)
    ap.add_argument("--tiles", type=int, default=6)
    ap.add_argument("--per-category", type=int, default=4)
    args = ap.parse_args()
    os.makedirs(args.out_dir, exist_ok=True)
    lib = load_library(args.library)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    obj = create_armature(bpy.context, lib.skeleton, "demonstrator")
    for category, names in contact_sheet_selection(lib, args.per_category).items():
        parts = []
        for name in names:
            clip = lib.get(name).clip
            bake_clip(obj, clip, f"sheet_{name}", frame_start=1)
            n = clip.resample(30).n_frames
            frames = np.linspace(1, n, args.tiles).round().astype(int)
            part = os.path.join(args.out_dir, f".part_{name}.png")
            render_contact_sheet(obj, frames, part, columns=args.tiles, tile_height=240)
            parts.append(part)
        out = os.path.join(args.out_dir, f"{category.replace(':', '_')}.png")
        stack_rows(parts, out)
        for p in parts:
            os.remove(p)
        print(f"{category}: {', '.join(names)} -> {out}")


if __name__ == "__main__":
    main()
