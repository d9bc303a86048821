"""Navigation grids by content: kept across bakes and sessions, never reused after an edit."""

import dataclasses
import json
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender import grid_cache, planning  # noqa: E402
from place_addon.core import prepcache  # noqa: E402
from place_addon.core.navigation import NavGrid, nav_grid_for_scene, reach_from  # noqa: E402
from place_addon.core.scene import load_scene  # noqa: E402

ARM_OBSTACLE = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                            "sample_scenes", "arm_obstacle.json")


def _same_grid(a, b):
    for f in dataclasses.fields(NavGrid):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "outline":
            assert vars(x).keys() == vars(y).keys()
            for k, v in vars(x).items():
                w = vars(y)[k]
                if isinstance(v, list):
                    assert all(np.array_equal(p, q) for p, q in zip(v, w)) and len(v) == len(w), k
                else:
                    assert np.array_equal(v, w), k
        elif f.name == "coarse_graph":
            assert x.shape == y.shape and (x != y).nnz == 0
        else:
            assert type(x) is type(y) and np.array_equal(x, y), f.name


def test_a_grid_read_back_from_disk_answers_as_the_built_one(tmp_path, monkeypatch):
    monkeypatch.setenv("PLACE_CACHE_DIR", str(tmp_path))
    scene = load_scene(ARM_OBSTACLE)
    built = nav_grid_for_scene(scene, 0.33, 0.05)
    prepcache.save("nav-grid", "k", grid_cache.grid_to_arrays(built))
    loaded = grid_cache.grid_from_arrays(prepcache.load("nav-grid", "k"))
    assert loaded is not None
    _same_grid(built, loaded)
    rng = np.random.default_rng(3)
    pts = rng.uniform(built.origin, built.origin + np.array(built.shape[::-1]) * built.cell, (400, 2))
    np.testing.assert_array_equal(built.point_clearance(pts), loaded.point_clearance(pts))
    np.testing.assert_array_equal(built.segments_clear(pts[:200], pts[200:]),
                                  loaded.segments_clear(pts[:200], pts[200:]))
    start = scene.demonstrator.position
    a, b = reach_from(built, start), reach_from(loaded, start)
    np.testing.assert_array_equal(a.query(pts).length, b.query(pts).length)
    goal = pts[np.argmax(a.query(pts).reachable)]
    np.testing.assert_array_equal(a.path_to(goal).points, b.path_to(goal).points)


def test_arrays_that_do_not_fit_the_current_grid_are_a_miss():
    scene = load_scene(ARM_OBSTACLE)
    arrays = grid_cache.grid_to_arrays(nav_grid_for_scene(scene, 0.33, 0.05))
    fewer = {k: v for k, v in arrays.items() if k != "clearance"}   # a field's array missing
    assert grid_cache.grid_from_arrays(fewer) is None
    manifest = json.loads(str(arrays["manifest"]))
    manifest["renamed_field"] = manifest.pop("free")                 # another NavGrid version
    assert grid_cache.grid_from_arrays({**arrays, "manifest": np.array(json.dumps(manifest))}) is None


def _plan():
    before = (grid_cache.GRIDS.hits, grid_cache.GRIDS.loads, grid_cache.GRIDS.builds)
    out = planning.plan_and_bake(bpy.context)
    after = (grid_cache.GRIDS.hits, grid_cache.GRIDS.loads, grid_cache.GRIDS.builds)
    return out, dict(zip(("hits", "loads", "builds"), np.subtract(after, before)))


def test_plan_and_bake_reads_the_grid_back_until_the_walking_geometry_changes(living_room, tmp_path,
                                                                              monkeypatch):
    planning.planner_for_settings(bpy.context.scene.place)      # the library's preparation first
    monkeypatch.setenv("PLACE_CACHE_DIR", str(tmp_path))          # then grids in a folder of their own
    planning.SCENE_MODELS.clear()
    grid_cache.GRIDS.clear()
    first, n = _plan()
    assert n["builds"] >= 1 and n["loads"] == 0
    root = first.demonstration.clip.root_translation.copy()

    # A new session: nothing in memory, the grid comes from disk and plans the same walk.
    planning.SCENE_MODELS.clear()
    grid_cache.GRIDS.clear()
    again, n = _plan()
    assert n["builds"] == 0 and n["loads"] >= 1
    np.testing.assert_array_equal(again.demonstration.clip.root_translation, root)

    # The observer moves inside the room: a new model, the same geometry and floor rectangle.
    bpy.context.scene.place.observer.location.x += 0.1
    _, n = _plan()
    assert n["builds"] == 0 and n["loads"] == 0 and n["hits"] >= 1

    # The sofa moves: another footprint, so the grid is built again, never read.
    bpy.data.objects["sofa"].location.x += 0.3
    planning.SCENE_MODELS.clear()
    grid_cache.GRIDS.clear()
    _, n = _plan()
    assert n["builds"] >= 1 and n["loads"] == 0


def test_scene_models_not_read_from_blender_get_the_core_grid():
    scene = load_scene(ARM_OBSTACLE)
    builds = grid_cache.GRIDS.builds
    grid = grid_cache.GRIDS.grid(scene, 0.33, 0.05)
    assert grid_cache.GRIDS.builds == builds                       # not cached: no key for it
    _same_grid(grid, nav_grid_for_scene(scene, 0.33, 0.05))
