"""Repeated plan-and-bakes in one session hold no memory from earlier jobs (issue 10's batch).

What leaked before (each job ~10 MB, 100 jobs ×2.95): every finished PlanJob was a
reference cycle (its stages were bound methods), so it and its scene model survived until
a full collection; and the core's obstacle-sphere cache, weakly keyed by the scene model,
held the model strongly in its value, so no model ever died and each kept its navigation
grids.  RSS itself is not asserted: the allocator moves it by up to ~10 % between jobs
that hold the same live data; ``bench/bench_batch.py`` measures it over 100 jobs.
"""

import gc
import weakref

import pytest

bpy = pytest.importorskip("bpy")

from place_addon.blender import planning  # noqa: E402


def _datablocks():
    d = bpy.data
    return {"actions": len(d.actions), "objects": len(d.objects), "meshes": len(d.meshes),
            "materials": len(d.materials), "collections": len(d.collections),
            "markers": len(bpy.context.scene.timeline_markers)}


def _bake():
    job = planning.PlanJob(bake=True)
    job.run(bpy.context)
    assert job.result.demonstration.ok, job.result.demonstration.reason
    return job


def test_repeated_bakes_free_evicted_models_and_leave_no_cycles(living_room, monkeypatch):
    monkeypatch.setattr(planning, "SCENE_MODELS", planning.SceneModelCache(size=1))
    observer = bpy.context.scene.place.observer
    _bake()                                   # first job: library, imports, first datablocks
    gc.collect()
    blocks = _datablocks()
    previous = None
    for i in range(3):
        observer.location.x += 0.1            # another task: a new model evicts the last one
        model = weakref.ref(_bake().model)
        if previous is not None:
            # Freed by reference counting alone, with its grids and obstacle spheres: nothing
            # (no cycle, no cache) still refers to a model the cache let go.
            assert previous() is None, f"job {i + 1}: the evicted scene model is still alive"
        previous = model
        assert gc.collect() == 0, f"job {i + 1} left reference cycles for the garbage collector"
        assert _datablocks() == blocks, f"job {i + 1} changed the datablocks a re-bake replaces"
