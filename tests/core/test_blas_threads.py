"""The planner plans and prepares on one BLAS thread, and gives the caller's count back."""
import os

import numpy as np
import pytest

from place_addon.core import blas_threads, pipeline
from place_addon.core.library import load_library
from place_addon.core.scene import load_scene

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                       "sample_scenes")


@pytest.fixture
def two_threads():
    """Every loaded OpenBLAS on two threads for the test (a two-core machine's default;
    set explicitly so the test means the same on a one-core runner), then back."""
    import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS too)
    libs = blas_threads._libs()
    assert libs, "the pinned numpy ships OpenBLAS: its thread functions must be found"
    before = [get() for get, _ in libs]
    for _, put in libs:
        put(2)
    yield [2] * len(libs)
    for (_, put), n in zip(libs, before):
        put(n)


def test_one_thread_inside_the_block_only(two_threads):
    with blas_threads.single_blas_thread():
        assert blas_threads.blas_thread_counts() == [1] * len(two_threads)
        with blas_threads.single_blas_thread():            # nested: still one thread
            assert blas_threads.blas_thread_counts() == [1] * len(two_threads)
        assert blas_threads.blas_thread_counts() == [1] * len(two_threads)
        a = np.random.default_rng(0).normal(size=(300, 300))
        np.testing.assert_allclose(a @ np.linalg.inv(a), np.eye(300), atol=1e-8)
    assert blas_threads.blas_thread_counts() == two_threads
    with pytest.raises(RuntimeError):                         # an error inside restores too
        with blas_threads.single_blas_thread():
            raise RuntimeError("planning failed")
    assert blas_threads.blas_thread_counts() == two_threads


def test_plan_and_prepare_run_on_one_thread(two_threads, monkeypatch):
    seen = {}

    def recording(name, fn):
        def wrapped(*args, **kwargs):
            seen.setdefault(name, blas_threads.blas_thread_counts())
            return fn(*args, **kwargs)
        return wrapped

    monkeypatch.setattr(pipeline, "prepare_locomotion", recording("prepare", pipeline.prepare_locomotion))
    monkeypatch.setattr(pipeline, "find_placements", recording("plan", pipeline.find_placements))
    planner = pipeline.Planner(load_library(pipeline.BUILTIN_LIBRARY))    # not prepared yet
    planner.prepare()
    assert blas_threads.blas_thread_counts() == two_threads
    demo = planner.plan(load_scene(os.path.join(SAMPLES, "living_room.json")))
    assert demo.ok, demo.reason
    assert seen == {"prepare": [1] * len(two_threads), "plan": [1] * len(two_threads)}
    assert blas_threads.blas_thread_counts() == two_threads   # the caller's own numpy keeps its threads
