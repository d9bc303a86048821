"""Glue tests run on the ``bpy`` module; every test starts from an empty factory scene.

The repository path and the ``cmu_dir`` fixture (../shared/mocap/cmu) come from
``tests/conftest.py``.  Each module starts with ``pytest.importorskip("bpy")``
so that without Blender's module these tests skip with that reason.
"""

import os

import pytest

try:
    import bpy
except ImportError:   # core-only environment: the test modules skip themselves
    bpy = None


@pytest.fixture(autouse=True)
def factory_scene():
    if bpy is None:
        yield None
        return
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene
    if bpy.context.object is not None and bpy.context.object.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')


@pytest.fixture
def living_room(registered):
    """The living-room sample scene built in Blender, with PLACE's own demonstrator, at 30 fps."""
    from place_addon.blender.scene_build import build_scene
    from place_addon.core import scene_builders
    built = build_scene(scene_builders.living_room_scene())
    bpy.context.scene.render.fps = 30
    return built


@pytest.fixture(scope="session")
def library_cache_session(tmp_path_factory):
    return str(tmp_path_factory.mktemp("place_libraries"))


@pytest.fixture(autouse=True)
def library_cache(library_cache_session, monkeypatch):
    """Imported BVH libraries go to a folder of this test session, not the user's own."""
    if bpy is None:
        return None
    from place_addon.blender import planning
    monkeypatch.setattr(planning, "library_cache_dir", lambda: library_cache_session)
    return library_cache_session


@pytest.fixture(scope="session")
def cmu_131_01(cmu_dir):
    from place_addon.core.bvh import read_bvh
    return read_bvh(os.path.join(cmu_dir, "131_01.bvh"))


def _small_skeleton(rest_rotations=None):
    """Hips, spine, head with eyes (leaves without end sites) and two legs; Z up, facing -Y."""
    from place_addon.core.skeleton import Skeleton
    names = ["Hips", "Spine", "Head", "Head_End", "LeftEye", "RightEye",
             "LeftUpLeg", "LeftLeg", "LeftLeg_End", "RightUpLeg", "RightLeg", "RightLeg_End"]
    parents = [-1, 0, 1, 2, 2, 2, 0, 6, 7, 0, 9, 10]
    offsets = [[0, 0, 1.0], [0, 0, 0.3], [0, 0, 0.3], [0, 0, 0.2], [0.03, -0.08, 0.08],
               [-0.03, -0.08, 0.08], [0.1, 0, 0], [0, 0, -0.45], [0, 0, -0.45],
               [-0.1, 0, 0], [0, 0, -0.45], [0, 0, -0.45]]
    ends = [n.endswith("_End") for n in names]
    return Skeleton(names, parents, offsets, rest_rotations, ends)


@pytest.fixture
def small_skeleton():
    return _small_skeleton


@pytest.fixture
def registered():
    """The whole extension registered from the source tree (properties, operators, panels, CLI)."""
    from place_addon import blender
    blender.register()
    yield
    blender.unregister()


def _keys(fc):
    n = len(fc.keyframe_points)
    out = {}
    for attr in ("co", "handle_left", "handle_right"):
        buf = [0.0] * (2 * n)
        fc.keyframe_points.foreach_get(attr, buf)
        out[attr] = buf
    for attr in ("interpolation", "easing"):
        buf = [0] * n
        fc.keyframe_points.foreach_get(attr, buf)
        out[attr] = buf
    return {"path": fc.data_path, "index": fc.array_index, "group": fc.group.name if fc.group else "",
            "mute": fc.mute, "keys": out}


def animation_state() -> bytes:
    """Every action (slots, layers, strips, channelbags, F-curves, keys), every object's
    animation data and NLA, every scene's markers and frame range, and the ID names,
    serialised so that two states compare byte for byte."""
    import json
    bpy.context.view_layer.update()     # evaluated pose and matrices flushed first, as after any operator
    actions = []
    for act in sorted(bpy.data.actions, key=lambda a: a.name):
        layers = []
        for layer in act.layers:
            strips = []
            for st in layer.strips:
                bags = [{"slot": cb.slot_handle, "fcurves": [_keys(fc) for fc in cb.fcurves]}
                        for cb in st.channelbags]
                strips.append({"type": st.type, "channelbags": bags})
            layers.append({"name": layer.name, "strips": strips})
        actions.append({"name": act.name, "props": sorted(act.keys()),
                        "slots": [s.identifier for s in act.slots], "layers": layers,
                        "users": act.users, "fake_user": act.use_fake_user})
    objects = []
    for obj in sorted(bpy.data.objects, key=lambda o: o.name):
        adt = obj.animation_data
        entry = {"name": obj.name, "matrix": [list(r) for r in obj.matrix_world]}
        if adt is not None:
            entry["action"] = adt.action.name if adt.action else None
            entry["slot"] = adt.action_slot.identifier if adt.action_slot else None
            entry["tracks"] = [{"name": t.name, "mute": t.mute, "solo": t.is_solo, "strips": [
                {"name": s.name, "action": s.action.name if s.action else None,
                 "slot": s.action_slot.identifier if s.action_slot else None,
                 "start": s.frame_start, "end": s.frame_end, "blend": s.blend_type,
                 "extrapolation": s.extrapolation, "influence": s.influence, "mute": s.mute}
                for s in t.strips]} for t in adt.nla_tracks]
        if obj.pose is not None:
            entry["pose"] = [(pb.name, list(pb.rotation_quaternion), list(pb.location),
                              pb.rotation_mode) for pb in obj.pose.bones]
        objects.append(entry)
    scenes = [{"name": sc.name, "markers": sorted((m.name, m.frame) for m in sc.timeline_markers),
               "range": [sc.frame_start, sc.frame_end, sc.frame_current]} for sc in bpy.data.scenes]
    ids = {kind: sorted(getattr(bpy.data, kind).keys()) for kind in
           ("objects", "meshes", "materials", "collections", "actions", "armatures")}
    return json.dumps({"actions": actions, "objects": objects, "scenes": scenes, "ids": ids},
                      sort_keys=True).encode()


@pytest.fixture
def anim_state():
    return animation_state


def this_blender_platform() -> str:
    """The Blender platform name (``linux-x64`` ...) of the machine running the tests."""
    import platform
    import sys
    machine = platform.machine().lower()
    arch = {"x86_64": "x64", "amd64": "x64", "arm64": "arm64", "aarch64": "arm64"}.get(machine, machine)
    system = {"linux": "linux", "win32": "windows", "darwin": "macos"}.get(sys.platform, sys.platform)
    return f"{system}-{arch}"


@pytest.fixture(scope="session")
def built_package(tmp_path_factory):
    """This machine's extension package, built by tools/build_package.py as a release is.

    The pinned scipy wheels are downloaded into build/wheels/ on first use and reused after;
    a failed download fails the test with the build's message (nothing is skipped)."""
    import sys
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.path.insert(0, os.path.join(repo, "tools"))
    try:
        import build_package
    finally:
        sys.path.pop(0)
    out = tmp_path_factory.mktemp("dist")
    try:
        ((path, _),) = build_package.build([this_blender_platform()], output_dir=str(out))
    except build_package.BuildError as exc:
        pytest.fail(f"building the extension package failed: {exc}", pytrace=False)
    return path
