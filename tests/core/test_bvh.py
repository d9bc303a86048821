"""BVH reader and writer: real CMU takes, round trips, channel layouts, units, bad input."""

import os

import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core import quat
from place_addon.core.bvh import CMU_UNIT, BVHError, load_bvh, read_bvh, write_bvh

SIMPLE = """HIERARCHY
ROOT Hips
{{
\tOFFSET 0 0 0
\tCHANNELS 6 {root_channels}
\tJOINT Spine
\t{{
\t\tOFFSET 0 {spine} 0
\t\tCHANNELS {joint_channels}
\t\tEnd Site
\t\t{{
\t\t\tOFFSET 0 {head} 0
\t\t}}
\t}}
}}
MOTION
Frames: 2
Frame Time: 0.0333333
{rows}
"""


def write(tmp_path, text, name="t.bvh"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def same_rotation(a, b, atol):
    assert_allclose(np.abs(np.sum(a * b, axis=-1)), 1.0, atol=atol)


def test_reads_cmu_take(cmu_dir):
    data = load_bvh(os.path.join(cmu_dir, "131_01.bvh"))
    clip = data.clip
    assert clip.n_frames == 994 and clip.fps == 120.0
    assert data.scale == pytest.approx(CMU_UNIT)
    # 31 joints plus their End Sites, rooted at Hips.
    assert clip.skeleton.n_joints - int(clip.skeleton.end_sites.sum()) == 31
    assert clip.skeleton.names[0] == "Hips"
    pos, _ = clip.fk()
    head, toe = clip.skeleton.index("Head"), clip.skeleton.index("LeftToe")
    # Z up after conversion, human-sized: the head joint 1.1–1.9 m above the toes.
    assert 1.1 < np.median(pos[:, head, 2] - pos[:, toe, 2]) < 1.9
    # The take walks about 2.6 m (mocap README).
    xy, _ = clip.floor_trajectory()
    assert 2.2 < np.linalg.norm(xy[-1] - xy[0]) < 3.0


@pytest.mark.parametrize("take", ["131_01.bvh", "131_02.bvh"])
def test_write_read_round_trip_on_real_takes(cmu_dir, tmp_path, take):
    data = load_bvh(os.path.join(cmu_dir, take))
    out = str(tmp_path / "rt.bvh")
    write_bvh(out, data.clip, order="ZYX", scale=data.scale)
    back = load_bvh(out)          # unit recognised again from the CMU names
    assert back.scale == pytest.approx(data.scale)
    assert back.clip.skeleton.same_as(data.clip.skeleton, atol=1e-6)
    assert_allclose(back.clip.root_translation, data.clip.root_translation, atol=1e-6)
    same_rotation(back.clip.rotations, data.clip.rotations, atol=1e-6)
    assert back.clip.fps == data.clip.fps


@pytest.mark.parametrize("order", ["XYZ", "YZX", "ZXY"])
def test_round_trip_other_orders_and_metres(tmp_path, order, cmu_dir):
    clip = read_bvh(os.path.join(cmu_dir, "131_02.bvh"))[::25]
    out = str(tmp_path / "o.bvh")
    write_bvh(out, clip, order=order, scale=0.01)   # centimetres
    back = read_bvh(out, scale=0.01)
    assert_allclose(back.root_translation, clip.root_translation, atol=1e-6)
    same_rotation(back.rotations, clip.rotations, atol=1e-6)
    assert "Zrotation" in open(out).read().split("CHANNELS 6")[1].split("\n")[0]


def test_channel_orders_mean_intrinsic_rotations(tmp_path):
    text = SIMPLE.format(root_channels="Xposition Yposition Zposition Xrotation Yrotation Zrotation",
                         joint_channels="3 Yrotation Xrotation Zrotation", spine=10, head=20,
                         rows="0 90 0 90 0 0 0 0 0\n1 90 2 0 90 0 30 0 0")
    clip = read_bvh(write(tmp_path, text), scale=0.01)
    # Root frame 0: +90° about file X; file X stays world X.
    same_rotation(clip.rotations[0, 0], quat.from_axis_angle([1, 0, 0], np.pi / 2), 1e-9)
    # Root frame 1: +90° about file Y (world Z after Y-up -> Z-up).
    same_rotation(clip.rotations[1, 0], quat.from_axis_angle([0, 0, 1], np.pi / 2), 1e-9)
    # Joint frame 1: Y then X then Z intrinsic -> only the Y angle (30°) is set; file Y = world Z.
    same_rotation(clip.rotations[1, 1], quat.from_axis_angle([0, 0, 1], np.radians(30)), 1e-9)
    # Positions: file (1, 90, 2) cm -> world (0.01, -0.02, 0.9) m.
    assert_allclose(clip.root_translation[1], [0.01, -0.02, 0.90], atol=1e-12)
    assert_allclose(clip.skeleton.offsets[1], [0.0, 0.0, 0.10], atol=1e-12)
    assert clip.skeleton.end_sites.tolist() == [False, False, True]
    assert clip.skeleton.names[2] == "Spine_End"


def test_six_channel_joints_and_z_up(tmp_path):
    text = SIMPLE.format(root_channels="Zrotation Yrotation Xrotation Xposition Yposition Zposition",
                         joint_channels="6 Xposition Yposition Zposition Zrotation Yrotation Xrotation",
                         spine=0.3, head=0.4,
                         rows="0 0 0 1 2 1   0 0.3 0   0 0 0\n0 0 0 1 2 1   0 0.3 0   0 0 0")
    data = load_bvh(write(tmp_path, text), scale=1.0, up="Z")
    # Position channels may come after rotations; root sits at its channels.
    assert_allclose(data.clip.root_translation[0], [1, 2, 1])
    assert_allclose(data.clip.skeleton.offsets[1], [0, 0.3, 0])
    assert data.warnings == []


def test_moving_six_channel_joint_is_reported(tmp_path):
    text = SIMPLE.format(root_channels="Xposition Yposition Zposition Zrotation Yrotation Xrotation",
                         joint_channels="6 Xposition Yposition Zposition Zrotation Yrotation Xrotation",
                         spine=10, head=20,
                         rows="0 90 0 0 0 0  0 10 0 0 0 0\n0 90 0 0 0 0  0 14 0 0 0 0")
    data = load_bvh(write(tmp_path, text), scale=0.01)
    assert len(data.warnings) == 1 and "Spine" in data.warnings[0]


@pytest.mark.parametrize("height, unit", [(1.7, 1.0), (170.0, 0.01), (67.0, 0.0254), (1700.0, 0.001)])
def test_unit_inference_from_rest_height(tmp_path, height, unit):
    text = SIMPLE.format(root_channels="Xposition Yposition Zposition Zrotation Yrotation Xrotation",
                         joint_channels="3 Zrotation Yrotation Xrotation", spine=height / 2,
                         head=height / 2, rows="0 0 0 0 0 0 0 0 0\n0 0 0 0 0 0 0 0 0")
    assert load_bvh(write(tmp_path, text)).scale == unit


def test_unrecognisable_unit_asks_for_explicit_scale(tmp_path):
    text = SIMPLE.format(root_channels="Xposition Yposition Zposition Zrotation Yrotation Xrotation",
                         joint_channels="3 Zrotation Yrotation Xrotation", spine=4, head=4,
                         rows="0 0 0 0 0 0 0 0 0\n0 0 0 0 0 0 0 0 0")
    with pytest.raises(BVHError, match="scale="):
        load_bvh(write(tmp_path, text))


GOOD_ROWS = "0 90 0 0 0 0 0 0 0\n0 90 0 0 0 0 0 0 0"


def good_text(**kw):
    args = dict(root_channels="Xposition Yposition Zposition Zrotation Yrotation Xrotation",
                joint_channels="3 Zrotation Yrotation Xrotation", spine=10, head=20, rows=GOOD_ROWS)
    args.update(kw)
    return SIMPLE.format(**args)


@pytest.mark.parametrize("text, line, words", [
    (good_text(rows="0 90 0 0 0 0 0 0 0"), 19, "truncated"),
    (good_text(rows="0 90 0 0 0 0 0 0 0\n0 90 0 0 0 0 0 0"), 20, "expected 9 values, found 8"),
    (good_text(rows="0 90 0 0 0 0 0 0 0\n0 90 0 zero 0 0 0 0 0"), 20, "'zero' is not a number"),
    (good_text(joint_channels="2 Zrotation Yrotation"), 9, "channel count"),
    (good_text(joint_channels="3 Zrotation Yrotation Xposition"), 9, "three distinct rotations"),
    ("HIERARCHY\nMOTION\nFrames: 1\nFrame Time: 0.1\n0\n", 2, "empty hierarchy"),
    ("", None, "empty"),
    ("HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0\n}\n", 5, "must be a number"),
    (good_text().replace("Frames: 2", "Frames: two"), 17, "integer"),
    (good_text().replace("Frame Time: 0.0333333", "Frame Time: -1"), 18, "positive"),
    (good_text().replace("MOTION\n", ""), 16, "unexpected 'Frames:'"),
    (good_text().replace("\t}\n}\nMOTION", "\t}\nMOTION"), None, "file ends inside HIERARCHY"),
])
def test_bad_input_names_file_and_line(tmp_path, text, line, words):
    path = write(tmp_path, text)
    with pytest.raises(BVHError) as err:
        load_bvh(path, scale=0.01)
    message = str(err.value)
    assert message.startswith(path)
    assert words in message
    if line is not None:
        assert message.startswith(f"{path}:{line}:")


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(BVHError, match="no such file"):
        load_bvh(str(tmp_path / "nope.bvh"))
    with pytest.raises(BVHError, match="folder"):
        load_bvh(str(tmp_path))


def _mutate(lines, rng):
    lines = list(lines)
    kind = rng.integers(7)
    i = int(rng.integers(len(lines)))
    if kind == 0:                                   # drop a line
        del lines[i]
    elif kind == 1:                                 # truncate the file
        lines = lines[:i]
        if lines and rng.random() < 0.5:
            lines[-1] = lines[-1][: int(rng.integers(len(lines[-1]) + 1))]
    elif kind == 2:                                 # garbage token
        words = lines[i].split() or [""]
        words[int(rng.integers(len(words)))] = rng.choice(["x", "nan", "inf", "{", "}", "-", "1e999", "JOINT"])
        lines[i] = " ".join(words)
    elif kind == 3:                                 # duplicate a line
        lines.insert(i, lines[i])
    elif kind == 4:                                 # change a number in the hierarchy or header
        lines[i] = "".join(c if not c.isdigit() else str(rng.integers(10)) for c in lines[i])
    elif kind == 5:                                 # delete a word
        words = lines[i].split()
        if words:
            del words[int(rng.integers(len(words)))]
        lines[i] = " ".join(words)
    else:                                           # binary junk
        lines[i] = "\x00\xff" + lines[i]
    return lines


def test_seeded_mutations_of_real_files_give_a_clip_or_a_bvh_error(cmu_dir, tmp_path):
    rng = np.random.default_rng(1234)
    outcomes = {"clip": 0, "error": 0}
    for take in ("131_01.bvh", "131_02.bvh"):
        lines = open(os.path.join(cmu_dir, take)).read().splitlines()
        motion = lines.index("MOTION")
        # Mutations concentrate on the hierarchy and header, where parsing is subtle;
        # a short motion block keeps each parse fast.
        short = lines[:motion + 1] + ["Frames: 12", lines[motion + 2]] + lines[motion + 3:motion + 15]
        for k in range(150):
            text = "\n".join(_mutate(short, rng)) + "\n"
            path = tmp_path / f"m{k}.bvh"
            path.write_text(text, errors="surrogateescape")
            try:
                clip = read_bvh(str(path), scale=CMU_UNIT)
            except BVHError as exc:
                assert str(exc).startswith(str(path))
                outcomes["error"] += 1
            else:
                assert np.all(np.isfinite(clip.rotations)) and clip.n_frames >= 1
                outcomes["clip"] += 1
    # Both outcomes occur, so the mutations really exercise the error paths.
    assert outcomes["error"] > 50 and outcomes["clip"] > 20, outcomes
