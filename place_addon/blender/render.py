"""Headless Workbench contact sheets: look at an animation without a GUI.

``render_contact_sheet(armature_obj, frames, filepath, ...) -> filepath`` renders
the given scene frames with one fixed orthographic camera that frames the
character over all of them (so each tile shows where the character is along its
trail), tiles them row by row into one PNG and burns the frame number into each
tile.  The camera, a floor plane and the root's floor trail are temporary: they
and every render setting touched are removed or restored afterwards.
"""

from __future__ import annotations

import math
import os
import tempfile

import bpy
import numpy as np
from mathutils import Matrix, Vector

from .bake import pose_bone_world_heads

__all__ = ["render_contact_sheet"]

_MARGIN = 0.25   # metres around the joints: the body mesh is thicker than its bones


class _Restore:
    """Remember attributes before changing them; put them back on exit."""

    def __init__(self):
        self._saved = []

    def set(self, owner, attr, value):
        self._saved.append((owner, attr, getattr(owner, attr)))
        setattr(owner, attr, value)

    def restore(self):
        for owner, attr, value in reversed(self._saved):
            setattr(owner, attr, value)


def _camera_basis(points, view):
    """Unit vectors (right, up, back) of a camera looking horizontally-ish at ``points``."""
    if view is None:
        xy = points[:, :2] - points[:, :2].mean(axis=0)
        travel = np.linalg.svd(xy, full_matrices=False)[2][0] if len(xy) > 2 else np.array([1.0, 0.0])
        back = np.array([-travel[1], travel[0], 0.0])        # perpendicular to the travel
        if back[1] > 0:                                      # prefer looking towards +Y
            back = -back
        back = back * math.cos(math.radians(8.0)) + np.array([0.0, 0.0, math.sin(math.radians(8.0))])
    else:
        back = np.asarray(view, dtype=float)
    back = back / np.linalg.norm(back)
    right = np.cross(np.array([0.0, 0.0, 1.0]), back)
    if np.linalg.norm(right) < 1e-6:          # looking straight down or up
        right = np.array([1.0, 0.0, 0.0])
    right = right / np.linalg.norm(right)
    up = np.cross(back, right)
    return right, up, back


def _unit2(v):
    return np.asarray(v, dtype=float) / max(float(np.linalg.norm(v)), 1e-12)


def _temp_mesh_object(name, verts, faces, colour, collection):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in verts], [], faces)
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = colour
    mesh.materials.append(mat)
    obj = bpy.data.objects.new(name, mesh)
    collection.objects.link(obj)
    return obj, mesh, mat


def _trail_geometry(root_xy, z, width=0.02):
    """A thin ribbon on the floor along ``root_xy`` (N,2)."""
    if len(root_xy) < 2:
        return np.zeros((0, 3)), []
    d = np.gradient(root_xy, axis=0)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9) * width
    left = np.column_stack([root_xy + n, np.full(len(root_xy), z)])
    right = np.column_stack([root_xy - n, np.full(len(root_xy), z)])
    verts = np.concatenate([left, right])
    N = len(root_xy)
    faces = [(i, i + 1, N + i + 1, N + i) for i in range(N - 1)]
    return verts, faces


def render_contact_sheet(armature_obj, frames, filepath, scene=None, columns=4, tile_height=360,
                         view=None, floor_z=0.0, trail=True):
    """Render ``frames`` of ``scene`` with Workbench into one tiled PNG at ``filepath``.

    ``view``: direction from the subject towards the camera; default: horizontal,
    perpendicular to the root's travel, slightly from above.
    """
    scene = scene if scene is not None else bpy.context.scene
    frames = [int(f) for f in frames]
    if not frames:
        raise ValueError("no frames to render")
    bone_names = [b.name for b in armature_obj.data.bones]
    root_name = next(b.name for b in armature_obj.data.bones if b.parent is None)
    every = range(min(frames), max(frames) + 1)
    positions = pose_bone_world_heads(armature_obj, frames, bone_names, scene)
    tails = pose_bone_world_heads(armature_obj, frames, bone_names, scene, tails=True)
    root_path = pose_bone_world_heads(armature_obj, list(every), [root_name], scene)[:, 0]
    pts = np.concatenate([positions.reshape(-1, 3), tails.reshape(-1, 3), root_path,
                          np.column_stack([root_path[:, :2], np.full(len(root_path), floor_z)])])
    right, up, back = _camera_basis(pts, view)
    u, v, w = pts @ right, pts @ up, pts @ back
    u0, u1 = u.min() - _MARGIN, u.max() + _MARGIN
    v0, v1 = v.min() - _MARGIN, v.max() + _MARGIN
    width, height = u1 - u0, v1 - v0
    tile_h = int(tile_height)
    tile_w = max(16, int(round(tile_h * width / height)))
    centre = right * (u0 + u1) / 2 + up * (v0 + v1) / 2 + back * (w.max() + 10.0)

    restore = _Restore()
    collection = scene.collection
    temp_ids = []
    tmpdir = tempfile.mkdtemp(prefix="place_sheet_")
    try:
        cam_data = bpy.data.cameras.new("PLACE_sheet_camera")
        cam_data.type = 'ORTHO'
        cam_data.ortho_scale = max(width, height)
        cam_data.clip_end = 1000.0
        cam = bpy.data.objects.new("PLACE_sheet_camera", cam_data)
        collection.objects.link(cam)
        temp_ids += [cam, cam_data]
        cam.matrix_world = Matrix((
            (right[0], up[0], back[0], centre[0]),
            (right[1], up[1], back[1], centre[1]),
            (right[2], up[2], back[2], centre[2]),
            (0.0, 0.0, 0.0, 1.0)))
        # Floor edges parallel to the image so the horizon is level.
        rh = _unit2(right[:2])
        bh = np.array([-rh[1], rh[0]])
        a, b = pts[:, :2] @ rh, pts[:, :2] @ bh
        floor = [tuple(rh * x + bh * y) + (floor_z,)
                 for x, y in ((a.min() - 5.0, b.min() - 5.0), (a.max() + 5.0, b.min() - 5.0),
                              (a.max() + 5.0, b.max() + 5.0), (a.min() - 5.0, b.max() + 5.0))]
        temp_ids += _temp_mesh_object("PLACE_sheet_floor", floor, [(0, 1, 2, 3)],
                                      (0.55, 0.57, 0.6, 1.0), collection)
        if trail:
            tv, tf = _trail_geometry(root_path[:, :2], floor_z + 0.002)
            if tf:
                temp_ids += _temp_mesh_object("PLACE_sheet_trail", tv, tf, (0.1, 0.1, 0.1, 1.0),
                                              collection)

        world = scene.world
        if world is None:
            world = bpy.data.worlds.new("PLACE_sheet_world")
            temp_ids.append(world)
            restore.set(scene, "world", world)
        restore.set(world, "color", (0.8, 0.82, 0.85))
        r = scene.render
        restore.set(scene, "camera", cam)
        restore.set(r, "engine", 'BLENDER_WORKBENCH')
        restore.set(r, "resolution_x", tile_w)
        restore.set(r, "resolution_y", tile_h)
        restore.set(r, "resolution_percentage", 100)
        restore.set(r, "pixel_aspect_x", 1.0)
        restore.set(r, "pixel_aspect_y", 1.0)
        restore.set(r, "film_transparent", False)
        restore.set(r, "use_stamp", True)
        for attr in ("use_stamp_date", "use_stamp_time", "use_stamp_render_time", "use_stamp_camera",
                     "use_stamp_lens", "use_stamp_scene", "use_stamp_filename", "use_stamp_memory",
                     "use_stamp_hostname", "use_stamp_marker", "use_stamp_frame_range",
                     "use_stamp_sequencer_strip", "use_stamp_note"):
            if hasattr(r, attr):
                restore.set(r, attr, False)
        restore.set(r, "use_stamp_frame", True)
        restore.set(r, "stamp_font_size", max(10, tile_h // 24))
        restore.set(r, "stamp_foreground", (1.0, 1.0, 1.0, 1.0))
        restore.set(r, "stamp_background", (0.0, 0.0, 0.0, 0.6))
        restore.set(r.image_settings, "file_format", 'PNG')
        restore.set(r.image_settings, "color_mode", 'RGB')
        restore.set(scene.view_settings, "view_transform", 'Standard')
        restore.set(scene.display.shading, "light", 'STUDIO')
        restore.set(scene.display.shading, "color_type", 'MATERIAL')
        restore.set(scene.display.shading, "show_shadows", True)
        restore.set(scene.display.shading, "show_cavity", False)
        restore.set(r, "filepath", os.path.join(tmpdir, "tile.png"))
        original_frame = scene.frame_current

        tiles = []
        for f in frames:
            scene.frame_set(f)
            bpy.ops.render.render(write_still=True)
            img = bpy.data.images.load(r.filepath, check_existing=False)
            px = np.empty(img.size[0] * img.size[1] * 4, dtype=np.float32)
            img.pixels.foreach_get(px)
            tiles.append(px.reshape(img.size[1], img.size[0], 4))
            bpy.data.images.remove(img)
        scene.frame_set(original_frame)
    finally:
        restore.restore()
        for idb in temp_ids:
            _remove_id(idb)
        for name in os.listdir(tmpdir):
            os.remove(os.path.join(tmpdir, name))
        os.rmdir(tmpdir)

    _write_sheet(tiles, columns, filepath)
    return filepath


def _remove_id(idb):
    collections = {bpy.types.Object: bpy.data.objects, bpy.types.Camera: bpy.data.cameras,
                   bpy.types.Mesh: bpy.data.meshes, bpy.types.Material: bpy.data.materials,
                   bpy.types.World: bpy.data.worlds}
    for kind, coll in collections.items():
        if isinstance(idb, kind):
            coll.remove(idb)
            return


def _write_sheet(tiles, columns, filepath):
    th, tw = tiles[0].shape[:2]
    columns = max(1, min(int(columns), len(tiles)))
    rows = math.ceil(len(tiles) / columns)
    gap = 4
    H, W = rows * th + (rows - 1) * gap, columns * tw + (columns - 1) * gap
    sheet = np.ones((H, W, 4), dtype=np.float32)
    for i, tile in enumerate(tiles):
        row, col = divmod(i, columns)
        # Blender images start at the bottom row: the first tile goes top-left.
        y0 = H - (row + 1) * th - row * gap
        x0 = col * (tw + gap)
        sheet[y0:y0 + th, x0:x0 + tw] = tile
    img = bpy.data.images.new("PLACE_contact_sheet", W, H, alpha=False)
    # Saved beside the target and renamed over it: a failed save never leaves half a PNG.
    path = os.path.abspath(filepath)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".png", dir=os.path.dirname(path))
    os.close(fd)
    try:
        img.pixels.foreach_set(sheet.ravel())
        img.filepath_raw = tmp
        img.file_format = 'PNG'
        img.save()
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    finally:
        bpy.data.images.remove(img)
