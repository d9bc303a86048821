"""The locomotion preparation (``LocomotionSet.from_library``) read from the disk cache
(``core.prepcache``): identical to a fresh build, keyed by the library's content, and a
cache that cannot be used is rebuilt, never an error."""
import os

import numpy as np
import pytest

from place_addon.core import prepcache
from place_addon.core.builtin_library import load_builtin_library
from place_addon.core.importer import import_bvh_folder
from place_addon.core.library import LibraryClip, MotionLibrary, load_library
from place_addon.core.locomotion import pieces
from place_addon.core.locomotion.pieces import LocomotionSet, Piece
from place_addon.core.pipeline import Planner
from place_addon.core.scene import load_scene

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
BUILTIN_LEGS = (("LeftUpLeg", "LeftLeg", "LeftFoot"), ("RightUpLeg", "RightLeg", "RightFoot"))
CMU_LEGS = (("LeftHip", "LeftKnee", "LeftAnkle"), ("RightHip", "RightKnee", "RightAnkle"))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("PLACE_CACHE_DIR", str(d))
    return d


@pytest.fixture(scope="module")
def builtin():
    return load_builtin_library()


@pytest.fixture(scope="module")
def cmu_library(cmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("lib") / "cmu.npz"
    import_bvh_folder(cmu_dir, out_path=out, report=lambda line: None)
    return load_library(str(out))


def _built(library, legs, monkeypatch):
    """A fresh build, the cache off."""
    with monkeypatch.context() as m:
        m.setenv("PLACE_CACHE_DIR", "off")
        return LocomotionSet.from_library(library, legs)


# Two builds in one process may differ in the last bit of a float: numpy's vectorised loops
# round differently with the memory alignment of their temporaries (seen with numpy 1.26:
# headings 2.2e-16 rad apart).  The cache promises the very arrays the build that wrote it
# made (compared exactly); an independent build agrees to this tolerance (m, rad).
INDEPENDENT_BUILD_ATOL = 1e-12


def _same_value(a, b, atol=0.0):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape):
            return False
        if atol == 0.0 or not np.issubdtype(a.dtype, np.inexact):
            return np.array_equal(a, b)
        return bool(np.all(np.abs(a - b) <= atol))
    if atol and isinstance(a, float) and type(b) is float:
        return abs(a - b) <= atol
    return type(a) is type(b) and a == b


def assert_identical(built: LocomotionSet, other: LocomotionSet, atol=0.0):
    """Every attribute of every piece (derived ones included) equal: arrays of the same dtype
    and shape, bit for bit (or floats within ``atol``); names, feet, indices and meta exactly."""
    assert other.fps == built.fps and other.skeleton is built.skeleton and other.legs == built.legs
    assert _same_value(built.body_joints, other.body_joints)
    for role in ("departures", "arrivals", "steps", "short_range"):
        a_pieces, b_pieces = getattr(built, role), getattr(other, role)
        assert [p.name for p in a_pieces] == [p.name for p in b_pieces], role
        for a, b in zip(a_pieces, b_pieces):
            assert type(b) is Piece and vars(a).keys() == vars(b).keys(), a.name
            for name, value in vars(a).items():
                if name == "clip":
                    assert b.clip.skeleton is a.clip.skeleton and b.clip.fps == a.clip.fps, a.name
                    assert _same_value(a.clip.root_translation, b.clip.root_translation, atol), a.name
                    assert _same_value(a.clip.rotations, b.clip.rotations, atol), a.name
                else:
                    assert _same_value(value, getattr(b, name), atol), (a.name, name)


def _cache_files(cache):
    return sorted(p.name for p in cache.iterdir()) if cache.exists() else []


@pytest.mark.parametrize("which", ["builtin", "cmu"])
def test_cached_set_is_identical_to_a_fresh_build(which, cache, monkeypatch, request):
    library, legs = ((request.getfixturevalue("builtin"), BUILTIN_LEGS) if which == "builtin"
                     else (request.getfixturevalue("cmu_library"), CMU_LEGS))
    first = LocomotionSet.from_library(library, legs)            # builds and writes the cache
    files = _cache_files(cache)
    assert len(files) == 1 and files[0].startswith("locomotion-set-")
    with monkeypatch.context() as m:                             # a hit derives nothing again
        m.setattr(LocomotionSet, "_build", classmethod(lambda *a: pytest.fail("rebuilt on a cache hit")))
        cached = LocomotionSet.from_library(library, legs)
    assert_identical(first, cached)
    assert_identical(_built(library, legs, monkeypatch), cached, INDEPENDENT_BUILD_ATOL)
    # What synthesis asks the set for is the same too.
    for f in (0, 1):
        a, b = first.steps_for(f), cached.steps_for(f)
        assert [p.name for p in a[0]] == [p.name for p in b[0]]
        assert all(np.array_equal(x, y) for x, y in zip(a[1:], b[1:]))
    assert all(np.array_equal(x, y) for x, y in zip(first.gait_offsets(), cached.gait_offsets()))


# The same plan from a set read from the cache as from the set that wrote it (m, and
# quaternion components); planning from bit-identical inputs may still round differently.
PLAN_ATOL = 1e-9


def test_a_plan_from_the_cached_preparation_is_the_same_motion(builtin, cache, monkeypatch):
    scene = load_scene(os.path.join(ROOT, "sample_scenes", "living_room.json"))
    filling = Planner(builtin)
    assert any(n.startswith("locomotion-set-") for n in _cache_files(cache))
    with monkeypatch.context() as m:
        m.setattr(LocomotionSet, "_build", classmethod(lambda *a: pytest.fail("rebuilt on a cache hit")))
        reading = Planner(builtin)
    fresh, cached = filling.plan(scene), reading.plan(scene)
    assert fresh.ok and cached.ok and fresh.clip.n_frames == cached.clip.n_frames
    assert np.abs(fresh.clip.root_translation - cached.clip.root_translation).max() <= PLAN_ATOL
    assert np.abs(fresh.clip.rotations - cached.clip.rotations).max() <= PLAN_ATOL


def _with_clip(library, name, clip=None, meta=None):
    """The library with clip ``name``'s motion (or meta) replaced."""
    out = []
    for c in library.clips:
        if c.name == name:
            c = LibraryClip(c.name, c.category, clip or c.clip, c.annotations, meta if meta is not None else c.meta)
        out.append(c)
    return MotionLibrary(library.skeleton, out, library.provenance)


def test_key_follows_the_locomotion_clips_legs_and_code(builtin, cache, monkeypatch):
    entries = lambda lib: [e for e in lib.clips if e.category in pieces._LOCOMOTION]
    key = pieces._prepared_key(builtin.skeleton, entries(builtin), BUILTIN_LEGS)
    assert key == pieces._prepared_key(builtin.skeleton, entries(load_builtin_library()), BUILTIN_LEGS)
    walk = builtin.category("walk_cycle")[0]
    rot = walk.clip.rotations.copy()
    rot[5, 3, 0] += 1e-9                                         # one number, far below any visible change
    nudged = _with_clip(builtin, walk.name, walk.clip.replace(rotations=rot))
    keys = {key,
            pieces._prepared_key(builtin.skeleton, entries(nudged), BUILTIN_LEGS),
            pieces._prepared_key(builtin.skeleton, entries(_with_clip(builtin, walk.name, meta={**walk.meta, "speed": 1.0})),
                                 BUILTIN_LEGS),
            pieces._prepared_key(builtin.skeleton, entries(builtin), BUILTIN_LEGS[::-1])}
    assert len(keys) == 4
    # An action clip is not part of the locomotion preparation: editing it keeps the key.
    point = builtin.category("action:point")[0]
    other_action = _with_clip(builtin, point.name, point.clip.transformed(0.3, (0.1, 0.0)))
    assert pieces._prepared_key(builtin.skeleton, entries(other_action), BUILTIN_LEGS) == key
    # The preparing code is part of the key: an edited module is another key.
    real_source_digest = prepcache.source_digest
    with monkeypatch.context() as m:
        m.setattr(prepcache, "source_digest", lambda *mods: real_source_digest(*mods) + "-edited")
        assert pieces._prepared_key(builtin.skeleton, entries(builtin), BUILTIN_LEGS) != key
    # The changed library is prepared from its own data, not read from the other's file.
    LocomotionSet.from_library(builtin, BUILTIN_LEGS)
    changed = LocomotionSet.from_library(nudged, BUILTIN_LEGS)
    assert len(_cache_files(cache)) == 2
    assert_identical(_built(nudged, BUILTIN_LEGS, monkeypatch), changed, INDEPENDENT_BUILD_ATOL)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "wrong layout", "wrong lengths"])
def test_an_unusable_cache_file_is_rebuilt(damage, builtin, cache, monkeypatch):
    built = LocomotionSet.from_library(builtin, BUILTIN_LEGS)
    (path,) = list(cache.iterdir())
    kind = "locomotion-set"
    key = path.name[len(kind) + 1:].split(".")[0]
    good = path.read_bytes()
    good_names = set(prepcache.load(kind, key))
    if damage == "garbage":
        path.write_bytes(b"not a cache file")
    elif damage == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif damage == "wrong layout":
        prepcache.save(kind, key, {"something_else": np.zeros(3)})
    else:
        arrays = dict(prepcache.load(kind, key))
        arrays["root"] = arrays["root"][:-5]
        prepcache.save(kind, key, arrays)
    with monkeypatch.context() as m:                 # the file is not used: the set is built
        calls = []
        real_build = LocomotionSet._build.__func__
        m.setattr(LocomotionSet, "_build", classmethod(lambda *a: calls.append(1) or real_build(*a)))
        again = LocomotionSet.from_library(builtin, BUILTIN_LEGS)
    assert calls == [1]
    assert_identical(built, again, INDEPENDENT_BUILD_ATOL)
    assert set(prepcache.load(kind, key)) == good_names    # rewritten with the real preparation
    assert_identical(built, LocomotionSet.from_library(builtin, BUILTIN_LEGS), INDEPENDENT_BUILD_ATOL)


def test_an_unwritable_cache_still_prepares(builtin, tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder should be")
    monkeypatch.setenv("PLACE_CACHE_DIR", str(blocker / "sub"))
    got = LocomotionSet.from_library(builtin, BUILTIN_LEGS)
    assert_identical(_built(builtin, BUILTIN_LEGS, monkeypatch), got, INDEPENDENT_BUILD_ATOL)



def test_the_walks_derived_tables_come_from_the_cache_as_built_and_a_wrong_file_is_rebuilt(
        builtin, cache, monkeypatch):
    # The transitions' reach tables and the limbs' reach are derived from the set alone; a
    # one-shot plan reads them from the cache instead of ~160 ms of building.
    from place_addon.core.locomotion import synthesis as syn

    def derived():
        ls = LocomotionSet.from_library(builtin, BUILTIN_LEGS)
        assert ls.prepared_key() is not None
        fams = {f: syn._family(ls, f) for f in (0, 1)}
        tables = [syn._reach(ls, fams, f, m) for f in (0, 1) for m in range(1, syn.REACH_MAX_STEPS + 1)]
        return tables, syn._limb_reach(ls)

    built, reach = derived()
    files = sorted(p.name for p in cache.iterdir() if p.name.startswith("walk-tables-"))
    assert len(files) == 3                                  # both feet's reach tables, the limbs' reach
    calls = []
    real = syn._reach_tables
    monkeypatch.setattr(syn, "_reach_tables", lambda *a: calls.append(a) or real(*a))
    cached, reach_cached = derived()
    assert not calls and reach_cached == reach             # read, not built
    for a, b in zip(built, cached):
        np.testing.assert_array_equal(a.lo, b.lo)
        np.testing.assert_array_equal(a.hi, b.hi)
    # A file holding other arrays (another layout) is a miss: built again, the same tables.
    for name in files:
        prepcache.save("walk-tables", name[len("walk-tables-"):-len(".arrays")], {"x": np.zeros(3)})
    again, reach_again = derived()
    assert len(calls) == 2 and reach_again == reach
    for a, b in zip(built, again):
        np.testing.assert_array_equal(a.lo, b.lo)
        np.testing.assert_array_equal(a.hi, b.hi)
