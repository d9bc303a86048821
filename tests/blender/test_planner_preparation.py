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
    first = planning.plan_and_bake(bpy.context).demonstration.clip
    # Built once: preparing again keeps the same tables, and the plan does not change.
    kept = dict(tables)
    synthesis.prepare(planner.locoset)
    assert all(planner.locoset.__dict__["_end_tables"][k] is v for k, v in kept.items())
    planning.SCENE_MODELS.clear()
    again = planning.plan_and_bake(bpy.context).demonstration.clip
    np.testing.assert_array_equal(again.root_translation, first.root_translation)
    np.testing.assert_array_equal(again.rotations, first.rotations)
