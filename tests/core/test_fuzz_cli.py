"""Seeded command lines for ``python -m place_addon``: exit 2 with one error line on stderr
(``prog: error: ...``; argument-syntax errors put argparse's usage block before it), never a
traceback, never a file written for bad input; ``--out`` is written atomically."""

import json
import os

import numpy as np
import pytest

from fuzzing import one_clear_line
from place_addon.__main__ import main
from place_addon.core import library as libmod

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCENE = os.path.join(ROOT, "sample_scenes", "living_room.json")


@pytest.fixture
def inputs(tmp_path):
    (tmp_path / "binary.json").write_bytes(b"\xff\xfe\x00garbage")
    (tmp_path / "empty.json").write_text("")
    (tmp_path / "list.json").write_text("[]")
    (tmp_path / "lib.npz").write_bytes(b"PK\x03\x04 not really")
    (tmp_path / "dir").mkdir()
    return tmp_path


def _words(t):
    return ["plan", "import-bvh", "--out", "--frames", "--library", "--lenient", "--label",
            "--bogus", "-h", "", "\x00x", "é", SCENE, str(t / "binary.json"), str(t / "empty.json"),
            str(t / "list.json"), str(t / "lib.npz"), str(t / "dir"), str(t / "missing.json"),
            str(t / "no_folder" / "r.json"), str(t / "dir"), "take=point", "=", "-"]


def test_seeded_argument_lists(inputs, capsys):
    rng = np.random.default_rng(2024)
    words = _words(inputs)
    seen = set()
    for trial in range(150):
        argv = [words[int(i)] for i in rng.integers(len(words), size=int(rng.integers(0, 6)))]
        if argv[:1] == ["plan"] and SCENE in argv and "--out" in argv:
            continue                                  # a real plan: covered below and in test_cli
        before = set(os.listdir(inputs))
        try:
            rc = main(argv)
        except SystemExit as exc:                     # never: main returns the status
            raise AssertionError(f"{argv}: SystemExit {exc.code}") from exc
        err = capsys.readouterr().err
        assert "Traceback" not in err, (argv, err)
        if "-h" in argv and rc == 0:
            continue
        assert rc == 2, (argv, rc, err)
        assert err.strip(), argv
        *usage, last = err.strip().splitlines()
        assert one_clear_line(last) and ": error: " in last, (argv, err)
        # Before the error line only argparse's usage block: "usage: ..." and its continuations.
        assert all(ln.startswith(("usage:", " ")) for ln in usage), (argv, err)
        assert not usage or usage[0].startswith("usage:"), (argv, err)
        assert set(os.listdir(inputs)) <= before | {"dir"}, argv      # nothing written
        seen.add(argv[0] if argv else "")
    assert {"plan", "import-bvh"} <= seen


@pytest.mark.parametrize("extra,fragment", [
    (["--library", "{t}/lib.npz"], "--library"),
    (["--library", "{t}/missing.npz"], "no such file"),
    (["--library", "{t}/dir"], "--library"),
])
def test_bad_library_argument(inputs, capsys, extra, fragment):
    out = inputs / "r.json"
    rc = main(["plan", SCENE, "--out", str(out)] + [e.format(t=inputs) for e in extra])
    err = capsys.readouterr().err
    assert rc == 2 and one_clear_line(err) and fragment in err, err
    assert not out.exists()


def test_out_is_replaced_atomically_and_a_failed_write_keeps_the_old_file(inputs, capsys,
                                                                         monkeypatch):
    out = inputs / "r.json"
    out.write_text('{"previous": true}')
    real_replace = os.replace

    def crash(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(libmod.os, "replace", crash)
    rc = main(["plan", SCENE, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and one_clear_line(err) and "No space left" in err, err
    assert json.loads(out.read_text()) == {"previous": True}
    assert sorted(os.listdir(inputs)) == sorted(["binary.json", "empty.json", "list.json",
                                                 "lib.npz", "dir", "r.json"])  # no temp left
    monkeypatch.setattr(libmod.os, "replace", real_replace)
    assert main(["plan", SCENE, "--out", str(out)]) == 0
    assert json.loads(out.read_text())["format"] == "place-result"
