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
