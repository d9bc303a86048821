"""What the planner's first plan would build lazily is built when the glue loads the library."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender import planning  # noqa: E402
from place_addon.core.locomotion import synthesis  # noqa: E402


def test_loading_the_library_builds_the_walk_tables_once(living_room):
    planner = planning.planner_for_settings(bpy.context.scene.place)
    tables = planner.locoset.__dict__.get("_end_tables", {})
    assert set(tables) == {"departures", "arrivals"}
    assert set(planner.locoset.__dict__.get("_families", {})) == {0, 1}
    assert set(planner.locoset.__dict__.get("_follow_limbs", {})) == {0, 1}     # the step search's
    first = planning.plan_and_bake(bpy.context).demonstration.clip
    # Built once: preparing again keeps the same tables, and the plan does not change.
    kept = dict(tables)
    synthesis.prepare(planner.locoset)
    assert all(planner.locoset.__dict__["_end_tables"][k] is v for k, v in kept.items())
    planning.SCENE_MODELS.clear()
    again = planning.plan_and_bake(bpy.context).demonstration.clip
    # Same plan to float noise (1e-9 m, 1e-9 in quaternion components): numpy's SIMD
    # reductions may round differently with the arrays' alignment, so not bit for bit.
    np.testing.assert_allclose(again.root_translation, first.root_translation, rtol=0, atol=1e-9)
    np.testing.assert_allclose(again.rotations, first.rotations, rtol=0, atol=1e-9)


def test_preparing_in_the_background_loads_the_planner_a_job_then_finds(registered, monkeypatch):
    from place_addon.core import pipeline
    monkeypatch.setattr(pipeline, "_PLANNERS", {})           # as in a new session
    settings = bpy.context.scene.place
    thread = planning.prepare_in_background(settings)
    assert thread is not None
    thread.join(120)
    assert not thread.is_alive()
    assert len(pipeline._PLANNERS) == 1
    prepared = next(iter(pipeline._PLANNERS.values()))
    assert "_end_tables" in prepared.locoset.__dict__
    assert planning.planner_for_settings(settings) is prepared


def test_nothing_is_prepared_for_a_missing_library_or_a_bvh_folder(registered, tmp_path):
    settings = bpy.context.scene.place
    settings.library_source = 'FILE'
    settings.library_path = str(tmp_path / "missing.npz")
    assert planning.prepare_in_background(settings) is None   # the job reports it, not a thread
    settings.library_source = 'BVH'
    settings.bvh_folder = str(tmp_path)
    assert planning.prepare_in_background(settings) is None   # imported only when a job asks
