"""Headless render of the Fig. 20-style case: pointing past a floor lamp, before and after
collision avoidance in blending space.

    /tmp/probe311/bin/python sample_scenes/render_fig20.py [--out /tmp]

Runs on the ``bpy`` module (Blender 4.5).  Builds the lamp of
``sample_scenes/fig20_lamp.py`` as meshes and a red marker at the target, synthesizes
the right-hand pointing action twice (``avoid=False`` and ``avoid=True``), bakes each
onto its own armature with a body mesh, and renders Workbench contact sheets of the
frames where the arm passes the lamp (rise, stroke, retraction) from two views, plus
stills at the stroke with both fingertip paths (red: without avoidance, green: with).  Writes

    <out>/fig20_before_side.png   <out>/fig20_after_side.png
    <out>/fig20_before_top.png    <out>/fig20_after_top.png
    <out>/fig20_paths_front.png   <out>/fig20_paths_top.png

and prints the clearances measured on the baked clips.
"""
import argparse
import os
import sys

import bpy
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from place_addon.blender.armature import create_armature  # noqa: E402
from place_addon.blender.bake import bake_clip  # noqa: E402
from place_addon.blender.render import render_contact_sheet  # noqa: E402
from place_addon.core.action import BlendedAction  # noqa: E402
from place_addon.core.builtin_library import load_builtin_library  # noqa: E402
from place_addon.core.scene import scene_from_dict  # noqa: E402
from sample_scenes import fig20_lamp  # noqa: E402

VIEWS = {"side": (-1.0, -0.55, 0.45),     # from the character's right-front, a little above
         "top": (-0.35, 0.25, 1.0)}       # from above, behind the right shoulder


def _mesh_object(name, verts, faces, colour):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in verts], [], [tuple(map(int, f)) for f in faces])
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = colour
    mesh.materials.append(mat)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _tube(points, radius=0.008, sides=8):
    """Vertices and quad faces of a thin tube along a polyline (N, 3)."""
    points = np.asarray(points, float)
    d = np.gradient(points, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    ref = np.where(np.abs(d[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(d, ref)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    v = np.cross(d, u)
    ang = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    ring = np.cos(ang)[None, :, None] * u[:, None] + np.sin(ang)[None, :, None] * v[:, None]
    verts = (points[:, None] + radius * ring).reshape(-1, 3)
    faces = [(i * sides + k, i * sides + (k + 1) % sides, (i + 1) * sides + (k + 1) % sides,
              (i + 1) * sides + k) for i in range(len(points) - 1) for k in range(sides)]
    return verts, faces


def _uv_sphere(centre, radius, rings=8, segs=12):
    th = np.linspace(0, np.pi, rings + 1)
    ph = np.linspace(0, 2 * np.pi, segs, endpoint=False)
    verts = [(centre[0] + radius * np.sin(t) * np.cos(p), centre[1] + radius * np.sin(t) * np.sin(p),
              centre[2] + radius * np.cos(t)) for t in th for p in ph]
    faces = [(r * segs + k, r * segs + (k + 1) % segs, (r + 1) * segs + (k + 1) % segs, (r + 1) * segs + k)
             for r in range(rings) for k in range(segs)]
    return verts, faces


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp")
    args = ap.parse_args(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:])

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = 30
    scene.frame_start = 1

    data = fig20_lamp.scene_dict()
    model = scene_from_dict(data)
    for o in data["objects"]:
        _mesh_object(o["name"], o["vertices"], o["triangles"], (0.93, 0.80, 0.35, 1.0))
    sv, sf = _uv_sphere(fig20_lamp.TARGET, 0.04)
    _mesh_object("target", sv, sf, (0.85, 0.1, 0.1, 1.0))

    act = BlendedAction.from_library(load_builtin_library(), hand="right")
    stance, target = fig20_lamp.stance(), np.array(fig20_lamp.TARGET)
    results = {"before": act.synthesize(stance, target, model, avoid=False),
               "after": act.synthesize(stance, target, model)}
    r = results["after"]
    print(f"before: clearance {results['before'].clearance_before * 100:.1f} cm (penetration), "
          f"after: {r.min_clearance * 100:.1f} cm, stroke error {r.residual_deg:.3f}°, "
          f"deformation {r.deformation * 100:.1f} cm, {r.adjusted_frames} adjustments, "
          f"{r.mesh_checks} mesh checks, feasible {r.feasible}")

    sk = r.clip.skeleton
    tip = sk.index("RightHandIndexTip")
    # Frames where the arm passes the lamp on the way up and down, and the stroke.
    s, e = r.stroke_frame, act.clusters["right"].stroke_end_frame
    frames = [8, 11, 14, 17, s, e + 3, e + 6, e + 9]
    rigs = {}
    for key, res in results.items():
        arm = create_armature(bpy.context, sk, f"fig20_{key}")
        bake_clip(arm, res.clip, f"fig20_{key}", scene=scene)
        rigs[key] = arm
    written = []
    for key, arm in rigs.items():
        # Only this armature (and its body) visible while its sheet renders.
        for other_key, other in rigs.items():
            hidden = other_key != key
            other.hide_render = hidden
            for child in other.children:
                child.hide_render = hidden
        for view_name, view in VIEWS.items():
            path = os.path.join(args.out, f"fig20_{key}_{view_name}.png")
            render_contact_sheet(arm, [scene.frame_start + f for f in frames], path, scene=scene,
                                 columns=4, tile_height=360, view=view, trail=False)
            written.append(path)

    # Both fingertip paths on one still, at the stroke, with the avoided body shown.
    for key, colour in (("before", (0.9, 0.15, 0.1, 1.0)), ("after", (0.1, 0.7, 0.2, 1.0))):
        pos, _ = results[key].clip.fk()
        tv, tf = _tube(pos[:, tip])
        _mesh_object(f"tip_path_{key}", tv, tf, colour)
    for other_key, other in rigs.items():
        hidden = other_key != "after"
        other.hide_render = hidden
        for child in other.children:
            child.hide_render = hidden
    for view_name, view in (("front", (0.55, -1.0, 0.35)), ("top", (-0.1, 0.05, 1.0))):
        path = os.path.join(args.out, f"fig20_paths_{view_name}.png")
        render_contact_sheet(rigs["after"], [scene.frame_start + s], path, scene=scene, columns=1,
                             tile_height=600, view=view, trail=False)
        written.append(path)
    for p in written:
        print(p)


if __name__ == "__main__":
    main()
