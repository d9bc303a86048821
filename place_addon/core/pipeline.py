"""The complete PLACE pipeline (paper §3): scene + task → whole-body demonstration.

Contract
--------
``plan(scene, task=None, library=None, options=None) -> Demonstration``
``Planner(library).plan(scene, task, options)`` (the prepared form; ``plan`` caches one
Planner per library, the built-in library by default).

Stages — pure functions of explicit inputs, run per target of the task:

1. **navigation**  ``SceneModel`` → ``NavGrid`` and the locomotion's clearance field on it
   (per scene and body radius, cached) and a ``ReachField`` from the current start.  Body
   radius = ``humanoid.body_radius`` + a tracking margin (``nav_margins[0]``, 5 cm); when no
   placement is reachable with it (a narrow passage), the next smaller margin is used and
   recorded.  A margin whose reach field reaches no spot the search would try
   (``placement.may_reach_placements``) is passed over without the search.
2. **placement**  → ranked valid ``Candidate`` list (``placement.find_placements``).
   The action test used while ranking is the action's cheap screen (reach, rest-pose
   and stroke-arm collisions; ``BlendedAction.screen``); the exact action synthesis below
   is the full test and a failure moves on to the next candidate.
3. **per candidate, best first** (at most ``max_attempts``): inverse blending at the
   stroke (cheap) → ``path_to`` → locomotion (``locomotion.synthesis``) checked
   against the arrival bounds → action synthesis with collision avoidance at the
   stance the locomotion actually reached → coordination (§7) → gaze (§8) →
   metrics checked against the bounds.  The action is synthesised at the stance that
   coordination's alignment leaves it on (``coordination.action_stance``), so the stroke
   is as exact as the inverse blending.  Every failed candidate is recorded in
   ``Step.attempts`` (rank, stage, reason); the first candidate meeting every bound
   is used; when none does, the first complete one is kept and ``ok`` is False.  A
   candidate whose walk touches an obstacle is first walked again along the same path with
   the next smaller tracking margins of ``nav_margins`` (the root keeps the body radius
   plus that margin; ``Step.nav_margin`` is the one its walk kept), and only when the
   smallest touches too does a later candidate whose path passes within ``same_walk_m`` of
   that spot go unsynthesised (recorded as a locomotion failure).
4. **sequence**  with several targets (a tour), the next leg starts where the
   previous demonstration ended.  When no candidate of a leg meets its bounds, the previous
   target is planned again from its next candidate standing ``replan_apart_m`` away (at
   most ``max_replans`` times; its ``attempts`` record the skipped ranks as ``next_leg``)
   and the leg is planned from there; when that does not give every leg its bounds, the
   plan as first found is kept.  Clips are joined with offset blending and the feet on
   the floor at the junction stay planted where the previous leg left them
   (``metrics["junction_skate_cm"]`` measures it); gaze durations decline with the leg
   index.

Beyond the paper (issue 11): a task with ``target_motion``/``observer_motion`` (moving
objects) is planned by ``moving.plan_moving`` — stages 1–3 at the start and again at walk
touchdowns, the walk continued (``locomotion/replan.py``); a task with ``stroke_time`` is
retimed last so its first stroke lands then (``timing.time_demonstration``).  SCENE.json:
``stroke_time`` or ``stroke_frame`` + ``fps``; ``motion`` samples in ``target``/``observer``.

Outputs: :class:`Demonstration` — ``clip`` (whole motion, time 0 = departure),
``steps`` (per target: placement, ranked candidates, path, timeline in seconds on the
whole clip's clock, metrics, attempts), ``metrics`` (worst case over steps plus
whole-motion foot skate and clearance), ``timings_ms`` (per stage, summed over legs
and attempts).  Failures that are the input's fault raise :class:`PlanInputError`
(a ValueError naming the field); a task with no possible demonstration returns
``ok`` False with a one-line ``reason``.

Cancellation: ``plan(..., checkpoint=f)`` calls ``f(stage)`` before every stage of every
candidate (``"navigation"``, ``"placement"``, ``"action"``, ``"path"``, ``"locomotion"``,
``"coordination"``, ``"gaze"``, ``"metrics"``, ``"join"``) and inside the action's
avoidance loop; ``f`` cancels by raising (:class:`PlanCancelled`), and ``plan`` returns
nothing.  The planner's caches hold only finished structures, so a later plan is unaffected.

Several observers (``scene.observer_group``, beyond the paper): placement ranks over all
of them (``placement``, "Several observers"); the gaze addresses each in the order of least
head travel (``gaze.observer_order``), the first at the stroke; each leg's metrics add
``observers`` (visibility of each), ``observer_gaze`` (per observer gaze event: contact time,
frame, error) and ``observer_gaze_error_deg`` (each observer's first contact, 180 for one
never addressed), bounded by ``Bounds.observer_gaze_deg``.  ``Task.urgency`` (when not
None) is the placement options' ``urgency`` (``placement``, "Urgency").

Metrics (DESIGN §5) are measured from the final motion (``metrics.py``):
arrival (cm, deg), foot skate (cm, mean and max per contact), clearance of joint
capsules vs walking obstacles on every frame of the whole motion (m), pointing error at the stroke
(deg), gaze error at the stroke (deg, worst eye), head yaw from +Z at the stroke
against the model's |φ|, visibility of the observer from the demonstrator's eyes.
"""

from __future__ import annotations

import math
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np

from . import humanoid, metrics as M, quat
from .action import BlendedAction, clusters_from_library
from .analysis import foot_contacts
from .blas_threads import single_blas_thread
from .clip import Clip
from .coordination import CoordinationOptions, action_stance, coordinate
from .gaze import GazeOptions, GazeTimeline, HeadLimit, apply_gaze, observer_order, plan_gaze
from .kinematics import fk, fk_joints, fk_positions
from .locomotion.footfix import plant_feet
from .locomotion.path import GridClearance
from .locomotion.pieces import LocomotionSet, leg_chains
from .locomotion.synthesis import LocomotionError, prepare as prepare_locomotion, synthesize
from .moving import TrackError, plan_moving, tracks_from_dict
from .navigation import nav_grid_for_scene, reach_from, straighten_narrow_passages
from .placement import (BodyProxy, Feasibility, PlacementError, PlacementOptions, Stance, find_placements,
                        may_reach_placements)
from .scene import Demonstrator, SceneModel, Target
from .timing import time_demonstration

__all__ = [
    "Task", "Bounds", "PipelineOptions", "Attempt", "Step", "Demonstration", "Planner",
    "PlanInputError", "PlanCancelled", "task_from_dict", "plan", "planner_for", "BUILTIN_LIBRARY",
]

import os as _os

BUILTIN_LIBRARY = _os.path.join(_os.path.dirname(_os.path.dirname(_os.path.abspath(__file__))),
                                "data", "builtin_library.npz")


class PlanInputError(ValueError):
    """The scene or task cannot be planned as given; the message names the field."""


class PlanCancelled(Exception):
    """Raised by a plan's ``checkpoint`` when its caller cancelled: ``plan`` returns nothing."""


#: Reach fields kept per navigation grid (one per start: a tour's legs start at each placement).
_FIELDS_PER_GRID = 8


def _no_checkpoint(stage: str) -> None:
    return None


@dataclass(frozen=True)
class Task:
    targets: tuple                      # scene.Target, visited in order
    action: str = "point"               # "point" or "touch"
    preferred_distance: float | None = None
    hand: str = "auto"
    urgency: float | None = None        # 0 comfort … 1 emergency; None: the placement options' own
    stroke_time: float | None = None    # s: the first stroke lands then (timing.py)
    target_motion: object = None         # moving.Track of the target, re-planned while walking
    observer_motion: object = None       # moving.Track of the observer's eye


@dataclass(frozen=True)
class Bounds:
    arrival_m: float = 0.02
    arrival_deg: float = 3.0
    pointing_deg: float = 2.0
    gaze_deg: float = 2.0
    observer_gaze_deg: float = 3.0      # several observers: each one's eye contact at its gaze event
    min_clearance: float = 0.0
    head_tolerance_deg: float = 0.5


@dataclass(frozen=True)
class PipelineOptions:
    # Tracking margins added to the body radius, tried in order: a passage too narrow for the
    # full margin is walked with the largest margin that still fits, which centres the path.
    nav_margins: tuple = (0.05, 0.04, 0.03, 0.02, 0.01, 0.0)
    nav_cell: float = 0.05
    max_attempts: int = 8
    bounds: Bounds = Bounds()
    coordination: CoordinationOptions = CoordinationOptions()
    gaze: GazeOptions = GazeOptions()
    placement: PlacementOptions | None = None   # body radius is set from the skeleton
    join_blend_s: float = 0.3
    # A candidate whose path passes this close to where an earlier candidate's walk touched an
    # obstacle with every margin is skipped: the walk there would be the same.
    same_walk_m: float = 0.10
    coincident_m: float = 0.10
    # A tour's leg that fails from the placement the previous leg chose re-plans that previous
    # target from its next placement standing at least ``replan_apart_m`` away (a start a few
    # cm off gives the same walk), at most ``max_replans`` times per plan.
    max_replans: int = 2
    replan_apart_m: float = 0.25


@dataclass(frozen=True)
class Attempt:
    rank: int
    stage: str      # "action", "path", "locomotion", "synthesis", "bounds", "next_leg" or "ok"
    ok: bool
    reason: str


@dataclass(frozen=True)
class Step:
    target: Target
    placement: object          # placement.Candidate used
    rank: int                  # its rank among the valid candidates
    candidates: tuple
    rejected_counts: dict
    nav_margin: float
    path: object               # navigation.PathResult
    locomotion: object         # LocomotionResult
    action: object             # ActionResult
    coordinated: object        # Coordinated
    gaze_plan: object          # GazePlan
    timeline: dict             # seconds on the whole clip's clock
    metrics: dict
    attempts: tuple
    ok: bool
    first_frame: int
    last_frame: int
    # World joint positions (n, J, 3) of the leg's own clip as planned (the gaze's FK of it,
    # before joining and retiming): a tour's overall metrics reuse them.
    positions: np.ndarray | None = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Demonstration:
    ok: bool
    reason: str
    clip: Clip | None
    steps: tuple
    metrics: dict
    timings_ms: dict
    roles: dict
    forward: dict
    warnings: tuple = ()


# --------------------------------------------------------------------------- task input


def _finite_point(v, where, n=3):
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise PlanInputError(f"{where}: expected a list of {n} numbers")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise PlanInputError(f"{where}[{i}]: expected a number, got {type(x).__name__}")
        if not math.isfinite(float(x)):
            raise PlanInputError(f"{where}[{i}]: not finite ({x})")
        out.append(float(x))
    return np.array(out)


def task_from_dict(data: dict, scene: SceneModel) -> Task:
    """The task of a SCENE.json document: ``targets`` (a tour) or ``target``, and ``action``."""
    if not isinstance(data, dict):
        raise PlanInputError("scene: expected a JSON object")
    targets = []
    if data.get("targets") is not None:
        tl = data["targets"]
        if not isinstance(tl, list) or not tl:
            raise PlanInputError("targets: expected a non-empty list of {name, position}")
        for i, t in enumerate(tl):
            if not isinstance(t, dict):
                raise PlanInputError(f"targets[{i}]: expected an object, got {type(t).__name__}")
            if "position" not in t:
                raise PlanInputError(f"targets[{i}].position: missing")
            name = t.get("name", f"target{i}")
            if not isinstance(name, str):
                raise PlanInputError(f"targets[{i}].name: expected a string")
            targets.append(Target(name, _finite_point(t["position"], f"targets[{i}].position")))
    elif scene.target is not None:
        targets.append(scene.target)
    else:
        raise PlanInputError("target: missing")
    act = scene.action or {}
    kind = act.get("type", "point")
    if kind not in ("point", "touch"):
        raise PlanInputError(f"action.type: expected 'point' or 'touch', got {kind!r}")
    hand = act.get("hand", "auto")
    if hand not in ("auto", "left", "right"):
        raise PlanInputError(f"action.hand: expected 'auto', 'left' or 'right', got {hand!r}")
    pd = act.get("preferred_distance")
    urgency = data.get("urgency")
    if urgency is not None:
        if isinstance(urgency, bool) or not isinstance(urgency, (int, float)) or not math.isfinite(urgency) \
                or not 0.0 <= urgency <= 1.0:
            raise PlanInputError(f"urgency: expected a number from 0 (comfort) to 1 (emergency), got {urgency!r}")
        urgency = float(urgency)
    try:
        target_motion, observer_motion = tracks_from_dict(data)
    except TrackError as exc:
        raise PlanInputError(str(exc)) from None
    return Task(tuple(targets), kind, None if pd is None else float(pd), hand, urgency,
                stroke_time=_stroke_time(data), target_motion=target_motion,
                observer_motion=observer_motion)


def _stroke_time(data: dict):
    """``stroke_time`` (s), or ``stroke_frame`` with the scene's ``fps``; None when neither."""
    def number(key):
        v = data[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise PlanInputError(f"{key}: expected a finite number, got {v!r}")
        if float(v) < 0:
            raise PlanInputError(f"{key}: must not be negative ({v})")
        return float(v)
    if data.get("stroke_time") is not None:
        if data.get("stroke_frame") is not None:
            raise PlanInputError("stroke_frame: give stroke_time or stroke_frame, not both")
        return number("stroke_time")
    if data.get("stroke_frame") is not None:
        if data.get("fps") is None:
            raise PlanInputError("fps: missing (needed to read stroke_frame)")
        fps = number("fps")
        if fps <= 0:
            raise PlanInputError(f"fps: must be positive ({fps})")
        return number("stroke_frame") / fps
    return None


def _check_task(scene: SceneModel, task: Task, coincident: float):
    if scene.observer is None:
        raise PlanInputError("observer: missing")
    if scene.demonstrator is None:
        raise PlanInputError("demonstrator: missing")
    start = scene.demonstrator.position
    group = scene.observer_group
    eye_field = [f"observers[{i}].eye" for i in range(len(group))] if scene.observers else ["observer.eye"]
    for o, where in zip(group, eye_field):
        d = float(np.linalg.norm(o.eye[:2] - start))
        if d < coincident:
            raise PlanInputError(f"{where}: coincident with the demonstrator "
                                 f"({d:.3f} m from its start position)")
    many = len(task.targets) > 1
    for i, t in enumerate(task.targets):
        where = f"targets[{i}].position" if many else "target.position"
        d = float(np.linalg.norm(t.position[:2] - start))
        if i == 0 and d < coincident:
            raise PlanInputError(f"{where}: coincident with the demonstrator ({d:.3f} m from its start position)")
        for o in group:
            d = float(np.linalg.norm(t.position[:2] - o.eye[:2]))
            if d < coincident:
                who = f"observer {o.name!r}" if scene.observers else "the observer"
                raise PlanInputError(f"{where}: coincident with {who} ({d:.3f} m)")


# --------------------------------------------------------------------------- planner


class RankingScreen:
    """The action test used while ranking (see stage 2): the action's cheap batched
    ``screen`` for every candidate; exact synthesis happens per candidate when planning."""

    def __init__(self, action):
        self.action = action

    def preferred_distance(self, target_xyz):
        return self.action.preferred_distance(target_xyz)

    def screen(self, positions, headings, target_xyz, scene):
        return self.action.screen(positions, headings, target_xyz, scene)

    #: nothing beyond the screen: placement asks ``feasible`` of no stance (its contract)
    screen_only = True

    def feasible(self, stance, target_xyz, scene):
        return Feasibility(True)


def _legs(skel, roles):
    return leg_chains(skel, (roles["left_ankle"], roles["right_ankle"]))


def _arms(skel, roles):
    out = {}
    for side in ("left", "right"):
        wrist = skel.index(roles[f"{side}_wrist"])
        j = wrist
        for _ in range(3):            # wrist → elbow → shoulder joint → clavicle
            j = int(skel.parents[j])
        out[side] = (skel.names[j], skel.names[wrist])
    return out


class Planner:
    """A motion library prepared for planning (locomotion pieces, action clusters, roles)."""

    def __init__(self, library):
        t = time.perf_counter()
        self.library = library
        self.skeleton = library.skeleton
        prov = library.provenance or {}
        roles = dict(prov.get("roles") or {})
        if not roles:
            from .importer import find_roles
            roles = find_roles(self.skeleton).names(self.skeleton)
            for side in ("left", "right"):       # the importer's names for the metric roles
                if f"{side}_hand_tip" in roles:
                    roles.setdefault(f"{side}_index_tip", roles[f"{side}_hand_tip"])
        self.roles = roles
        self.forward = {k: list(v) for k, v in (prov.get("role_forward") or humanoid.ROLE_FORWARD).items()}
        self.legs = _legs(self.skeleton, roles)
        self.arms = _arms(self.skeleton, roles)
        self.locoset = LocomotionSet.from_library(library, self.legs)
        t1 = time.perf_counter()
        self._actions = {}
        self._clusters = {}             # action category -> clusters_from_library(...)
        # Shoulder joints (two parents above the wrists) set the walking radius.
        shoulders = tuple(self.skeleton.names[int(self.skeleton.parents[self.skeleton.parents[
            self.skeleton.index(roles[f"{s}_wrist"])]])] for s in ("left", "right"))
        self.body_radius = humanoid.body_radius(self.skeleton, shoulders=shoulders)
        self.capsules = M.body_capsules(self.skeleton)
        ank = [roles["left_ankle"], roles["right_ankle"]]
        toes = [roles[k] for k in ("left_toe", "right_toe") if k in roles]
        self.foot_joints = self.skeleton.indices(ank + toes)
        self.foot_offsets = humanoid.foot_floor_offsets(self.skeleton, ank + toes)
        self.prepare_ms = {"locomotion_set": (t1 - t) * 1e3}
        self._grids: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
        #: Builds the NavGrid of (scene, body radius, cell) when this planner has none for the
        #: model yet; a host may put a longer-lived cache in front (the Blender glue does).
        self.grid_builder = nav_grid_for_scene

    def prepare(self) -> None:
        """Build now what a session's first plan would build lazily: the walk's tables
        (``locomotion.synthesis.prepare``) and the action clusters of every action category
        the library has.  A host calls this when it loads the library (the Blender glue in
        the background when a file opens), so the first plan costs what later ones do.
        Once per planner: hosts call it before every job."""
        if "locomotion_tables" in self.prepare_ms:
            return
        with single_blas_thread():
            t = time.perf_counter()
            prepare_locomotion(self.locoset)
            self.prepare_ms["locomotion_tables"] = (time.perf_counter() - t) * 1e3
            for category in ("action:point", "action:touch"):
                if self.library.category(category):
                    self._action_clusters(category)

    def _action_clusters(self, category):
        """The library's clusters of ``category``, aligned once and shared by the action
        models of every hand and preferred distance."""
        if category not in self._clusters:
            t = time.perf_counter()
            self._clusters[category] = clusters_from_library(self.library, category, self.roles)
            self.prepare_ms["action_model"] = self.prepare_ms.get("action_model", 0.0) + \
                (time.perf_counter() - t) * 1e3
        return self._clusters[category]

    def action_model(self, task: Task) -> BlendedAction:
        key = (task.action, task.hand, task.preferred_distance)
        if key not in self._actions:
            cat = "action:point" if task.action == "point" or not self.library.category("action:touch") \
                else "action:touch"
            self._actions[key] = BlendedAction(self._action_clusters(cat), mode=task.action, hand=task.hand,
                                               preferred_distance=task.preferred_distance)
        return self._actions[key]

    def _grid(self, scene, radius, cell):
        """The navigation grid of ``scene`` for a body ``radius`` (cached per scene)."""
        per = self._grids.setdefault(scene, {})
        key = (round(radius, 6), cell)
        if key not in per:
            per[key] = self.grid_builder(scene, radius, cell)
        return per[key]

    def _field(self, scene, radius, cell, start_xy):
        """``reach_from`` the :meth:`_grid` from ``start_xy``, cached per scene for the last
        few starts (a re-plan from the same start, for another target or observer, reads
        the same field; it depends on the grid and the start alone)."""
        per = self._grids.setdefault(scene, {})
        fields = per.setdefault(("fields", round(radius, 6), cell), OrderedDict())
        key = tuple(float(v) for v in start_xy[:2])
        if key in fields:
            fields.move_to_end(key)
        else:
            fields[key] = reach_from(self._grid(scene, radius, cell), start_xy[:2])
            while len(fields) > _FIELDS_PER_GRID:
                fields.popitem(last=False)
        return fields[key]

    def _clearance(self, scene, radius, cell):
        """The locomotion's clearance field of :meth:`_grid` (a distance transform: cached too)."""
        per = self._grids.setdefault(scene, {})
        key = ("clearance", round(radius, 6), cell)
        if key not in per:
            per[key] = GridClearance(self._grid(scene, radius, cell))
        return per[key]

    # ------------------------------------------------------------------- plan
    def plan(self, scene: SceneModel, task: Task | None = None,
             options: PipelineOptions | None = None, checkpoint=None) -> Demonstration:
        """Plan a demonstration (see the module contract).  ``checkpoint(stage)`` is called
        before every stage of every candidate (and inside the action's avoidance loop) with
        the stage's name; it cancels the plan by raising (:class:`PlanCancelled`), which
        ``plan`` lets through without returning anything.

        Plans on one BLAS thread (:mod:`.blas_threads`): the planner's matrices are tiny, and
        a woken OpenBLAS pool spinning beside it doubled a plan's CPU time on two cores."""
        with single_blas_thread():
            return self._plan(scene, task, options, checkpoint)

    def _plan(self, scene, task, options, checkpoint):
        opt = options if options is not None else PipelineOptions()
        cp = checkpoint if checkpoint is not None else _no_checkpoint
        timings: dict = {}

        def add(name, t0):
            timings[name] = timings.get(name, 0.0) + (time.perf_counter() - t0) * 1e3

        t_all = time.perf_counter()
        if task is None:
            if scene.target is None:
                raise PlanInputError("target: missing")
            act = scene.action or {}
            task = Task((scene.target,), act.get("type", "point"), act.get("preferred_distance"),
                        act.get("hand", "auto"))
        _check_task(scene, task, opt.coincident_m)
        if task.urgency is not None:
            opt = replace(opt, placement=replace(opt.placement or PlacementOptions(), urgency=task.urgency))
        t0 = time.perf_counter()
        action = self.action_model(task)
        add("action_prepare", t0)
        if task.target_motion is not None or task.observer_motion is not None:
            return self._retime(plan_moving(self, scene, task, action, opt, timings, cp), task, scene, timings)
        start0 = (float(scene.demonstrator.position[0]), float(scene.demonstrator.position[1]),
                  float(scene.demonstrator.heading))
        # legs[i]: (step shifted onto the whole clip, the whole clip up to it, where the next
        # leg starts).  When a later leg fails from the placement an earlier leg chose, that
        # earlier target is planned again from its next placement (at most ``max_replans``
        # times); if that does not give every leg its bounds, the plan as first found is kept.
        legs = []
        first_rank = [0] * len(task.targets)
        earlier = {}              # target index -> attempts of its previous plans
        saved = None              # (legs, k, outcome of leg k) before the first re-plan
        replans = 0
        reason = ""
        k = 0
        while k < len(task.targets):
            target = task.targets[k]
            start = legs[-1][2] if legs else start0
            leg_scene = scene if (k == 0 and scene.target is target) else scene.with_task(
                target=target, demonstrator=Demonstrator(np.array(start[:2]), start[2]))
            outcome = self._plan_leg(scene, leg_scene, action, target, start, k, opt, timings, cp,
                                     first_rank[k], earlier.get(k, ()))
            step, leg_clip, why = outcome
            if step is None or not step.ok:
                prev = legs[-1][0] if legs else None
                nxt = None if prev is None or replans >= opt.max_replans else _next_apart(prev, opt)
                if nxt is not None:
                    if saved is None:
                        saved = (list(legs), k, outcome)
                    failure = why if step is None else "; ".join(
                        a.reason for a in step.attempts if a.rank == step.rank and not a.ok)
                    earlier[k - 1] = prev.attempts[:-1] + (Attempt(
                        prev.rank, "next_leg", False,
                        f"target {k} ({target.name}) failed from this placement: {failure}"),) + tuple(
                        Attempt(r, "next_leg", False, f"stands within {opt.replan_apart_m:.2f} m of rank "
                                f"{prev.rank}, from where target {k} failed") for r in range(prev.rank + 1, nxt))
                    first_rank[k - 1], first_rank[k] = nxt, 0
                    earlier.pop(k, None)
                    legs.pop()
                    replans += 1
                    k -= 1
                    continue
                if saved is not None:
                    # Re-planning did not help: back to the plan as first found.
                    legs, k, (step, leg_clip, why) = saved
                    target = task.targets[k]
                    saved, replans = None, opt.max_replans
            if step is None:
                reason = f"target {k} ({target.name}): {why}" if len(task.targets) > 1 else why
                break
            cp("join")
            t0 = time.perf_counter()
            clip = legs[-1][1] if legs else None
            if clip is None:
                offset = 0
                clip = leg_clip
            else:
                offset = clip.n_frames - 1
                clip = self._join(clip, leg_clip, opt)
            add("join", t0)
            step = _shift_step(step, offset, clip.fps)
            xy, h = clip[-1].floor_trajectory()
            legs.append((step, clip, (float(xy[0, 0]), float(xy[0, 1]), float(h[0]))))
            k += 1
        steps = tuple(leg[0] for leg in legs)
        clip = legs[-1][1] if legs else None
        if not steps:
            timings["total"] = (time.perf_counter() - t_all) * 1e3
            return Demonstration(False, reason, None, (), {}, timings, self.roles, self.forward,
                                 tuple(scene.warnings))
        cp("metrics")
        t0 = time.perf_counter()
        overall = self._overall_metrics(scene, clip, steps, opt)
        add("metrics", t0)
        timings["total"] = (time.perf_counter() - t_all) * 1e3
        ok = all(s.ok for s in steps) and not reason
        if not reason and not ok:
            # The kept demonstration's own failure (its candidate's attempt), per target.
            reason = "; ".join(f"target {i}: " + next(a.reason for a in s.attempts if a.rank == s.rank)
                               for i, s in enumerate(steps) if not s.ok)
        return self._retime(Demonstration(ok, reason, clip, tuple(steps), overall, timings, self.roles,
                                          self.forward, tuple(scene.warnings)), task, scene, timings)

    def _retime(self, demo, task, scene, timings):
        """The demonstration with its stroke at the task's ``stroke_time`` (timing.py), if any."""
        if task.stroke_time is None:
            return demo
        t0 = time.perf_counter()
        demo = time_demonstration(self, demo, task.stroke_time, scene.floor_z, task.target_motion)
        timings["timing"] = (time.perf_counter() - t0) * 1e3
        return demo

    # ------------------------------------------------------------------- one leg
    def _plan_leg(self, geo_scene, scene, action, target, start, k, opt, timings, cp, first_rank=0,
                  earlier=(), walk=None):
        """One target from ``start``: candidates from ``first_rank`` on (``earlier``: the
        attempts of a previous plan of this target, kept in the record).  ``walk(path, start,
        goal, clearance, body_radius)`` synthesises the locomotion (default ``synthesize``;
        moving targets continue a walk already under way).  ``(step, clip, why)``."""
        search = self._leg_search(geo_scene, scene, action, target, start, k, opt, timings, cp,
                                  first_rank, earlier, walk)
        while True:
            try:
                next(search)
            except StopIteration as done:
                return done.value

    def _walk_leg(self, geo_scene, scene, action, target, start, k, opt, timings, cp, walk=None):
        """:meth:`_plan_leg` up to the first candidate whose walk arrives: a :class:`PendingLeg`
        whose action, coordination and gaze are not solved yet (``finish()`` solves them and
        goes on exactly as ``_plan_leg`` would).  When no candidate walks there its ``walked``
        is None and ``finished`` holds ``_plan_leg``'s ``(None, None, why)``."""
        search = self._leg_search(geo_scene, scene, action, target, start, k, opt, timings, cp, 0, (), walk)
        try:
            walked = next(search)
        except StopIteration as done:
            return PendingLeg(target, None, search, done.value)
        return PendingLeg(target, walked, search, None)

    def _leg_search(self, geo_scene, scene, action, target, start, k, opt, timings, cp, first_rank, earlier,
                    walk):
        """The body of :meth:`_plan_leg` as a generator: it yields a :class:`_Walked` each time a
        candidate's walk arrives within the bounds (before its action is synthesised) and
        returns ``(step, clip, why)``."""
        def add(name, t0):
            timings[name] = timings.get(name, 0.0) + (time.perf_counter() - t0) * 1e3

        base_opt = opt.placement if opt.placement is not None else PlacementOptions()
        pr = field = None
        margin = opt.nav_margins[0]
        for margin in opt.nav_margins:
            radius = self.body_radius + margin
            popt = replace(base_opt, body=replace(base_opt.body, radius=radius), nav_cell=opt.nav_cell)
            cp("navigation")
            t0 = time.perf_counter()
            grid = self._grid(geo_scene, radius, opt.nav_cell)
            add("navigation_grid", t0)
            t0 = time.perf_counter()
            field = self._field(geo_scene, radius, opt.nav_cell, start)
            add("navigation_field", t0)
            cp("placement")
            t0 = time.perf_counter()
            if margin != opt.nav_margins[-1] and not may_reach_placements(scene, RankingScreen(action), field, popt):
                # Every orientation would be unreachable with this margin (a passage too
                # narrow for it): on to the next without the search.
                add("placement", t0)
                continue
            try:
                pr = find_placements(scene, RankingScreen(action), grid, field, popt)
            except PlacementError as exc:
                add("placement", t0)
                if "demonstrator start" in str(exc) and margin != opt.nav_margins[-1]:
                    continue
                return None, None, f"placement: {exc}"
            add("placement", t0)
            if pr.ok:
                break
        if pr is None or not pr.ok:
            return None, None, f"placement: {pr.failure_summary() if pr else 'not run'}"

        attempts = list(earlier)
        fallback = None
        walk_contacts = []       # (rank, root xy, joint) where a candidate's walk touched an obstacle
        b = opt.bounds
        t0 = time.perf_counter()
        clearance = self._clearance(geo_scene, radius, opt.nav_cell)
        add("navigation_grid", t0)
        tpos = target.position
        # (rank, tracking margin its walk keeps): a candidate whose walk touches an obstacle is
        # walked again with the next smaller margin before the next candidate is tried.
        todo = [(rank, margin) for rank in range(first_rank, min(len(pr.candidates), max(1, opt.max_attempts)))]
        while todo:
            rank, walk_margin = todo.pop(0)
            c = pr.candidates[rank]
            cp("action")
            t0 = time.perf_counter()
            # Solved where the action will be synthesised when the walk arrives as planned
            # (the synthesis below then reuses this solution).
            sol = action.solve(c.stance, tpos, floor_z=scene.floor_z, align=lambda cl, w: action_stance(
                (c.position[0], c.position[1], c.heading), cl, w, opt.coordination.transition_s))
            add("action", t0)
            limit = action.settings.max_stroke_error_deg if action.mode == "point" else \
                1.5 * action.settings.touch_tolerance
            if sol.residual > limit:
                attempts.append(Attempt(rank, "action", False, f"inverse blending leaves "
                                        f"{sol.residual:.3g} at the stroke (limit {limit:.3g})"))
                continue
            cp("path")
            t0 = time.perf_counter()
            path = field.path_to(c.position)
            touched = path.ok and walk_margin == margin and next((w for w in walk_contacts if _polyline_distance(
                path.points, w[1]) < opt.same_walk_m), None)
            if not touched and path.ok:
                # Narrow passages are crossed straight through, the way a walking body can.
                path = straighten_narrow_passages(grid, path, field=field)
            add("path", t0)
            if not path.ok:
                attempts.append(Attempt(rank, "path", False, path.reason))
                continue
            if touched:
                # Walks are synthesised from the path: along the same stretch they are the same.
                attempts.append(Attempt(rank, "locomotion", False, f"its path crosses the spot where the walk "
                                        f"of rank {touched[0]} touched an obstacle ({touched[2]})"))
                continue
            cp("locomotion")
            t0 = time.perf_counter()
            # The field is a distance (exact beyond the larger radius), so it serves any margin.
            walk_radius = self.body_radius + walk_margin
            try:
                # The body radius plus the tracking margin: keep the root that far from obstacles,
                # and the swinging limbs clear too (locomotion's own checks).
                goal = (c.position[0], c.position[1], c.heading)
                loco = walk(path.points, start, goal, clearance, walk_radius) if walk else \
                    synthesize(self.locoset, path.points, start, goal, clearance, walk_radius)
            except LocomotionError as exc:
                add("locomotion", t0)
                attempts.append(Attempt(rank, "locomotion", False, str(exc)))
                continue
            add("locomotion", t0)
            if loco.arrival_error_m > b.arrival_m or loco.arrival_heading_error_deg > b.arrival_deg:
                attempts.append(Attempt(rank, "locomotion", False,
                                        f"arrival {loco.arrival_error_m * 100:.1f} cm / "
                                        f"{loco.arrival_heading_error_deg:.1f}° off the placement "
                                        f"(bounds {b.arrival_m * 100:.0f} cm / {b.arrival_deg:.0f}°)"))
                continue
            yield _Walked(c, path, loco, action.clusters[sol.hand], opt.coordination.transition_s)
            cp("action")
            t0 = time.perf_counter()
            # The action addresses the target from where the character actually stands once
            # coordination has aligned it on the locomotion's end (see ``action_stance``).
            window = min(opt.coordination.transition_s, loco.clip.duration)
            gx, gy, gh = loco.goal_reached
            ar = action.synthesize(Stance(np.array([gx, gy]), gh), tpos, geo_scene, checkpoint=cp,
                                   align=lambda cl, w: action_stance(loco.goal_reached, cl, w, window),
                                   near=sol)
            add("action", t0)
            if not ar.feasible:
                attempts.append(Attempt(rank, "action", False, ar.reason))
                continue
            cp("coordination")
            t0 = time.perf_counter()
            co = coordinate(loco, _WithHold(ar, action), self.legs, opt.coordination, self.arms)
            add("coordination", t0)
            cp("gaze")
            t0 = time.perf_counter()
            gz, world, plan_g, head_rot, contacts = self._gaze(co, c, scene, tpos, k, opt)
            co = replace(co, world=None)      # the gaze updated its arrays into ``world``
            add("gaze", t0)
            cp("metrics")
            t0 = time.perf_counter()
            mets, timeline = self._leg_metrics(scene, gz, world, co, loco, ar, c, tpos, plan_g, head_rot, opt,
                                               contacts)
            add("metrics", t0)
            bad = _violations(mets, b)
            step = Step(target, c, rank, pr.candidates, pr.rejection_counts(), walk_margin, path, loco, ar,
                        co, plan_g, timeline, mets, (), not bad, 0, gz.n_frames - 1, world[0])
            if bad:
                attempts.append(Attempt(rank, "bounds", False, "; ".join(bad) + (
                    "" if walk_margin == margin else f" (walked with a {walk_margin * 100:.0f} cm margin)")))
                f = mets["clearance_frame"]
                if mets["clearance_m"] < b.min_clearance and f < int(co.action_start * gz.fps):
                    # A limb swinging into an obstacle where the root keeps its full margin on
                    # the other side (a pinch): the margin is for tracking, the body radius is
                    # what must stay clear, so the same path is walked with less margin.
                    smaller = [m for m in opt.nav_margins if m < walk_margin]
                    if smaller:
                        todo.insert(0, (rank, max(smaller)))
                    else:
                        walk_contacts.append((rank, gz.root_translation[f, :2].copy(), mets["clearance_joint"]))
                if fallback is None:
                    fallback = (step, gz)
                continue
            attempts.append(Attempt(rank, "ok", True, ""))
            return replace(step, attempts=tuple(attempts)), gz, ""
        if fallback is not None:
            step, gz = fallback
            return replace(step, attempts=tuple(attempts), ok=False), gz, ""
        why = attempts[-1].reason if attempts else "no candidate"
        return None, None, f"no candidate among {len(attempts)} tried could be synthesised " \
                           f"(last: {attempts[-1].stage if attempts else '-'}: {why})"

    def _gaze(self, co, cand, scene, tpos, k, opt):
        clip = co.clip
        fps = clip.fps
        fs = int(round(co.stroke * fps))
        head = co.world[0][fs, self.skeleton.index(self.roles["head"])]
        group = scene.observer_group
        eyes = np.array([o.eye for o in group])
        # Several observers: addressed in the order of least head travel from the target.
        order = observer_order(head, tpos, eyes, [o.importance for o in group])
        obs = eyes[order[0]]
        z_heading = cand.head_limit_heading - math.radians(cand.phi_deg)
        lim = abs(math.radians(cand.phi_deg))

        def rel(p):
            return math.atan2(p[1] - head[1], p[0] - head[0]) - z_heading

        wrap = lambda a: math.atan2(math.sin(a), math.cos(a))  # noqa: E731
        yo = float(np.clip(wrap(rel(obs)), -lim, lim))
        yt = float(np.clip(wrap(rel(tpos)), -lim, lim))
        head_rot = abs(math.degrees(wrap(yo - yt)))
        tl = GazeTimeline(0.0, co.action_start, co.stroke, clip.duration, head_rot, order)
        plan_g = plan_gaze(tl, k, opt.gaze)
        res = apply_gaze(clip, plan_g, tpos, eyes, self.roles, self.forward,
                         HeadLimit(z_heading, math.radians(cand.phi_deg)), walk_end=co.locomotion_end,
                         floor_z=scene.floor_z, options=opt.gaze, world=co.world, world_in_place=True)
        return res.clip, res.world, plan_g, head_rot, res.contacts

    def _leg_metrics(self, scene, clip, world, co, loco, ar, cand, tpos, plan_g, head_rot, opt, contacts=()):
        """Metrics of one leg's final ``clip`` from its FK ``world`` (positions, rotations)."""
        skel = self.skeleton
        fps = clip.fps
        pos, rot = world
        e = co.locomotion_end_frame
        heading = float(quat.yaw_of(clip.rotations[e, 0], skel.forward))
        arr_m, arr_deg = M.arrival_error(clip.root_translation[e, :2], heading, cand.position, cand.heading)
        fs = int(round(co.stroke * fps))
        hand = ar.hand
        w = skel.index(self.roles[f"{hand}_wrist"])
        tip = skel.index(self.roles.get(f"{hand}_index_tip", self.roles[f"{hand}_wrist"]))
        point = M.pointing_error_deg(pos[fs, w], pos[fs, tip], tpos)
        group = scene.observer_group
        # The observer of the stroke's eye contact: the first addressed (the only one, with one).
        first = next((ev.observer for ev in plan_g.events if ev.kind == "observer"), 0)
        obs = group[first].eye
        h = skel.index(self.roles["head"])
        eye_joints = [(skel.index(self.roles[r]), self.forward.get(r, self.forward["head"]))
                      for r in ("left_eye", "right_eye") if r in self.roles and skel.has(self.roles[r])]
        sight = eye_joints or [(h, self.forward["head"])]   # no eye bones: the head looks

        def gaze_error(f, eye_point):
            return max(M.gaze_error_deg(pos[f, j], rot[f, j], fwd, eye_point) for j, fwd in sight)

        gerr = gaze_error(fs, obs)
        eyes = [pos[fs, j] for j, _ in sight]
        hf = quat.rotate(rot[fs, h], np.asarray(self.forward["head"], float))
        z_heading = cand.head_limit_heading - math.radians(cand.phi_deg)
        head_yaw = math.degrees(math.atan2(math.sin(math.atan2(hf[1], hf[0]) - z_heading),
                                           math.cos(math.atan2(hf[1], hf[0]) - z_heading)))
        eye_mid = np.mean(eyes, axis=0)
        exclude = (scene.target.name if scene.target else "",) + tuple(o.name for o in group)
        vis_each = scene.visibility(np.repeat(eye_mid[None], len(group), axis=0), np.array([o.eye for o in group]),
                                    target_radius=0.1, n_rays=7, exclude=exclude)
        vis = float(np.min(vis_each))
        clr, clr_f, clr_j = M.clearance(pos, scene, self.capsules)
        sk = M.foot_skate(pos, fps, self.foot_joints, self.foot_offsets, scene.floor_z)
        mets = {
            "arrival_error_cm": arr_m * 100.0, "arrival_heading_error_deg": arr_deg,
            "pointing_error_deg": point, "gaze_error_deg": gerr,
            "head_yaw_from_z_deg": head_yaw, "head_limit_deg": abs(cand.phi_deg),
            "head_within_limit": bool(abs(head_yaw) <= abs(cand.phi_deg) + opt.bounds.head_tolerance_deg),
            "gaze_head_rotation_deg": head_rot,
            "visibility": vis, "clearance_m": clr, "clearance_frame": clr_f,
            "clearance_joint": skel.names[clr_j] if clr_j >= 0 else "",
            "foot_skate_cm_mean": float(np.mean(sk) * 100.0) if len(sk) else 0.0,
            "foot_skate_cm_max": float(np.max(sk) * 100.0) if len(sk) else 0.0,
            "action_clearance_m": float(ar.min_clearance), "foot_ik_error_cm": co.foot_ik_error_m * 100.0,
            "stroke_frame": fs, "hand": hand,
        }
        if len(group) > 1:
            # Each observer event's eye contact, measured on the final motion at the contact frame.
            observer_gaze = []
            for c in contacts:
                f = min(int(round(c.time * fps)), clip.n_frames - 1)
                observer_gaze.append({"observer": group[c.observer].name, "time": c.time, "frame": f,
                                      "error_deg": gaze_error(f, group[c.observer].eye)})
            mets["observers"] = [{"name": o.name, "visibility": float(v)} for o, v in zip(group, vis_each)]
            mets["observer_gaze"] = observer_gaze
            # each observer's first gaze event; one never addressed counts as 180°
            first_contact = {}
            for g in observer_gaze:
                first_contact.setdefault(g["observer"], g["error_deg"])
            mets["observers_addressed"] = len(first_contact)
            mets["observer_gaze_error_deg"] = max(first_contact.get(o.name, 180.0) for o in group)
        ev = loco.events
        timeline = {
            "departure": 0.0,
            "departure_end": float(ev.get("departure_end", 0.0)),
            "arrival": float(ev.get("arrival_start", ev.get("locomotion_end", co.locomotion_end))),
            "locomotion_end": co.locomotion_end, "action_start": co.action_start,
            "stroke": co.stroke, "stroke_end": co.stroke_end, "action_end": co.action_end,
            "end": clip.duration, "blend_window_s": co.blend_window_s,
            "adjusted_window_s": co.adjusted_window_s, "arm_swing": co.swing.case,
            "gaze_delta_t": plan_g.delta_t,
            "gaze": [{"kind": g.kind, "start": g.start, "end": g.end,
                      **({"observer": group[g.observer].name} if g.kind == "observer" else {})}
                     for g in plan_g.events],
        }
        return mets, timeline

    def _overall_metrics(self, scene, clip, steps, opt):
        junctions = []
        if len(steps) == 1:
            # One leg: its clip is the whole motion, already measured.
            m = steps[0].metrics
            clr, f = m["clearance_m"], m["clearance_frame"]
            j = self.skeleton.index(m["clearance_joint"]) if m["clearance_joint"] else -1
            sk = np.array([m["foot_skate_cm_mean"] / 100.0])
            sk_max = m["foot_skate_cm_max"] / 100.0
        else:
            pos = self._tour_positions(clip, steps, opt)
            clr, f, j = self._tour_clearance(pos, scene, clip.fps, steps, opt)
            # The feet's contacts, found once for the skates and the junctions' skates.
            contacts = foot_contacts(pos[:, self.foot_joints], clip.fps, self.foot_offsets, scene.floor_z)
            sk = M.foot_skate(pos, clip.fps, self.foot_joints, self.foot_offsets, scene.floor_z, contacts)
            sk_max = float(np.max(sk)) if len(sk) else 0.0
            # Where one leg's clip joins the next the feet must stay planted.
            w = max(1, int(round(opt.join_blend_s * clip.fps)))
            junctions = M.junction_skates(pos, clip.fps, self.foot_joints, self.foot_offsets,
                                          [s.first_frame for s in steps[1:]], w, scene.floor_z, contacts)
        worst = {}
        for key in ("arrival_error_cm", "arrival_heading_error_deg", "pointing_error_deg", "gaze_error_deg"):
            worst[key] = max(s.metrics[key] for s in steps)
        worst["visibility"] = min(s.metrics["visibility"] for s in steps)
        if any("observer_gaze_error_deg" in s.metrics for s in steps):
            worst["observer_gaze_error_deg"] = max(s.metrics.get("observer_gaze_error_deg", 0.0) for s in steps)
        worst["head_within_limit"] = all(s.metrics["head_within_limit"] for s in steps)
        worst.update({"clearance_m": clr, "clearance_frame": f,
                      "clearance_joint": self.skeleton.names[j] if j >= 0 else "",
                      "foot_skate_cm_mean": float(np.mean(sk) * 100.0) if len(sk) else 0.0,
                      "foot_skate_cm_max": sk_max * 100.0,
                      "duration_s": clip.duration, "frames": clip.n_frames})
        if junctions:
            worst["junction_skate_cm"] = [sk * 100.0 for sk, _ in junctions]
            worst["junction_contacts"] = [n for _, n in junctions]
        return worst

    def _below_hips(self):
        """(J,) bool: the joints below the hips (the legs), which a join's re-planting moves."""
        hips = {self.skeleton.index(leg[0]) for leg in self.legs}
        below = np.zeros(self.skeleton.n_joints, bool)
        for j in range(1, self.skeleton.n_joints):                 # parents come before children
            p = int(self.skeleton.parents[j])
            below[j] = p in hips or below[p]
        return below

    def _tour_positions(self, clip, steps, opt):
        """World joint positions of a tour's joined ``clip`` from its legs' own FK
        (``Step.positions``): frames no join changed are the legs' frames; FK is redone only
        on the frames a join changed (every joint over its offset blend, the legs below the
        hips where it re-planted the feet: ``_join_span``)."""
        pos = np.concatenate([steps[0].positions] + [s.positions[1:] for s in steps[1:]])
        everything, feet = _join_masks(steps, clip.n_frames, clip.fps, opt)
        feet &= ~everything
        for frames, joints in ((everything, None), (feet, np.flatnonzero(self._below_hips()))):
            idx = np.flatnonzero(frames)
            if not len(idx):
                continue
            if joints is None:
                pos[idx] = fk(self.skeleton, clip.root_translation[idx], clip.rotations[idx])[0]
            else:
                pos[idx[:, None], joints] = fk_positions(self.skeleton, clip.root_translation[idx],
                                                         clip.rotations[idx], joints)
        return pos

    def _tour_clearance(self, pos, scene, fps, steps, opt):
        """``M.clearance`` of a tour's whole motion, from its legs' own measurements.

        Frames no join changed are the legs' own frames, already measured.  A join changes
        every joint over its offset blend (``_join_span``'s ``blend``) and only the legs below
        the hips where it re-plants the feet (``feet``).  A leg whose closest capsule and frame
        no join changed keeps its value; the changed frames (the leg capsules only, where only
        the feet were re-planted) and the legs whose closest frame a join changed are
        measured again."""
        T = len(pos)
        par, chi, rad = self.capsules
        below_hips = self._below_hips()
        leg_capsule = below_hips[chi]
        everything, feet = _join_masks(steps, T, fps, opt)
        best = (M.CLEARANCE_CAP, -1, -1)
        for s in steps:
            f = s.metrics["clearance_frame"]
            if f < 0 or not s.metrics["clearance_joint"]:
                continue                                   # nothing within the cap on this leg
            g = s.first_frame + f
            j = self.skeleton.index(s.metrics["clearance_joint"])
            if everything[g] or (feet[g] and below_hips[j]):
                everything[s.first_frame + (s is not steps[0]):s.last_frame + 1] = True
            elif s.metrics["clearance_m"] < best[0]:
                best = (s.metrics["clearance_m"], g, j)
        feet &= ~everything
        for frames, caps in ((everything, slice(None)), (feet, leg_capsule)):
            idx = np.flatnonzero(frames)
            if not len(idx):
                continue
            c, f, j = M.clearance(pos[idx], scene, (par[caps], chi[caps], rad[caps]))
            if math.isinf(c):
                return c, f, j                             # no walking obstacles at all
            if f >= 0 and c < best[0]:
                best = (c, int(idx[f]), j)
        return best

    def _join(self, prev: Clip, nxt: Clip, opt) -> Clip:
        """Offset blending at the junction (pose and height decay smoothly), feet replanted."""
        skel = self.skeleton
        fps = prev.fps
        n = max(1, int(round(opt.join_blend_s * fps)))
        off = quat.mul(prev.rotations[-1], quat.inv(nxt.rotations[0]))
        off[0] = quat.identity()          # the root's yaw and position are placed exactly
        dz = prev.root_translation[-1, 2] - nxt.root_translation[0, 2]
        body_rots, body_root = nxt.rotations[1:], nxt.root_translation[1:]
        # The offset fades out over the first m frames of the next leg; later frames are as
        # they were.  Arrays are joined directly: both clips are valid and normalised already.
        m = min(n, len(body_rots))
        t = np.arange(1, m + 1) / (m + 1)
        w = 1.0 - t * t * (3.0 - 2.0 * t)
        J = body_rots.shape[1]
        blended = quat.mul(quat.slerp(quat.identity((m, J)), np.broadcast_to(off, (m, J, 4)),
                                      np.broadcast_to(w[:, None], (m, J))), body_rots[:m])
        rots = np.concatenate([prev.rotations, blended, body_rots[m:]])
        lifted = body_root[:m].copy()
        lifted[:, 2] += dz * w
        root = np.concatenate([prev.root_translation, lifted, body_root[m:]])
        # Feet: contacts around the junction are re-planted so neither the blend nor the jump
        # of the root's height/hips between the two legs slides them.  Contacts are found on
        # each leg's own (continuous) motion: a jump found on the joined motion would split
        # the contact in two and each half would be planted on its own spot.
        j = prev.n_frames - 1
        _, (lo, hi) = _join_span(j, len(rots), fps, opt)
        ank = skel.indices([self.roles["left_ankle"], self.roles["right_ankle"]])
        cont = self._contacts(root[lo:hi], rots[lo:hi], fps, ank, split=j + 1 - lo)
        # Start at the first contact still on at the junction (and its IK ramp), so that the
        # point a foot is planted on is one the previous leg also had it on.
        first = j - lo
        for f in range(cont.shape[1]):
            while first > 0 and cont[j - lo, f] and cont[first - 1, f]:
                first -= 1
        first = max(0, first - int(round(0.1 * fps)) - 2)      # plant_feet's ramp before a run
        lo += first
        fixed = plant_feet(Clip.trusted(skel, fps, root[lo:hi], rots[lo:hi]), self.legs, cont[first:])
        rots[lo:hi] = fixed.rotations
        return Clip.trusted(skel, fps, root, rots)

    def _contacts(self, root, rots, fps, ankles, split=None):
        """Foot contacts of the ankles over frames given as arrays (FK of the leg chains only);
        with ``split``, found apart on the frames before it and on those from it on."""
        pos, _ = fk_joints(self.skeleton, root, rots, ankles)
        feet = pos[:, ankles]
        if split is None:
            return foot_contacts(feet, fps, self.foot_offsets[:2])
        return np.concatenate([foot_contacts(feet[:split], fps, self.foot_offsets[:2]),
                               foot_contacts(feet[split:], fps, self.foot_offsets[:2])])


def _join_masks(steps, n_frames: int, fps: float, opt):
    """(T,) bool masks of a tour's frames its joins change: every joint (the offset blends)
    and the legs below the hips (where the feet are re-planted), ``_join_span`` of each leg
    after the first."""
    everything, feet = np.zeros(n_frames, bool), np.zeros(n_frames, bool)
    for s in steps[1:]:
        (blo, bhi), (flo, fhi) = _join_span(s.first_frame, n_frames, fps, opt)
        everything[blo:bhi] = True
        feet[flo:fhi] = True
    return everything, feet


def _join_span(j: int, n_frames: int, fps: float, opt) -> tuple:
    """Frames of a joined clip that the join at frame ``j`` may change, as ``[lo, hi)`` pairs:
    ``blend`` (every joint: the offset blend after ``j``, with ``j`` itself, where the next
    leg's own first frame was dropped) and ``feet`` (the legs below the hips, re-planted
    3 s before to 2 s after)."""
    fps_i = int(round(fps))
    n = max(1, int(round(opt.join_blend_s * fps)))
    return (j, min(n_frames, j + n + 1)), (max(0, j - 3 * fps_i), min(n_frames, j + 2 * fps_i))


@dataclass(frozen=True)
class _Walked:
    """A candidate whose walk arrived, before its action: the timeline it is expected to
    have (coordination's, with the stroke of the hand inverse blending solved at the
    placement and no arm swing shortened)."""

    placement: object
    path: object
    locomotion: object
    cluster: object
    transition_s: float

    def expected_timeline(self):
        loco_end = (self.locomotion.clip.n_frames - 1) / self.locomotion.clip.fps
        action_start = loco_end - min(self.transition_s, loco_end)
        return {"locomotion_end": loco_end, "action_start": action_start,
                "stroke": action_start + self.cluster.stroke_frame / self.cluster.fps}


class PendingLeg:
    """A leg planned up to its walk (:meth:`Planner._walk_leg`).  Reads like the
    :class:`Step` it is expected to become (``target``, ``placement``, ``path``,
    ``locomotion``, ``timeline`` with the expected ``action_start`` and ``stroke``,
    ``metrics["stroke_frame"]``); ``finish()`` -> ``(step, clip, why)`` of
    :meth:`Planner._plan_leg`, solved once (the same afterwards)."""

    def __init__(self, target, walked, search, finished):
        self.target = target
        self.walked = walked
        self._search = search
        self.finished = finished
        if walked is not None:
            self.placement, self.path, self.locomotion = walked.placement, walked.path, walked.locomotion
            self.timeline = walked.expected_timeline()
            self.metrics = {"stroke_frame": int(round(self.timeline["stroke"] * walked.locomotion.clip.fps))}

    def finish(self):
        while self.finished is None:
            try:
                next(self._search)
            except StopIteration as done:
                self.finished = done.value
        return self.finished


class _WithHold:
    """An ActionResult seen with the end of its stroke hold (the cluster knows it)."""

    def __init__(self, result, action):
        self._r = result
        cl = action.clusters.get(result.hand)
        self.stroke_end_frame = getattr(cl, "stroke_end_frame", result.stroke_frame)

    def __getattr__(self, name):
        return getattr(self._r, name)


def _violations(m, b: Bounds):
    out = []
    if m["arrival_error_cm"] > b.arrival_m * 100 + 1e-9 or m["arrival_heading_error_deg"] > b.arrival_deg:
        out.append(f"arrival {m['arrival_error_cm']:.1f} cm / {m['arrival_heading_error_deg']:.1f}°")
    if m["pointing_error_deg"] > b.pointing_deg:
        out.append(f"pointing error {m['pointing_error_deg']:.2f}° > {b.pointing_deg}°")
    if m["gaze_error_deg"] > b.gaze_deg:
        out.append(f"gaze error {m['gaze_error_deg']:.2f}° > {b.gaze_deg}°")
    if not m["head_within_limit"]:
        out.append(f"head {m['head_yaw_from_z_deg']:.1f}° beyond its limit {m['head_limit_deg']:.1f}°")
    if m.get("observer_gaze_error_deg", 0.0) > b.observer_gaze_deg:
        out.append(f"eye contact {m['observer_gaze_error_deg']:.2f}° off an observer "
                   f"({m['observers_addressed']} of {len(m['observers'])} addressed) > {b.observer_gaze_deg}°")
    if m["clearance_m"] < b.min_clearance:
        out.append(f"clearance {m['clearance_m'] * 100:.1f} cm ({m['clearance_joint']})")
    return out


def _next_apart(step: Step, opt: PipelineOptions):
    """Rank of the first candidate after ``step``'s that stands ``replan_apart_m`` from it
    (within ``max_attempts``), or None."""
    here = step.placement.position
    for r in range(step.rank + 1, min(len(step.candidates), max(1, opt.max_attempts))):
        if np.linalg.norm(step.candidates[r].position - here) >= opt.replan_apart_m:
            return r
    return None


def _polyline_distance(points, p) -> float:
    """Distance from the point ``p`` (2,) to the polyline ``points`` (n, 2)."""
    a = np.asarray(points, float)[:, :2]
    if len(a) == 1:
        return float(np.linalg.norm(a[0] - p))
    d = a[1:] - a[:-1]
    t = np.clip(np.einsum("ij,ij->i", p - a[:-1], d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a[:-1] + t[:, None] * d - p, axis=1)))


def _shift_step(step: Step, offset: int, fps: float) -> Step:
    if offset == 0:
        return step
    dt = offset / fps
    tl = dict(step.timeline)
    for key in ("departure", "departure_end", "arrival", "locomotion_end", "action_start", "stroke",
                "stroke_end", "action_end", "end"):
        tl[key] = tl[key] + dt
    tl["gaze"] = [{**g, "start": g["start"] + dt, "end": g["end"] + dt} for g in tl["gaze"]]
    m = dict(step.metrics)
    m["stroke_frame"] = m["stroke_frame"] + offset
    if "observer_gaze" in m:
        m["observer_gaze"] = [{**g, "time": g["time"] + dt, "frame": g["frame"] + offset} for g in m["observer_gaze"]]
    return replace(step, timeline=tl, metrics=m, first_frame=offset, last_frame=offset + step.last_frame)


# --------------------------------------------------------------------------- entry points

_PLANNERS: dict = {}


def planner_for(library=None) -> Planner:
    """The Planner of ``library`` (a MotionLibrary, a path, or None for the built-in one), cached."""
    from .library import MotionLibrary, load_library
    if library is None or isinstance(library, str):
        path = _os.path.abspath(library or BUILTIN_LIBRARY)
        if path not in _PLANNERS:
            _PLANNERS[path] = Planner(load_library(path))
        return _PLANNERS[path]
    if not isinstance(library, MotionLibrary):
        raise TypeError(f"library: expected a MotionLibrary or a path, got {type(library).__name__}")
    key = id(library)
    p = _PLANNERS.get(key)
    if p is None or p.library is not library:
        p = _PLANNERS[key] = Planner(library)
    return p


def plan(scene: SceneModel, task: Task | None = None, library=None,
         options: PipelineOptions | None = None, checkpoint=None) -> Demonstration:
    """Plan a whole demonstration (see the module contract and :meth:`Planner.plan`)."""
    return planner_for(library).plan(scene, task, options, checkpoint)
