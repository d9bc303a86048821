"""Motion library file: round trip, validation with one clear message, atomic writes."""

import io
import json
import os

import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core import library as libmod
from place_addon.core.bvh import read_bvh
from place_addon.core.library import (LibraryClip, LibraryError, MotionLibrary, load_library,
                                      save_library)


@pytest.fixture(scope="module")
def real_library(cmu_dir):
    clip = read_bvh(os.path.join(cmu_dir, "131_01.bvh")).resample(30)
    contacts = np.zeros((clip.n_frames, 2), bool)
    contacts[:40] = True
    clips = [LibraryClip("rest", "idle", clip[:40], {"contacts": contacts[:40]}, {"note": "start"}),
             LibraryClip("walk", "walk_cycle", clip[60:100], {"phase": np.linspace(0, 1, 40)}),
             LibraryClip("walk_mirror", "walk_cycle", clip[60:100].mirrored()),
             LibraryClip("wave", "action:point", clip[100:130], meta={"stroke_frame": 12})]
    return MotionLibrary(clip.skeleton, clips, {"source": "131_01.bvh"})


def test_round_trip_keeps_everything(real_library, tmp_path):
    path = str(tmp_path / "lib.npz")
    save_library(real_library, path)
    back = load_library(path)
    assert back.provenance == {"source": "131_01.bvh"}
    assert back.skeleton.same_as(real_library.skeleton, atol=1e-12)
    assert back.categories() == {"idle": 1, "walk_cycle": 2, "action:point": 1}
    for a, b in zip(real_library.clips, back.clips):
        assert (a.name, a.category, a.meta) == (b.name, b.category, b.meta)
        # Root positions as float32 (1e-5 m), rotations as int16 components: the
        # same rotation within 0.01° (dot product of unit quaternions).
        assert_allclose(b.clip.root_translation, a.clip.root_translation, atol=1e-5)
        assert np.all(np.abs(np.sum(b.clip.rotations * a.clip.rotations, -1)) > np.cos(np.radians(0.01) / 2))
        assert sorted(a.annotations) == sorted(b.annotations)
        for k in a.annotations:
            assert_allclose(b.annotations[k], a.annotations[k], atol=1e-6)
    assert back.get("rest").annotations["contacts"].dtype == bool


def test_require_names_missing_categories(real_library):
    with pytest.raises(LibraryError, match="departure, arrival"):
        real_library.require("walk_cycle", "departure", "arrival")


def _rewrite(path, edit):
    """Rewrite an archive with ``edit(arrays)`` applied, bypassing save_library's checks."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    np.savez(path, **arrays)


def _meta(arrays):
    return json.loads(bytes(arrays["meta.json"]).decode())


def _set_meta(arrays, meta):
    arrays["meta.json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)


@pytest.mark.parametrize("edit, words", [
    (lambda a: _set_meta(a, {**_meta(a), "version": 99}), "version 99 is not supported"),
    (lambda a: _set_meta(a, {**_meta(a), "format": "other"}), "wrong format tag"),
    (lambda a: a.pop("skeleton/parents"), "skeleton arrays missing: parents"),
    (lambda a: a.__setitem__("rot", a["rot"][:, :5]), "motion arrays have shapes"),
    (lambda a: a.__setitem__("root", a["root"][:-3]), "motion arrays have shapes"),
    (lambda a: _set_meta(a, {**_meta(a), "clips": [{**_meta(a)["clips"][0], "category": "dance"}]
                                                   + _meta(a)["clips"][1:]}),
     "unknown category 'dance'"),
    (lambda a: a.__setitem__("meta.json", np.frombuffer(b"{nope", np.uint8)), "not valid JSON"),
    (lambda a: a.pop("rot"), "corrupt motion library"),
    (lambda a: _set_meta(a, {**_meta(a), "groups": []}), "clip 0 (rest): annotation 'contacts' points at no stored array"),
])
def test_corrupt_files_fail_with_one_clear_message(real_library, tmp_path, edit, words):
    path = str(tmp_path / "lib.npz")
    save_library(real_library, path)
    _rewrite(path, edit)
    with pytest.raises(LibraryError) as err:
        load_library(path)
    assert str(err.value).startswith(path) and words in str(err.value)


def test_foreign_and_broken_files(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip archive")
    with pytest.raises(LibraryError, match="not a motion library"):
        load_library(str(junk))
    plain = tmp_path / "plain.npz"
    np.savez(plain, x=np.arange(3))
    with pytest.raises(LibraryError, match="no meta.json"):
        load_library(str(plain))
    with pytest.raises(LibraryError, match="no such file"):
        load_library(str(tmp_path / "missing.npz"))
    # A truncated archive (an interrupted copy) is reported, not a crash.
    good = io.BytesIO()
    np.savez(good, x=np.arange(1000))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.getvalue()[:200])
    with pytest.raises(LibraryError):
        load_library(str(cut))


def test_interrupted_write_leaves_previous_library_intact(real_library, tmp_path, monkeypatch):
    path = str(tmp_path / "lib.npz")
    save_library(real_library, path)
    before = open(path, "rb").read()

    def explode(fd):
        raise OSError("disk full")

    monkeypatch.setattr(libmod.os, "fsync", explode)
    smaller = MotionLibrary(real_library.skeleton, real_library.clips[:1])
    with pytest.raises(OSError, match="disk full"):
        save_library(smaller, path)
    assert open(path, "rb").read() == before
    assert [f for f in os.listdir(tmp_path) if f != "lib.npz"] == []   # no temporary left behind


def test_library_rejects_inconsistent_content(real_library):
    clip = real_library.clips[0].clip
    with pytest.raises(LibraryError, match="annotation 'contacts'"):
        LibraryClip("x", "idle", clip, {"contacts": np.zeros((3, 2), bool)})
    with pytest.raises(LibraryError, match="duplicate"):
        MotionLibrary(clip.skeleton, [real_library.clips[0], real_library.clips[0]])
    other = clip.skeleton.__class__(names=("a",), parents=[-1], offsets=[[0, 0, 1]])
    with pytest.raises(LibraryError, match="different skeleton"):
        MotionLibrary(other, [real_library.clips[0]])
