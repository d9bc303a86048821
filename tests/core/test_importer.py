"""Importer: real motion capture (../shared/mocap/cmu) → motion library, and its bad inputs.

Measurements here are recomputed from each clip's forward kinematics with the
``analysis`` functions, never read back from the importer's own annotations,
so a wrong segmentation or annotation makes them fail.
"""

import os
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core import analysis, library_quality, quat
from place_addon.core.bvh import load_bvh, write_bvh
from place_addon.core.clip import Clip
from place_addon.core.importer import (CYCLE_MISMATCH_MAX, MotionImportError, build_library_from_clips,
                                       detect_stroke, find_roles, geometric_mirror_map,
                                       import_bvh_folder)
from place_addon.core.library import load_library
from place_addon.core.skeleton import Skeleton

RNG = np.random.default_rng(131)
LOCOMOTION = ("departure", "arrival", "walk_cycle", "short_range", "idle")

# The built-in library's bounds (tests/core/test_builtin_library.py), measured the same way.
SKATE_MAX = 0.005           # m, any single contact of any clip
BELOW_FLOOR_MAX = 0.01      # m a foot joint may go below where it stands, or a toe tip below z = 0
# m mean joint distance between a looped cycle's first and last pose: what is left after the
# feet are put back on their recorded footprints (two strides of a take are never exactly equal).
LOOP_RESIDUAL_MAX = 0.02
RAW_SKATE_MEDIAN_MIN = 0.005  # m: the takes do skate before the clean-up (so it had work to do)


@pytest.fixture(scope="module")
def cmu(cmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("lib") / "cmu.npz"
    lines = []
    result = import_bvh_folder(cmu_dir, out_path=out, report=lines.append)
    return result, out, lines


def _by_take(result):
    return {t.name: t for t in result.takes}


def test_roles_found_by_names_and_by_topology_alone(cmu_dir):
    skel = load_bvh(os.path.join(cmu_dir, "131_02.bvh")).clip.skeleton
    roles = find_roles(skel)
    names = roles.names(skel)
    assert names["left_ankle"] == "LeftAnkle" and names["right_toe"] == "RightToe"
    assert names["left_wrist"] == "LeftWrist" and names["right_shoulder"] == "RightShoulder"
    assert names["head"] == "Head" and names["hips"] == "Hips"
    # Same skeleton with meaningless names: topology alone must find the same joints.
    anon = Skeleton(names=tuple(f"j{i}" for i in range(skel.n_joints)), parents=skel.parents,
                    offsets=skel.offsets, end_sites=skel.end_sites, forward=skel.forward)
    anon_roles = find_roles(anon)
    for role in roles.ROLE_NAMES:
        assert getattr(anon_roles, role) == getattr(roles, role), role
    # Mirror pairing: names miss lhand/rhand; geometry pairs them, and pairs everything
    # when there are no names at all.
    by_names = skel.mirror_map()
    assert by_names[skel.index("lhand")] == skel.index("lhand")
    mirror, problems = geometric_mirror_map(skel)
    assert not problems and mirror[skel.index("lhand")] == skel.index("rhand")
    anon_mirror, anon_problems = geometric_mirror_map(anon)
    assert not anon_problems and np.array_equal(anon_mirror, mirror)


def test_each_take_segments_into_library_categories(cmu):
    result, _, lines = cmu
    takes = _by_take(result)
    assert set(takes) == {"131_01", "131_02"}
    c2 = takes["131_02"].counts()
    assert c2.get("departure", 0) >= 1 and c2.get("arrival", 0) >= 1 and c2.get("walk_cycle", 0) >= 2, c2
    c1 = takes["131_01"].counts()
    assert c1.get("arrival", 0) >= 1, c1
    # 131_01 walks only ~1.5 strides between a lunge and a high-knee stop: its cycles
    # and departure must be rejected with the reason, not silently dropped.
    rej = "\n".join(takes["131_01"].rejected)
    if c1.get("walk_cycle", 0) < 2:
        assert "cyclic mismatch" in rej and "cm >" in rej, rej
    if not c1.get("departure"):
        assert "departure" in rej, rej
    # The per-take report was streamed and names frame ranges.
    text = "\n".join(lines)
    assert "131_01" in text and "131_02" in text and "source frames" in text and "rejected" in text
    # Floor: both takes (one subject, one session) keep the recording's floor, so their feet
    # stand at the same heights and clips from both can be joined: ankles within 1 cm, toes
    # (which bend, and which the markers follow less well) within 2 cm.  The old estimate (the
    # lowest toe-tip dip) put the two takes' feet 3.5 cm apart.
    assert takes["131_01"].floor_offset_m == takes["131_02"].floor_offset_m == 0.0
    h1, h2 = (np.array(takes[n].foot_heights_m) for n in ("131_01", "131_02"))   # [la, lt, ra, rt]
    assert np.all(np.abs(h1 - h2)[[0, 2]] <= 0.01) and np.all(np.abs(h1 - h2)[[1, 3]] <= 0.02), (h1, h2)


def test_library_file_loads_and_clips_pass_contact_and_skate_measurements(cmu):
    result, out, _ = cmu
    lib = load_library(out)
    assert lib.categories() == result.library.categories()
    r = lib.provenance["roles"]
    names = (r["left_ankle"], r["right_ankle"], r["left_toe"], r["right_toe"])     # measure_clip's order
    offsets = [lib.provenance["foot_floor_offsets"][n] for n in names]
    tips = lib.skeleton.indices([r["left_toe_tip"], r["right_toe_tip"]])
    skates = []
    looped = 0
    for c in lib.clips:
        T = c.clip.n_frames
        assert c.clip.fps == 30.0
        ann = c.annotations
        assert ann["contacts"].shape == (T, 2) and ann["contacts"].dtype == bool
        assert ann["phase"].shape == (T,) and ann["root_xyh"].shape == (T, 3)
        xy, h = c.clip.floor_trajectory()
        assert_allclose(ann["root_xyh"][:, :2], xy, atol=1e-4)
        assert_allclose(xy[0], [0.0, 0.0], atol=1e-4)              # normalised start
        pos, _ = c.clip.fk()
        # The built-in library's measurement, with this library's standing heights as floor offsets.
        m = library_quality.measure_clip(c.clip, feet=names, floor_offsets=offsets,
                                         wrists=(r["left_wrist"], r["right_wrist"]))
        con = m["contacts"]
        left, right = con[:, 0] | con[:, 2], con[:, 1] | con[:, 3]
        if c.category != "action:point":
            assert left.any() and right.any(), f"{c.name}: a foot never touches the floor"
        skates += list(m["skate"])
        assert m["lowest"] >= -BELOW_FLOOR_MAX, (c.name, m["lowest"])
        assert pos[:, tips, 2].min() >= -BELOW_FLOOR_MAX, c.name
        if c.category == "walk_cycle":
            # Each foot strikes: contact to the same foot's next contact.
            assert len(analysis.contact_runs(left)) >= 1 and len(analysis.contact_runs(right)) >= 1
            body = np.flatnonzero(~lib.skeleton.end_sites)
            m = analysis.cyclic_mismatch(pos[:, body], xy, h)
            # Accepted on the raw take's mismatch, then looped: the residual is what is left.
            assert c.meta["cyclic_mismatch_m"] <= CYCLE_MISMATCH_MAX, c.name
            assert m <= LOOP_RESIDUAL_MAX, f"{c.name}: mismatch {m:.3f} m after looping"
            if c.meta["looped"]:
                looped += 1
                assert m < c.meta["unlooped_mismatch_m"], c.name      # looping helped
            assert m == pytest.approx(c.meta["loop_residual_m"], abs=1e-3)
    assert looped >= lib.categories()["walk_cycle"] // 2        # looping is the rule, not the exception
    skates = np.array(skates)
    assert skates.size > 50
    assert skates.max() <= SKATE_MAX, (np.median(skates), skates.max())
    # The clean-up did the work: before it, the same takes skated (figures from the report).
    for t in result.takes:
        note = next(n for n in t.notes if n.startswith("foot clean-up"))
        before = float(note.split("median ")[1].split(" ")[0]) / 100
        assert before >= RAW_SKATE_MEDIAN_MIN, note


def test_locomotion_clips_are_mirrored(cmu):
    result, _, _ = cmu
    lib = result.library
    skel = lib.skeleton
    names = {c.name for c in lib.clips}
    originals = [c for c in lib.clips if c.category in LOCOMOTION and not c.meta["mirrored"]]
    assert originals
    pairs = [("LeftWrist", "RightWrist"), ("lhand", "rhand"), ("LeftAnkle", "RightAnkle")]
    for c in originals:
        assert c.name + "_mirror" in names
        m = lib.get(c.name + "_mirror")
        assert m.meta["mirror_of"] == c.name and m.category == c.category
        _, rot = c.clip.fk()
        _, rot_m = m.clip.fk()
        # Rest rotations are identity and the sagittal plane is x = 0 after
        # normalisation: a reflected rotation is (w, x, -y, -z) on the other side.
        for a, b in pairs:
            ia, ib = skel.index(a), skel.index(b)
            ref = rot[:, ib] * np.array([1.0, 1.0, -1.0, -1.0])
            d = np.abs(np.sum(ref * rot_m[:, ia], axis=-1))
            assert d.min() > 1 - 1e-4, (c.name, a)
        assert m.meta["turn_rad"] == pytest.approx(-c.meta["turn_rad"])
        if "start_foot" in c.meta:
            assert m.meta["start_foot"] != c.meta["start_foot"]
    assert not any(c.name.endswith("_mirror") for c in lib.clips if c.category.startswith("action:"))


def test_arrivals_record_final_arm_swing(cmu):
    result, _, _ = cmu
    for c in result.library.category("arrival"):
        swing = c.meta["arm_swing"]
        for side in ("left", "right"):
            assert swing[side]["end"] in (-1, 0, 1)
        k = 1
        v = c.annotations["arm_swing"][:, k]
        # Independent check of the right arm's last noticeable swing direction.
        pos, _ = c.clip.fk()
        xy, h = c.clip.floor_trajectory()
        r = result.library.provenance["roles"]
        wrist = result.library.skeleton.index(r["right_wrist"])
        local = analysis.heading_frame(pos[:, [wrist]], xy, h)[:, 0, 0]
        vel = np.gradient(local) * c.clip.fps
        f = swing["right"]["end_frame"]
        if f >= 0:
            assert np.sign(vel[f]) == swing["right"]["end"] or abs(vel[f]) < 0.05
            assert np.sign(v[f]) == swing["right"]["end"]


def _small_body():
    """A symmetric T-pose humanoid facing -Y with fingers, toes and a head (metres)."""
    rows = [("Hips", -1, (0, 0, 0.95)),
            ("LHip", 0, (0.09, 0, -0.05)), ("LKnee", 1, (0, 0, -0.42)), ("LAnkle", 2, (0, 0, -0.40)),
            ("LToe", 3, (0, -0.13, -0.06)), ("LToeTip", 4, (0, -0.05, 0)),
            ("RHip", 0, (-0.09, 0, -0.05)), ("RKnee", 6, (0, 0, -0.42)), ("RAnkle", 7, (0, 0, -0.40)),
            ("RToe", 8, (0, -0.13, -0.06)), ("RToeTip", 9, (0, -0.05, 0)),
            ("Spine", 0, (0, 0, 0.15)), ("Chest", 11, (0, 0, 0.25)), ("Neck", 12, (0, 0, 0.12)),
            ("Head", 13, (0, 0, 0.10)), ("HeadTop", 14, (0, 0, 0.15)),
            ("LClav", 12, (0.05, 0, 0.08)), ("LArm", 16, (0.12, 0, 0)), ("LElbow", 17, (0.28, 0, 0)),
            ("LWrist", 18, (0.25, 0, 0)), ("LTip", 19, (0.15, 0, 0)),
            ("RClav", 12, (-0.05, 0, 0.08)), ("RArm", 21, (-0.12, 0, 0)), ("RElbow", 22, (-0.28, 0, 0)),
            ("RWrist", 23, (-0.25, 0, 0)), ("RTip", 24, (-0.15, 0, 0))]
    ends = np.zeros(len(rows), bool)
    ends[[5, 10, 15, 20, 25]] = True
    return Skeleton(names=tuple(r[0] for r in rows), parents=[r[1] for r in rows],
                    offsets=[r[2] for r in rows], end_sites=ends)


def _pointing_clip(skel, frames=60, stroke=37, fps=30.0, noise=0.01):
    """Right elbow bent 90° except around ``stroke``, where it straightens: extension peaks there."""
    t = np.arange(frames)
    bump = np.exp(-0.5 * ((t - stroke) / 6.0) ** 2)          # 1 at the stroke
    rots = quat.identity((frames, skel.n_joints))
    elbow = skel.index("RElbow")
    rots[:, elbow] = quat.from_axis_angle([0, 0, 1], np.radians(90.0) * (1.0 - bump))
    # Small seeded wobble elsewhere, so nothing is artificially perfect.
    for j in (skel.index("Spine"), skel.index("LElbow"), skel.index("Neck")):
        rots[:, j] = quat.from_axis_angle(RNG.normal(size=3), noise * np.sin(t / 5.0 + RNG.uniform(0, 6)))
    root = np.tile([0.0, 0.0, 0.95], (frames, 1))
    return Clip(skel, fps, root, rots)


@pytest.mark.parametrize("stroke", [17, 37, 52])
def test_synthetic_stroke_detected_within_two_frames(stroke):
    skel = _small_body()
    roles = find_roles(skel)
    assert roles.names(skel)["right_wrist"] == "RWrist" and roles.names(skel)["right_shoulder"] == "RArm"
    clip = _pointing_clip(skel, stroke=stroke)
    info = detect_stroke(clip, roles)
    assert info.hand == "right"
    assert abs(info.frame - stroke) <= 2, info
    # Through the whole pipeline, from a take at another frame rate (60 fps → 30 fps).
    clip60 = _pointing_clip(skel, frames=120, stroke=2 * stroke, fps=60.0)
    res = build_library_from_clips([("pt", clip60)], action_labels={"pt": "point"})
    (c,) = res.library.category("action:point")
    assert abs(c.meta["stroke_frame"] - stroke) <= 2 and c.meta["stroke_method"] == "detected"
    assert abs(c.meta["stroke_source_frame"] - 2 * stroke) <= 4


def test_labelled_real_take_goes_through_stroke_detection_and_override(cmu_dir):
    clip = load_bvh(os.path.join(cmu_dir, "131_02.bvh")).clip
    piece = clip[600:840]                                   # 2 s of walking, arms swinging
    res = build_library_from_clips([("wave", piece)], action_labels={"wave": "point"})
    assert res.library.categories() == {"action:point": 1}
    (c,) = res.library.category("action:point")
    f, hand = c.meta["stroke_frame"], c.meta["hand"]
    assert 0 <= f < c.clip.n_frames and hand in ("left", "right")
    roles = res.library.provenance["roles"]
    pos, _ = c.clip.fk()
    skel = res.library.skeleton
    ext = np.linalg.norm(pos[:, skel.index(roles[f"{hand}_hand_tip"])]
                         - pos[:, skel.index(roles[f"{hand}_shoulder"])], axis=-1)
    assert ext[f] >= ext.max() - 0.02                       # at the extension plateau
    assert c.meta["extension_m"] == pytest.approx(ext[f], abs=1e-3)
    # The user's frame wins over the detection (frame of the 120 fps source).
    res2 = build_library_from_clips([("wave", piece)], action_labels={"wave": "point"},
                                    stroke_frames={"wave": 100})
    (c2,) = res2.library.category("action:point")
    assert c2.meta["stroke_method"] == "override" and c2.meta["stroke_frame"] == 25
    assert c2.meta["stroke_source_frame"] == 100


def test_folder_labels_by_subfolder_and_option(cmu_dir, tmp_path):
    clip = load_bvh(os.path.join(cmu_dir, "131_02.bvh")).clip
    (tmp_path / "point").mkdir()
    write_bvh(tmp_path / "point" / "p1.bvh", clip[600:760], scale=0.056444)
    write_bvh(tmp_path / "walk.bvh", clip, scale=0.056444)
    write_bvh(tmp_path / "w2.bvh", clip[600:760], scale=0.056444)
    (tmp_path / "notes.txt").write_text("not motion")
    res = import_bvh_folder(tmp_path, action_labels={"w2": "touch"})
    cats = res.library.categories()
    assert cats.get("action:point") == 1 and cats.get("action:touch") == 1 and cats.get("walk_cycle")
    assert "notes.txt" in res.ignored


def test_empty_folder_writes_nothing(tmp_path):
    out = tmp_path / "lib.npz"
    (tmp_path / "takes").mkdir()
    with pytest.raises(MotionImportError, match="no .bvh files"):
        import_bvh_folder(tmp_path / "takes", out_path=out)
    assert not out.exists()


def test_non_bvh_file_writes_nothing(tmp_path):
    (tmp_path / "take.bvh").write_text("this is not motion capture\n")
    out = tmp_path / "lib.npz"
    with pytest.raises(MotionImportError) as err:
        import_bvh_folder(tmp_path, out_path=out)
    assert "take.bvh:1" in str(err.value) and "HIERARCHY" in str(err.value)
    assert err.value.result.takes[0].status == "error"
    assert not out.exists() and os.listdir(tmp_path) == ["take.bvh"]   # no temporary left


@pytest.mark.parametrize("frames", [1, 90])
def test_static_pose_writes_nothing(cmu_dir, tmp_path, frames):
    clip = load_bvh(os.path.join(cmu_dir, "131_01.bvh")).clip
    still = clip[np.zeros(frames, dtype=int)]                 # one pose, held
    write_bvh(tmp_path / "still.bvh", still, scale=0.056444)
    out = tmp_path / "lib.npz"
    with pytest.raises(MotionImportError, match="no usable motion"):
        import_bvh_folder(tmp_path, out_path=out)
    assert not out.exists()


def _cli(args):
    code = ("import sys; from place_addon.core.cli_import import main; sys.exit(main(sys.argv[1:]))")
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return subprocess.run([sys.executable, "-c", code, *args], cwd=repo, capture_output=True,
                          text=True, timeout=60)


def test_cli_bad_input_exit_2_one_line_no_traceback(tmp_path):
    (tmp_path / "x.bvh").write_text("garbage")
    for args in ([str(tmp_path / "missing"), "--out", str(tmp_path / "a.npz")],
                 [str(tmp_path), "--out", str(tmp_path / "a.npz")],
                 [str(tmp_path), "--out", str(tmp_path / "a.npz"), "--label", "x"]):
        r = _cli(args)
        assert r.returncode == 2, r
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert r.stderr.startswith("import-bvh: error:")
    assert not (tmp_path / "a.npz").exists()


def test_cli_success(cmu_dir, tmp_path):
    out = tmp_path / "lib.npz"
    r = _cli([cmu_dir, "--out", str(out), "--fps", "30", "--quiet"])
    assert r.returncode == 0, r.stderr
    assert "wrote" in r.stdout and out.exists()
    assert load_library(str(out)).category("walk_cycle")


def test_cycle_phase_starts_at_its_strike_and_mirror_shifts_half_a_cycle(cmu):
    result, _, _ = cmu
    lib = result.library
    for c in lib.category("walk_cycle"):
        ph = c.annotations["phase"]
        start = 0.0 if c.meta["start_foot"] == "left" else 0.5
        assert np.all(np.isfinite(ph)), c.name
        d0 = abs((ph[0] - start + 0.5) % 1.0 - 0.5)
        assert d0 <= 0.1, (c.name, ph[0])
        # Over the cycle the phase advances by one whole turn (wrapping once).
        assert np.count_nonzero(np.diff(ph) < -0.5) == 1 or abs((ph[-1] - ph[0] + 0.5) % 1 - 0.5) < 0.1
    for c in lib.category("walk_cycle"):
        if c.meta["mirrored"]:
            orig = lib.get(c.meta["mirror_of"]).annotations["phase"]
            assert_allclose(c.annotations["phase"], np.mod(orig + 0.5, 1.0), atol=1e-9)
            assert np.array_equal(c.annotations["contacts"], lib.get(c.meta["mirror_of"]).annotations["contacts"][:, ::-1])
