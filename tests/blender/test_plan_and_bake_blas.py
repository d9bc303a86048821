"""Plan and Bake plans on one BLAS thread, and Blender's own numpy users keep theirs."""

import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender import planning  # noqa: E402
from place_addon.core import blas_threads, pipeline  # noqa: E402


def test_plan_and_bake_plans_on_one_blas_thread(living_room, monkeypatch):
    seen = []
    original = pipeline.Planner.plan

    def plan(self, *args, **kwargs):
        seen.append(blas_threads.blas_thread_counts())
        return original(self, *args, **kwargs)

    monkeypatch.setattr(pipeline.Planner, "plan", plan)
    before = blas_threads.blas_thread_counts()
    assert planning.plan_and_bake(bpy.context).demonstration.ok
    assert seen and all(n == 1 for n in seen[0])
    assert blas_threads.blas_thread_counts() == before       # Blender's own numpy users keep theirs
