"""The built-in library: coverage, person-likeness measured from the motion, file agreement.

Thresholds (issue 3): walking 1.1–1.5 m/s; 95–125 steps/min; skate ≤ 0.5 cm for every
detected contact (analysis.foot_contacts on ankles and toes with their rest heights);
no foot joint more than 1 cm below its rest height; local joint angular acceleration
≤ ANG_ACC_BOUND at 30 fps (CMU 131_01/131_02 resampled to 30 fps reach 411–459 rad/s²
at the knees and 540–929 at ankles/toes, so the bound sits below real capture);
pointing strokes held ≥ 0.2 s.
"""

import math
import os

import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core import builtin_library, humanoid, library, library_quality, quat

ANG_ACC_BOUND = 400.0         # rad/s², any joint, any clip
SKATE_MAX = 0.005             # m per contact
BELOW_FLOOR = 0.01            # m
LOCOMOTION = ("departure", "arrival", "walk_cycle", "short_range")


@pytest.fixture(scope="module")
def lib():
    return builtin_library.build_builtin_library()


@pytest.fixture(scope="module")
def measured(lib):
    return {c.name: library_quality.measure_clip(c.clip) for c in lib.clips}


def originals(lib, cat):
    return [c for c in lib.category(cat) if not c.meta["mirrored"]]


def assert_same_meta(a, b, rtol=1e-9):
    """JSON metadata equal; floats (measured figures in m, deg, m/s) to ``rtol`` or 1e-4
    absolute, which absorbs last-bit differences between numpy builds."""
    assert type(a) is type(b) or {type(a), type(b)} <= {int, float}, (a, b)
    if isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            assert_same_meta(a[k], b[k], rtol)
    elif isinstance(a, list):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            assert_same_meta(x, y, rtol)
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=rtol, abs=1e-4)
    else:
        assert a == b


def test_committed_file_agrees_with_the_generator(lib):
    path = builtin_library.DEFAULT_PATH
    assert os.path.getsize(path) <= 5e6
    disk = library.load_library(path)
    assert disk.provenance["generator_version"] == builtin_library.GENERATOR_VERSION
    assert [c.name for c in disk.clips] == [c.name for c in lib.clips]
    for a, b in zip(disk.clips, lib.clips):
        assert a.category == b.category
        assert_same_meta(a.meta, b.meta)
        assert_allclose(a.clip.root_translation, b.clip.root_translation, atol=builtin_library.FILE_TOLERANCE)
        # Quaternions are stored as float32: compare as rotations (sign-insensitive).
        d = np.abs(np.sum(a.clip.rotations * b.clip.rotations, -1))
        assert np.all(d > 1 - builtin_library.FILE_TOLERANCE)
        for key in b.annotations:
            assert_allclose(a.annotations[key], b.annotations[key], atol=builtin_library.FILE_TOLERANCE)


def test_two_builds_are_identical(lib):
    # Same names, metadata and contacts exactly; floats to 1e-12.  Bit-for-bit equality
    # is not a property numpy offers: the rounding of small reductions can depend on
    # where an array lands in memory, and CI saw last-bit differences in root_xyh.
    again = builtin_library.build_builtin_library()
    assert [c.name for c in again.clips] == [c.name for c in lib.clips]
    for a, b in zip(again.clips, lib.clips):
        assert a.name == b.name
        assert_same_meta(a.meta, b.meta, rtol=1e-12)
        assert_allclose(a.clip.rotations, b.clip.rotations, rtol=0, atol=1e-12)
        assert_allclose(a.clip.root_translation, b.clip.root_translation, rtol=0, atol=1e-12)
        for key in b.annotations:
            if b.annotations[key].dtype == bool:
                assert np.array_equal(a.annotations[key], b.annotations[key])
            else:
                assert_allclose(a.annotations[key], b.annotations[key], rtol=0, atol=1e-12)


def test_round_trip(lib, tmp_path):
    path = str(tmp_path / "lib.npz")
    library.save_library(lib, path)
    back = library.load_library(path)
    assert back.categories() == lib.categories()
    assert back.skeleton == lib.skeleton
    assert back.provenance["grid"] == library.load_library(builtin_library.DEFAULT_PATH).provenance["grid"]


def test_categories_annotations_and_mirrors(lib):
    cats = lib.categories()
    for cat in LOCOMOTION + ("idle", "action:point"):
        assert cats.get(cat, 0) >= 2, cat
    names = {c.name for c in lib.clips}
    for c in lib.clips:
        T = c.clip.n_frames
        assert c.annotations["contacts"].shape == (T, 2) and c.annotations["contacts"].dtype == bool
        ph = c.annotations["phase"]
        assert ph.shape == (T,) and np.all((ph >= 0) & (ph < 1))
        xy, h = c.clip.floor_trajectory()
        assert_allclose(c.annotations["root_xyh"], np.concatenate([xy, h[:, None]], -1), atol=1e-9)
        if c.meta["mirrored"]:
            assert c.meta["mirror_of"] in names
        else:
            assert c.name + "_m" in names
    # A mirror image really is one: the mirrored clip's left wrist follows the original's right.
    c = lib.get("point_az+045_h100")
    m = lib.get("point_az+045_h100_m")
    p, _ = c.clip.fk()
    q, _ = m.clip.fk()
    sk = lib.skeleton
    assert_allclose(q[:, sk.index("LeftHand")] * [-1, 1, 1], p[:, sk.index("RightHand")], atol=1e-6)


def test_feet_planted_without_skate_and_above_floor(lib, measured):
    sk = lib.skeleton
    heel = np.array([0.0, 0.06, -0.08])     # the heel point (not a joint): behind and below the ankle
    for c in lib.clips:
        m = measured[c.name]
        assert m["skate"].size > 0, c.name
        assert m["skate"].max() <= SKATE_MAX, (c.name, m["skate"].max())
        assert m["lowest"] >= -BELOW_FLOOR, c.name
        pos, rot = c.clip.fk()
        for side in ("Left", "Right"):
            j = sk.index(side + "Foot")
            heel_z = pos[:, j, 2] + quat.rotate(rot[:, j], heel)[:, 2]
            assert heel_z.min() >= -BELOW_FLOOR, c.name
            assert pos[:, sk.index(side + "Toe_End"), 2].min() >= 0.025 - BELOW_FLOOR, c.name


def test_no_joint_popping(lib, measured):
    worst = max(float(measured[c.name]["max_angular_acceleration"].max()) for c in lib.clips)
    assert worst <= ANG_ACC_BOUND, worst


def test_walking_speed_and_cadence(lib, measured):
    for c in lib.category("walk_cycle"):
        m = measured[c.name]
        assert 1.1 <= m["speed"] <= 1.5, (c.name, m["speed"])
    fps = builtin_library.FPS
    for c in lib.category("departure") + lib.category("arrival"):
        xy, _ = c.clip.floor_trajectory()
        # Steady part: the last cycle of a departure, the first of an arrival.
        span = int(2 * 15)
        a, b = (len(xy) - 1 - span, len(xy) - 1) if c.category == "departure" else (0, span)
        v = np.linalg.norm(xy[b] - xy[a]) / (span / fps)
        assert 1.1 <= v <= 1.5, (c.name, v)
    for cat in LOCOMOTION:
        for c in lib.category(cat):
            cad = measured[c.name]["cadence"]
            assert 95.0 <= cad <= 125.0, (c.name, cad)


def test_arms_swing_opposite_to_legs(lib, measured):
    for c in lib.category("walk_cycle") + lib.category("departure") + lib.category("arrival"):
        for side, r in measured[c.name]["arm_leg_correlation"].items():
            assert r["opposite"] > 0.5, (c.name, side, r)
            assert r["same"] < -0.3, (c.name, side, r)


def _circular_max_gap(deg):
    a = np.sort(np.mod(np.asarray(deg), 360.0))
    return float(np.max(np.diff(np.concatenate([a, [a[0] + 360.0]]))))


def test_departure_and_arrival_coverage_measured_from_motion(lib):
    dep, arr = [], []
    for c in lib.category("departure"):
        xy, h = c.clip.floor_trajectory()
        d = xy[-1] - xy[-31]
        dep.append(math.degrees(math.atan2(d[1], d[0]) - h[0]))
    for c in lib.category("arrival"):
        xy, h = c.clip.floor_trajectory()
        d = xy[30] - xy[0]
        arr.append(math.degrees(h[-1] - math.atan2(d[1], d[0])))
    assert _circular_max_gap(dep) <= 30.0
    assert _circular_max_gap(arr) <= 30.0
    # Sharp turns (paper §5): a 180° departure has turned round (±15°) by the fourth
    # touchdown, 2.2 s in, within 0.6 m of where it stood.
    k = int(2.2 * builtin_library.FPS)
    for name in ("departure_180", "departure_180_m"):
        xy, h = lib.get(name).clip.floor_trajectory()
        assert abs(abs(h[k] - h[0]) - math.pi) < math.radians(15)
        assert np.linalg.norm(xy[k] - xy[0]) < 0.6


def test_walk_cycles_are_cyclic_and_turn(lib):
    turns = []
    for c in lib.category("walk_cycle"):
        rel = library_quality.body_frame(c.clip)
        mismatch = np.max(np.linalg.norm(rel[-1] - rel[0], axis=-1))
        assert mismatch < 0.01, (c.name, mismatch)
        _, h = c.clip.floor_trajectory()
        turns.append(math.degrees(h[-1] - h[0]))
        con = c.annotations["contacts"]
        foot = 0 if c.meta["start_foot"] == "left" else 1
        assert con[0, foot] and con[-1, foot]
    for want in (0, 10, -10, 20, -20, 35, -35):
        assert min(abs(t - want) for t in turns) < 1.0, want


def test_short_range_coverage(lib, measured):
    disp, turn = [], []
    for c in lib.category("short_range"):
        xy, h = c.clip.floor_trajectory()
        disp.append(np.linalg.norm(xy[-1] - xy[0]))
        turn.append(math.degrees(h[-1] - h[0]))
        steps = len(measured[c.name]["touchdowns"])
        assert 2 <= steps <= 4, (c.name, steps)
        assert np.linalg.norm(np.diff(xy[-5:], axis=0), axis=-1).max() < 1e-3   # ends at rest
    assert max(disp) >= 1.45 and min(disp) < 0.05
    assert max(turn) >= 175 and min(turn) <= -175
    # Long displacements are combined with large turns.
    assert any(d >= 1.45 and abs(t) >= 175 for d, t in zip(disp, turn))


def test_idle_shifts_weight(lib):
    for c in lib.category("idle"):
        xy, _ = c.clip.floor_trajectory()
        lateral = np.ptp(xy[:, 0])
        assert 0.01 < lateral < 0.12, (c.name, lateral)


def test_pointing_cluster(lib):
    sk = lib.skeleton
    fps = builtin_library.FPS
    hands = {"left": 0, "right": 0}
    heights, azimuths = [], []
    for c in lib.category("action:point"):
        meta = c.meta
        hands[meta["hand"]] += 1
        side = "Left" if meta["hand"] == "left" else "Right"
        pos, _ = c.clip.fk()
        tip = pos[:, sk.index(side + "HandIndexTip")]
        wrist = pos[:, sk.index(side + "Hand")]
        speed = np.linalg.norm(np.gradient(tip, axis=0) * fps, axis=-1)
        k = meta["stroke_frame"]
        still = speed < 0.1
        a = k
        while a > 0 and still[a - 1]:
            a -= 1
        b = k
        while b + 1 < len(still) and still[b + 1]:
            b += 1
        assert still[k] and (b - a) / fps >= 0.2, (c.name, (b - a) / fps)
        ray = tip[k] - wrist[k]
        target = np.array(meta["target"])
        want = target - wrist[k]
        err = math.degrees(math.acos(np.clip(np.dot(ray, want) / np.linalg.norm(ray) / np.linalg.norm(want), -1, 1)))
        assert err < 1.0, (c.name, err)
        heights.append(target[2])
        # Azimuth of the pointing ray, measured from the motion, relative to the body's facing.
        _, h = c.clip.floor_trajectory()
        azimuths.append(math.degrees(math.remainder(math.atan2(ray[1], ray[0]) - h[k], 2 * math.pi)))
        assert meta["arm_swing"][meta["hand"]] in (-1, 1)
    assert hands["left"] >= 12 and hands["right"] >= 12
    assert min(heights) <= 0.05 and max(heights) >= humanoid.HEIGHT
    assert min(azimuths) <= -80 and max(azimuths) >= 80


def test_contact_sheet_selection_names_exist(lib):
    sel = builtin_library.contact_sheet_selection(lib)
    assert set(sel) == set(lib.categories())
    for names in sel.values():
        assert names
        for n in names:
            lib.get(n)
