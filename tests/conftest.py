"""Shared test fixtures: repository paths and the real motion capture in ../shared/mocap."""

import os
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

# The preparation cache (core.prepcache) of a test run lives and dies with the run: tests
# neither read a developer's ~/.cache nor leave files there.
if "PLACE_CACHE_DIR" not in os.environ:
    import atexit
    import shutil
    import tempfile
    os.environ["PLACE_CACHE_DIR"] = tempfile.mkdtemp(prefix="place-test-cache-")
    atexit.register(shutil.rmtree, os.environ["PLACE_CACHE_DIR"], True)

MOCAP_CMU = os.path.join(os.path.dirname(REPO), "shared", "mocap", "cmu")


@pytest.fixture(scope="session")
def cmu_dir():
    if not os.path.isfile(os.path.join(MOCAP_CMU, "131_01.bvh")):
        pytest.skip(f"real motion capture not found at {MOCAP_CMU} (../shared/mocap/cmu beside the repository)")
    return MOCAP_CMU
