"""Plan the living room onto users' rigs (Mixamo-style, a CMU BVH import) and render sheets.

    python tools/render_retarget_sheets.py [--out DIR] [--tiles 8]

For each rig: builds the living room, creates the rig as its tool would (the test
builders in tests/rig_builders.py), runs Plan and Bake (which retargets), gives the rig
a plain capsule body per bone (users' rigs carry their own meshes; these have none) and
writes ``DIR/retarget_<rig>.png``, the tiles spread from departure to the stroke and
after.  Prints the retarget report and the metrics measured on the rig.  Runs on the
bpy module; for looking at results, not for tests.
"""

import argparse
import math
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Matrix  # noqa: E402

import rig_builders as RB  # noqa: E402
from place_addon import blender  # noqa: E402
from place_addon.blender import planning  # noqa: E402
from place_addon.blender.armature import capsule  # noqa: E402
from place_addon.blender.render import render_contact_sheet  # noqa: E402
from place_addon.blender.retarget import evaluated_bones  # noqa: E402
from place_addon.blender.scene_build import build_scene  # noqa: E402
from place_addon.core import scene_builders  # noqa: E402
from place_addon.core.retarget import rig_metrics  # noqa: E402

CMU = os.path.join(os.path.dirname(ROOT), "shared", "mocap", "cmu", "131_01.bvh")


def capsule_body(rig):
    """One capsule per bone longer than 2 cm, rigidly skinned, so a render shows the rig."""
    verts, faces, groups = [], [], []
    mw = np.array(rig.matrix_world)
    for bone in rig.data.bones:
        M = mw @ np.array(bone.matrix_local)
        length = bone.length * np.linalg.norm(mw[:3, 0])
        if length < 0.02:
            continue
        r = min(0.05, 0.2 * length)
        v, f = capsule(0.0, length, r, r)
        R = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0)
        v = v @ R.T + M[:3, 3]
        faces += [tuple(i + len(verts) for i in face) for face in f]
        groups.append((bone.name, range(len(verts), len(verts) + len(v))))
        verts += v.tolist()
    mesh = bpy.data.meshes.new(rig.name + "_capsules")
    mesh.from_pydata(verts, [], faces)
    body = bpy.data.objects.new(rig.name + "_capsules", mesh)
    bpy.context.scene.collection.objects.link(body)
    for name, idx in groups:
        body.vertex_groups.new(name=name).add(list(idx), 1.0, 'REPLACE')
    body.modifiers.new("Armature", 'ARMATURE').object = rig
    return body


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "out"))
    ap.add_argument("--tiles", type=int, default=8)
    ap.add_argument("--side", action="store_true",
                    help="side view with the room hidden (to see the feet on the floor)")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    blender.register()
    for name, make in (("mixamo", RB.mixamo_armature), ("cmu_bvh", lambda s: RB.cmu_armature(CMU, s))):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        data = scene_builders.living_room_scene()
        built = build_scene(data, demonstrator=False)
        scene = bpy.context.scene
        scene.render.fps = 30
        d = data["demonstrator"]
        start = Matrix.Translation((d["position"][0], d["position"][1], 0.0)) @ \
            Matrix.Rotation(math.radians(float(d.get("heading_deg", 0.0))) + math.pi / 2, 4, 'Z')
        rig = make(start)
        scene.place.armature = rig
        out = planning.plan_and_bake(bpy.context)
        res, demo = out.retarget, out.demonstration
        step = demo.steps[0]
        frames = out.strip.frame_start + np.arange(demo.clip.n_frames)
        pos, rot = evaluated_bones(rig, frames, list(res.skeleton.names))
        m = rig_metrics(pos, rot, demo.clip.fps, res, step.metrics["stroke_frame"],
                        step.target.position, scene.place.observer.matrix_world.translation,
                        step.metrics["hand"], names=list(res.skeleton.names))
        print(name, "|", " | ".join(res.report.lines()))
        print(name, {k: round(v, 3) for k, v in m.items()})
        capsule_body(rig)
        stroke = int(out.strip.frame_start + step.metrics["stroke_frame"])
        tiles = np.unique(np.r_[np.linspace(out.strip.frame_start, out.strip.frame_end,
                                            args.tiles - 1).round().astype(int), stroke])
        path = os.path.join(args.out, f"retarget_{name}{'_side' if args.side else ''}.png")
        # From the front and 60° up, as the place command's preview: room walls do not hide it.
        view = (0.0, -math.cos(math.radians(60.0)), math.sin(math.radians(60.0)))
        if args.side:
            view = None
            for obj in built["collection"].objects:
                obj.hide_render = True
        render_contact_sheet(rig, sorted(tiles), path, scene=scene, view=view, columns=4)
        print(name, "sheet:", path, "stroke frame", stroke)
    blender.unregister()


if __name__ == "__main__":
    main()
