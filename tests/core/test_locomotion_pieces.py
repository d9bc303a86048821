"""The body joints a locomotion set screens against obstacles (``LocomotionSet.body_joints``):
the legs from the knee to the toes and both arms from the shoulder to the fingers, on the
built-in skeleton and on a real capture's (CMU), whose toes stand out wider than its hands
at rest and must not be taken for arms."""
import os

import pytest

from place_addon.core import importer, prepcache
from place_addon.core.importer import find_roles, import_bvh_folder
from place_addon.core.library import load_library
from place_addon.core.locomotion import pieces, synthesis
from place_addon.core.locomotion.pieces import LocomotionSet, leg_chains

LIB_PATH = os.path.join(os.path.dirname(__file__), "..", "..", "place_addon", "data", "builtin_library.npz")

BUILTIN_ARMS = {side: {f"{side}Arm", f"{side}ForeArm", f"{side}Hand", f"{side}HandIndex1",
                       f"{side}HandIndex2", f"{side}HandIndex3"} for side in ("Left", "Right")}
BUILTIN_LEGS = {side: {f"{side}Leg", f"{side}Foot", f"{side}ToeBase"} for side in ("Left", "Right")}
# CMU: LeftShoulder is the upper arm; lhand/LFingers and LThumb hang from the wrist.
CMU_ARMS = {"Left": {"LeftShoulder", "LeftElbow", "LeftWrist", "lhand", "LFingers", "LThumb"},
            "Right": {"RightShoulder", "RightElbow", "RightWrist", "rhand", "RFingers", "RThumb"}}
CMU_LEGS = {side: {f"{side}Knee", f"{side}Ankle", f"{side}Toe"} for side in ("Left", "Right")}


@pytest.fixture(scope="module")
def builtin_set():
    lib = load_library(LIB_PATH)
    return _locoset(lib)


@pytest.fixture(scope="module")
def cmu_set(cmu_dir):
    return _locoset(import_bvh_folder(cmu_dir).library)


def _locoset(library):
    roles = find_roles(library.skeleton)
    return LocomotionSet.from_library(library, leg_chains(library.skeleton,
                                                          (roles.left_ankle, roles.right_ankle)))


@pytest.mark.parametrize("which, arms, legs", [("builtin_set", BUILTIN_ARMS, BUILTIN_LEGS),
                                               ("cmu_set", CMU_ARMS, CMU_LEGS)])
def test_screened_joints_are_both_arms_to_the_fingers_and_the_legs_to_the_toes(which, arms, legs,
                                                                             request):
    locoset = request.getfixturevalue(which)
    sk = locoset.skeleton
    chosen = {sk.names[j] for j in locoset.body_joints}
    assert chosen == set().union(*arms.values(), *legs.values())
    # The synthesis' limb capsules (step screening and clearance repair) reach each hand's
    # tip: a capsule ends at an end site below the wrist on both sides.
    par, chi, _ = synthesis._limb_capsule_samples(locoset)
    roles = find_roles(sk)
    for wrist in (roles.left_wrist, roles.right_wrist):
        hand_ends = [int(c) for c in chi if sk.end_sites[c] and wrist in sk.chain(int(c))]
        assert hand_ends, sk.names[wrist]


def test_the_preparation_key_covers_the_code_that_finds_the_arms(monkeypatch):
    # The arms come from importer.find_roles: an edit there may change the screened joints,
    # so the cached set must be keyed on its source too.
    seen = []
    real = prepcache.source_digest
    monkeypatch.setattr(prepcache, "source_digest", lambda *mods: seen.extend(mods) or real(*mods))
    lib = load_library(LIB_PATH)
    pieces._prepared_key(lib.skeleton, [], (("LeftUpLeg", "LeftLeg", "LeftFoot"),
                                            ("RightUpLeg", "RightLeg", "RightFoot")))
    assert importer in seen and pieces in seen
