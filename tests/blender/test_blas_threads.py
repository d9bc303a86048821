"""The planner runs on one BLAS thread, and only while it plans."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender import blas_threads, planning  # noqa: E402
from place_addon.core import pipeline  # noqa: E402


def test_numpys_openblas_is_found_and_set_to_one_thread_inside_the_block_only():
    import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS too)
    before = blas_threads.blas_thread_counts()
    assert before, "the pinned numpy ships OpenBLAS: its thread functions must be found"
    with blas_threads.single_blas_thread():
        assert blas_threads.blas_thread_counts() == [1] * len(before)
        with blas_threads.single_blas_thread():            # nested: still one thread
            assert blas_threads.blas_thread_counts() == [1] * len(before)
        assert blas_threads.blas_thread_counts() == [1] * len(before)
        a = np.random.default_rng(0).normal(size=(300, 300))
        np.testing.assert_allclose(a @ np.linalg.inv(a), np.eye(300), atol=1e-8)
    assert blas_threads.blas_thread_counts() == before
    with pytest.raises(RuntimeError):                         # an error inside restores too
        with blas_threads.single_blas_thread():
            raise RuntimeError("planning failed")
    assert blas_threads.blas_thread_counts() == before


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
