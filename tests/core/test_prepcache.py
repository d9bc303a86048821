"""Disk cache of library-derived preparation (prepcache) and the action clusters it serves."""
import os

import numpy as np
import pytest

from place_addon.core import action, prepcache
from place_addon.core.builtin_library import load_builtin_library


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("PLACE_CACHE_DIR", str(d))
    return d


def test_save_load_round_trip_and_keys(cache):
    a = {"x": np.arange(6.0).reshape(2, 3), "y": np.array([1, 2], np.int64)}
    key = prepcache.digest("kind", a["x"], 3)
    assert prepcache.load("thing", key) is None
    prepcache.save("thing", key, a)
    got = prepcache.load("thing", key)
    assert set(got) == {"x", "y"} and np.array_equal(got["x"], a["x"]) and np.array_equal(got["y"], a["y"])
    # Nothing but the file itself is left behind (the temporary file was renamed).
    assert [p.name for p in cache.iterdir()] == [f"thing-{key}.arrays"]
    # The key changes with any part: data, shape, dtype, order.
    assert len({prepcache.digest(a["x"]), prepcache.digest(a["x"].reshape(3, 2)),
                prepcache.digest(a["x"].astype(np.float32)), prepcache.digest(1, 2),
                prepcache.digest(2, 1), prepcache.digest(a["x"] + 1e-12)}) == 6


def test_unreadable_file_is_a_miss_and_off_switch(cache, monkeypatch):
    key = prepcache.digest("k")
    cache.mkdir()
    (cache / f"thing-{key}.arrays").write_bytes(b"not a cache file")
    assert prepcache.load("thing", key) is None
    monkeypatch.setenv("PLACE_CACHE_DIR", "off")
    prepcache.save("thing", "other", {"x": np.zeros(1)})
    assert prepcache.load("thing", "other") is None
    assert sorted(p.name for p in cache.iterdir()) == [f"thing-{key}.arrays"]


def test_unwritable_cache_folder_does_not_fail(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the folder should be")
    monkeypatch.setenv("PLACE_CACHE_DIR", str(blocker / "sub"))
    prepcache.save("thing", "k", {"x": np.zeros(1)})          # no exception
    assert prepcache.load("thing", "k") is None


def test_cached_action_clusters_equal_built_ones(cache, monkeypatch):
    lib = load_builtin_library()
    built = action.clusters_from_library(lib)                      # builds and writes the cache
    files = list(cache.iterdir())
    assert len(files) == 1 and files[0].name.startswith("action-clusters-")
    calls = []
    original = action.Clip.sample
    monkeypatch.setattr(action.Clip, "sample", lambda self, t: calls.append(1) or original(self, t))
    cached = action.clusters_from_library(lib)
    assert not calls, "a cache hit must not run the time alignment again"
    for h in ("right", "left"):
        a, b = built[h], cached[h]
        assert a.names == b.names and a.metas == b.metas and a.n_frames == b.n_frames
        assert np.array_equal(a.rotations, b.rotations) and np.array_equal(a.root, b.root)
        assert np.array_equal(a.stroke_tip, b.stroke_tip) and a.reach == b.reach
    # Another category or other roles are other keys: the touch clusters are built, not read.
    if lib.category("action:touch"):
        action.clusters_from_library(lib, "action:touch")
        assert len(list(cache.iterdir())) == 2


def test_cache_with_wrong_shapes_is_rebuilt(cache):
    lib = load_builtin_library()
    built = action.clusters_from_library(lib)
    (path,) = list(cache.iterdir())
    key = path.name[len("action-clusters-"):].split(".")[0]
    prepcache.save("action-clusters", key, {
        "right_rotations": np.zeros((1, 2, 3, 4)), "right_root": np.zeros((1, 2, 3)),
        "left_rotations": np.zeros((1, 2, 3, 4)), "left_root": np.zeros((1, 2, 3))})
    assert os.path.getsize(path) < 10_000
    again = action.clusters_from_library(lib)
    assert np.array_equal(again["right"].rotations, built["right"].rotations)
    assert os.path.getsize(path) > 10_000        # rewritten with the real alignment


def test_only_the_newest_files_of_a_kind_are_kept(cache):
    for i in range(prepcache.KEEP_PER_KIND + 3):
        prepcache.save("thing", f"k{i}", {"x": np.full(1, i)})
        os.utime(cache / f"thing-k{i}.arrays", (1000 + i, 1000 + i))   # distinct, increasing ages
    prepcache.save("other", "k", {"x": np.zeros(1)})
    names = sorted(p.name for p in cache.iterdir())
    kept = [f"thing-k{i}.arrays" for i in range(3, prepcache.KEEP_PER_KIND + 3)]
    assert names == sorted(kept + ["other-k.arrays"])
    assert prepcache.load("thing", f"k{prepcache.KEEP_PER_KIND + 2}")["x"][0] == prepcache.KEEP_PER_KIND + 2


def test_host_folder_is_used_unless_the_environment_says_otherwise(tmp_path, monkeypatch):
    monkeypatch.delenv("PLACE_CACHE_DIR", raising=False)
    monkeypatch.setattr(prepcache, "_host_dir", None)
    prepcache.set_default_dir(str(tmp_path / "host"))
    assert prepcache.cache_dir() == str(tmp_path / "host")
    monkeypatch.setenv("PLACE_CACHE_DIR", str(tmp_path / "env"))
    assert prepcache.cache_dir() == str(tmp_path / "env")
    monkeypatch.setenv("PLACE_CACHE_DIR", "off")
    assert prepcache.cache_dir() is None


def test_every_kind_of_plain_array_reads_back_exactly_and_writable(cache):
    a = {"scalar": np.array(0.25), "count": np.int64(7), "text": np.array('{"json": "manifest"}'),
         "names": np.array(["walk", "turn_left"]), "mask": np.array([[True, False]]),
         "complex": np.array([1 + 2j, -3j]), "empty": np.zeros((0, 3)),
         "transposed": np.arange(12.0).reshape(3, 4).T, "big_endian": np.arange(3, dtype=">i4")}
    prepcache.save("thing", "k", a)
    got = prepcache.load("thing", "k")
    assert list(got) == list(a)
    for name, want in a.items():
        want = np.asarray(want)
        assert got[name].dtype == want.dtype and got[name].shape == want.shape, name
        assert np.array_equal(got[name], want), name
        assert got[name].flags.writeable and got[name].flags.aligned, name
    got["transposed"][0, 0] = 5.0             # a reader may work in place on what it loaded
    assert prepcache.load("thing", "k")["transposed"][0, 0] == 0.0


@pytest.mark.parametrize("damage", ["one byte short", "one byte more", "object dtype", "wrong size in header",
                                    "empty file"])
def test_a_file_that_does_not_match_its_header_is_a_miss(cache, damage):
    prepcache.save("thing", "k", {"x": np.arange(10.0), "y": np.arange(3)})
    path = cache / "thing-k.arrays"
    data = path.read_bytes()
    if damage == "one byte short":
        data = data[:-1]
    elif damage == "one byte more":
        data = data + b"\0"
    elif damage == "object dtype":          # same length: the header says objects
        data = data.replace(b'"<f8"', b'"|O8"', 1)
    elif damage == "wrong size in header":
        data = data.replace(b"80]", b"88]", 1)      # x's size: 10 float64 = 80 bytes
    else:
        data = b""
    assert data != path.read_bytes()
    path.write_bytes(data)
    assert prepcache.load("thing", "k") is None


def test_arrays_of_objects_are_not_saved(cache):
    prepcache.save("thing", "k", {"x": np.zeros(2), "objects": np.array([{"a": 1}, None], dtype=object)})
    assert prepcache.load("thing", "k") is None
    assert not cache.exists() or not list(cache.iterdir())


def test_saving_removes_the_kinds_files_in_the_old_npz_format(cache):
    cache.mkdir()
    np.savez(cache / "thing-old.npz", x=np.zeros(1))
    np.savez(cache / "other-old.npz", x=np.zeros(1))
    prepcache.save("thing", "new", {"x": np.zeros(1)})
    assert {p.name for p in cache.iterdir()} == {"thing-new.arrays", "other-old.npz"}


def test_reading_a_file_keeps_it_when_newer_ones_are_written(cache):
    for i in range(prepcache.KEEP_PER_KIND):
        prepcache.save("thing", f"k{i}", {"x": np.full(1, i)})
        os.utime(cache / f"thing-k{i}.arrays", (1000 + i, 1000 + i))
    assert prepcache.load("thing", "k0")["x"][0] == 0       # the oldest file, used again now
    prepcache.save("thing", "new", {"x": np.zeros(1)})
    names = {p.name for p in cache.iterdir()}
    assert "thing-k0.arrays" in names and "thing-k1.arrays" not in names
    assert len(names) == prepcache.KEEP_PER_KIND
    prepcache.save("thing", "newest", {"x": np.zeros(1)}, keep=2)   # a kind that keeps fewer
    assert {p.name for p in cache.iterdir()} == {"thing-new.arrays", "thing-newest.arrays"}
