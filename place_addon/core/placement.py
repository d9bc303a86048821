"""Body placement (paper §4, Appendix A): where to stand and which way to face.

Contract
--------
``find_placements(scene, action, grid=None, field=None, options=PlacementOptions())
-> PlacementResult``

Inputs: a ``SceneModel`` with target, observer and demonstrator; an ``action``
implementing ``ActionModel`` (the action module's ``preferred_distance`` and
``feasible``, and optionally the batched cheap ``screen(positions, headings,
target, scene) -> ActionScreen``: when present it judges every candidate first,
and ``feasible`` is asked only for those it passes; an action with a true
``screen_only`` attribute tests nothing beyond its screen: ``feasible`` is not asked,
and every stance that passes is feasible with ``Feasibility(True)``: the pipeline's
ranking, whose exact synthesis comes later); optionally a prebuilt
``navigation.NavGrid`` (one per scene and body radius) and ``ReachField`` (one per
start), otherwise both are built here.

Steps: placement frame (below) -> first candidate from the Appendix A model at
``d_pref`` -> re-orientation towards the observer when the target lies between the
observer and that candidate -> the frame rotated in ``step_deg`` increments both
ways (72 orientations at 5 degrees, nearest first) -> for each: body collision
(with small perturbations of frame angle and distance when it collides), action
screen and feasibility (perturbed likewise when the arm collides), reachability
with clearance from ONE navigation field, visibility -> ranking
``f_c = w_v*e_vis + w_n*e_neck + w_a*e_action + w_p*path_length``.

Output: ``PlacementResult`` with the valid candidates sorted by cost (every cost
term kept, so later stages can fall back to the next one) and every rejected
orientation with its reason (``collision``, ``action``, ``unreachable``,
``visibility``). No valid candidate is a result (``ok`` False, ``failure_summary``
counts the failed constraints); ``require_best()`` turns that into a
``PlacementError``. Bad input (no target/observer/start, target or observer inside
an obstacle, start in collision, target below the floor, no walkable floor) raises
``PlacementError`` (a ValueError) with one clear line; so does an observer eye
coincident with the target.

Placement frame convention (DESIGN §3, paper Fig. 5) -- the only place it is coded
---------------------------------------------------------------------------------
Origin: the target's floor projection p_t. Forward axis "+Z": the inward normal of
the supporting table's edge closest to the target (from the edge into the table);
with no support, the direction from the demonstrator's start towards the target.
The frame is stored as ``z_heading``: the world heading (radians CCW from +X) of +Z.
All angles are signed CCW seen from above, in degrees:

- alpha: direction of the observer measured from +Z;
- beta:  direction of the demonstrator's position measured from -Z, so
         p_d = p_t + d * u(z_heading + 180 deg + beta), u(h) = (cos h, sin h);
- theta: body orientation measured from +Z: heading = z_heading + theta;
- phi:   maximum head rotation towards the observer, measured from +Z:
         the head may turn up to world heading z_heading + phi.

beta, theta and phi are the Appendix A polynomials of alpha (degrees).

Cost terms: e_vis = 1 - v_o * v_t, with v_o the visible fraction of the observer's
head from the demonstrator's eyes and v_t that of the target from the observer's
eye with the demonstrator's body proxy in the way; e_neck = |neck| / 180 with neck
the signed angle from the body heading to the observer's eye; e_action =
|d - d_pref| in metres (the paper's term); path_length in metres (grid estimate).
Candidates with v_o or v_t below ``min_visibility`` are discarded.

Several observers (beyond the paper, which models one)
------------------------------------------------------
``scene.observer_group`` may hold several observers with importances w_i (normalised
to sum 1). The Appendix A model is evaluated for one *model observer*: the direction
from p_t of the importance-weighted mean of the unit directions from p_t to the
observers (alpha, beta, theta follow from it; with one observer it is that observer;
when the directions cancel out, the most important observer's). Then per candidate:
every observer must see the demonstrator and the target (v_o,i and v_t,i at least
``min_visibility``, else ``visibility`` rejection naming the observer), and

    e_vis  = sum_i w_i (1 - v_o,i v_t,i),    e_neck = sum_i w_i |neck_i| / 180.

The head limit is the widest of the observers' own limits: phi_i = model_phi(alpha_i)
with alpha_i observer i's angle from the candidate's +Z, and ``phi_deg`` the phi_i of
largest magnitude, so the head may turn as far as the model allows for the observer it
addresses. ``visibility_observer``/``visibility_target`` are the smallest over the
observers, ``neck_deg`` the largest turn; ``observers`` has each observer's terms.

Urgency (the paper's §9 context example: in an emergency a shorter path is preferred
even if the demonstration is uncomfortable)
--------------------------------------------------------------------------
``options.urgency`` u in [0, 1] ranks by

    cost = (1 - u) f_c + u * w_u * path_length       (w_u = ``weights.urgent_path``)

a convex combination of the comfort ranking above (``comfort_cost``) and the walking
effort: u = 0 is the comfort ranking exactly, u = 1 the shortest valid path. Validity
(collision, action, reachability, every observer's visibility) does not change with u.
Because the cost is linear in u, the chosen path length never increases with u: were a
longer path chosen at a higher urgency, its comfort cost would have to be lower by more
than the extra path costs, and then it would have been chosen at every lower urgency too.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from dataclasses import fields as dataclass_fields
from dataclasses import field as dc_field
from functools import lru_cache
from typing import Protocol, runtime_checkable

import numpy as np

from .navigation import NavGrid, ReachField, nav_grid_for_scene, reach_from
from .scene import Occluders, SceneModel

__all__ = [
    "Stance",
    "Feasibility",
    "ActionScreen",
    "ActionModel",
    "PlacementError",
    "PlacementFrame",
    "BodyProxy",
    "PlacementWeights",
    "PlacementOptions",
    "Candidate",
    "ObserverTerms",
    "Rejection",
    "PlacementResult",
    "model_beta",
    "model_theta",
    "model_phi",
    "placement_frame",
    "apply_model",
    "model_observer_xy",
    "find_placements",
    "may_reach_placements",
]

# Appendix A, coefficients highest power first, degrees in and out.
BETA_COEFFS = (2.392e-6, 0.0003056, 0.1145, -6.062)
THETA_COEFFS = (0.0006228, 0.3267, 11.29)
PHI_COEFFS = (0.0006673, 0.6736, 2.073)


def _horner(coeffs, x):
    """``np.polyval(coeffs, x)`` (the same operations in the same order), without its
    per-call overhead: the search evaluates the model many times."""
    x = np.asarray(x, dtype=np.float64)
    y = np.zeros_like(x)
    for c in coeffs:
        y = y * x + c
    return y


def model_beta(alpha_deg):
    """Demonstrator position angle from -Z (degrees) for observer angle alpha."""
    return _horner(BETA_COEFFS, alpha_deg)


def model_theta(alpha_deg):
    """Body orientation from +Z (degrees)."""
    return _horner(THETA_COEFFS, alpha_deg)


def model_phi(alpha_deg):
    """Maximum head rotation towards the observer from +Z (degrees)."""
    return _horner(PHI_COEFFS, alpha_deg)


def _wrap_deg(a):
    return (np.asarray(a, dtype=np.float64) + 180.0) % 360.0 - 180.0


def _heading(v) -> float:
    return float(math.atan2(v[1], v[0]))


def _unit(h):
    h = np.asarray(h, dtype=np.float64)
    return np.stack([np.cos(h), np.sin(h)], axis=-1)


# --------------------------------------------------------------------------- action API


@dataclass(frozen=True)
class Stance:
    """Where the demonstrator stands: floor position and heading (radians CCW from +X)."""

    position: np.ndarray  # (2,)
    heading: float


@dataclass(frozen=True)
class Feasibility:
    """Answer of ``ActionModel.feasible``."""

    ok: bool
    residual_deg: float = 0.0  # remaining error of the synthesized action (degrees)
    collides: bool = False  # the action itself would hit the scene
    reason: str = ""


@dataclass(frozen=True)
class ActionScreen:
    """Answer of the optional batched ``ActionModel.screen`` (cheap necessary conditions)."""

    ok: np.ndarray  # (k,) bool
    collides: np.ndarray  # (k,) bool: rejected because the arm would hit the scene
    reason: tuple  # (k,) str, "" where ok


@runtime_checkable
class ActionModel(Protocol):
    """What placement needs from the action module (paper §6)."""

    def preferred_distance(self, target_xyz: np.ndarray) -> float:
        """d_pref: preferred floor distance from the demonstrator to the target (m)."""

    def feasible(self, stance: Stance, target_xyz: np.ndarray, scene: SceneModel) -> Feasibility:
        """Can the action address ``target_xyz`` from ``stance`` in ``scene``?"""


_SCREENED = Feasibility(True)  # what a stance the screen passes gets from a ``screen_only`` action


class PlacementError(ValueError):
    """Placement cannot run on this input, or found no valid placement."""


# --------------------------------------------------------------------------- frame


@dataclass(frozen=True)
class PlacementFrame:
    """Local placement frame: origin p_t (floor xy) and the world heading of +Z."""

    origin: np.ndarray  # (2,)
    z_heading: float  # radians
    source: str  # "support", "start" (no support) or "observer" (re-oriented)
    support_object: str = ""

    @property
    def z_axis(self) -> np.ndarray:
        return _unit(self.z_heading)

    def angle_of(self, point_xy) -> float:
        """Signed angle (degrees, CCW) of ``point_xy`` seen from the origin, from +Z."""
        d = np.asarray(point_xy, dtype=np.float64)[:2] - self.origin
        return float(_wrap_deg(math.degrees(math.atan2(d[1], d[0]) - self.z_heading)))

    def rotated(self, deg: float, source: str | None = None) -> "PlacementFrame":
        return replace(self, z_heading=self.z_heading + math.radians(deg), source=source or self.source)


def placement_frame(scene: SceneModel) -> PlacementFrame:
    """Frame from the supporting surface under the target, else from the start (§3)."""
    t = scene.target.position
    edge = scene.support_edge(t)
    if edge is not None:
        return PlacementFrame(t[:2].copy(), _heading(edge.inward_normal), "support", edge.object_name)
    d = t[:2] - scene.demonstrator.position
    if np.linalg.norm(d) < 1e-9:
        return PlacementFrame(t[:2].copy(), float(scene.demonstrator.heading), "start")
    return PlacementFrame(t[:2].copy(), _heading(d), "start")


@dataclass(frozen=True)
class ModelPlacement:
    """The Appendix A model evaluated for one or more frame headings (arrays)."""

    z_heading: np.ndarray
    alpha_deg: np.ndarray
    beta_deg: np.ndarray
    theta_deg: np.ndarray
    phi_deg: np.ndarray
    position: np.ndarray  # (..., 2)
    heading: np.ndarray  # body heading, radians CCW from +X
    head_limit_heading: np.ndarray  # z_heading + phi


def apply_model(origin, z_heading, observer_xy, distance) -> ModelPlacement:
    """Evaluate the placement model for frame(s) ``z_heading`` at ``distance`` (m)."""
    origin = np.asarray(origin, dtype=np.float64)[:2]
    z = np.asarray(z_heading, dtype=np.float64)
    dist = np.asarray(distance, dtype=np.float64)
    do = np.asarray(observer_xy, dtype=np.float64)[:2] - origin
    alpha = _wrap_deg(np.degrees(math.atan2(do[1], do[0]) - z))
    beta = model_beta(alpha)
    theta = model_theta(alpha)
    phi = model_phi(alpha)
    pos = origin + dist[..., None] * _unit(z + math.pi + np.radians(beta))
    return ModelPlacement(
        z_heading=z,
        alpha_deg=alpha,
        beta_deg=beta,
        theta_deg=theta,
        phi_deg=phi,
        position=pos,
        heading=z + np.radians(theta),
        head_limit_heading=z + np.radians(phi),
    )


# --------------------------------------------------------------------------- options


@dataclass(frozen=True)
class BodyProxy:
    """Simple demonstrator body: a collision cylinder and sight-blocking capsules."""

    radius: float = 0.25  # walking/collision cylinder radius
    eye_height: float = 1.6
    eye_forward: float = 0.08  # eyes sit in front of the body axis
    torso_radius: float = 0.2
    torso_bottom: float = 0.25
    torso_top: float = 1.4
    head_radius: float = 0.12
    head_height: float = 1.62

    def eyes(self, positions, headings, floor_z: float) -> np.ndarray:
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        f = _unit(np.asarray(headings, dtype=np.float64).reshape(-1))
        xy = p + self.eye_forward * f
        return np.c_[xy, np.full(len(p), floor_z + self.eye_height)]

    def occluders(self, positions, floor_z: float) -> Occluders:
        """Torso capsule and head sphere per position; capsule owner = row index."""
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        k = len(p)
        z = np.full(k, floor_z)
        torso0 = np.c_[p, z + self.torso_bottom]
        torso1 = np.c_[p, z + self.torso_top]
        head = np.c_[p, z + self.head_height]
        return Occluders(
            p0=np.concatenate([torso0, head]),
            p1=np.concatenate([torso1, head]),
            radius=np.r_[np.full(k, self.torso_radius), np.full(k, self.head_radius)],
            owner=np.r_[np.arange(k), np.arange(k)],
            opacity=np.ones(2 * k),
        )


@dataclass(frozen=True)
class PlacementWeights:
    visibility: float = 4.0  # dominant: bad visibility is worse than discomfort
    neck: float = 1.0
    action: float = 1.0
    path: float = 0.0  # per metre of walking; the paper's optional extension
    urgent_path: float = 0.5  # w_u: per metre of walking at urgency 1 (see "Urgency")


@dataclass(frozen=True)
class PlacementOptions:
    step_deg: float = 5.0
    stop_after: int | None = None  # None: exhaustive; K: stop once K valid are found
    min_visibility: float = 0.6
    between_tolerance_deg: float = 30.0  # re-orientation when p_t is this close to on-line
    # (frame angle offset in degrees, distance offset in metres), tried in order on collision
    perturbations: tuple = ((0.0, 0.1), (0.0, -0.1), (2.5, 0.0), (-2.5, 0.0), (0.0, 0.2), (0.0, 0.3), (2.5, 0.2), (-2.5, 0.2))
    observer_head_radius: float = 0.1
    target_radius: float = 0.03
    n_rays: int = 5
    body: BodyProxy = BodyProxy()
    weights: PlacementWeights = PlacementWeights()
    nav_cell: float = 0.05
    walk_step_height: float = 0.05
    walk_height: float = 1.8
    urgency: float = 0.0  # 0 = comfort (the paper's ranking), 1 = emergency (shortest path)


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class ObserverTerms:
    """One observer's share of a candidate's cost (see "Several observers")."""

    name: str
    importance: float  # normalised: the observers' importances sum to 1
    visibility_observer: float
    visibility_target: float
    neck_deg: float  # signed rotation from the body heading to this observer's eye
    alpha_deg: float  # this observer's angle from the candidate's +Z
    phi_deg: float  # the model's head limit for this observer alone


@dataclass(frozen=True)
class Candidate:
    rotation_deg: float  # frame rotation from the initial frame
    alpha_deg: float
    beta_deg: float
    theta_deg: float
    phi_deg: float
    position: np.ndarray  # (2,)
    heading: float  # radians CCW from +X
    distance: float  # from p_t, metres
    perturbation: tuple  # (frame angle deg, distance m) applied after a collision
    visibility_observer: float
    visibility_target: float
    neck_deg: float  # signed rotation from the body heading to the observer's eye
    head_limit_heading: float  # radians: z_heading + phi
    e_vis: float
    e_neck: float
    e_action: float
    path_length: float
    cost: float  # the ranking cost at the options' urgency
    feasibility: Feasibility
    comfort_cost: float  # f_c: the cost at urgency 0
    observers: tuple  # ObserverTerms per observer, in the scene's order

    @property
    def stance(self) -> Stance:
        return Stance(self.position, self.heading)


@dataclass(frozen=True)
class Rejection:
    rotation_deg: float
    position: np.ndarray
    heading: float
    reason: str  # "collision", "action", "unreachable" or "visibility"
    detail: str


@dataclass(frozen=True)
class PlacementResult:
    candidates: tuple  # valid Candidates, best first
    rejected: tuple  # Rejections
    frame: PlacementFrame  # initial frame (after re-orientation)
    preferred_distance: float
    reoriented: bool
    timings_ms: dict = dc_field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return len(self.candidates) > 0

    @property
    def best(self) -> Candidate | None:
        return self.candidates[0] if self.candidates else None

    def rejection_counts(self) -> dict:
        out: dict = {}
        for r in self.rejected:
            out[r.reason] = out.get(r.reason, 0) + 1
        return out

    def failure_summary(self) -> str:
        """One line: how many orientations failed which constraint; action failures also
        by their cause (the detail's lead phrase, e.g. "target out of reach")."""
        n = len(self.candidates) + len(self.rejected)
        parts = []
        for reason, count in sorted(self.rejection_counts().items(), key=lambda kv: -kv[1]):
            part = f"{count} {reason}"
            if reason == "action":
                causes: dict = {}
                for r in self.rejected:
                    if r.reason == "action":
                        key = r.detail.split(":")[0] or "not feasible"
                        causes[key] = causes.get(key, 0) + 1
                part += " (" + ", ".join(f"{k} for {v}" for k, v in sorted(causes.items(), key=lambda kv: -kv[1])) + ")"
            parts.append(part)
        return f"no valid placement among {n} orientations: {', '.join(parts) or 'none tested'}"

    def require_best(self) -> Candidate:
        if not self.candidates:
            raise PlacementError(self.failure_summary())
        return self.candidates[0]


def _frozen_maker(cls):
    """``cls(**fields)`` for a frozen dataclass without defaults or ``__post_init__``, the
    instance's fields set in one dict update: the generated ``__init__`` calls
    ``object.__setattr__`` once per field (~4 µs for a Candidate's 21, a third of the
    search's packing), and the search builds one per valid orientation."""
    names = frozenset(f.name for f in dataclass_fields(cls))
    new = object.__new__

    def make(**values):
        if values.keys() != names:
            raise TypeError(f"{cls.__name__}: expected the fields {sorted(names)}, got {sorted(values)}")
        obj = new(cls)
        obj.__dict__.update(values)
        return obj
    return make


_new_candidate = _frozen_maker(Candidate)
_new_observer_terms = _frozen_maker(ObserverTerms)


# --------------------------------------------------------------------------- search


@lru_cache(maxsize=8)
def _rotation_order(step_deg: float) -> np.ndarray:
    """The frame rotations in search order (read-only: one array per step, shared)."""
    n = int(round(360.0 / step_deg))
    k = np.arange(n)
    # 0, +s, -s, +2s, -2s, ... , 180
    offs = np.where(k % 2 == 1, (k + 1) // 2, -(k // 2)) * step_deg
    offs = _wrap_deg(offs)
    offs[np.isclose(offs, -180.0)] = 180.0
    offs.flags.writeable = False
    return offs


def _check_inputs(scene: SceneModel, grid: NavGrid, field_: ReachField):
    t, group = scene.target, scene.observer_group
    if t.position[2] < scene.floor_z:
        raise PlacementError(f"target '{t.name}': below the floor (z {t.position[2]:.2f} < floor_z {scene.floor_z:.2f})")
    for o in group:
        if o.eye[2] <= scene.floor_z:
            raise PlacementError(f"observer '{o.name}': eye at or below the floor (z {o.eye[2]:.2f})")
        gap = float(np.linalg.norm(o.eye - t.position))
        if gap < 0.05:
            raise PlacementError(f"observer '{o.name}': eye coincident with target '{t.name}' ({gap:.3f} m apart)")
    if not grid.free.any():
        raise PlacementError("no floor: no walkable floor area with enough clearance for the body")
    names = (t.name,) + tuple(o.name for o in group)
    inside = scene.objects_containing(np.stack([t.position] + [o.eye for o in group]), exclude=names)
    if inside[0]:
        raise PlacementError(f"target '{t.name}': inside obstacle {', '.join(inside[0])}")
    for o, hit in zip(group, inside[1:]):
        if hit:
            raise PlacementError(f"observer '{o.name}': eye inside obstacle {', '.join(hit)}")
    if not field_.ok:
        raise PlacementError(f"demonstrator start: {field_.reason}")


def find_placements(
    scene: SceneModel,
    action: ActionModel,
    grid: NavGrid | None = None,
    field: ReachField | None = None,
    options: PlacementOptions | None = None,
) -> PlacementResult:
    """Search, validate and rank placements. See the module contract."""
    opt = options if options is not None else PlacementOptions()
    timings: dict = {}
    clock = time.perf_counter()

    def lap(name):
        nonlocal clock
        now = time.perf_counter()
        timings[name] = timings.get(name, 0.0) + (now - clock) * 1e3
        clock = now

    for what in ("target", "observer", "demonstrator"):
        if getattr(scene, what) is None:
            raise PlacementError(f"{what}: missing from the scene")
    if grid is None:
        grid = nav_grid_for_scene(scene, opt.body.radius, opt.nav_cell, opt.walk_step_height, opt.walk_height)
        lap("grid")
    elif not math.isclose(grid.body_radius, opt.body.radius):
        raise PlacementError(f"navigation grid body radius {grid.body_radius} differs from the body radius {opt.body.radius}")
    if field is None:
        field = reach_from(grid, scene.demonstrator.position)
        lap("field")
    _check_inputs(scene, grid, field)
    if not 0.0 <= opt.urgency <= 1.0:
        raise PlacementError(f"urgency: expected a number from 0 (comfort) to 1 (emergency), got {opt.urgency}")
    lap("checks")

    target = scene.target.position
    d_pref = float(action.preferred_distance(target))
    if not (math.isfinite(d_pref) and d_pref > 0.0):
        raise PlacementError(f"action: preferred distance must be a positive number, got {d_pref}")

    frame = placement_frame(scene)
    obs_xy = model_observer_xy(scene.observer_group, frame.origin)
    first = apply_model(frame.origin, frame.z_heading, obs_xy, d_pref)
    to_obs = obs_xy - frame.origin
    to_dem = first.position - frame.origin
    reoriented = False
    if np.linalg.norm(to_obs) > 1e-9:
        between = abs(_wrap_deg(math.degrees(_heading(to_obs) - _heading(to_dem)))) >= 180.0 - opt.between_tolerance_deg
        if between:
            frame = PlacementFrame(frame.origin, _heading(to_obs), "observer", frame.support_object)
            reoriented = True
    lap("frame")

    rotations = _rotation_order(opt.step_deg)
    chunk = len(rotations) if opt.stop_after is None else max(int(opt.stop_after), 8)
    valid: list = []
    rejected: list = []
    for s in range(0, len(rotations), chunk):
        rot = rotations[s : s + chunk]
        _evaluate(scene, action, grid, field, opt, frame, obs_xy, rot, d_pref, valid, rejected, lap)
        if opt.stop_after is not None and len(valid) >= opt.stop_after:
            break
    valid.sort(key=lambda c: c.cost)
    lap("ranking")
    timings["search"] = sum(v for k, v in timings.items() if k not in ("grid", "field"))
    return PlacementResult(tuple(valid), tuple(rejected), frame, d_pref, reoriented, timings)


def may_reach_placements(scene: SceneModel, action: ActionModel, field: ReachField,
                         options: PlacementOptions | None = None) -> bool:
    """False only when :func:`find_placements` is bound to find every orientation unreachable
    from ``field``'s start: no grid node the start reaches lies within 4 cells of a distance
    from p_t at which the search places the body (d_pref, d_pref plus each perturbation's
    distance offset).  A query point connects to a node at most 2 cells off its own cell
    (``ReachField.query``), so its centre is within 2.5 * sqrt(2) < 4 cells of the point.

    A necessary condition, cheap beside the search: a caller trying several body radii
    (the pipeline's tracking margins) skips the searches that cannot succeed.  True when
    it cannot tell (no target, no valid start, a bad preferred distance): the search
    itself then reports what is wrong."""
    opt = options if options is not None else PlacementOptions()
    if scene.target is None or not field.ok:
        return True
    d_pref = float(action.preferred_distance(scene.target.position))
    if not (math.isfinite(d_pref) and d_pref > 0.0):
        return True
    grid = field.grid
    pt = scene.target.position[:2]
    # Quick yes (the usual answer, ~10x cheaper than the scan below): a reached node in the
    # cell of a point at d_pref from p_t has its centre within sqrt(2)/2 cell of that distance.
    n_ring = max(8, int(math.ceil(2.0 * math.pi * d_pref / grid.cell)))
    ang = np.arange(n_ring) * (2.0 * math.pi / n_ring)
    ring = grid.cell_of(np.stack([pt[0] + d_pref * np.cos(ang), pt[1] + d_pref * np.sin(ang)], axis=1))
    ring = ring[grid.inside(ring)]
    ring_nodes = grid.node_of[ring[:, 0], ring[:, 1]]
    if np.isfinite(field.dist[ring_nodes[ring_nodes >= 0]]).any():
        return True
    radii = np.array([d_pref] + [d_pref + dd for _, dd in _perturbations(opt, d_pref)])
    near = 4.0 * grid.cell
    # the nodes of the cells within the outer radius's square around p_t, those reached
    far = float(radii.max()) + near
    (y0, x0), (y1, x1) = np.clip(grid.cell_of(np.stack([pt - far, pt + far])), 0, np.array(grid.shape) - 1)
    nodes = grid.node_of[y0:y1 + 1, x0:x1 + 1].ravel()
    nodes = nodes[nodes >= 0]
    nodes = nodes[np.isfinite(field.dist[nodes])]
    cells = grid.node_cells[nodes]
    off = grid.centers(cells[:, 0], cells[:, 1]) - pt
    d = np.sqrt(off[:, 0] * off[:, 0] + off[:, 1] * off[:, 1])
    return bool(np.any(np.abs(d[:, None] - radii[None]) <= near))


def model_observer_xy(observers, origin) -> np.ndarray:
    """The model observer's floor point for ``observers`` seen from ``origin`` (see
    "Several observers"): p_t plus the importance-weighted mean of the unit directions
    to them; the most important observer's eye when those directions cancel out."""
    origin = np.asarray(origin, dtype=np.float64)[:2]
    if len(observers) == 1:
        return observers[0].eye[:2].copy()
    d = np.array([o.eye[:2] for o in observers]) - origin
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    w = np.array([o.importance for o in observers])
    mean = (w[:, None] * u).sum(axis=0) / w.sum()
    if np.linalg.norm(mean) < 1e-3:
        return max(observers, key=lambda o: o.importance).eye[:2].copy()
    return origin + mean / np.linalg.norm(mean)


def _evaluate(scene, action, grid, field, opt, frame, obs_xy, rot, d_pref, valid, rejected, lap):
    target = scene.target.position
    k = len(rot)
    z = frame.z_heading + np.radians(rot)
    dist = np.full(k, d_pref)
    pert = [(0.0, 0.0)] * k
    m = apply_model(frame.origin, z, obs_xy, dist)
    pos = m.position.copy()
    lap("candidates")

    # body collision, with local perturbation of frame angle and distance (the first
    # clear one in the options' order; all tried in one batch)
    clear = grid.points_clear(pos)
    todo = np.nonzero(~clear)[0]
    tries = _perturbations(opt, d_pref)
    if todo.size and tries:
        pm = _perturbed(frame, obs_xy, z[todo], d_pref, tries)
        ok = grid.points_clear(pm.position.reshape(-1, 2)).reshape(len(tries), todo.size)
        moved = np.nonzero(ok.any(axis=0))[0]
        for j in moved:
            t = int(np.argmax(ok[:, j]))
            i = todo[j]
            z[i] = pm.z_heading[t, j]
            dist[i] = d_pref + tries[t][1]
            pos[i] = pm.position[t, j]
            pert[i] = tries[t]
            clear[i] = True
        if moved.size:        # the model at the perturbed frame angles and distances
            m = apply_model(frame.origin, z, obs_xy, dist)
    alive = np.flatnonzero(clear).tolist()
    for i in np.flatnonzero(~clear).tolist():
        rejected.append(Rejection(float(rot[i]), pos[i].copy(), float(m.heading[i]), "collision",
                                  f"body within {opt.body.radius:.2f} m of a walking obstacle, also after {len(opt.perturbations)} perturbations"))
    lap("collision")

    # the action's cheap batched screen, when it has one: every candidate, perturbing
    # those whose arm would hit the scene
    if getattr(action, "screen", None) is not None and alive:
        alive, moved = _screen_action(action, scene, grid, opt, frame, obs_xy, rot, z, dist, pos, pert, m, d_pref,
                                      alive, rejected)
        if moved:
            # the headings of the stances the screen perturbed (their model at the new frame angle)
            m = apply_model(frame.origin, z, obs_xy, dist)

    # action feasibility (the action module's query), perturbing when the action collides
    exact = not getattr(action, "screen_only", False)
    feas = {} if exact else dict.fromkeys(alive, _SCREENED)
    still = [] if exact else list(alive)
    moved = False
    for i in alive if exact else ():
        f = action.feasible(Stance(pos[i].copy(), float(m.heading[i])), target, scene)
        if not f.ok and f.collides:
            for da, dd in opt.perturbations:
                if d_pref + dd <= opt.body.radius:
                    continue
                pm = apply_model(frame.origin, z[i] + math.radians(da), obs_xy, d_pref + dd)
                if not grid.points_clear(pm.position[None])[0]:
                    continue
                f2 = action.feasible(Stance(pm.position.copy(), float(pm.heading)), target, scene)
                if f2.ok:
                    z[i] = z[i] + math.radians(da)
                    dist[i] = d_pref + dd
                    pos[i] = pm.position
                    pert[i] = (da, dd)
                    f = f2
                    moved = True
                    break
        if f.ok:
            feas[i] = f
            still.append(i)
        else:
            rejected.append(Rejection(float(rot[i]), pos[i].copy(), float(m.heading[i]), "action",
                                      f.reason or ("action collides" if f.collides else "action not feasible")))
    if moved:
        m = apply_model(frame.origin, z, obs_xy, dist)
    lap("action")
    if not still:
        return

    idx = np.array(still)
    # every stance left passed the body test on ``grid`` where it stands (perturbed ones too)
    reach = field.query(pos[idx], clear=np.ones(len(idx), dtype=bool) if field.grid is grid else None)
    for j in np.flatnonzero(~reach.reachable).tolist():
        i = idx[j]
        rejected.append(Rejection(float(rot[i]), pos[i].copy(), float(m.heading[i]), "unreachable", reach.reason[j]))
    lap("reachability")
    keep = np.flatnonzero(reach.reachable)
    if not keep.size:
        return
    idx_k = idx[keep]
    path_len = reach.length[keep]

    eyes = opt.body.eyes(pos[idx_k], m.heading[idx_k], scene.floor_z)
    group = scene.observer_group
    names = (scene.target.name,) + tuple(o.name for o in group)
    obs_eyes = np.array([o.eye for o in group])
    kk, g = len(idx_k), len(group)
    # one ray cast through the scene: every (observer, candidate) pair, observer-major, then
    # each observer's view of the target (the same for every candidate)
    tgt = np.repeat(target[None], g, axis=0)
    seen = scene.visibility(
        np.r_[np.tile(eyes, (g, 1)), obs_eyes], np.r_[np.repeat(obs_eyes, kk, axis=0), tgt],
        target_radius=np.r_[np.full(g * kk, opt.observer_head_radius), np.full(g, opt.target_radius)],
        n_rays=opt.n_rays, exclude=names, per_ray=True,
    )
    vis_o = seen[: g * kk].mean(axis=1).reshape(g, kk)
    vis_t = _target_visibility(scene, opt, pos[idx_k], obs_eyes, seen[g * kk:])
    lap("visibility")

    w = opt.weights
    share = np.array([o.importance for o in group])
    share = share / share.sum()
    u = float(opt.urgency)
    # every term for every (observer, candidate) at once; the Python loop below only
    # packs the numbers into results
    heading = m.heading[idx_k]
    seen_min = np.minimum(vis_o, vis_t).min(axis=0)
    obs_xy = obs_eyes[:, :2]
    neck = _wrap_deg(np.degrees(np.arctan2(obs_xy[:, None, 1] - eyes[None, :, 1], obs_xy[:, None, 0] - eyes[None, :, 0])
                                - heading[None, :]))
    # the candidate's frame heading exactly as PlacementFrame.rotated builds it
    cand_z = frame.z_heading + np.radians(np.degrees(z[idx_k] - frame.z_heading))
    to_obs = obs_xy - frame.origin
    alpha = _wrap_deg(np.degrees(np.arctan2(to_obs[:, 1], to_obs[:, 0])[:, None] - cand_z[None, :]))
    phi_each = model_phi(alpha)
    e_vis = share @ (1.0 - vis_o * vis_t)
    e_neck = share @ np.abs(neck) / 180.0
    off = pos[idx_k] - frame.origin
    distance = np.sqrt(off[:, 0] * off[:, 0] + off[:, 1] * off[:, 1])
    e_action = np.abs(distance - d_pref)
    comfort = w.visibility * e_vis + w.neck * e_neck + w.action * e_action + w.path * path_len
    cost = (1.0 - u) * comfort + u * w.urgent_path * path_len
    if len(group) == 1:
        phi = m.phi_deg[idx_k]
    else:
        phi = np.take_along_axis(phi_each, np.argmax(np.abs(phi_each), axis=0)[None], axis=0)[0]
    widest_neck = np.take_along_axis(neck, np.argmax(np.abs(neck), axis=0)[None], axis=0)[0]
    head_limit = z[idx_k] + np.radians(phi)
    cols = (heading, seen_min, distance, e_vis, e_neck, e_action, comfort, cost, phi, widest_neck, head_limit,
            vis_o.min(axis=0), vis_t.min(axis=0), path_len, m.alpha_deg[idx_k], m.beta_deg[idx_k], m.theta_deg[idx_k])
    rows = zip(*(c.tolist() for c in cols))
    per_obs = list(zip(vis_o.T.tolist(), vis_t.T.tolist(), neck.T.tolist(), alpha.T.tolist(), phi_each.T.tolist()))
    names_share = [(o.name, s) for o, s in zip(group, share.tolist())]
    for j, (i, row) in enumerate(zip(idx_k.tolist(), rows)):
        (h, seen, dist_j, ev, en, ea, cf, cst, ph, nk, hl, vo_min, vt_min, pl, al, be, th) = row
        if seen < opt.min_visibility:
            vo_j, vt_j = vis_o[:, j], vis_t[:, j]
            b = int(np.argmin(np.minimum(vo_j, vt_j)))
            who = f"observer '{group[b].name}': " if len(group) > 1 else "observer "
            rejected.append(Rejection(float(rot[i]), pos[i].copy(), h, "visibility",
                                      f"{who}{vo_j[b]:.0%} visible, target {vt_j[b]:.0%} visible to "
                                      f"the observer (minimum {opt.min_visibility:.0%})"))
            continue
        vo_j, vt_j, nk_j, al_j, ph_j = per_obs[j]
        terms = tuple([_new_observer_terms(name=name, importance=s, visibility_observer=vo_j[b],
                                           visibility_target=vt_j[b], neck_deg=nk_j[b], alpha_deg=al_j[b],
                                           phi_deg=ph_j[b])
                       for b, (name, s) in enumerate(names_share)])
        valid.append(_new_candidate(
            rotation_deg=float(rot[i]),
            alpha_deg=al,
            beta_deg=be,
            theta_deg=th,
            phi_deg=ph,
            position=pos[i].copy(),
            heading=h,
            distance=dist_j,
            perturbation=pert[i],
            visibility_observer=vo_min,
            visibility_target=vt_min,
            neck_deg=nk,
            head_limit_heading=hl,
            e_vis=ev,
            e_neck=en,
            e_action=ea,
            path_length=pl,
            cost=cst,
            feasibility=feas[i],
            comfort_cost=cf,
            observers=terms,
        ))
    lap("ranking")


def _perturbations(opt, d_pref):
    """The options' (frame angle, distance) perturbations that keep the body off p_t."""
    return [(da, dd) for da, dd in opt.perturbations if d_pref + dd > opt.body.radius]


def _perturbed(frame, obs_xy, z, d_pref, tries) -> ModelPlacement:
    """The model at every perturbation (rows, in order) of frame headings ``z`` (columns)."""
    za = z[None, :] + np.radians([da for da, _ in tries])[:, None]
    dd = np.broadcast_to(np.array([dd for _, dd in tries])[:, None], za.shape)
    return apply_model(frame.origin, za, obs_xy, d_pref + dd)


def _screen_action(action, scene, grid, opt, frame, obs_xy, rot, z, dist, pos, pert, m, d_pref, alive, rejected):
    """Apply ``action.screen`` to the ``alive`` candidates (arrays updated in place on a
    successful perturbation); returns the candidates that pass and whether any was perturbed."""
    target = scene.target.position
    idx = np.array(alive)
    scr = action.screen(pos[idx], m.heading[idx], target, scene)
    ok, reason = scr.ok.copy(), list(scr.reason)
    todo = np.nonzero(~ok & scr.collides)[0]
    tries = _perturbations(opt, d_pref)
    moved = False
    if todo.size and tries:
        # every perturbation of every colliding candidate in one body check and one screen
        pm = _perturbed(frame, obs_xy, z[idx[todo]], d_pref, tries)
        flat_pos, flat_h = pm.position.reshape(-1, 2), pm.heading.reshape(-1)
        good = grid.points_clear(flat_pos)
        cand = np.nonzero(good)[0]
        if cand.size:
            good[cand] = action.screen(flat_pos[cand], flat_h[cand], target, scene).ok
        good = good.reshape(len(tries), todo.size)
        for j in np.nonzero(good.any(axis=0))[0]:
            t = int(np.argmax(good[:, j]))
            i = idx[todo[j]]
            z[i] = pm.z_heading[t, j]
            dist[i] = d_pref + tries[t][1]
            pos[i] = pm.position[t, j]
            pert[i] = tries[t]
            ok[todo[j]] = True
            moved = True
    for j, i in enumerate(idx):
        if not ok[j]:
            rejected.append(Rejection(float(rot[i]), pos[i].copy(), float(m.heading[i]), "action", reason[j]))
    return [int(i) for i in idx[ok]], moved


def _target_visibility(scene, opt, positions, observer_eyes, static):
    """Target seen from each of ``observer_eyes`` (m, 3), each candidate's body in the
    way: (m, candidates).

    ``static`` (m, n_rays) is the scene's share, the same bundle for every candidate;
    only the body capsules differ per candidate.  Every ray of an observer's bundle lies
    within ``target_radius`` of its eye → target line, and the body's capsules within
    their widest radius of its vertical axis: a body whose axis stands farther than both
    from that line's floor projection blocks none of its rays (a transmission of 1), so
    only the bodies nearer are tested.
    """
    k = len(positions)
    eyes = np.asarray(observer_eyes, dtype=np.float64).reshape(-1, 3)
    m = len(eyes)
    target = scene.target.position
    n = max(int(opt.n_rays), 1)
    ab = target[:2] - eyes[:, :2]                                         # (m, 2)
    ap = positions[None, :, :] - eyes[:, None, :2]                        # (m, k, 2)
    den = np.maximum(ab[:, 0] * ab[:, 0] + ab[:, 1] * ab[:, 1], 1e-300)[:, None]
    t = np.clip((ap[..., 0] * ab[:, None, 0] + ap[..., 1] * ab[:, None, 1]) / den, 0.0, 1.0)
    gx, gy = ap[..., 0] - t * ab[:, None, 0], ap[..., 1] - t * ab[:, None, 1]
    reach = max(opt.body.torso_radius, opt.body.head_radius) + opt.target_radius + 1e-6   # + rounding
    oi, ci = np.nonzero(gx * gx + gy * gy <= reach * reach)
    blocked = np.ones((m, k, n))
    if oi.size:
        occ = opt.body.occluders(positions[ci], scene.floor_z)               # owner: the pair
        blocked[oi, ci] = scene.visibility(
            eyes[oi], np.repeat(target[None], oi.size, axis=0), target_radius=opt.target_radius,
            n_rays=n, occluders=occ, scene_rays=False, per_ray=True,
        )
    return (blocked * static[:, None, :]).mean(axis=2)
