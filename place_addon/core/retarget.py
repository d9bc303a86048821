"""Retargeting: a clip of the library skeleton onto another character's rig.

Contract
--------
**Rig.**  :class:`TargetRig` describes the user's armature in world space (metres,
Z up): bone names, parents (topologically sorted), rest heads and tails, and rest
orientations (each bone's frame, w-x-y-z).  The Blender glue reads it from an
armature (:mod:`place_addon.blender.retarget`); nothing here knows about Blender.

**Mapping.**  :class:`BoneMap` pairs library joints with rig bones (``{joint: bone}``),
named after a preset or "custom".  Presets (:data:`PRESETS`) are written against the
built-in humanoid's joint names (Mixamo's own names without the ``mixamorig:``
prefix): ``mixamo``, ``rigify_def`` (Rigify's deform bones), ``rigify_fk`` (the
control rig's FK controls), ``mpfb`` (MakeHuman/MPFB default skeleton) and
``cmu_bvh`` (a CMU take as Blender's BVH importer creates it).
:func:`guess_mapping` picks the preset that covers the rig, else finds the body by
names and topology (``importer.find_roles``).  A mapping is saved and loaded as JSON
(:meth:`BoneMap.to_json` / :meth:`BoneMap.from_json`) so a user can edit it.

**Transfer** (:func:`retarget_clip`).  For every mapped joint, ``D = W_src · R_src⁻¹``
(its world rotation away from rest) is applied to the bone's rest frame through an
alignment ``A`` between the two rest poses: ``W_bone = D · A · R_bone``, where ``A``
turns the bone's rest frame (its direction towards the next mapped joint, and the
character's forward) onto the joint's.  So a rig resting in an A-pose, facing +Y,
or with any bone rolls gets the same world-space limb directions as the library
character.  Unmapped bones keep their rest pose relative to their parents.

Root: the hips' height above the floor is scaled by the ratio of the rigs' rest hips
heights; the horizontal root motion is scaled by the ratio of their leg lengths
(hip → knee → ankle) about the root's position at ``anchor_frame`` (the arrival:
where the demonstration happens stays where it was planned; the start moves by
``(s − 1)`` times its distance, reported as ``start_offset_m``).

**Clean-up on the target rig**, in this order:

* feet: contacts found on the *source* motion (``analysis.foot_contacts``) are
  planted on the rig with the analytical two-bone IK (``locomotion.footfix``);
* pointing: on frames where the source's pointing ray (wrist → index tip) is within
  ``POINT_FULL_DEG`` of the target, the rig's upper arm and then its hand are turned
  so that its ray passes through the target; fading out to ``POINT_NONE_DEG``;
* gaze: likewise for every eye (or the head when the rig has no eye bones) and the
  points the source looks at (observer, target).

Missing bones degrade: no index finger → the hand's forward axis (the library's
wrist → tip direction carried into the hand's frame) is the pointing ray; no eyes →
the head's forward axis is the gaze; no neck → the head alone.  The
:class:`RetargetReport` lists what was mapped, skipped and how pointing and gaze are
measured on the rig.

Errors (a mapping naming bones the rig lacks, a rig without legs) raise
:class:`RetargetError` with one line naming the bone or role.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .analysis import foot_contacts
from .clip import Clip
from .kinematics import fk, local_from_world
from .locomotion.footfix import plant_feet
from .skeleton import Skeleton

__all__ = ["TargetRig", "BoneMap", "RetargetError", "RetargetReport", "RetargetResult",
           "PRESETS", "preset", "guess_mapping", "retarget_clip", "rig_metrics",
           "POINT_FULL_DEG", "POINT_NONE_DEG"]

UP = np.array([0.0, 0.0, 1.0])
POINT_FULL_DEG = 3.0     # source ray this close to a goal: the rig's ray is put exactly on it
POINT_NONE_DEG = 10.0    # farther: no correction (the hand or eye is on its way elsewhere)
_SIDES = (("Left", "L"), ("Right", "R"))


class RetargetError(ValueError):
    """The rig or the mapping cannot be used; the message names the bone or role."""


# --------------------------------------------------------------------------- rig


@dataclass(frozen=True, eq=False)
class TargetRig:
    names: tuple
    parents: np.ndarray           # (B,) −1 for roots, parents before children
    heads: np.ndarray             # (B, 3) rest, world
    tails: np.ndarray             # (B, 3) rest, world
    rest_rotations: np.ndarray    # (B, 4) rest bone frames, world
    name: str = "rig"
    forward: tuple = (0.0, -1.0, 0.0)   # a hint of where it faces (its object's axes), for guessing

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        par = np.asarray(self.parents, dtype=np.int64).reshape(-1)
        B = len(names)
        if B == 0:
            raise RetargetError(f"rig {self.name!r} has no bones")
        if par.shape != (B,) or np.any(par >= np.arange(B)):
            raise RetargetError(f"rig {self.name!r}: parents must come before their children")
        for attr, shape in (("heads", (B, 3)), ("tails", (B, 3)), ("rest_rotations", (B, 4))):
            a = np.asarray(getattr(self, attr), dtype=float)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise RetargetError(f"rig {self.name!r}: {attr} must be finite with shape {shape}")
            object.__setattr__(self, attr, quat.normalize(a) if attr == "rest_rotations" else a)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", par)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    def index(self, name):
        return self._index[name]

    def has(self, name):
        return name in self._index

    def skeleton(self, bones=None) -> Skeleton:
        """A core skeleton of ``bones`` (an ancestor-closed subset, default all) whose joint
        frames are the bone frames: FK at rest reproduces heads and rest orientations."""
        keep = list(range(len(self.names))) if bones is None else sorted(self.index(b) for b in bones)
        col = {b: i for i, b in enumerate(keep)}
        parents, offsets, rest = [], [], []
        for b in keep:
            p = int(self.parents[b])
            if p >= 0 and p in col:
                inv_p = quat.inv(self.rest_rotations[p])
                parents.append(col[p])
                offsets.append(quat.rotate(inv_p, self.heads[b] - self.heads[p]))
                rest.append(quat.mul(inv_p, self.rest_rotations[b]))
            else:
                parents.append(-1)
                offsets.append(self.heads[b])
                rest.append(self.rest_rotations[b])
        if sum(p < 0 for p in parents) != 1:
            raise RetargetError(f"rig {self.name!r}: the chosen bones do not hang from one root")
        return Skeleton(tuple(self.names[b] for b in keep), parents, offsets, rest,
                        forward=(0.0, -1.0, 0.0))

    def guess_skeleton(self) -> Skeleton:
        """All bones plus a tip joint ``<bone>.tip`` at every leaf bone's tail, world-aligned
        (identity rest rotations), for finding the body's roles.  Extra root bones (props,
        controls) hang from the first."""
        parents, offsets = [], []
        for b in range(len(self.names)):
            p = int(self.parents[b])
            if b == 0:
                parents.append(-1)
                offsets.append(self.heads[0])
                continue
            p = p if p >= 0 else 0
            parents.append(p)
            offsets.append(self.heads[b] - self.heads[p])
        has_child = np.zeros(len(self.names), bool)
        has_child[self.parents[self.parents >= 0]] = True
        leaves = np.flatnonzero(~has_child)
        names = list(self.names) + [self.names[b] + ".tip" for b in leaves]
        parents += [int(b) for b in leaves]
        offsets += [self.tails[b] - self.heads[b] for b in leaves]
        ends = [False] * len(self.names) + [True] * len(leaves)
        return Skeleton(tuple(names), parents, offsets, end_sites=ends, forward=self.forward)


# --------------------------------------------------------------------------- mapping


@dataclass(frozen=True)
class BoneMap:
    pairs: dict                       # library joint -> rig bone
    name: str = "custom"

    def to_json(self) -> str:
        return json.dumps({"preset": self.name, "bones": dict(self.pairs)}, indent=1)

    @classmethod
    def from_json(cls, text: str, where: str = "mapping") -> "BoneMap":
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise RetargetError(f"{where}: not valid JSON ({exc})") from None
        bones = data.get("bones") if isinstance(data, dict) else None
        if not isinstance(bones, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                                   for k, v in bones.items()):
            raise RetargetError(f"{where}: expected {{\"bones\": {{library joint: rig bone}}}}")
        return cls(dict(bones), str(data.get("preset", "custom")))

    def resolved(self, source: Skeleton, rig: TargetRig):
        """``(pairs present in both, skipped joints, errors)``: joints of ``source`` with a bone."""
        pairs, skipped, missing = {}, [], []
        used = {}
        for j, b in self.pairs.items():
            if not source.has(j):
                continue
            if not rig.has(b):
                missing.append(b)
                continue
            if b in used:
                raise RetargetError(f"mapping {self.name!r}: bone {b!r} is given to both "
                                    f"{used[b]!r} and {j!r}")
            used[b] = j
            pairs[j] = b
        skipped = [n for i, n in enumerate(source.names) if n not in pairs and not source.end_sites[i]]
        return pairs, skipped, missing


def _sided(table):
    """Expand ``{"{S}Arm": "upper_arm.{s}"}`` for both sides with the formats' side markers."""
    out = {}
    for j, b in table.items():
        if "{S}" not in j:
            out[j] = b
            continue
        for full, short in _SIDES:
            out[j.replace("{S}", full)] = b.replace("{S}", full).replace("{s}", short)
    return out


_BUILTIN = ["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "HeadTop_End"] + [
    "{S}" + n for n in ("Eye", "Shoulder", "Arm", "ForeArm", "Hand", "HandIndex1", "HandIndex2",
                        "HandIndex3", "UpLeg", "Leg", "Foot", "ToeBase", "Toe_End")]

PRESETS = {
    "mixamo": dict(_sided({**{n: "mixamorig:" + n for n in _BUILTIN},
                           "{S}HandIndexTip": "mixamorig:{S}HandIndex4"})),
    "rigify_def": _sided({
        "Hips": "DEF-spine", "Spine": "DEF-spine.001", "Spine1": "DEF-spine.002",
        "Spine2": "DEF-spine.003", "Neck": "DEF-spine.004", "Head": "DEF-spine.006",
        "{S}Shoulder": "DEF-shoulder.{s}", "{S}Arm": "DEF-upper_arm.{s}",
        "{S}ForeArm": "DEF-forearm.{s}", "{S}Hand": "DEF-hand.{s}",
        "{S}HandIndex1": "DEF-f_index.01.{s}", "{S}HandIndex2": "DEF-f_index.02.{s}",
        "{S}HandIndex3": "DEF-f_index.03.{s}", "{S}UpLeg": "DEF-thigh.{s}",
        "{S}Leg": "DEF-shin.{s}", "{S}Foot": "DEF-foot.{s}", "{S}ToeBase": "DEF-toe.{s}"}),
    "rigify_fk": _sided({
        "Hips": "torso", "Spine": "spine_fk.001", "Spine1": "spine_fk.002", "Spine2": "spine_fk.003",
        "Neck": "neck", "Head": "head", "{S}Eye": "eye.{s}",
        "{S}Shoulder": "shoulder.{s}", "{S}Arm": "upper_arm_fk.{s}",
        "{S}ForeArm": "forearm_fk.{s}", "{S}Hand": "hand_fk.{s}",
        "{S}HandIndex1": "f_index.01.{s}", "{S}HandIndex2": "f_index.02.{s}",
        "{S}HandIndex3": "f_index.03.{s}", "{S}UpLeg": "thigh_fk.{s}",
        "{S}Leg": "shin_fk.{s}", "{S}Foot": "foot_fk.{s}", "{S}ToeBase": "toe_fk.{s}"}),
    "mpfb": _sided({
        "Hips": "root", "Spine": "spine05", "Spine1": "spine03", "Spine2": "spine01",
        "Neck": "neck01", "Head": "head", "{S}Eye": "eye.{s}",
        "{S}Shoulder": "clavicle.{s}", "{S}Arm": "upperarm01.{s}",
        "{S}ForeArm": "lowerarm01.{s}", "{S}Hand": "wrist.{s}",
        "{S}HandIndex1": "finger2-1.{s}", "{S}HandIndex2": "finger2-2.{s}",
        "{S}HandIndex3": "finger2-3.{s}", "{S}UpLeg": "upperleg01.{s}",
        "{S}Leg": "lowerleg01.{s}", "{S}Foot": "foot.{s}", "{S}ToeBase": "toe1-1.{s}"}),
    # CMU's ASF names as the BVH conversion spells them: collar/shoulder/elbow/wrist,
    # hip/knee/ankle/toe; the hand has a palm and a finger block but no index finger.
    "cmu_bvh": _sided({
        "Hips": "Hips", "Spine": "lowerback", "Spine1": "Chest", "Spine2": "Chest2",
        "Neck": "Neck", "Head": "Head",
        "{S}Shoulder": "{S}Collar", "{S}Arm": "{S}Shoulder", "{S}ForeArm": "{S}Elbow",
        "{S}Hand": "{S}Wrist", "{S}UpLeg": "{S}Hip", "{S}Leg": "{S}Knee",
        "{S}Foot": "{S}Ankle", "{S}ToeBase": "{S}Toe"}),
}

#: Roles every mapping must cover: without them there is no walking body.
REQUIRED = ("Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot",
            "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand", "Head")


def preset(name: str) -> BoneMap:
    if name not in PRESETS:
        raise RetargetError(f"mapping preset {name!r}: unknown (known: {', '.join(sorted(PRESETS))})")
    return BoneMap(dict(PRESETS[name]), name)


def _strip_namespace(name):
    return name.split(":")[-1].split("|")[-1]


def guess_mapping(rig: TargetRig) -> BoneMap:
    """The preset covering the most of :data:`REQUIRED` on ``rig`` (all of it), else a mapping
    found from names and topology; raises :class:`RetargetError` when no body is found."""
    best, best_n = None, -1
    for name, table in PRESETS.items():
        n = sum(rig.has(table[j]) for j in REQUIRED if j in table)
        if n > best_n:
            best, best_n = name, n
    if best_n == len(REQUIRED):
        return preset(best)
    # Mixamo-like names under another namespace ("Armature|mixamorig1:Hips", "Character1_Hips").
    stripped = {}
    for b in rig.names:
        short = _strip_namespace(b)
        stripped.setdefault(short, b)
        stripped.setdefault(short.split("_", 1)[-1], b)      # "Character1_LeftForeArm"
    pairs = {j: stripped[j] for j in PRESETS["mixamo"] if j in stripped and not j.endswith("Tip")}
    if all(j in pairs for j in REQUIRED):
        return BoneMap(pairs, "guessed")
    return _guess_topology(rig)


# Human proportions used where names say nothing, relative to the leg (hip → ankle):
# hand with fingers 0.23, forearm 0.30, upper arm 0.35 (the built-in humanoid's).
_ARM_SEGMENTS = (0.23, 0.30, 0.35)


def _guess_topology(rig: TargetRig) -> BoneMap:
    """Body roles from ``importer.find_roles`` (names where they help, else topology), then
    the limbs' joints from the rest geometry: a leg's hip joint is the first joint off the
    midline, its ankle the first low joint whose next bone runs along the floor, its knee
    the joint between them farthest from both; an arm's wrist, elbow and shoulder joint
    are picked back from the arm's tip with human proportions."""
    from .importer import MotionImportError, find_roles
    skel = rig.guess_skeleton()
    try:
        roles = find_roles(skel)
    except MotionImportError as exc:
        raise RetargetError(f"rig {rig.name!r}: {exc}") from None
    if not roles.has_arms or roles.head < 0:
        raise RetargetError(f"rig {rig.name!r}: cannot find both arms and the head by names or "
                            f"topology; choose a preset or edit a mapping")
    P, _ = skel.rest_world()
    lat = (P - P[roles.hips]) @ skel.lateral_axis()
    height = float(np.ptp(P[:, 2])) or 1.0
    bone = lambda j: skel.names[j]  # noqa: E731
    dist = lambda a, b: float(np.linalg.norm(P[a] - P[b]))  # noqa: E731
    floor = float(P[:, 2].min())
    pairs = {"Hips": bone(roles.hips)}
    leg_len = []
    for side in ("left", "right"):
        S = side.capitalize()
        tip = getattr(roles, f"{side}_toe_tip")
        chain = [j for j in skel.chain(tip) if j not in skel.chain(roles.hips)]
        hip = next(j for j in chain if abs(lat[j]) > 0.025 * height)
        below = chain[chain.index(hip) + 1:]
        ankle = getattr(roles, f"{side}_ankle") if roles.methods.get("feet") == "names" else next(
            (j for j, k in zip(below, below[1:] + [tip])
             if P[j, 2] - floor < 0.25 * (P[hip, 2] - floor)
             and abs(P[k, 2] - P[j, 2]) < np.linalg.norm((P[k] - P[j])[:2])), below[-1])
        mid = chain[chain.index(hip) + 1:chain.index(ankle)]
        knee = max(mid, key=lambda j: min(dist(j, hip), dist(j, ankle)))
        pairs.update({f"{S}UpLeg": bone(hip), f"{S}Leg": bone(knee), f"{S}Foot": bone(ankle)})
        after = chain[chain.index(ankle) + 1:]
        if after and not skel.end_sites[after[0]]:
            pairs[f"{S}ToeBase"] = bone(after[0])
        leg_len.append(dist(hip, knee) + dist(knee, ankle))
    L = float(np.mean(leg_len))
    chest = _common_parent(skel, roles.left_hand_tip, roles.right_hand_tip)
    for side in ("left", "right"):
        S = side.capitalize()
        tip = getattr(roles, f"{side}_hand_tip")
        arm = skel.chain(tip)[skel.chain(tip).index(chest) + 1:]
        if roles.methods.get("hands") == "names":
            wrist = getattr(roles, f"{side}_wrist")
        else:
            wrist = _closest_back(arm, arm.index(tip), P, _ARM_SEGMENTS[0] * L, skel)
        elbow = _closest_back(arm, arm.index(wrist), P, _ARM_SEGMENTS[1] * L, skel)
        upper = _closest_back(arm, arm.index(elbow), P, _ARM_SEGMENTS[2] * L, skel)
        pairs.update({f"{S}Arm": bone(upper), f"{S}ForeArm": bone(elbow), f"{S}Hand": bone(wrist)})
        if arm.index(upper) > 0:
            pairs[f"{S}Shoulder"] = bone(arm[0])
        inside = lambda j, root=wrist: root in skel.chain(j) and not skel.end_sites[j]  # noqa: E731
        eye = [j for j in range(skel.n_joints) if not skel.end_sites[j]
               and re.search(r"eye", skel.names[j], re.I) and _side_of(skel.names[j]) == side]
        if eye:
            pairs[f"{S}Eye"] = bone(eye[0])
        idx = [j for j in range(skel.n_joints) if inside(j) and j != wrist
               and re.search(r"index|finger2|f_index", skel.names[j], re.I)]
        for k, j in enumerate(sorted(idx, key=lambda j: len(skel.chain(j)))[:3]):
            pairs[f"{S}HandIndex{k + 1}"] = bone(j)
    head = roles.head
    parent = int(skel.parents[head])
    if (not [k for k in skel.children(head) if not skel.end_sites[k]]
            and len(skel.children(parent)) > 1 and roles.methods.get("head") != "names"):
        head = parent                   # the top leaf was a head-top or eye bone on the head
    pairs["Head"] = bone(head)
    spine = skel.chain(chest)[skel.chain(chest).index(roles.hips) + 1:]
    neck = skel.chain(head)[skel.chain(head).index(chest) + 1:-1]
    for name, k in zip(("Spine", "Spine1"), (0, len(spine) // 2)):
        if k < len(spine) - 1:
            pairs[name] = bone(spine[k])
    pairs["Spine2"] = bone(chest)
    if neck:
        pairs["Neck"] = bone(neck[0])
    used, out = set(), {}
    for k, v in pairs.items():           # one bone per joint: the first role keeps it
        if v not in used:
            out[k] = v
            used.add(v)
    return BoneMap(out, "guessed")


def _closest_back(chain, start, P, length, skel):
    """The joint above ``chain[start]`` whose distance from it is closest to ``length``."""
    above = [j for j in chain[:start] if not skel.end_sites[j]]
    if not above:
        raise RetargetError("cannot find the arm's joints: the arm chain is too short")
    return min(above, key=lambda j: abs(float(np.linalg.norm(P[j] - P[chain[start]])) - length))


def _common_parent(skel, a, b):
    ca, cb = skel.chain(a), set(skel.chain(b))
    return [j for j in ca if j in cb][-1]


_LEFT = re.compile(r"[Ll]eft|LEFT|(^|[._\-\s])[Ll]($|[._\-\s\d])|^l(?=[A-Z])")
_RIGHT = re.compile(r"[Rr]ight|RIGHT|(^|[._\-\s])[Rr]($|[._\-\s\d])|^r(?=[A-Z])")


def _side_of(name):
    n = _strip_namespace(name)
    if _LEFT.search(n):
        return "left"
    return "right" if _RIGHT.search(n) else ""


# --------------------------------------------------------------------------- retarget


@dataclass
class RetargetReport:
    mapping: str
    mapped: dict                   # library joint -> rig bone
    skipped: list                  # library joints without a bone (their motion is folded away)
    missing_bones: list            # bones the mapping names that the rig does not have
    pointing_axis: dict            # side -> "index finger" or "hand forward axis"
    gaze_joints: list              # rig bones that carry the gaze
    leg_scale: float
    height_scale: float
    start_offset_m: float
    notes: list = field(default_factory=list)

    def lines(self) -> list:
        out = [f"mapping {self.mapping}: {len(self.mapped)} joints on bones; leg scale "
               f"{self.leg_scale:.3f}, hips height scale {self.height_scale:.3f}; start moved "
               f"{self.start_offset_m * 100:.1f} cm to keep strides in proportion"]
        if self.skipped:
            out.append("skipped (no bone): " + ", ".join(self.skipped))
        if self.missing_bones:
            out.append("not on this rig: " + ", ".join(self.missing_bones))
        out.append("pointing: " + ", ".join(f"{s} {a}" for s, a in sorted(self.pointing_axis.items())))
        out.append("gaze on: " + ", ".join(self.gaze_joints))
        return out + list(self.notes)


@dataclass
class RetargetResult:
    clip: Clip                     # on ``skeleton`` (rig bones), world space
    skeleton: Skeleton
    report: RetargetReport
    roles: dict                    # metric role -> rig bone (ankles, toes, wrists, head, eyes)
    forward: dict                  # bone -> local forward axis (head, eyes, hands)
    tips: dict                     # side -> (bone, local tip offset) of the pointing ray
    floor_offsets: dict            # foot bone -> rest height above the floor


def _frame(direction, forward):
    """Rotation matrix whose columns are the bone direction, the forward reference and their cross."""
    d = direction / max(np.linalg.norm(direction), 1e-12)
    ref = forward if abs(np.dot(d, forward)) < 0.9 else UP
    r = ref - d * np.dot(ref, d)
    r /= max(np.linalg.norm(r), 1e-12)
    return np.column_stack([d, r, np.cross(d, r)])


def _primary_children(skel: Skeleton):
    """Per joint, the child its bone points at: a midline child first, then the largest subtree."""
    pos, _ = skel.rest_world()
    size = np.ones(skel.n_joints, int)
    for j in range(skel.n_joints - 1, 0, -1):
        size[skel.parents[j]] += size[j]
    lat = skel.lateral_axis()
    out = {}
    for j in range(skel.n_joints):
        kids = [int(k) for k in skel.children(j)]
        if kids:
            out[j] = min(kids, key=lambda k: (abs(float((pos[k] - pos[0]) @ lat)) > 0.02, -size[k], k))
    return out


def _source_facing(skel: Skeleton):
    _, rot = skel.rest_world()
    f = quat.rotate(rot[0], skel.forward)
    f = f - UP * np.dot(f, UP)
    return f / max(np.linalg.norm(f), 1e-12)


def _rig_facing(rig: TargetRig, pairs):
    """Forward at rest from the rig's own left/right hips and shoulders (its object may be rotated)."""
    left = np.zeros(3)
    for l, r in (("LeftUpLeg", "RightUpLeg"), ("LeftArm", "RightArm")):
        if l in pairs and r in pairs:
            left += rig.heads[rig.index(pairs[l])] - rig.heads[rig.index(pairs[r])]
    left[2] = 0.0
    if np.linalg.norm(left) < 1e-6:
        raise RetargetError(f"rig {rig.name!r}: left and right hips are not apart on the floor; "
                            f"cannot tell which way it faces")
    f = np.cross(left, UP)
    return f / np.linalg.norm(f)


def _leg_length(pos, hip, knee, ankle):
    return float(np.linalg.norm(pos[knee] - pos[hip]) + np.linalg.norm(pos[ankle] - pos[knee]))


def _smooth_weight(angle_deg):
    x = np.clip((POINT_NONE_DEG - angle_deg) / (POINT_NONE_DEG - POINT_FULL_DEG), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _angle_deg(u, v):
    c = np.sum(u * v, -1) / np.maximum(np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1), 1e-12)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def retarget_clip(clip: Clip, rig: TargetRig, mapping: BoneMap, roles: dict, forward: dict,
                  floor_z: float = 0.0, rig_floor_z: float | None = None, anchor_frame: int = -1,
                  target=None, look_points=(), hand: str | None = None,
                  plant: bool = True) -> RetargetResult:
    """Move ``clip`` (library skeleton, world space) onto ``rig`` (see the module contract).

    ``roles``/``forward``: the library's metric roles and forward axes (``Planner.roles``,
    ``Planner.forward``).  ``floor_z``: the scene floor.  ``rig_floor_z``: the height of the
    rig's soles in its rest pose (default: estimated from its feet).  ``target``: the point
    the demonstration points at; ``look_points``: points the gaze addresses (observer,
    target); ``hand``: "left"/"right" (default: the hand pointing closest to ``target``).
    """
    src = clip.skeleton
    pairs, skipped, missing = mapping.resolved(src, rig)
    if not all(src.has(j) for j in REQUIRED):
        raise RetargetError("retargeting needs a library on the built-in skeleton (joint names "
                            "Hips, LeftUpLeg, ...); this library's skeleton has other names")
    absent = [j for j in REQUIRED if j not in pairs]
    if absent:
        raise RetargetError(f"mapping {mapping.name!r} on rig {rig.name!r}: no bone for "
                            f"{', '.join(absent)}" + (f" (rig lacks {', '.join(missing[:4])})"
                                                      if missing else ""))
    # Rotation-carrying pairs; end-site joints (tips) are only measured.
    rot_pairs = {j: b for j, b in pairs.items() if not src.end_sites[src.index(j)]}
    bones = _closure(rig, rot_pairs.values())
    tskel = rig.skeleton(bones)
    s_pos, s_rot = src.rest_world()
    t_pos, t_rot = tskel.rest_world()
    ti = {n: i for i, n in enumerate(tskel.names)}
    f_src, f_rig = _source_facing(src), _rig_facing(rig, pairs)

    # Alignment of every mapped bone's rest frame onto its joint's (module contract).
    primary = _primary_children(src)
    align = {}
    for j, b in rot_pairs.items():
        sj = src.index(j)
        k, d_s, d_t = primary.get(sj), None, None
        while k is not None:
            # The next mapped joint down the bone's primary path that is apart on both rigs
            # (a BVH import puts a joint on its parent's head: Hips and lowerback).
            kb = pairs.get(src.names[k])
            if kb is not None:
                d_s = s_pos[k] - s_pos[sj]
                d_t = (t_pos[ti[kb]] if kb in ti else rig.heads[rig.index(kb)]) - t_pos[ti[b]]
                if min(np.linalg.norm(d_s), np.linalg.norm(d_t)) > 1e-4:
                    break
            k = primary.get(k)
        if k is None:
            child = primary.get(sj)
            d_s = (s_pos[child] - s_pos[sj]) if child is not None else quat.rotate(s_rot[sj], src.forward)
            d_t = rig.tails[rig.index(b)] - rig.heads[rig.index(b)]
        align[j] = quat.from_matrix(_frame(d_s, f_src) @ _frame(d_t, f_rig).T)

    s_wpos, s_wrot = clip.fk()
    T = clip.n_frames
    src_rest_inv = quat.inv(s_rot)
    world = np.empty((T, tskel.n_joints, 4))
    mapped_col = {ti[b]: src.index(j) for j, b in rot_pairs.items()}
    for c in range(tskel.n_joints):
        if c in mapped_col:
            sj = mapped_col[c]
            D = quat.mul(s_wrot[:, sj], src_rest_inv[sj][None])
            world[:, c] = quat.mul(D, quat.mul(align[src.names[sj]], t_rot[c])[None])
        else:
            p = tskel.parents[c]
            world[:, c] = (quat.mul(world[:, p], tskel.rest_rotations[c][None]) if p >= 0
                           else np.broadcast_to(t_rot[c], (T, 4)))
    local = quat.make_continuous(local_from_world(tskel, world), axis=0)

    # Root: hips height and stride scaled; the root joint of the rig's subset is moved so
    # that the hips bone lands where it should (bones between them are at rest).
    hips_s, hips_b = src.index("Hips"), ti[pairs["Hips"]]
    legs_s = [_leg_length(s_pos, *(src.index(f"{S}{n}") for n in ("UpLeg", "Leg", "Foot")))
              for S in ("Left", "Right")]
    legs_t = [_leg_length(t_pos, *(ti[pairs[f"{S}{n}"]] for n in ("UpLeg", "Leg", "Foot")))
              for S in ("Left", "Right")]
    s = float(np.mean(legs_t) / np.mean(legs_s))
    src_floor_offsets = _source_floor_offsets(src, roles)
    src_sole = float(s_pos[src.index(roles["left_ankle"]), 2] - src_floor_offsets[0])
    if rig_floor_z is None:
        ankle_t = t_pos[ti[pairs["LeftFoot"]], 2]
        rig_floor_z = float(ankle_t - s * src_floor_offsets[0])
    h_s = float(s_pos[hips_s, 2] - src_sole)
    h_t = float(t_pos[hips_b, 2] - rig_floor_z)
    if h_t <= 0.0:
        raise RetargetError(f"rig {rig.name!r}: its hips are not above its feet at rest")
    k_h = h_t / h_s
    hips_src = s_wpos[:, hips_s]
    anchor = hips_src[anchor_frame, :2]
    hips = np.empty_like(hips_src)
    hips[:, :2] = anchor + s * (hips_src[:, :2] - anchor)
    hips[:, 2] = floor_z + k_h * (hips_src[:, 2] - floor_z)
    root_pos = _root_for_hips(tskel, local, hips_b, hips)
    out = Clip(tskel, clip.fps, root_pos, local)

    # Feet: plant the source's contacts on the rig.
    foot_roles = {}
    legs, contact_cols = [], []
    s_foot = [src.index(roles["left_ankle"]), src.index(roles["right_ankle"])]
    contacts = foot_contacts(s_wpos[:, s_foot], clip.fps, src_floor_offsets[:2], floor_z)
    for f, S in enumerate(("Left", "Right")):
        legs.append(tuple(pairs[f"{S}{n}"] for n in ("UpLeg", "Leg", "Foot")))
        contact_cols.append(contacts[:, f])
        foot_roles[f"{S.lower()}_ankle"] = pairs[f"{S}Foot"]
        if f"{S}ToeBase" in rot_pairs:
            foot_roles[f"{S.lower()}_toe"] = pairs[f"{S}ToeBase"]
    if plant:
        out = _plant(out, legs, np.column_stack(contact_cols), rig_floor_z, floor_z)

    # Pointing and gaze axes carried into the rig's bone frames.
    fwd_local, tips, pointing_axis = {}, {}, {}
    for S in ("Left", "Right"):
        side = S.lower()
        wj = src.index(roles[f"{side}_wrist"])
        tj = src.index(roles.get(f"{side}_index_tip", roles[f"{side}_wrist"]))
        wb = pairs[f"{S}Hand"]
        u_s = s_pos[tj] - s_pos[wj]
        u_t = quat.rotate(quat.inv(align[src.names[wj]]), u_s)
        fwd_local[wb] = quat.rotate(quat.inv(t_rot[ti[wb]]), u_t / max(np.linalg.norm(u_t), 1e-12))
        # The finger's last bone's tail is the tip (tips are not bones that carry rotation).
        parent_joint = src.names[src.parents[tj]]
        if tj != wj and parent_joint in rot_pairs and parent_joint != src.names[wj]:
            pb = rot_pairs[parent_joint]
            r = rig.index(pb)
            tips[side] = (pb, quat.rotate(quat.inv(rig.rest_rotations[r]), rig.tails[r] - rig.heads[r]))
            pointing_axis[side] = "index finger"
        else:
            tips[side] = (wb, fwd_local[wb] * 0.15 * s)
            pointing_axis[side] = "hand forward axis"
    gaze_bones = []
    for r in ("left_eye", "right_eye"):
        jn = roles.get(r)
        if jn in rot_pairs:
            b = rot_pairs[jn]
            f_s = quat.rotate(s_rot[src.index(jn)], np.asarray(forward.get(r, forward["head"]), float))
            fwd_local[b] = quat.rotate(quat.inv(t_rot[ti[b]]),
                                       quat.rotate(quat.inv(align[jn]), f_s))
            gaze_bones.append(b)
    hb = rot_pairs[roles["head"]]
    f_s = quat.rotate(s_rot[src.index(roles["head"])], np.asarray(forward["head"], float))
    fwd_local[hb] = quat.rotate(quat.inv(t_rot[ti[hb]]), quat.rotate(quat.inv(align[roles["head"]]), f_s))
    if not gaze_bones:
        gaze_bones = [hb]

    notes = []
    if target is not None:
        hand = hand or _pointing_hand(src, s_wpos, roles, target)
        out = _resolve_pointing(out, src, s_wpos, roles, pairs, hand, tips[hand], np.asarray(target, float))
    if len(look_points):
        out = _resolve_gaze(out, src, s_wpos, s_wrot, roles, forward, gaze_bones, fwd_local,
                            np.asarray(look_points, float).reshape(-1, 3))
    if "Neck" not in rot_pairs and src.has("Neck"):
        notes.append("no neck bone: the neck's turn is carried by the head")
    if gaze_bones == [hb]:
        notes.append("no eye bones: the head's forward axis carries the gaze")
    metric_roles = dict(foot_roles)
    for S in ("Left", "Right"):
        metric_roles[f"{S.lower()}_wrist"] = pairs[f"{S}Hand"]
    metric_roles["head"] = hb
    for r in ("left_eye", "right_eye"):
        if roles.get(r) in rot_pairs:
            metric_roles[r] = rot_pairs[roles[r]]
    t_rest = dict(zip(tskel.names, t_pos[:, 2]))
    floor_offsets = {b: float(t_rest[b] - rig_floor_z) for b in foot_roles.values()}
    report = RetargetReport(
        mapping=mapping.name, mapped=dict(pairs), skipped=skipped, missing_bones=missing,
        pointing_axis=pointing_axis, gaze_joints=gaze_bones, leg_scale=s, height_scale=k_h,
        start_offset_m=float(np.linalg.norm(hips[0, :2] - hips_src[0, :2])), notes=notes)
    return RetargetResult(out, tskel, report, metric_roles, fwd_local, tips, floor_offsets)


def _plant(clip, legs, contacts, rig_floor_z, floor_z, rounds=4):
    """Plant the feet over the source's contacts and every contact the rig's own motion shows.

    Contacts are measured on the rig as the skate metric measures them; planting slows the
    frames next to a run, which can make them contacts too, so the runs grow until the
    planted motion has no contact that was not planted.
    """
    skel = clip.skeleton
    rest, _ = skel.rest_world()
    ankles = skel.indices([leg[2] for leg in legs])
    offsets = rest[ankles, 2] - rig_floor_z
    mask = np.asarray(contacts, bool).copy()
    planted = clip
    for _ in range(rounds):
        pos, _ = planted.fk()
        seen = foot_contacts(pos[:, ankles], clip.fps, offsets, floor_z)
        if planted is not clip and not np.any(seen & ~mask):
            break
        mask |= seen
        planted = plant_feet(clip, legs, mask)
    return planted


def _closure(rig: TargetRig, bones):
    """Mapped bones and their ancestors up to the lowest bone above all of them."""
    idx = [rig.index(b) for b in bones]
    chains = []
    for b in idx:
        chain, j = [], b
        while j >= 0:
            chain.append(j)
            j = int(rig.parents[j])
        chains.append(chain[::-1])
    common = 0
    while all(len(c) > common + 1 for c in chains) and len({c[common + 1] for c in chains}) == 1:
        common += 1
    if len({c[0] for c in chains}) != 1:
        raise RetargetError(f"rig {rig.name!r}: the mapped bones do not share a root bone")
    keep = set()
    for c in chains:
        keep.update(c[common:])
    return [rig.names[j] for j in sorted(keep)]


def _root_for_hips(skel: Skeleton, local, hips_col, hips_world):
    """Root positions that put joint ``hips_col`` at ``hips_world`` (T, 3)."""
    if hips_col == 0:
        return hips_world.copy()
    pos, _ = fk(skel, np.broadcast_to(skel.offsets[0], hips_world.shape), local)
    return skel.offsets[0][None] + hips_world - pos[:, hips_col]


def _source_floor_offsets(src, roles):
    names = [roles["left_ankle"], roles["right_ankle"]]
    pos, _ = src.rest_world()
    return pos[src.indices(names), 2] - min(0.0, float(pos[:, 2].min()))


def _pointing_hand(src, s_wpos, roles, target):
    best, side_best = math.inf, "right"
    for side in ("left", "right"):
        w = s_wpos[:, src.index(roles[f"{side}_wrist"])]
        t = s_wpos[:, src.index(roles.get(f"{side}_index_tip", roles[f"{side}_wrist"]))]
        a = float(np.min(_angle_deg(t - w, np.asarray(target)[None] - w)))
        if a < best:
            best, side_best = a, side
    return side_best


def _tip_world(pos, rot, col, offset):
    return pos[:, col] + quat.rotate(rot[:, col], np.broadcast_to(offset, (pos.shape[0], 3)))


def _rotate_world(skel, local, rot, col, q):
    """Local rotations with joint ``col``'s world rotation pre-multiplied by ``q`` (T, 4)."""
    local = local.copy()
    p = skel.parents[col]
    W = quat.mul(q, rot[:, col])
    Wp = rot[:, p] if p >= 0 else quat.identity(len(q))
    local[:, col] = quat.mul(quat.inv(Wp), W)
    return local


def _resolve_pointing(out, src, s_wpos, roles, pairs, hand, tip, target):
    """Turn the rig's upper arm, then its hand, so its pointing ray meets ``target``."""
    skel = out.skeleton
    S = hand.capitalize()
    w_s = s_wpos[:, src.index(roles[f"{hand}_wrist"])]
    t_s = s_wpos[:, src.index(roles.get(f"{hand}_index_tip", roles[f"{hand}_wrist"]))]
    weight = _smooth_weight(_angle_deg(t_s - w_s, target[None] - w_s))
    frames = np.flatnonzero(weight > 0.0)
    if frames.size == 0:
        return out
    tip_col, tip_off = skel.index(tip[0]), tip[1]
    rots = out.rotations.copy()
    for col_name in (pairs[f"{S}Arm"], pairs[f"{S}Hand"]):
        col = skel.index(col_name)
        pos, rot = fk(skel, out.root_translation[frames], rots[frames])
        origin = pos[:, col]
        tip_w = _tip_world(pos, rot, tip_col, tip_off)
        wrist = pos[:, skel.index(pairs[f"{S}Hand"])]
        # Upper arm: the tip onto the shoulder → target line; hand: the ray onto the target.
        start = tip_w - origin if col_name != pairs[f"{S}Hand"] else tip_w - wrist
        q = quat.between(start, target[None] - origin)
        q = quat.slerp(quat.identity(len(frames)), q, weight[frames])
        rots[frames] = _rotate_world(skel, rots[frames], rot, col, q)
    return out.replace(rotations=quat.make_continuous(rots, axis=0))


def _resolve_gaze(out, src, s_wpos, s_wrot, roles, forward, gaze_bones, fwd_local, points):
    """Turn each gaze bone (eyes, else the head) onto the point the source looks at."""
    skel = out.skeleton
    eye_roles = [r for r in ("left_eye", "right_eye") if roles.get(r) and src.has(roles[r])]
    src_eyes = [src.index(roles[r]) for r in eye_roles] or [src.index(roles["head"])]
    src_fwd = [np.asarray(forward.get(r, forward["head"]), float) for r in eye_roles] or \
        [np.asarray(forward["head"], float)]
    # The point each source frame addresses and how closely (worst eye).
    best_angle = np.full((out.n_frames, len(points)), 0.0)
    for j, f in zip(src_eyes, src_fwd):
        ray = quat.rotate(s_wrot[:, j], np.broadcast_to(f, (out.n_frames, 3)))
        for p, pt in enumerate(points):
            best_angle[:, p] = np.maximum(best_angle[:, p], _angle_deg(ray, pt[None] - s_wpos[:, j]))
    which = np.argmin(best_angle, axis=1)
    weight = _smooth_weight(best_angle[np.arange(out.n_frames), which])
    frames = np.flatnonzero(weight > 0.0)
    if frames.size == 0:
        return out
    goal = points[which[frames]]
    rots = out.rotations.copy()
    for b in gaze_bones:
        col = skel.index(b)
        pos, rot = fk(skel, out.root_translation[frames], rots[frames])
        ray = quat.rotate(rot[:, col], np.broadcast_to(fwd_local[b], (len(frames), 3)))
        q = quat.between(ray, goal - pos[:, col])
        q = quat.slerp(quat.identity(len(frames)), q, weight[frames])
        rots[frames] = _rotate_world(skel, rots[frames], rot, col, q)
    return out.replace(rotations=quat.make_continuous(rots, axis=0))


# --------------------------------------------------------------------------- metrics


def rig_metrics(positions, rotations, fps, result: RetargetResult, stroke_frame, target,
                observer, hand, floor_z=0.0, names=None) -> dict:
    """Foot skate, pointing and gaze errors measured on the rig's bones.

    ``positions``/``rotations`` ``(T, B, 3/4)``: world heads and bone frames of the bones
    ``names`` (default: ``result.skeleton.names``) — from core FK or from Blender's own
    evaluation, so both can be checked with one definition.
    """
    from . import metrics as M
    names = list(result.skeleton.names if names is None else names)
    col = {n: i for i, n in enumerate(names)}
    feet = [b for b in result.floor_offsets]
    idx = [col[b] for b in feet]
    sk = M.foot_skate(positions, fps, idx, [result.floor_offsets[b] for b in feet], floor_z)
    fs = int(stroke_frame)
    tb, toff = result.tips[hand]
    wrist = positions[fs, col[result.roles[f"{hand}_wrist"]]]
    tip = positions[fs, col[tb]] + quat.rotate(rotations[fs, col[tb]], toff)
    point = M.pointing_error_deg(wrist, tip, target)
    gaze = max(M.gaze_error_deg(positions[fs, col[b]], rotations[fs, col[b]], result.forward[b], observer)
               for b in result.report.gaze_joints)
    return {"foot_skate_cm_median": float(np.median(sk) * 100) if len(sk) else 0.0,
            "foot_skate_cm_mean": float(np.mean(sk) * 100) if len(sk) else 0.0,
            "foot_skate_cm_max": float(np.max(sk) * 100) if len(sk) else 0.0,
            "contacts": int(len(sk)), "pointing_error_deg": point, "gaze_error_deg": gaze}
