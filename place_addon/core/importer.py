"""Importer: real motion capture → motion library (paper §5/§6, DESIGN §6).

Contract
--------
``import_bvh_folder(folder, out_path=None, action_labels=None, fps=None, report=None,
stroke_frames=None, strict=False) -> ImportResult``
    Reads every ``*.bvh`` in ``folder`` (locomotion takes) and in its direct
    sub-folders (action takes: the sub-folder's name is the action cluster,
    ``point/a.bvh`` → ``action:point``; a sub-folder named ``locomotion`` holds
    locomotion takes).  ``action_labels`` maps a take name (file stem, or
    ``sub/stem``) to a cluster and wins over the folder; the label
    ``"locomotion"`` forces segmentation.  Other files are listed as ignored.
    Writes the library to ``out_path`` (atomically) when given.
``build_library_from_clips(named_clips, action_labels=None, fps=None, report=None,
stroke_frames=None, strict=False, provenance=None) -> ImportResult``
    The same pipeline for clips already in memory (the Blender glue extracts
    Actions into :class:`Clip` objects and calls this).  ``named_clips`` is a
    list of ``(take_name, Clip)``; takes need not share fps.

``report`` (optional) is called with each line of the per-take report as
soon as a take is done (``print``, an operator's report, a progress bar).

Failure policy: a take that cannot be used (not BVH, a static pose, nothing
recognisable) is reported in its :class:`TakeReport` and skipped; ``strict``
turns any such take into a failure.  When no take yields a clip — an empty
folder, only bad files — :class:`MotionImportError` is raised carrying the
:class:`ImportResult` (``err.result``) and **no file is written**.  It derives
from ``ValueError``, not the builtin ``ImportError``: that one means "a Python
module failed to import", and catching it for bad data would hide real
failures.

Pipeline per take (every threshold is a module constant below):

1. **Roles** (:func:`find_roles`): hips, ankles, toes, wrists, shoulders,
   hand tips and head from names where they are unambiguous, otherwise from
   topology: the feet are the two lowest leaves on opposite sides, the hips
   their common ancestor, the knee/ankle the ends of the two longest
   consecutive bones of the leg chain; the hands are the most lateral leaves,
   the wrist the joint where the fingers branch; the head the highest other
   leaf.  Left is the skeleton's ``lateral_axis()`` side.
2. **Resample** to ``fps`` (default :data:`DEFAULT_FPS`), then **floor**:
   where each foot point (ankles, toes, toe tips) stands is
   ``analysis.standing_heights``; when the lowest of these is 0 to
   ``FLOOR_TRUST_MAX`` above the file's z = 0, the recording's floor is kept
   (takes of one session then share it), otherwise that lowest standing point
   is moved to z = 0 by shifting the root.  The shift is recorded
   (``floor_offset_m``).  Not the lowest point ever: toe tips dip through the
   floor in some frames, and that made two takes of one session disagree by
   3.5 cm.
3. **Contacts**: ``analysis.foot_contacts`` on ankles and toes with floor
   offsets from ``analysis.standing_heights`` (CONTACT_HEIGHT = 6 cm above
   the joint's standing height, CONTACT_SPEED = 0.25 m/s); a foot is in
   contact when its ankle or its toe is.  Segmentation (steps 4–6) reads the
   recorded motion with these contacts.
3b. **Foot clean-up** (the clips are cut from its result): every contact of
   a foot is planted where it is in the middle of the contact, with
   :func:`locomotion.footfix.plant_feet` (analytical two-bone leg IK, foot
   orientation held, corrections faded over ``FOOT_BLEND_S``); where a planted
   leg cannot reach its footprint the root is lowered just enough (smoothly);
   a foot point that dips more than ``FOOT_BELOW_TOL`` below where it stands
   is lifted.  Contacts are then detected on the cleaned motion and planted
   again until no new ones appear (at most ``FOOT_CLEAN_PASSES``).  The take
   report prints skate before and after.
4. **Plants and steps**: a foot's contact runs whose toe positions differ by
   less than ``PLANT_MERGE_DIST`` (and yaw by less than ``PLANT_MERGE_YAW``)
   are one plant (the foot was lifted and put back).  A step is a move from
   one plant to the next; ``MIN_STEP_LENGTH`` separates walking steps from
   shuffles.
5. **Rests**: both feet in contact (gaps up to ``REST_GAP_S`` closed) and the
   root slower than ``REST_SPEED`` for ``REST_MIN_S`` (``REST_MIN_EDGE_S`` at
   the take's start or end, where the recording may cut a rest short).
6. **Segments**, per bout of steps between two rests: the walk is the
   longest run of alternating walking steps at most ``MAX_STEP_S`` apart;
   its steps are *steady* when their duration and root speed are within
   ``STEADY_TOL`` of the walk's medians.

   * departure: from ``REST_LEAD_S`` before the rest ends to the strike that
     starts the first steady step, with ``DEPARTURE_STEPS`` steps;
   * arrival: from a steady strike ``ARRIVAL_STEPS`` steps before the walk
     ends to ``REST_TAIL_S`` into the rest;
   * walk cycles: a strike to the same foot's next strike over two steady
     steps, kept when the cyclic mismatch (``analysis.cyclic_mismatch`` of
     the recorded motion) is at most ``CYCLE_MISMATCH_MAX``; a kept cycle is
     then looped: its last pose's difference from the first (local
     rotations, root tilt and height) is spread linearly over the cycle and
     the feet are put back on their footprints; the looped version is kept
     when it loops better (``looped``, ``unlooped_mismatch_m`` and
     ``loop_residual_m`` in its meta);
   * short-range: a bout between two rests with 2–4 steps and no steady walk;
   * idle: a rest of at least ``IDLE_MIN_S``.

7. **Actions** (labelled takes): the whole take is one example of its
   cluster; the acting hand is the one whose extension (shoulder → hand tip)
   varies most; the stroke is, within the plateau where the extension is
   within ``STROKE_PLATEAU`` of its peak, the earliest frame whose hand speed
   is within ``STROKE_SPEED_TOL`` of the plateau's minimum.  ``stroke_frames``
   (take → frame of the *source* take) overrides the detection.
8. Every clip is normalised (frame 0's root floor projection at the origin,
   facing the skeleton's forward) and annotated: ``contacts`` (T, 2) bool
   [left, right] and ``phase`` (T,) (``analysis.phase_from_strikes`` over the
   strikes of the walks found, NaN outside walks), both computed on the whole
   take and sliced, ``root_xyh``
   (T, 3) x, y, unwrapped heading, ``arm_swing`` (T, 2) forward hand speed
   [left, right].  Scalars go into ``meta`` (units in the key names, angles in
   radians).  Locomotion clips are mirrored (``_mirror`` suffix).

The library's provenance records the roles (joint names), the foot floor
offsets and every take's report.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass, field

import numpy as np

from . import analysis, quat
from .bvh import BVHError, load_bvh
from .clip import Clip, ClipError
from .ik import solve_two_bone_fk
from .library import LibraryClip, LibraryError, MotionLibrary, save_library
from .locomotion.footfix import contact_targets, plant_feet
from .skeleton import Skeleton

__all__ = [
    "DEFAULT_FPS", "MotionImportError", "BodyRoles", "Segment", "TakeReport", "ImportResult",
    "StrokeInfo", "find_roles", "geometric_mirror_map", "detect_stroke", "import_bvh_folder",
    "build_library_from_clips",
]

#: The built-in library is authored at 30 fps; imported clips match it by default.
DEFAULT_FPS = 30.0
FLOOR_TRUST_MAX = 0.05        # m: a recording whose feet stand this close above z = 0 keeps its floor
FOOT_BLEND_S = 0.2            # s over which foot corrections fade in and out (0.1 s doubles leg accelerations)
FOOT_REACH = 0.995            # fraction of the leg's length the clean-up lets it stretch to
FOOT_CLEAN_PASSES = 3         # plant → re-detect contacts → plant again, at most this often
FOOT_BELOW_TOL = 0.005        # m a foot point may dip below where it stands before it is lifted
PLANT_MERGE_DIST = 0.08       # m: a foot put back within this distance did not step
PLANT_MERGE_YAW = np.radians(25.0)
PLANT_GAP_S = 0.25            # s: a shorter lapse of contact with the ankle kept low is a slide
MIN_STEP_LENGTH = 0.10        # m of foot travel for a walking step (shorter: a shuffle)
MAX_STEP_S = 1.5              # s between strikes of a walk; slower creeping walks still count
REST_SPEED = 0.15             # m/s root speed (smoothed over REST_SMOOTH_S) for a rest
REST_SMOOTH_S = 0.25
REST_GAP_S = 0.1              # s of one-foot flicker tolerated inside a rest
REST_MIN_S = 0.4              # s; shorter double-support pauses belong to the walk
REST_MIN_EDGE_S = 0.25        # s for a rest cut by the start or end of the take
STEADY_TOL = 0.35             # relative deviation from the walk's median step duration and speed
DEPARTURE_STEPS = (2, 5)      # steps from rest to steady walking (paper: 2-3 sharp-turn steps)
ARRIVAL_STEPS = (2, 4)
REST_LEAD_S = 0.5             # s of rest kept before a departure / short-range clip
REST_TAIL_S = 0.5             # s of rest kept after an arrival / short-range clip
CYCLE_MISMATCH_MAX = 0.05     # m mean joint distance between a cycle's first and last pose (*)
CYCLE_REFINE_S = 0.07         # s: a cycle's last frame may move this much to the best loop point
MIN_STEP_S = 0.1              # s between strikes of alternating feet (closer: one event seen twice)
# (*) Concatenating cycles blends the mismatch away over ~0.25 s: 5 cm spread over
#     7 frames at 30 fps adds < 0.2 m/s to joints that move at ~1 m/s in a walk.
IDLE_MIN_S = 1.0              # s
SHORT_RANGE_STEPS = (2, 4)
SHORT_RANGE_MIN_MOVE = 0.10   # m of root travel, or SHORT_RANGE_MIN_TURN of heading change
SHORT_RANGE_MIN_TURN = np.radians(20.0)
MIN_TAKE_S = 0.5              # s: shorter takes hold no usable motion
STATIC_MOTION = 0.01          # m: a take whose joints move less than this is a static pose
STROKE_PLATEAU = 0.02         # m below the peak extension that still counts as "extended"
STROKE_SPEED_TOL = 0.05       # m/s above the plateau's minimum hand speed
MIRROR_TOL = 0.02             # m between a joint and its mirrored counterpart at rest

LOCOMOTION_LABEL = "locomotion"
_CLUSTER_RE = re.compile(r"^[A-Za-z0-9_.-]+$")


class MotionImportError(ValueError):
    """Nothing usable was imported; ``result`` holds the per-take report.  No file was written."""

    def __init__(self, message: str, result: "ImportResult" = None):
        super().__init__(message)
        self.result = result


# ---------------------------------------------------------------------------
# Roles
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class BodyRoles:
    """Joint indices playing a part in segmentation; ``methods`` says how each was found."""
    hips: int
    left_ankle: int
    left_toe: int
    left_toe_tip: int
    right_ankle: int
    right_toe: int
    right_toe_tip: int
    left_wrist: int = -1
    right_wrist: int = -1
    left_shoulder: int = -1
    right_shoulder: int = -1
    left_hand_tip: int = -1
    right_hand_tip: int = -1
    head: int = -1
    methods: dict = field(default_factory=dict)

    ROLE_NAMES = ("hips", "left_ankle", "left_toe", "left_toe_tip", "right_ankle", "right_toe",
                  "right_toe_tip", "left_wrist", "right_wrist", "left_shoulder", "right_shoulder",
                  "left_hand_tip", "right_hand_tip", "head")

    def names(self, skeleton: Skeleton) -> dict:
        """Role → joint name (roles that were not found are left out)."""
        return {r: skeleton.names[getattr(self, r)] for r in self.ROLE_NAMES if getattr(self, r) >= 0}

    @property
    def has_arms(self) -> bool:
        return min(self.left_wrist, self.right_wrist, self.left_hand_tip, self.right_hand_tip) >= 0


def _descendants(skeleton: Skeleton, j: int) -> np.ndarray:
    inside = np.zeros(skeleton.n_joints, bool)
    inside[j] = True
    for k in range(j + 1, skeleton.n_joints):
        inside[k] = inside[skeleton.parents[k]]
    return inside


def _lca(skeleton: Skeleton, a: int, b: int) -> int:
    chain_a = skeleton.chain(a)
    chain_b = set(skeleton.chain(b))
    return [j for j in chain_a if j in chain_b][-1]


def _name_match(skeleton: Skeleton, joints, pattern: str, exclude: str = None):
    rx = re.compile(pattern, re.I)
    ex = re.compile(exclude, re.I) if exclude else None
    return [j for j in joints if rx.search(skeleton.names[j])
            and not (ex and ex.search(skeleton.names[j]))]


def find_roles(skeleton: Skeleton) -> BodyRoles:
    """Find the body roles of ``skeleton`` (see the module contract, step 1).

    Raises :class:`MotionImportError` when no two legs can be found.
    """
    P, _ = skeleton.rest_world()
    left_axis = skeleton.lateral_axis()
    lateral = P @ left_axis
    J = skeleton.n_joints
    has_child = np.zeros(J, bool)
    has_child[skeleton.parents[1:]] = True
    leaves = np.flatnonzero(~has_child)
    height = float(np.ptp(P[:, 2])) or 1.0
    methods = {}

    # Feet: the lowest leaf, and the lowest leaf clearly on the other side of it.
    by_height = leaves[np.argsort(P[leaves, 2], kind="stable")]
    foot_a = int(by_height[0]) if by_height.size else -1
    foot_b = next((int(k) for k in by_height[1:]
                   if np.sign(lateral[k]) != np.sign(lateral[foot_a])
                   and abs(lateral[k] - lateral[foot_a]) > 0.05 * height), -1)
    if foot_a < 0 or foot_b < 0:
        raise MotionImportError("cannot find two legs in the skeleton (need two low leaf joints "
                                "on opposite sides of the body)")
    if lateral[foot_a] < lateral[foot_b]:
        foot_a, foot_b = foot_b, foot_a            # foot_a is the left one
    hips = _lca(skeleton, foot_a, foot_b)
    methods["hips"] = "topology"

    def leg(tip):
        chain = [j for j in skeleton.chain(tip) if j not in skeleton.chain(hips)]
        rot = [j for j in chain if not skeleton.end_sites[j]]
        named_ankle = _name_match(skeleton, rot, r"ankle|foot", r"toe|ball")
        named_toe = _name_match(skeleton, rot, r"toe|ball")
        if len(named_ankle) == 1:
            ankle, how = named_ankle[0], "names"
        else:
            # Thigh and shin are the two longest consecutive bones of a leg.
            lengths = np.linalg.norm(skeleton.offsets[chain], axis=1)
            k = int(np.argmax(lengths[:-1] + lengths[1:])) if len(chain) > 1 else 0
            ankle, how = chain[min(k + 1, len(chain) - 1)], "topology"
            if skeleton.end_sites[ankle]:
                ankle = int(skeleton.parents[ankle])
        below = chain[chain.index(ankle) + 1:]
        if named_toe and named_toe[0] in below:
            toe = named_toe[0]
        else:
            toe = below[0] if below else ankle
        return ankle, toe, int(tip), how

    la, lt, ltt, how_l = leg(foot_a)
    ra, rt, rtt, how_r = leg(foot_b)
    methods["feet"] = how_l if how_l == how_r else f"{how_l}/{how_r}"

    # Arms: the most lateral leaves outside the legs.
    in_legs = (_descendants(skeleton, skeleton.chain(foot_a)[skeleton.chain(foot_a).index(hips) + 1])
               | _descendants(skeleton, skeleton.chain(foot_b)[skeleton.chain(foot_b).index(hips) + 1]))
    upper = [int(k) for k in leaves if not in_legs[k]]
    roles = dict(hips=hips, left_ankle=la, left_toe=lt, left_toe_tip=ltt,
                 right_ankle=ra, right_toe=rt, right_toe_tip=rtt)
    arm_tips = {}
    if upper:
        lt_tip = max(upper, key=lambda k: lateral[k])
        rt_tip = min(upper, key=lambda k: lateral[k])
        if lateral[lt_tip] > 0.08 * height and lateral[rt_tip] < -0.08 * height:
            arm_tips = {"left": lt_tip, "right": rt_tip}
    if arm_tips:
        chest = _lca(skeleton, arm_tips["left"], arm_tips["right"])
        arm_how = set()
        for side, tip in arm_tips.items():
            chain = skeleton.chain(tip)
            branch = chain[chain.index(chest) + 1]
            sub = _descendants(skeleton, branch)
            arm_chain = [j for j in chain[chain.index(chest) + 1:] if not skeleton.end_sites[j]]
            named = _name_match(skeleton, arm_chain, r"wrist|hand", r"index|finger|thumb")
            sub_leaves = [int(k) for k in leaves if sub[k]]
            if named:
                wrist, how = named[0], "names"
            elif len(sub_leaves) >= 2:
                wrist = sub_leaves[0]
                for k in sub_leaves[1:]:
                    wrist = _lca(skeleton, wrist, k)
                how = "topology"
            else:
                wrist = int(skeleton.parents[tip]) if skeleton.end_sites[tip] else tip
                how = "topology"
            arm_how.add(how)
            # Elbow and shoulder: the next two ancestors reached over bones of non-zero length.
            up = [wrist]
            j = wrist
            while len(up) < 3 and j != chest:
                if np.linalg.norm(P[skeleton.parents[j]] - P[up[-1]]) > 0.02 * height:
                    up.append(int(skeleton.parents[j]))
                j = int(skeleton.parents[j])
            shoulder = up[2] if len(up) == 3 else chest
            in_hand = [k for k in sub_leaves if wrist in skeleton.chain(k)] or [tip]
            named_tip = _name_match(skeleton, in_hand, r"index")
            hand_tip = named_tip[0] if named_tip else max(
                in_hand, key=lambda k: np.linalg.norm(P[k] - P[wrist]))
            roles[f"{side}_wrist"] = int(wrist)
            roles[f"{side}_shoulder"] = int(shoulder)
            roles[f"{side}_hand_tip"] = int(hand_tip)
        methods["hands"] = "/".join(sorted(arm_how))
        others = [k for k in upper if k not in arm_tips.values()
                  and not any(_descendants(skeleton, roles[f"{s}_shoulder"])[k] for s in arm_tips)]
        if others:
            top = max(others, key=lambda k: P[k, 2])
            named = _name_match(skeleton, skeleton.chain(top), r"head")
            roles["head"] = int(named[0]) if named else (
                int(skeleton.parents[top]) if skeleton.end_sites[top] else int(top))
            methods["head"] = "names" if named else "topology"
    return BodyRoles(**roles, methods=methods)


def geometric_mirror_map(skeleton: Skeleton):
    """Left/right joint pairing: names first, rest-pose geometry for joints names leave unpaired.

    Returns ``(map, problems)``; ``problems`` lists joints that are off the
    midline but have no counterpart (mirroring would be wrong for them).
    """
    P, _ = skeleton.rest_world()
    n = skeleton.lateral_axis()
    M = np.eye(3) - 2.0 * np.outer(n, n)
    mirror = skeleton.mirror_map().copy()
    centre = float(P[0] @ n)      # the sagittal plane through the root at rest
    off_m = skeleton.offsets @ M.T
    # A joint belongs to a side when its subtree does: a CMU "LHipJoint" sits on
    # the midline at rest, but everything below it is on the left.
    J = skeleton.n_joints
    subtree = [_descendants(skeleton, j) for j in range(J)]
    size = np.array([np.count_nonzero(d) for d in subtree])
    centroid = np.array([P[d].mean(axis=0) for d in subtree])
    lat = centroid @ n - centre
    shape = centroid - P               # where the subtree lies relative to its joint
    shape_m = shape @ M.T
    problems = []
    for j in range(1, J):
        if mirror[j] != j or abs(lat[j]) <= MIRROR_TOL:
            continue
        # The counterpart hangs from the parent's counterpart with a mirrored offset
        # (real skeletons are not exactly symmetric: compare bones, not positions).
        pj = skeleton.parents[j]
        cands = [k for k in range(1, J) if k != j and mirror[k] == k
                 and skeleton.parents[k] == mirror[pj] and size[k] == size[j]
                 and (np.sign(lat[k]) == -np.sign(lat[j]) or mirror[pj] != pj)]
        if cands:
            k = min(cands, key=lambda k: np.linalg.norm(off_m[k] - skeleton.offsets[j])
                    + np.linalg.norm(shape_m[k] - shape[j]))
            tol = MIRROR_TOL + 0.2 * np.linalg.norm(skeleton.offsets[j])
            if np.linalg.norm(off_m[k] - skeleton.offsets[j]) <= tol:
                mirror[j], mirror[k] = k, j
                continue
        problems.append(skeleton.names[j])
    return mirror, problems


# ---------------------------------------------------------------------------
# Reports
# ---------------------------------------------------------------------------

@dataclass
class Segment:
    """One clip found in a take (before mirroring)."""
    category: str
    name: str
    frames: tuple           # inclusive range in the resampled take
    source_frames: tuple    # inclusive range in the source take's own frame numbering
    seconds: tuple
    meta: dict = field(default_factory=dict)

    def line(self) -> str:
        extra = []
        m = self.meta
        if "speed_m_s" in m:
            extra.append(f"{m['speed_m_s']:.2f} m/s")
        if "steps" in m:
            extra.append(f"{m['steps']} steps")
        if "turn_rad" in m:
            extra.append(f"turn {np.degrees(m['turn_rad']):+.0f}°")
        if "cyclic_mismatch_m" in m:
            extra.append(f"mismatch {m['cyclic_mismatch_m'] * 100:.1f} cm"
                         + (f" → {m['loop_residual_m'] * 100:.1f} cm "
                            + ("looped" if m.get("looped") else "after the foot clean-up (looping did not help)")
                            if "loop_residual_m" in m else ""))
        if "stroke_source_frame" in m:
            extra.append(f"stroke at source frame {m['stroke_source_frame']} ({m['stroke_method']}, "
                         f"{m['hand']} hand)")
        return (f"{self.category:<12} {self.name}: source frames {self.source_frames[0]}–"
                f"{self.source_frames[1]} ({self.seconds[0]:.2f}–{self.seconds[1]:.2f} s)"
                + (f"; {', '.join(extra)}" if extra else ""))


@dataclass
class TakeReport:
    name: str
    source: str = ""
    status: str = "ok"              # "ok", "rejected" (read but nothing usable) or "error"
    source_frames: int = 0
    source_fps: float = 0.0
    frames: int = 0
    fps: float = 0.0
    label: str = ""                 # action cluster, "" for locomotion
    roles: dict = field(default_factory=dict)
    floor_offset_m: float = 0.0
    foot_heights_m: list = field(default_factory=list)   # standing heights [l ankle, l toe, r ankle, r toe]
    segments: list = field(default_factory=list)
    rejected: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    error: str = ""

    def counts(self) -> dict:
        out: dict = {}
        for s in self.segments:
            out[s.category] = out.get(s.category, 0) + 1
        return out

    def lines(self) -> list:
        if self.status == "error":
            return [f"{self.name}: ERROR {self.error}"]
        head = (f"{self.name}: {self.source_frames} frames at {self.source_fps:g} fps "
                f"({(self.source_frames - 1) / max(self.source_fps, 1e-9):.2f} s)")
        if self.label:
            head += f", labelled action:{self.label}"
        out = [head]
        if self.roles:
            r = self.roles
            out.append("  roles: " + ", ".join(f"{k}={v}" for k, v in r.items()))
        if self.status == "ok" or self.segments:
            out.append("  floor: the recording's own z = 0 (the feet stand on it)" if self.floor_offset_m == 0
                       else f"  floor: moved to where the lowest foot point stands (root shifted by "
                            f"{-self.floor_offset_m * 100:+.1f} cm)")
        out += [f"  note: {n}" for n in self.notes]
        counts = self.counts()
        if counts:
            out.append("  found: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
                       + " (before mirroring)")
        out += [f"  + {s.line()}" for s in self.segments]
        out += [f"  - rejected: {r}" for r in self.rejected]
        if self.status == "rejected":
            out.append(f"  => take not used: {self.error}")
        return out

    def to_json(self) -> dict:
        return {"name": self.name, "source": self.source, "status": self.status,
                "source_frames": self.source_frames, "source_fps": self.source_fps,
                "frames": self.frames, "fps": self.fps, "label": self.label, "roles": self.roles,
                "floor_offset_m": self.floor_offset_m, "foot_heights_m": self.foot_heights_m,
                "error": self.error,
                "segments": [{"category": s.category, "name": s.name,
                              "source_frames": list(s.source_frames)} for s in self.segments],
                "rejected": list(self.rejected), "notes": list(self.notes)}


@dataclass
class ImportResult:
    library: MotionLibrary = None
    takes: list = field(default_factory=list)
    errors: list = field(default_factory=list)       # problems that made takes unusable
    ignored: list = field(default_factory=list)      # files that were not considered
    written: str = None                               # path of the library file, if written
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.library is not None

    def counts(self) -> dict:
        return self.library.categories() if self.library is not None else {}

    def lines(self) -> list:
        out = []
        for t in self.takes:
            out += t.lines()
        out += [f"ignored: {p}" for p in self.ignored]
        if self.library is not None:
            out.append("library: " + ", ".join(f"{v} {k}" for k, v in sorted(self.counts().items()))
                       + f" ({len(self.library.clips)} clips incl. mirrors)")
        if self.written:
            out.append(f"written: {self.written}")
        return out

    def text(self) -> str:
        return "\n".join(self.lines())


# ---------------------------------------------------------------------------
# Analysis of one take
# ---------------------------------------------------------------------------

@dataclass
class _Step:
    foot: int           # 0 left, 1 right
    liftoff: int
    strike: int
    length: float
    turn: float


@dataclass
class _Take:
    name: str
    clip: Clip          # resampled, floor corrected
    roles: BodyRoles
    source_fps: float
    source_frames: int
    floor_offset: float
    positions: np.ndarray
    contacts: np.ndarray            # (T, 2) per foot
    joint_contacts: np.ndarray      # (T, 4) [l ankle, l toe, r ankle, r toe]
    stand: np.ndarray               # (4,) standing heights
    root_xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    phase: np.ndarray
    floor_heights: np.ndarray = None  # (6,) heights below which the clean-up lifts a foot point
    # Segmentation reads the recorded motion above; clips are cut from the cleaned one.
    clean_clip: Clip = None
    clean_contacts: np.ndarray = None        # (T, 2) per foot, of the cleaned motion
    clean_joint_contacts: np.ndarray = None  # (T, 4)
    raw_skate: np.ndarray = None    # foot skate per contact (m) before the clean-up
    clean_skate: np.ndarray = None  # and after it
    steps: list = field(default_factory=list)
    rests: list = field(default_factory=list)   # [(a, b)] half-open

    def src(self, f: int) -> int:
        """Resampled frame → source frame (nearest)."""
        return int(min(self.source_frames - 1, round(f * self.source_fps / self.clip.fps)))


def _foot_index(roles: BodyRoles):
    return [roles.left_ankle, roles.left_toe, roles.right_ankle, roles.right_toe]


def _legs(skeleton: Skeleton, roles: BodyRoles) -> list:
    """(hip, knee, ankle) joint names per foot [left, right]: the ankle's two parents, which
    are the ends of the leg's two longest bones (see :func:`find_roles`)."""
    out = []
    for ankle in (roles.left_ankle, roles.right_ankle):
        knee = int(skeleton.parents[ankle])
        out.append((skeleton.names[int(skeleton.parents[knee])], skeleton.names[knee],
                    skeleton.names[ankle]))
    return out


def _smooth_bump(x: np.ndarray, frames: int) -> np.ndarray:
    """A smooth curve at or above ``x`` (T,) ≥ 0: a moving maximum, then a moving average of
    the same width, so a correction ramps in and out over ``frames`` instead of popping."""
    from scipy.ndimage import maximum_filter1d, uniform_filter1d
    size = 2 * int(frames) + 1
    return uniform_filter1d(maximum_filter1d(x, size, mode="nearest"), size, mode="nearest")


def _lower_root_for_reach(clip: Clip, legs: list, pos: np.ndarray, rot: np.ndarray,
                          mask: np.ndarray, anchors=None) -> Clip:
    """Lower the root where a planted ankle's anchor is out of the leg's reach (mocap legs
    stretch a little; the skeleton's cannot), smoothly over ``FOOT_BLEND_S``."""
    sk, fps = clip.skeleton, clip.fps
    need = np.zeros(clip.n_frames)
    for f, (hip, knee, ankle) in enumerate(legs):
        h, k, a = sk.index(hip), sk.index(knee), sk.index(ankle)
        reach = FOOT_REACH * (np.linalg.norm(sk.offsets[k]) + np.linalg.norm(sk.offsets[a]))
        targets, _, w = contact_targets(pos[:, a], rot[:, a], mask[:, f], fps, FOOT_BLEND_S,
                                        None if anchors is None else (anchors[0][:, a], anchors[1][:, a]))
        goal = pos[:, a] + w[:, None] * (targets - pos[:, a])
        v = pos[:, h] - goal
        flat = np.minimum(np.linalg.norm(v[:, :2], axis=1), reach)
        # Hip height above the goal at which the leg just reaches it.
        need = np.maximum(need, v[:, 2] - np.sqrt(reach * reach - flat * flat))
    drop = _smooth_bump(np.maximum(need, 0.0), int(round(FOOT_BLEND_S * fps)))
    if not np.any(drop > 0):
        return clip
    root = clip.root_translation.copy()
    root[:, 2] -= drop
    return clip.replace(root_translation=root)


def _lift_above_floor(clip: Clip, roles: BodyRoles, legs: list, floor_heights: np.ndarray) -> Clip:
    """Raise a foot (by leg IK, foot orientation kept) on frames where one of its points
    (ankle, toe, toe tip) is lower than its standing height ``floor_heights`` (6,)."""
    pos, rot = clip.fk()
    rots = clip.rotations
    frames = int(round(FOOT_BLEND_S * clip.fps))
    for f, points in enumerate(((roles.left_ankle, roles.left_toe, roles.left_toe_tip),
                                (roles.right_ankle, roles.right_toe, roles.right_toe_tip))):
        depth = np.max(floor_heights[3 * f:3 * f + 3][None] - pos[:, list(points), 2], axis=1)
        lift = _smooth_bump(np.maximum(depth, 0.0), frames)
        if not np.any(lift > 0):
            continue
        ankle = points[0]
        targets = pos[:, ankle] + lift[:, None] * np.array([0.0, 0.0, 1.0])
        rots = solve_two_bone_fk(clip.skeleton, rots, pos, rot, legs[f], targets)
    return clip.replace(rotations=rots)


def _clean_feet(clip: Clip, roles: BodyRoles, stand: np.ndarray, floor_heights: np.ndarray,
                joint_contacts: np.ndarray = None, anchors=None):
    """Foot-contact clean-up (contract step 3b): ``(clean clip, joint contacts (T, 4))``.

    ``joint_contacts`` (T, 4), when given, are the contacts to plant, and ``anchors`` the
    world FK whose planted feet to keep (a piece of a take already cleaned, then edited);
    otherwise contacts are detected on ``clip`` and its own feet planted where they are.
    """
    fps = clip.fps
    legs = _legs(clip.skeleton, roles)
    fj = _foot_index(roles)
    pos, rot = clip.fk()
    jc = (analysis.foot_contacts(pos[:, fj], fps, stand) if joint_contacts is None
          else np.asarray(joint_contacts, bool))
    mask = np.stack([jc[:, 0] | jc[:, 1], jc[:, 2] | jc[:, 3]], axis=1)
    for _ in range(FOOT_CLEAN_PASSES):
        lowered = _lower_root_for_reach(clip, legs, pos, rot, mask, anchors)
        clean = _lift_above_floor(plant_feet(lowered, legs, mask, FOOT_BLEND_S, anchors), roles,
                                  legs, floor_heights)
        cpos, _ = clean.fk()
        jc = analysis.foot_contacts(cpos[:, fj], fps, stand)
        found = np.stack([jc[:, 0] | jc[:, 1], jc[:, 2] | jc[:, 3]], axis=1)
        if not np.any(found & ~mask):
            break
        # The clean motion shows contact on frames the plant ramped into: plant those too.
        mask |= found
    return clean, jc


def _prepare(name: str, clip: Clip, roles: BodyRoles, fps: float) -> _Take:
    source_fps, source_frames = clip.fps, clip.n_frames
    if abs(clip.fps - fps) > 1e-9:
        clip = clip.resample(fps)
    pos, _ = clip.fk()
    points = [roles.left_ankle, roles.left_toe, roles.left_toe_tip,
              roles.right_ankle, roles.right_toe, roles.right_toe_tip]
    # The floor: the recording's own when the feet stand on it, else where the lowest foot
    # point stands (toe tips dip through the floor in some frames, so not the lowest ever).
    floor = float(np.min(analysis.standing_heights(pos[:, points], fps)))
    if 0.0 <= floor <= FLOOR_TRUST_MAX:
        floor = 0.0
    root = clip.root_translation.copy()
    root[:, 2] -= floor
    clip = clip.replace(root_translation=root)
    pos = pos.copy()
    pos[..., 2] -= floor
    # Where each foot point stands, the same on both sides (mirrored clips swap them), never
    # below the floor: the clean-up lifts a foot that dips lower.
    heights = analysis.standing_heights(pos[:, points], fps).reshape(2, 3).max(axis=0)
    floor_heights = np.tile(np.maximum(heights - FOOT_BELOW_TOL, 0.0), 2)
    fj = _foot_index(roles)
    stand = analysis.standing_heights(pos[:, fj], fps)
    jc = analysis.foot_contacts(pos[:, fj], fps, stand)
    contacts = np.stack([jc[:, 0] | jc[:, 1], jc[:, 2] | jc[:, 3]], axis=1)
    clean, clean_jc = _clean_feet(clip, roles, stand, floor_heights)
    clean_pos, _ = clean.fk()
    xy, heading = clip.floor_trajectory()
    speed = analysis.root_speed(xy, fps, REST_SMOOTH_S)
    # Phase is filled in from the walks found by segmentation; NaN elsewhere.
    return _Take(name, clip, roles, source_fps, source_frames, floor, pos, contacts, jc, stand,
                 xy, heading, speed, np.full(clip.n_frames, np.nan), floor_heights=floor_heights,
                 clean_clip=clean, clean_joint_contacts=clean_jc,
                 clean_contacts=np.stack([clean_jc[:, 0] | clean_jc[:, 1],
                                          clean_jc[:, 2] | clean_jc[:, 3]], axis=1),
                 raw_skate=analysis.foot_skate(pos[:, fj], jc),
                 clean_skate=analysis.foot_skate(clean_pos[:, fj], clean_jc))


def _plants_and_steps(t: _Take) -> list:
    """Steps of both feet sorted by strike frame (see the contract, step 4)."""
    r = t.roles
    steps = []
    for foot, (ankle, toe) in enumerate(((r.left_ankle, r.left_toe), (r.right_ankle, r.right_toe))):
        plants = []   # [start, stop, xy, yaw]
        lift = t.positions[:, ankle, 2] - t.stand[2 * foot]
        for a, b in analysis.contact_runs(t.contacts[:, foot]):
            xy = np.median(t.positions[a:b, toe, :2], axis=0)
            d = np.median(t.positions[a:b, toe, :2] - t.positions[a:b, ankle, :2], axis=0)
            yaw = float(np.arctan2(d[1], d[0])) if np.linalg.norm(d) > 1e-4 else 0.0
            if plants:
                p = plants[-1]
                dyaw = abs((yaw - p[3] + np.pi) % (2 * np.pi) - np.pi)
                put_back = np.linalg.norm(xy - p[2]) < PLANT_MERGE_DIST and dyaw < PLANT_MERGE_YAW
                # A foot that never rose above the contact band in the gap slid: no step.
                slid = (a - p[1]) / t.clip.fps <= PLANT_GAP_S and lift[p[1]:a].max() <= analysis.CONTACT_HEIGHT
                if put_back or slid:
                    p[1] = b
                    continue
            plants.append([a, b, xy, yaw])
        for p, q in zip(plants[:-1], plants[1:]):
            steps.append(_Step(foot, p[1], q[0], float(np.linalg.norm(q[2] - p[2])),
                               float((q[3] - p[3] + np.pi) % (2 * np.pi) - np.pi)))
    steps.sort(key=lambda s: s.strike)
    return steps


def _rests(t: _Take) -> list:
    fps = t.clip.fps
    both = t.contacts[:, 0] & t.contacts[:, 1]
    gap = int(round(REST_GAP_S * fps))
    for a, b in analysis.contact_runs(~both):
        if 0 < a and b < len(both) and b - a <= gap:
            both[a:b] = True
    mask = both & (t.speed < REST_SPEED)
    out = []
    T = len(mask)
    for a, b in analysis.contact_runs(mask):
        need = REST_MIN_EDGE_S if (a == 0 or b == T) else REST_MIN_S
        if (b - a) / fps >= need - 1e-9:
            out.append((a, b))
    return out


def _clip_stats(t: _Take, a: int, b: int) -> dict:
    """Speed, turn and displacement of take frames a..b inclusive."""
    fps = t.clip.fps
    h0, h1 = t.heading[a], t.heading[b]
    d = t.root_xy[b] - t.root_xy[a]
    dist = float(np.linalg.norm(d))
    travel = float(np.arctan2(d[1], d[0]) - h0) if dist > 0.05 else 0.0
    return {"speed_m_s": round(float(np.sum(np.linalg.norm(np.diff(t.root_xy[a:b + 1], axis=0), axis=1))
                                     / max((b - a) / fps, 1e-9)), 4),
            "turn_rad": round(float(h1 - h0), 4),
            "relative_heading_rad": round(float((h1 - h0 + np.pi) % (2 * np.pi) - np.pi), 4),
            "distance_m": round(dist, 4),
            "travel_direction_rad": round(float((travel + np.pi) % (2 * np.pi) - np.pi), 4),
            "duration_s": round((b - a) / fps, 4)}


def _cadence(steps, fps) -> float:
    if len(steps) < 2:
        return 0.0
    span = (steps[-1].strike - steps[0].strike) / fps
    return round(60.0 * (len(steps) - 1) / span, 2) if span > 0 else 0.0


def _walk_runs(steps: list, fps: float) -> list:
    """Runs of consecutive alternating walking steps at most MAX_STEP_S apart."""
    runs, cur = [], []
    for s in steps:
        ok = s.length >= MIN_STEP_LENGTH
        gap = (s.strike - cur[-1].strike) / fps if cur else 0.0
        if cur and ok and s.foot != cur[-1].foot and MIN_STEP_S <= gap <= MAX_STEP_S:
            cur.append(s)
            continue
        if cur and len(cur) >= 2 and s.foot == cur[-1].foot and gap <= MAX_STEP_S:
            # The same foot twice in a row: a step followed by a correction of its
            # placement.  One step, landing where the correction puts it.
            p = cur[-1]
            cur[-1] = _Step(p.foot, p.liftoff, s.strike, p.length + s.length, p.turn + s.turn)
            continue
        if len(cur) >= 2:
            runs.append(cur)
        cur = [s] if ok else []
    if len(cur) >= 2:
        runs.append(cur)
    return runs


def _steady_flags(t: _Take, run: list) -> np.ndarray:
    """steady[i]: step i of the run (strike i-1 → strike i) is steady; steps 0 and 1 never are.

    Judged per stride (strike i-2 → strike i), which averages out the
    left/right asymmetry of a step pair: stride duration and root speed within
    STEADY_TOL of the walk's medians.
    """
    fps = t.clip.fps
    if len(run) < 3:
        return np.zeros(len(run), bool)
    dur = np.array([(run[i].strike - run[i - 2].strike) / fps for i in range(2, len(run))])
    spd = np.array([np.linalg.norm(t.root_xy[run[i].strike] - t.root_xy[run[i - 2].strike]) / d
                    for i, d in zip(range(2, len(run)), dur)])
    md, ms = np.median(dur), np.median(spd)
    ok = (np.abs(dur - md) <= STEADY_TOL * md) & (np.abs(spd - ms) <= STEADY_TOL * ms) & (ms > 0)
    return np.concatenate([[False, False], ok])


# ---------------------------------------------------------------------------
# Segmentation
# ---------------------------------------------------------------------------

_FOOT = ("left", "right")


def _segment_locomotion(t: _Take, report: TakeReport) -> list:
    """[(category, a, b, extra_meta)] with a..b inclusive frames of the take."""
    fps = t.clip.fps
    T = t.clip.n_frames
    lead = int(round(REST_LEAD_S * fps))
    tail = int(round(REST_TAIL_S * fps))
    out = []
    rests = t.rests
    body = np.flatnonzero(~t.clip.skeleton.end_sites)    # cyclic mismatch over rotating joints
    # Bouts: between consecutive rests, plus before the first and after the last.
    bounds = [(None, rests[0])] if rests and rests[0][0] > 0 else []
    bounds += list(zip(rests[:-1], rests[1:]))
    if rests and rests[-1][1] < T:
        bounds.append((rests[-1], None))
    if not rests:
        bounds = [(None, None)]
        report.rejected.append("no rest found (both feet down and root slower than "
                               f"{REST_SPEED} m/s for {REST_MIN_S} s): no departure, arrival or idle")
    for k, (r0, r1) in enumerate(bounds):
        lo = r0[1] if r0 else 0
        hi = r1[0] if r1 else T
        steps = [s for s in t.steps if lo - 1 <= s.liftoff and s.strike <= hi]
        runs = _walk_runs(steps, fps)
        where = f"bout {t.src(lo)}–{t.src(hi - 1)}"
        if not steps:
            continue
        for run in runs:
            # Phase from the strikes segmentation trusts (corrections merged), per walk.
            ph = analysis.phase_from_strikes(T, [s.strike for s in run], [s.foot for s in run])
            inside = np.isfinite(ph)
            t.phase[inside] = ph[inside]
        walk = max(runs, key=len) if runs else []
        for other in runs:
            if other is not walk:
                report.notes.append(f"{where}: a second walk of {len(other)} steps (source frames "
                                    f"{t.src(other[0].strike)}–{t.src(other[-1].strike)}) was not segmented")
        steady = _steady_flags(t, walk) if len(walk) >= 3 else np.zeros(len(walk), bool)
        n_steady = int(np.count_nonzero(steady))
        if n_steady < 2:
            # No steady walking: a short-range clip when it lies between two rests.
            n = len(steps)
            if r0 and r1 and SHORT_RANGE_STEPS[0] <= n <= SHORT_RANGE_STEPS[1]:
                a, b = max(r0[0], lo - lead), min(r1[1] - 1, hi + tail)
                st = _clip_stats(t, lo, hi)
                if st["distance_m"] >= SHORT_RANGE_MIN_MOVE or abs(st["turn_rad"]) >= SHORT_RANGE_MIN_TURN:
                    out.append(("short_range", a, b, {"steps": n, "cadence_steps_min": _cadence(steps, fps)}))
                else:
                    report.rejected.append(f"short-range {t.src(a)}–{t.src(b)}: moves only "
                                           f"{st['distance_m'] * 100:.0f} cm and turns "
                                           f"{np.degrees(st['turn_rad']):+.0f}°")
            elif n:
                why = (f"{n} steps between rests (short-range clips have {SHORT_RANGE_STEPS[0]}–"
                       f"{SHORT_RANGE_STEPS[1]})" if r0 and r1 else
                       "not between two rests" if n <= SHORT_RANGE_STEPS[1] else f"{n} steps")
                report.rejected.append(f"{where}: no steady walking ({len(walk)} alternating walking "
                                       f"steps, {n_steady} steady); {why}")
            continue
        first = int(np.argmax(steady))                 # index of the first steady step
        last = len(walk) - 1 - int(np.argmax(steady[::-1]))
        speed_steady = float(np.median([np.linalg.norm(t.root_xy[walk[i].strike] - t.root_xy[walk[i - 1].strike])
                                        / ((walk[i].strike - walk[i - 1].strike) / fps)
                                        for i in range(1, len(walk)) if steady[i]]))
        # Departure: rest → strike that starts the first steady step.
        start = first - 1
        n_dep = 1 + steps.index(walk[start])           # steps since the rest, shuffles included
        if r0 is None:
            report.rejected.append(f"departure before source frame {t.src(walk[start].strike)}: "
                                   "the take does not start at rest")
        elif n_dep < DEPARTURE_STEPS[0]:
            # Started in stride already: extend to the next steady strike.
            start = first
            n_dep += 1
        if r0 is not None:
            a = max(r0[0], lo - lead)
            b = walk[start].strike
            if DEPARTURE_STEPS[0] <= n_dep <= DEPARTURE_STEPS[1]:
                out.append(("departure", a, b, {"steps": n_dep, "end_foot": _FOOT[walk[start].foot],
                                                "steady_speed_m_s": round(speed_steady, 4),
                                                "cadence_steps_min": _cadence(steps[:n_dep], fps)}))
            else:
                # Say what lies between the rest and the steady walk, so a user can judge the take.
                between = steps[:n_dep]
                hips = t.clip.root_translation[:, 2]
                standing = float(np.median(hips[r0[0]:r0[1]]))
                report.rejected.append(
                    f"departure {t.src(a)}–{t.src(b)}: {n_dep} steps over {(b - lo) / fps:.1f} s before "
                    f"steady walking (allowed {DEPARTURE_STEPS[0]}–{DEPARTURE_STEPS[1]}); on the way the "
                    f"steps turn by up to {np.degrees(max(abs(x.turn) for x in between)):.0f}° and the "
                    f"hips drop to {100 * hips[lo:b + 1].min() / standing:.0f}% of their standing height")
        # Arrival: steady strike ARRIVAL_STEPS before the walk ends → into the rest.
        after = steps[steps.index(walk[last]) + 1:]    # steps after the last steady one
        # Start at the strike that ends a steady step, early enough for ARRIVAL_STEPS[0] steps.
        begin = max(0, last - max(0, ARRIVAL_STEPS[0] - len(after)))
        n_arr = (last - begin) + len(after)
        if r1 is None:
            report.rejected.append(f"arrival after source frame {t.src(walk[last].strike)}: "
                                   "the take does not end at rest")
        else:
            a = walk[begin].strike
            b = min(r1[1] - 1, hi + tail)
            if begin >= 0 and steady[begin] and ARRIVAL_STEPS[0] <= n_arr <= ARRIVAL_STEPS[1]:
                out.append(("arrival", a, b, {"steps": n_arr, "start_foot": _FOOT[walk[begin].foot],
                                              "steady_speed_m_s": round(speed_steady, 4),
                                              "cadence_steps_min": _cadence([walk[begin]] + walk[begin + 1:last + 1] + after, fps)}))
            else:
                why = ("it does not start in steady walking" if not steady[begin] else
                       f"{n_arr} steps from steady walking to rest (allowed "
                       f"{ARRIVAL_STEPS[0]}–{ARRIVAL_STEPS[1]})")
                report.rejected.append(f"arrival {t.src(a)}–{t.src(b)}: {why}")
        # Walk cycles: strike i → strike i+2 (same foot) over two steady steps.
        for i in range(len(walk) - 2):
            if not (steady[i + 1] and steady[i + 2]):
                continue
            a, b0 = walk[i].strike, walk[i + 2].strike
            # Strikes are found to a frame; end the cycle at the best loop point nearby.
            r = int(round(CYCLE_REFINE_S * fps))
            cands = [b for b in range(b0 - r, b0 + r + 1) if a < b < T]
            scores = [analysis.cyclic_mismatch(t.positions[[a, b]][:, body], t.root_xy[[a, b]],
                                               t.heading[[a, b]]) for b in cands]
            b, mismatch = cands[int(np.argmin(scores))], float(np.min(scores))
            label = f"walk cycle {t.src(a)}–{t.src(b)} ({_FOOT[walk[i].foot]} foot)"
            if mismatch > CYCLE_MISMATCH_MAX:
                report.rejected.append(f"{label}: cyclic mismatch {mismatch * 100:.1f} cm > "
                                       f"{CYCLE_MISMATCH_MAX * 100:.0f} cm")
                continue
            out.append(("walk_cycle", a, b, {"steps": 2, "start_foot": _FOOT[walk[i].foot],
                                             "cyclic_mismatch_m": round(mismatch, 5),
                                             "cadence_steps_min": round(120.0 / ((b - a) / fps), 2)}))
    # Idle: long rests.
    for a, b in rests:
        if (b - a) / fps >= IDLE_MIN_S:
            out.append(("idle", a, b - 1, {}))
    return out


# ---------------------------------------------------------------------------
# Actions
# ---------------------------------------------------------------------------

@dataclass
class StrokeInfo:
    frame: int
    hand: str                 # "left" or "right"
    extension_m: float        # shoulder → hand tip distance at the stroke
    hold_s: float             # time the extension stays within STROKE_PLATEAU of its peak
    method: str = "detected"  # or "override"


def detect_stroke(clip: Clip, roles: BodyRoles, hand: str = None) -> StrokeInfo:
    """Stroke frame of an action clip (see the module contract, step 7)."""
    if not roles.has_arms:
        raise MotionImportError("cannot detect a stroke: the skeleton's hands were not found")
    pos, _ = clip.fk()
    fps = clip.fps
    ext, spd = {}, {}
    for side in ("left", "right"):
        tip = pos[:, getattr(roles, f"{side}_hand_tip")]
        sh = pos[:, getattr(roles, f"{side}_shoulder")]
        ext[side] = np.linalg.norm(tip - sh, axis=-1)
        spd[side] = analysis.joint_speeds(tip[:, None], fps, horizontal=False)[:, 0]
    if hand is None:
        hand = max(("left", "right"), key=lambda s: np.ptp(ext[s]))
    e, v = ext[hand], spd[hand]
    peak = int(np.argmax(e))
    plateau = e >= e[peak] - STROKE_PLATEAU
    a = peak
    while a > 0 and plateau[a - 1]:
        a -= 1
    b = peak
    while b < len(e) - 1 and plateau[b + 1]:
        b += 1
    window = v[a:b + 1]
    frame = a + int(np.flatnonzero(window <= window.min() + STROKE_SPEED_TOL)[0])
    return StrokeInfo(frame, hand, float(e[frame]), (b - a) / fps)


# ---------------------------------------------------------------------------
# Clip building
# ---------------------------------------------------------------------------

def _normalise(clip: Clip) -> Clip:
    """Frame 0's root floor projection at the origin, facing the skeleton's forward axis."""
    xy, heading = clip.floor_trajectory()
    fwd = clip.skeleton.forward
    target = float(np.arctan2(fwd[1], fwd[0]))
    yaw = target - heading[0]
    c, s = np.cos(yaw), np.sin(yaw)
    p0 = np.array([c * xy[0, 0] - s * xy[0, 1], s * xy[0, 0] + c * xy[0, 1]])
    return clip.transformed(yaw, -p0)


def _annotate(clip: Clip, roles: BodyRoles, contacts: np.ndarray, phase: np.ndarray):
    """Annotations and arm-swing meta of a finished (normalised) clip.

    Contacts and phase come from the whole take (sliced), so a clip that starts
    on a strike has its phase from frame 0 and edges do not change contacts.
    """
    pos, _ = clip.fk()
    fps = clip.fps
    xy, heading = clip.floor_trajectory()
    ann = {"contacts": np.array(contacts, bool), "phase": np.array(phase, float),
           "root_xyh": np.column_stack([xy, heading])}
    meta = {}
    if roles.has_arms:
        swing = analysis.arm_swing(pos[:, [roles.left_wrist, roles.right_wrist]],
                                   pos[:, roles.hips], heading, fps)
        ann["arm_swing"] = swing
        arms = {}
        for k, side in enumerate(("left", "right")):
            s0, f0 = analysis.first_swing_sign(swing[:, k])
            s1, f1 = analysis.last_swing_sign(swing[:, k])
            arms[side] = {"start": s0, "start_frame": f0, "end": s1, "end_frame": f1}
        meta["arm_swing"] = arms
    return ann, meta


def _retarget(clip: Clip, skeleton: Skeleton) -> Clip:
    """Same joint names and hierarchy, other bone lengths: keep rotations, scale the root path."""
    src = clip.skeleton
    h_src = float(np.ptp(src.rest_world()[0][:, 2])) or 1.0
    h_dst = float(np.ptp(skeleton.rest_world()[0][:, 2])) or 1.0
    return Clip(skeleton, clip.fps, clip.root_translation * (h_dst / h_src), clip.rotations)


def _unique(name: str, used: set) -> str:
    base, k = name, 2
    while name in used:
        name, k = f"{base}_{k}", k + 1
    used.add(name)
    return name


def _clip_mismatch(clip: Clip) -> float:
    """:func:`analysis.cyclic_mismatch` of a clip over its rotating joints (m)."""
    pos, _ = clip.fk()
    xy, heading = clip.floor_trajectory()
    return analysis.cyclic_mismatch(pos[:, ~clip.skeleton.end_sites], xy, heading)


def _loop_fixed(t: _Take, a: int, b: int) -> Clip:
    """Take frames a..b made to loop: the last pose's difference from the first (every local
    rotation, the root's tilt and height — not its floor position or heading, which a cycle
    changes) is spread linearly over the cycle, then the feet are planted again."""
    piece = t.clean_clip[a:b + 1]
    s = np.linspace(0.0, 1.0, piece.n_frames)[:, None]
    rots = piece.rotations.copy()
    delta = quat.mul(rots[0, 1:], quat.inv(rots[-1, 1:]))
    rots[:, 1:] = quat.mul(quat.slerp(quat.identity(delta.shape[0])[None], delta[None], s), rots[:, 1:])
    fwd = piece.skeleton.forward
    yaw = quat.from_yaw(quat.yaw_of(rots[:, 0], fwd) - np.arctan2(fwd[1], fwd[0]))
    tilt = quat.mul(quat.inv(yaw), rots[:, 0])
    tilt = quat.mul(quat.slerp(quat.identity(), quat.mul(tilt[0], quat.inv(tilt[-1])), s[:, 0]), tilt)
    rots[:, 0] = quat.mul(yaw, tilt)
    root = piece.root_translation.copy()
    root[:, 2] += s[:, 0] * (root[0, 2] - root[-1, 2])
    fixed = piece.replace(root_translation=root, rotations=quat.make_continuous(rots, axis=0))
    # Plant the take's contacts: the spread correction may move a planted foot fast enough
    # that detecting contacts afresh would miss it.
    return _clean_feet(fixed, t.roles, t.stand, t.floor_heights, t.clean_joint_contacts[a:b + 1],
                       anchors=piece.fk())[0]


def _emit(report: TakeReport, t: _Take, category: str, a: int, b: int, extra: dict,
          lib_clips: list, used: set, mirror_map, mirror_ok: bool, name_hint: str) -> None:
    piece = _normalise(t.clean_clip[a:b + 1])
    if category == "walk_cycle":
        # Keep the looped version where it loops better (a cycle already close to looping can
        # lose more to its feet being put back than the spreading gains).
        looped = _normalise(_loop_fixed(t, a, b))
        unlooped = _clip_mismatch(piece)
        extra = dict(extra, looped=bool(_clip_mismatch(looped) < unlooped),
                     unlooped_mismatch_m=round(unlooped, 5))
        piece = looped if extra["looped"] else piece
    name = _unique(f"{t.name}_{name_hint}", used)
    meta = {"source": t.name, "source_frames": [t.src(a), t.src(b)], "source_fps": t.source_fps,
            "take_frames": [a, b], "floor_offset_m": round(t.floor_offset, 5), "mirrored": False}
    meta.update(_clip_stats(t, a, b))
    meta.update(extra)
    if category == "walk_cycle":
        meta["loop_residual_m"] = round(_clip_mismatch(piece), 5)
    ann, arm_meta = _annotate(piece, t.roles, t.clean_contacts[a:b + 1], t.phase[a:b + 1])
    meta.update(arm_meta)
    lib_clips.append(LibraryClip(name, category, piece, ann, meta))
    report.segments.append(Segment(category, name, (a, b), (t.src(a), t.src(b)),
                                   (a / t.clip.fps, b / t.clip.fps), meta))
    if category.startswith("action:") or not mirror_ok:
        return
    mirror = _normalise(piece.mirrored(mirror_map))
    # Joint names keep their side: the mirrored left foot moves as the right one
    # did, so contacts swap columns and the phase moves by half a cycle.
    mann, marm = _annotate(mirror, t.roles, t.clean_contacts[a:b + 1, ::-1],
                           np.mod(t.phase[a:b + 1] + 0.5, 1.0))
    mmeta = dict(meta, mirrored=True, mirror_of=name, **marm)
    for key in ("turn_rad", "relative_heading_rad", "travel_direction_rad"):
        mmeta[key] = -meta[key]
    for key in ("start_foot", "end_foot"):
        if key in meta:
            mmeta[key] = _FOOT[1 - _FOOT.index(meta[key])]
    lib_clips.append(LibraryClip(_unique(name + "_mirror", used), category, mirror, mann, mmeta))


def _process_take(name: str, clip: Clip, label: str, fps: float, lib_skeleton: Skeleton,
                  roles: BodyRoles, mirror_map, mirror_ok: bool, stroke_override,
                  lib_clips: list, used: set) -> TakeReport:
    rep = TakeReport(name=name, source_frames=clip.n_frames, source_fps=clip.fps,
                     label=label if label != LOCOMOTION_LABEL else "")
    rep.roles = roles.names(lib_skeleton)
    if clip.duration < MIN_TAKE_S:
        rep.status, rep.error = "rejected", (f"no usable motion: {clip.n_frames} frame(s), "
                                             f"{clip.duration:.2f} s (at least {MIN_TAKE_S} s needed)")
        return rep
    t = _prepare(name, clip, roles, fps)
    rep.frames, rep.fps, rep.floor_offset_m = t.clip.n_frames, t.clip.fps, round(t.floor_offset, 5)
    rep.foot_heights_m = [round(float(h), 5) for h in t.stand]
    if t.raw_skate.size and t.clean_skate.size:
        rep.notes.append(f"foot clean-up: skate per contact median {np.median(t.raw_skate) * 100:.2f} → "
                         f"{np.median(t.clean_skate) * 100:.2f} cm, max {t.raw_skate.max() * 100:.2f} → "
                         f"{t.clean_skate.max() * 100:.2f} cm ({t.clean_skate.size} contacts)")
    motion = float(np.max(np.ptp(t.positions, axis=0)))
    if motion < STATIC_MOTION:
        rep.status, rep.error = "rejected", (f"no usable motion: a static pose (no joint moves more "
                                             f"than {motion * 1000:.1f} mm)")
        return rep
    if rep.label:
        if stroke_override is not None:
            f_src = int(stroke_override)
            if not 0 <= f_src < t.source_frames:
                rep.status, rep.error = "rejected", (f"stroke frame {f_src} is outside the take "
                                                     f"(0–{t.source_frames - 1})")
                return rep
            f = int(min(t.clip.n_frames - 1, round(f_src * fps / t.source_fps)))
            if not roles.has_arms:
                rep.status, rep.error = "rejected", "the skeleton's hands were not found"
                return rep
            auto = detect_stroke(t.clip, roles)
            info = StrokeInfo(f, auto.hand, float("nan"), auto.hold_s, "override")
            pos, _ = t.clip.fk()
            info.extension_m = float(np.linalg.norm(
                pos[f, getattr(roles, f"{info.hand}_hand_tip")] - pos[f, getattr(roles, f"{info.hand}_shoulder")]))
        else:
            try:
                info = detect_stroke(t.clip, roles)
            except MotionImportError as exc:
                rep.status, rep.error = "rejected", str(exc)
                return rep
        T = t.clip.n_frames
        extra = {"stroke_frame": info.frame, "stroke_time_s": round(info.frame / fps, 4),
                 "stroke_source_frame": t.src(info.frame), "stroke_method": info.method,
                 "hand": info.hand, "extension_m": round(info.extension_m, 4),
                 "stroke_hold_s": round(info.hold_s, 4)}
        n0 = len(lib_clips)
        _emit(rep, t, f"action:{rep.label}", 0, T - 1, extra, lib_clips, used, mirror_map, False,
              rep.label)
        # Stroke position in the normalised clip's root frame at the stroke (for inverse blending).
        lc = lib_clips[n0]
        pos, _ = lc.clip.fk()
        xyh = lc.annotations["root_xyh"]
        tip = getattr(roles, f"{info.hand}_hand_tip")
        local = analysis.heading_frame(pos[[info.frame], [tip]][None], xyh[[info.frame], :2],
                                       xyh[[info.frame], 2])[0, 0]
        lc.meta["stroke_position_local"] = [round(float(x), 4) for x in local]
        acting = lc.meta.get("arm_swing", {}).get(info.hand, {})
        lc.meta["action_swing"] = acting.get("start", 0)
        return rep
    t.steps = _plants_and_steps(t)
    t.rests = _rests(t)
    found = _segment_locomotion(t, rep)
    counters: dict = {}
    short = {"departure": "dep", "arrival": "arr", "walk_cycle": "cycle", "idle": "idle",
             "short_range": "short"}
    for category, a, b, extra in sorted(found, key=lambda x: (x[1], x[0])):
        k = counters.get(category, 0)
        counters[category] = k + 1
        hint = f"{short[category]}{k}"
        if category == "walk_cycle":
            hint += "_" + extra["start_foot"][0].upper()
        _emit(rep, t, category, a, b, extra, lib_clips, used, mirror_map, mirror_ok, hint)
    if not found:
        rep.status = "rejected"
        rep.error = ("no usable motion: no departure, arrival, walk cycle, short-range stepping "
                     f"or idle found ({len(t.steps)} steps, {len(t.rests)} rests)")
    return rep


def _check_label(label: str) -> str:
    label = str(label).strip()
    if not _CLUSTER_RE.match(label):
        raise MotionImportError(f"action label {label!r} must be letters, digits, '_', '-' or '.'")
    return label


def build_library_from_clips(named_clips, action_labels=None, fps=None, report=None,
                             stroke_frames=None, strict: bool = False, provenance=None,
                             _result: ImportResult = None) -> ImportResult:
    """Segment and annotate ``[(take_name, Clip), ...]`` into a library (see the contract)."""
    started = time.perf_counter()
    fps = DEFAULT_FPS if fps is None else float(fps)
    if not (np.isfinite(fps) and fps > 0):
        raise MotionImportError(f"fps must be a positive number, got {fps!r}")
    labels = {k: _check_label(v) for k, v in (action_labels or {}).items()}
    strokes = dict(stroke_frames or {})
    result = _result if _result is not None else ImportResult()
    emit = report if report is not None else (lambda line: None)
    named_clips = list(named_clips)
    names = [n for n, _ in named_clips]
    for n in set(labels) | set(strokes):
        if n not in names:
            result.errors.append(f"label or stroke given for unknown take {n!r}")
    lib_clips: list = []
    used: set = set()
    skeleton = roles = mirror_map = None
    mirror_ok = True
    for name, clip in named_clips:
        note = None
        try:
            if skeleton is None:
                # The first take whose body can be read defines the library's skeleton.
                roles = find_roles(clip.skeleton)
                skeleton = clip.skeleton
                mirror_map, problems = geometric_mirror_map(skeleton)
                if problems:
                    mirror_ok = False
                    result.errors.append("no mirrored clips: joints without a left/right "
                                         f"counterpart: {', '.join(problems)}")
            elif not clip.skeleton.same_as(skeleton):
                s = clip.skeleton
                if s.names == skeleton.names and np.array_equal(s.parents, skeleton.parents):
                    diff = float(np.max(np.linalg.norm(s.offsets - skeleton.offsets, axis=1)))
                    clip = _retarget(clip, skeleton)
                    note = (f"bone lengths differ from the first take's by up to {diff * 100:.1f} cm: "
                            "rotations kept on the first take's skeleton, root path scaled")
                else:
                    raise MotionImportError("its skeleton (joint names or hierarchy) differs from the "
                                            "first take's; a library holds one skeleton")
            rep = _process_take(name, clip, labels.get(name, ""), fps, skeleton, roles, mirror_map,
                                mirror_ok, strokes.get(name), lib_clips, used)
            if note:
                rep.notes.append(note)
        except (MotionImportError, ClipError, LibraryError) as exc:
            rep = TakeReport(name=name, status="error", error=str(exc),
                             source_frames=clip.n_frames, source_fps=clip.fps)
        if rep.status != "ok":
            result.errors.append(f"{name}: {rep.error}")
        result.takes.append(rep)
        for line in rep.lines():
            emit(line)
    bad = [t for t in result.takes if t.status != "ok"]
    if not lib_clips:
        msg = ("no usable motion in any take" if result.takes else "no takes to import")
        if bad:
            msg += ": " + "; ".join(f"{t.name}: {t.error}" for t in bad)
        result.seconds = time.perf_counter() - started
        raise MotionImportError(msg, result)
    if strict and bad:
        result.seconds = time.perf_counter() - started
        raise MotionImportError("strict import: " + "; ".join(f"{t.name}: {t.error}" for t in bad), result)
    floor_offsets = {skeleton.names[j]: round(float(h), 5)
                     for j, h in zip(_foot_index(roles), _stand_of(result.takes))}
    prov = {"importer": "place_addon.core.importer", "fps": fps, "roles": roles.names(skeleton),
            "role_methods": roles.methods, "foot_floor_offsets": floor_offsets,
            "takes": [t.to_json() for t in result.takes],
            "thresholds": {"contact_height_m": analysis.CONTACT_HEIGHT,
                           "contact_speed_m_s": analysis.CONTACT_SPEED,
                           "rest_speed_m_s": REST_SPEED, "rest_min_s": REST_MIN_S,
                           "steady_tol": STEADY_TOL, "cycle_mismatch_max_m": CYCLE_MISMATCH_MAX}}
    prov.update(provenance or {})
    result.library = MotionLibrary(skeleton, lib_clips, prov)
    result.seconds = time.perf_counter() - started
    return result


def _stand_of(takes) -> np.ndarray:
    """Median standing heights of the foot joints over the locomotion takes used (provenance;
    contacts and the foot clean-up of each take use that take's own)."""
    vals = [t.foot_heights_m for t in takes if t.status == "ok" and not t.label and t.foot_heights_m]
    return np.median(vals, axis=0) if vals else np.full(4, np.nan)


def import_bvh_folder(folder, out_path=None, action_labels=None, fps=None, report=None,
                      stroke_frames=None, strict: bool = False) -> ImportResult:
    """Import a folder of BVH takes into a library (see the contract); write it to ``out_path``."""
    started = time.perf_counter()
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise MotionImportError(f"{folder}: not a folder")
    result = ImportResult()
    takes = []        # (take name, path, folder label)
    for entry in sorted(os.listdir(folder)):
        path = os.path.join(folder, entry)
        if os.path.isdir(path):
            for sub in sorted(os.listdir(path)):
                p = os.path.join(path, sub)
                if os.path.isfile(p) and sub.lower().endswith(".bvh"):
                    takes.append((f"{entry}/{os.path.splitext(sub)[0]}", p, entry))
                else:
                    result.ignored.append(os.path.join(entry, sub))
        elif entry.lower().endswith(".bvh"):
            takes.append((os.path.splitext(entry)[0], path, ""))
        elif not entry.startswith("."):
            result.ignored.append(entry)
    if not takes:
        raise MotionImportError(f"{folder}: no .bvh files"
                                + (f" (found {len(result.ignored)} other files)" if result.ignored else ""),
                                result)
    labels = {}
    for name, _, folder_label in takes:
        if folder_label and folder_label != LOCOMOTION_LABEL:
            labels[name] = folder_label
    for key, value in (action_labels or {}).items():
        matches = [n for n, _, _ in takes if n == key or n.split("/")[-1] == key]
        if not matches:
            result.errors.append(f"label {key}={value}: no take named {key!r}")
        for n in matches:
            labels[n] = value
    strokes = {}
    for key, value in (stroke_frames or {}).items():
        for n, _, _ in takes:
            if n == key or n.split("/")[-1] == key:
                strokes[n] = value
    named = []
    emit = report if report is not None else (lambda line: None)
    for name, path, _ in takes:
        try:
            data = load_bvh(path)
        except BVHError as exc:
            rep = TakeReport(name=name, source=path, status="error", error=f"not a usable BVH file: {exc}")
            result.takes.append(rep)
            result.errors.append(f"{name}: {rep.error}")
            for line in rep.lines():
                emit(line)
            continue
        named.append((name, data.clip))
    if not named:
        raise MotionImportError("no readable BVH take in " + folder + ": "
                                + "; ".join(t.error for t in result.takes), result)
    result = build_library_from_clips(named, action_labels=labels, fps=fps, report=report,
                                      stroke_frames=strokes, strict=strict, _result=result,
                                      provenance={"folder": os.path.abspath(folder)})
    result.seconds = time.perf_counter() - started
    by_name = {n: p for n, p, _ in takes}
    for t in result.takes:
        t.source = t.source or by_name.get(t.name, "")
    if out_path is not None:
        save_library(result.library, os.fspath(out_path))
        result.written = os.fspath(out_path)
        emit(f"written: {result.written}")
    return result
