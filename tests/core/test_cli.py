"""``python -m place_addon plan``: bad input → exit 2 + one line; RESULT.json checked independently."""
import copy
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from frame_checks import angle_deg, rotate
from place_addon.__main__ import main
from place_addon.core import scene_builders

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _mutations(base):
    """(name, scene text or dict, field the error must name)."""
    out = [("not json", '{"objects": [', "invalid JSON"),
           ("top-level list", [1, 2], "scene")]

    def m(name, fn, field):
        d = copy.deepcopy(base)
        fn(d)
        out.append((name, d, field))

    m("no objects", lambda d: d.pop("objects"), "objects")
    m("objects not a list", lambda d: d.__setitem__("objects", {"a": 1}), "objects")
    m("no target", lambda d: d.pop("target"), "target")
    m("no observer", lambda d: d.pop("observer"), "observer")
    m("no demonstrator", lambda d: d.pop("demonstrator"), "demonstrator")
    m("target position missing", lambda d: d["target"].pop("position"), "target.position")
    m("observer eye string", lambda d: d["observer"].__setitem__("eye", "1,2,3"), "observer.eye")
    m("target position short", lambda d: d["target"].__setitem__("position", [1.0, 2.0]), "target.position")
    m("target NaN", lambda d: d["target"]["position"].__setitem__(2, float("nan")), "target.position[2]")
    m("observer inf", lambda d: d["observer"]["eye"].__setitem__(0, float("inf")), "observer.eye[0]")
    m("vertex NaN", lambda d: d["objects"][3]["vertices"][2].__setitem__(1, float("nan")), "objects[3].vertices[2][1]")
    m("vertex bool", lambda d: d["objects"][1]["vertices"][0].__setitem__(0, True), "objects[1].vertices")
    m("index out of range", lambda d: d["objects"][4]["triangles"][5].__setitem__(2, 999), "objects[4].triangles[5]")
    m("negative index", lambda d: d["objects"][4]["triangles"][0].__setitem__(0, -1), "objects[4].triangles[0]")
    m("zero-area triangle", lambda d: d["objects"][2]["triangles"].append([0, 0, 1]), "objects[2].triangles")
    m("float index", lambda d: d["objects"][2]["triangles"][1].__setitem__(1, 1.5), "objects[2].triangles")
    m("bad walk", lambda d: d["objects"][0].__setitem__("walk", "maybe"), "objects[0].walk")
    m("sight above 1", lambda d: d["objects"][0].__setitem__("sight", 1.5), "objects[0].sight")
    m("support not bool", lambda d: d["objects"][0].__setitem__("support", "yes"), "objects[0].support")
    m("duplicate names", lambda d: d["objects"][1].__setitem__("name", d["objects"][0]["name"]), "objects[1].name")
    m("heading string", lambda d: d["demonstrator"].__setitem__("heading_deg", "east"), "demonstrator.heading_deg")
    m("observer coincident", lambda d: d["observer"].__setitem__("eye", d["demonstrator"]["position"] + [1.6]), "observer.eye")
    m("target coincident", lambda d: d["target"].__setitem__("position", d["demonstrator"]["position"] + [0.8]), "target.position")
    m("negative preferred distance", lambda d: d["action"].__setitem__("preferred_distance", -1.0), "action.preferred_distance")
    m("bad action type", lambda d: d["action"].__setitem__("type", "wave"), "action.type")
    m("tour entry without position", lambda d: d.__setitem__("targets", [{"name": "a", "position": [3.4, 2.8, 0.8]}, {"name": "b"}]), "targets[1].position")
    m("tour entry NaN", lambda d: d.__setitem__("targets", [{"name": "a", "position": [3.4, float("nan"), 0.8]}]), "targets[0].position[1]")
    return out


BASE = scene_builders.living_room_scene()
CASES = _mutations(BASE)


def _write(tmp_path, content):
    p = tmp_path / "scene.json"
    p.write_text(content if isinstance(content, str) else json.dumps(content), encoding="utf-8")
    return str(p)


@pytest.mark.parametrize("name,content,field", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gives_exit_2_and_one_line(tmp_path, capsys, name, content, field):
    scene = _write(tmp_path, content)
    out = tmp_path / "result.json"
    rc = main(["plan", scene, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, (name, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert field in lines[0], (field, lines[0])
    assert "Traceback" not in err
    assert not out.exists()


def test_seeded_random_corruptions_never_trace_back(tmp_path, capsys):
    rng = np.random.default_rng(20240601)
    garbage = [None, "x", -1, 1e308, [], {}, [1, "a"], float("nan"), True]
    for i in range(12):
        d = copy.deepcopy(BASE)
        idx = int(rng.integers(len(d["objects"])))
        obj = d["objects"][idx]
        key = ["vertices", "triangles", "walk", "sight", "name"][int(rng.integers(5))]
        obj[key] = garbage[int(rng.integers(len(garbage)))]
        if key in ("sight",) and isinstance(obj[key], (int, float)) and 0 <= obj[key] <= 1:
            continue
        rc = main(["plan", _write(tmp_path, d), "--out", str(tmp_path / "r.json")])
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (key, obj[key], err)
        assert f"objects[{idx}]" in err, (key, obj[key], err)        # the line names the object


def test_subprocess_bad_input_exit_code(tmp_path):
    scene = _write(tmp_path, {"objects": "none"})
    p = subprocess.run([sys.executable, "-m", "place_addon", "plan", scene, "--out", str(tmp_path / "r.json")],
                       cwd=ROOT, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": ROOT})
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "objects" in p.stderr


def test_result_frames_checked_independently(tmp_path, capsys):
    scene_path = os.path.join(ROOT, "sample_scenes", "living_room.json")
    out = tmp_path / "result.json"
    rc = main(["plan", scene_path, "--out", str(out), "--frames"])
    assert rc == 0, capsys.readouterr().err
    r = json.loads(out.read_text())
    scene = json.loads(open(scene_path).read())
    f = r["frames"]
    names = f["joints"]
    P = np.array(f["position"])
    Q = np.array(f["rotation"])
    assert P.shape == (f["count"], len(names), 3) and Q.shape == (f["count"], len(names), 4)
    roles = f["roles"]
    fps = f["fps"]
    tl = r["timeline"]
    k = int(round(tl["stroke"] * fps))
    target = np.array(scene["target"]["position"])
    eye_obs = np.array(scene["observer"]["eye"])
    # Pointing: the better hand's wrist → index tip ray against wrist → target.
    errs = []
    for side in ("left", "right"):
        w, t = names.index(roles[f"{side}_wrist"]), names.index(roles[f"{side}_index_tip"])
        errs.append(angle_deg(P[k, t] - P[k, w], target - P[k, w]))
    assert min(errs) <= 2.0, errs
    # Gaze: every eye's forward axis against the direction to the observer's eye.
    for side in ("left", "right"):
        j = names.index(roles[f"{side}_eye"])
        g = rotate(Q[k, j], np.array(f["forward_axes"][f"{side}_eye"], float))
        assert angle_deg(g, eye_obs - P[k, j]) <= 2.0
    # Arrival: the root's floor projection at the end of the locomotion.
    e = int(round(tl["locomotion_end"] * fps))
    pl = r["placement"]
    assert np.linalg.norm(P[e, 0, :2] - np.array(pl["position"])) <= 0.02
    # The recomputation agrees with the reported metrics.
    assert min(errs) == pytest.approx(r["metrics"]["pointing_error_deg"], abs=0.05)
    # Contract fields of RESULT.json.
    assert r["ok"] and r["candidates"] and r["path"] and r["timeline"]["gaze"]
    assert set(r["timings_ms"]) >= {"startup", "planning", "scene_load"}
    assert {"imports", "library_load"} <= set(r["timings_ms"]["startup"])
    assert r["candidates"][r["placement"]["rank"]]["position"] == pl["position"]
