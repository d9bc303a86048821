"""Workbench contact sheet: one fixed camera, tiles in order, scene left as it was."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender.armature import create_armature  # noqa: E402
from place_addon.blender.bake import bake_clip  # noqa: E402
from place_addon.blender.render import render_contact_sheet  # noqa: E402


def _left_side_mask(px):
    """Pixels of the body's left-side material (blue): the character is there."""
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return (b > r + 0.2) & (b > g + 0.1)


def test_contact_sheet_of_a_walk(cmu_131_01, tmp_path):
    scene = bpy.context.scene
    scene.render.fps = 24
    obj = create_armature(bpy.context, cmu_131_01.skeleton, "Demo")
    _, _, strip = bake_clip(obj, cmu_131_01, "walk")
    kinds = ("objects", "meshes", "cameras", "materials", "worlds")
    counts = {k: len(getattr(bpy.data, k)) for k in kinds}
    engine, camera, res = scene.render.engine, scene.camera, scene.render.resolution_y
    out = tmp_path / "sheet.png"
    frames = [int(strip.frame_start), int(strip.frame_end)]
    render_contact_sheet(obj, frames, str(out), columns=2, tile_height=120)

    assert {k: len(getattr(bpy.data, k)) for k in kinds} == counts      # temporary data removed
    assert [i.type for i in bpy.data.images] == ['RENDER_RESULT']         # Blender's own, not ours
    assert (scene.render.engine, scene.camera, scene.render.resolution_y) == (engine, camera, res)
    assert scene.frame_current == 1

    img = bpy.data.images.load(str(out))
    w, h = img.size
    px = np.empty(w * h * 4, dtype=np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(h, w, 4)[::-1]            # top row first
    assert h == 120
    tile_w = (w - 4) // 2
    tiles = [px[:, :tile_w], px[:, tile_w + 4:]]
    centres = []
    for tile in tiles:
        mask = _left_side_mask(tile)
        assert mask.sum() > 30, "character not visible in a tile"
        ys, xs = np.nonzero(mask)
        assert ys.min() > 2 and ys.max() < h - 2, "character cut off at the top or bottom"
        centres.append(xs.mean() / tile_w)
    # 131_01 walks about 2.6 m: with one fixed camera the character moves across the tile.
    assert abs(centres[0] - centres[1]) > 0.3
