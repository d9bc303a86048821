"""Write the .blend sample scenes of this folder from the same builders as the JSON ones.

    .venv/py311-bpy45/bin/python sample_scenes/build_blend_scenes.py [NAME ...]

Each scene (``core.scene_builders``) becomes a .blend with the meshes and their
PLACE roles, the target (with its exact point), the observer (an empty at the
eye), the built-in demonstrator at the start pose, a camera and a sun, and the
PLACE panel filled in — so ``blender -b living_room.blend -c place --target fax
--observer viewer --output out.blend`` bakes it, and reading it back gives the
JSON scene (tests/blender/test_scene_reader.py checks this).

living_room       sofa observer, coffee table with a fax, house plant (Fig. 1, 2)
table_objects     the living room with a cup and a book on the table (Fig. 18, 19)
arm_obstacle      a lamp beside the target that the pointing arm must avoid (Fig. 20)
narrow_passage    a wall with a 0.6 m gap between start and table (Fig. 12)
short_range       the start is 0.6 m from the placement: stepping, no walk (Fig. 13)
"""
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import bpy  # noqa: E402
from mathutils import Vector  # noqa: E402

from place_addon import blender as place_blender  # noqa: E402
from place_addon.core import scene_builders  # noqa: E402
from place_addon.blender.scene_build import build_scene  # noqa: E402

SCENES = scene_builders.SAMPLE_SCENES


def _camera_and_light(data, scene):
    xs = [v[0] for o in data["objects"] for v in o["vertices"]]
    ys = [v[1] for o in data["objects"] for v in o["vertices"]]
    centre = Vector(((min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2, 0.8))
    size = max(max(xs) - min(xs), max(ys) - min(ys))
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location = centre + Vector((0.0, -0.75 * size, 0.85 * size))
    cam.rotation_euler = (centre - cam.location).to_track_quat('-Z', 'Y').to_euler()
    cam.data.lens = 28
    scene.collection.objects.link(cam)
    scene.camera = cam
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    sun.rotation_euler = (0.6, 0.2, 0.4)
    scene.collection.objects.link(sun)


def build(name, folder=HERE):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    scene.frame_start, scene.frame_end = 1, 300
    data = SCENES[name]()
    build_scene(data, bpy.context, collection_name=name)
    _camera_and_light(data, scene)
    path = os.path.join(folder, name + ".blend")
    bpy.ops.wm.save_as_mainfile(filepath=path, compress=True)
    return path


def main(names):
    place_blender.register()
    try:
        for name in names or SCENES:
            path = build(name)
            print(f"wrote {path}: {os.path.getsize(path) / 1024:.0f} KiB")
    finally:
        place_blender.unregister()


if __name__ == "__main__":
    main(sys.argv[1:])
