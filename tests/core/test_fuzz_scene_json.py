"""Seeded mutations of SCENE.json: every one is a valid scene or ONE SceneError/PlanInputError
line naming where; a sample goes through the ``plan`` command end to end (exit 0/1 with a
RESULT.json, or exit 2 with one line and no file).  Extends the hand-picked malformed
scenes of test_cli.py with mutations of any node of the document."""

import json

import numpy as np

from fuzzing import json_paths, mutate_json, one_clear_line
from place_addon.__main__ import main
from place_addon.core import scene_builders
from place_addon.core.pipeline import PlanInputError, task_from_dict
from place_addon.core.scene import SceneError, scene_from_dict

BASE = scene_builders.living_room_scene()
# Mutations spread over the structure, not only over the thousands of vertex numbers.
STRUCTURE = [p for p in json_paths(BASE) if not (len(p) >= 4 and p[2] in ("vertices", "triangles"))]
GEOMETRY = [p for p in json_paths(BASE) if len(p) >= 4 and p[2] in ("vertices", "triangles")]


def _validate(doc):
    """'ok' or the error text; any other exception fails the test."""
    try:
        scene = scene_from_dict(doc)
        task_from_dict(doc, scene)
    except (SceneError, PlanInputError) as exc:
        return str(exc)
    return "ok"


def test_structure_and_geometry_mutations_validate_or_name_the_problem():
    rng = np.random.default_rng(31)
    outcomes = {"ok": 0, "error": 0}
    for k in range(400):
        doc, label = mutate_json(BASE, rng, STRUCTURE if k % 4 else GEOMETRY)
        try:
            got = _validate(doc)
        except Exception as exc:                      # noqa: BLE001 - the point of the test
            raise AssertionError(f"{label}: {type(exc).__name__}: {exc}") from exc
        if got == "ok":
            outcomes["ok"] += 1
        else:
            assert one_clear_line(got), (label, got)
            outcomes["error"] += 1
    assert outcomes["error"] > 150 and outcomes["ok"] > 50, outcomes


def test_mutated_scenes_through_the_plan_command(tmp_path, capsys):
    rng = np.random.default_rng(32)
    codes = []
    for k in range(14):
        doc, label = mutate_json(BASE, rng, STRUCTURE)
        scene = tmp_path / f"s{k}.json"
        scene.write_text(json.dumps(doc), encoding="utf-8")
        out = tmp_path / f"r{k}.json"
        rc = main(["plan", str(scene), "--out", str(out)])
        cap = capsys.readouterr()
        assert "Traceback" not in cap.err, (label, cap.err)
        assert rc in (0, 1, 2), (label, rc)
        if rc == 2:
            assert one_clear_line(cap.err) and not out.exists(), (label, cap.err)
        else:
            result = json.loads(out.read_text())
            assert result["ok"] == (rc == 0), (label, result["reason"])
            assert rc == 0 or one_clear_line(cap.err), (label, cap.err)
        codes.append(rc)
    assert codes.count(2) >= 4 and codes.count(2) < len(codes), codes
