"""The import operator, registered from the source tree (the packaged copy is tested separately)."""

import os

import pytest

bpy = pytest.importorskip("bpy")

from place_addon import blender  # noqa: E402


@pytest.fixture
def registered():
    blender.register()
    yield
    blender.unregister()


def test_import_bvh_as_demonstrator(registered, cmu_dir):
    path = os.path.join(cmu_dir, "131_01.bvh")
    assert bpy.ops.place.import_bvh_demonstrator(filepath=path, track_name="Walk") == {'FINISHED'}
    obj = bpy.context.view_layer.objects.active
    assert obj.name == "131_01" and obj.type == 'ARMATURE'
    assert [t.name for t in obj.animation_data.nla_tracks] == ["Walk"]
    assert bpy.data.objects["131_01_body"].parent == obj


def test_bad_file_is_reported_not_raised_as_traceback(registered, tmp_path):
    missing = str(tmp_path / "nope.bvh")
    with pytest.raises(RuntimeError, match="nope.bvh"):      # bpy.ops turns the ERROR report into this
        bpy.ops.place.import_bvh_demonstrator(filepath=missing)
    assert not [o for o in bpy.data.objects if o.type == 'ARMATURE']
