"""Locomotion clips prepared for synthesis: canonical frames, feet, closed-form end poses.

Contract
--------
A :class:`Piece` is one library clip (departure, arrival, walk step or
short-range clip) moved so that its first frame's root stands at the floor
origin with heading 0 (facing +X).  It knows:

* ``lead_in`` / ``lead_out``: the foot (0 left, 1 right) that has just landed
  at the first / last frame.  Pieces join when the foot matches.
* ``end_pose(r, sigma)``: the root's floor pose at the last frame after
  :func:`~.deform.deform` with bend ``r`` and heading offset ``h = r``
  (the body keeps facing where it walks) and stride scale ``sigma``, in
  closed form, vectorised over arrays of parameters — the searches evaluate
  thousands of candidates without building a clip.
* ``placed_root(start, r, h, sigma)``: the deformed clip's world root placed at ``start``.

Walk cycles are split at the other foot's touchdown into two *steps*, the
unit of path following and of the transition (paper §5: the transition is
one specific stepping motion).

:meth:`LocomotionSet.from_library` is most of the planner's start-up; the prepared
pieces are kept in the disk cache (:mod:`..prepcache`) as plain arrays, keyed by the
locomotion clips, the skeleton, the legs and the source of the code that prepares them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .. import prepcache, quat
from ..importer import find_roles
from ..analysis import contact_runs
from ..clip import Clip
from ..library import LibraryError, MotionLibrary
from .deform import MAX_BEND, DeformationError, progress, within_bounds

__all__ = ["Piece", "LocomotionSet", "canonical", "pose_compose", "wrap", "leg_chains"]

LEFT, RIGHT = 0, 1
#: Bend values at which every piece tabulates its end pose (paths search on this grid).
BEND_TABLE = np.linspace(-MAX_BEND, MAX_BEND, 101)


def wrap(a):
    """Angles wrapped to (−π, π]."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def pose_compose(base, rel):
    """World pose of ``rel`` (x, y, heading) expressed in the frame of ``base``; broadcasts."""
    bx, by, bh = np.asarray(base[0]), np.asarray(base[1]), np.asarray(base[2])
    rx, ry, rh = np.asarray(rel[0]), np.asarray(rel[1]), np.asarray(rel[2])
    c, s = np.cos(bh), np.sin(bh)
    return bx + c * rx - s * ry, by + s * rx + c * ry, bh + rh


def canonical(clip: Clip, frame: int = 0) -> Clip:
    """The clip moved rigidly so the root at ``frame`` is at the floor origin, heading 0."""
    xy, heading = clip.floor_trajectory()
    moved = clip.transformed(0.0, -xy[frame])
    return moved.transformed(-float(heading[frame]), (0.0, 0.0))


def _landing_foot(contacts: np.ndarray, at_end: bool) -> int:
    """The foot that has just landed at the first (or last) frame: its contact run is the newest."""
    T = contacts.shape[0]
    best, best_len = LEFT, None
    for f in (LEFT, RIGHT):
        runs = contact_runs(contacts[:, f])
        if at_end:
            run = next((r for r in runs if r[1] == T), None)
            length = (run[1] - run[0]) if run else None
            # Just landed at the end: the shortest run reaching the last frame.
            if length is not None and (best_len is None or length < best_len):
                best, best_len = f, length
        else:
            run = next((r for r in runs if r[0] == 0), None)
            length = (run[1] - run[0]) if run else None
            # Just landed at the start: the longest run from frame 0 (the other foot is about to lift).
            if length is not None and (best_len is None or length > best_len):
                best, best_len = f, length
    return best


def _floor_steps(xy, heading, s):
    """What closed-form end poses read of a root floor track (positions (T, 2), unwrapped
    headings (T,), progress (T,)): the steps as complex numbers, the progress at each step's
    middle, and the heading turned from the first frame to the last."""
    d = np.diff(xy, axis=0)
    return d[:, 0] + 1j * d[:, 1], 0.5 * (s[1:] + s[:-1]), float(heading[-1] - heading[0])


class _ClosedFormEnds:
    """End poses of a root floor track after bend ``r`` and stride ``sigma``, in closed form
    from ``_d``, ``_s_mid`` and ``_end_heading`` (:func:`_floor_steps`)."""

    def end_pose(self, r=0.0, sigma=1.0):
        """``(x, y, heading)`` of the last frame for bend ``r`` (= heading offset) and stride ``sigma``."""
        r = np.asarray(r, dtype=float)
        sigma = np.asarray(sigma, dtype=float)
        z = np.exp(1j * r[..., None] * self._s_mid) @ self._d if self._d.size else np.zeros(r.shape)
        z = z * sigma
        return z.real, z.imag, self._end_heading + r

    def end_point(self, r: float = 0.0, sigma: float = 1.0):
        """:meth:`end_pose` of one deformation, as floats (no array overhead: searches place
        thousands of single steps)."""
        z = complex(np.dot(np.exp(1j * r * self._s_mid), self._d)) * sigma if self._d.size else 0j
        return z.real, z.imag, self._end_heading + r


@dataclass(frozen=True, eq=False)
class Piece(_ClosedFormEnds):
    name: str
    category: str
    clip: Clip                 # canonical
    contacts: np.ndarray       # (T, 2) bool, left/right
    lead_in: int
    lead_out: int
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        xy, heading = self.clip.floor_trajectory()
        s = progress(self.clip)
        object.__setattr__(self, "_progress", s)
        for name, value in zip(("_d", "_s_mid", "_end_heading"), _floor_steps(xy, heading, s)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "length", float(np.abs(self._d).sum()))
        object.__setattr__(self, "mean_speed", self.length / max(self.clip.duration, 1e-9))
        # Speed over the last third of a second: what the next piece should continue.
        k = max(1, min(len(self._d), int(round(0.33 * self.clip.fps))))
        object.__setattr__(self, "exit_speed", float(np.abs(self._d[-k:]).sum()) * self.clip.fps / k)
        object.__setattr__(self, "body_frames", None)
        object.__setattr__(self, "body_offsets", None)

    # End poses on a fine bend grid, for searches that evaluate thousands of candidates (walk
    # steps): derived when first read, since most blended pieces are only ever placed.
    def _derive_tables(self, name):
        ex, ey, eh = self.end_pose(BEND_TABLE)
        self.__dict__.update(table_x=ex, table_y=ey, table_heading=eh)
        return self.__dict__[name]

    table_x = cached_property(lambda self: self._derive_tables("table_x"))
    table_y = cached_property(lambda self: self._derive_tables("table_y"))
    table_heading = cached_property(lambda self: self._derive_tables("table_heading"))

    @classmethod
    def restored(cls, name, category, clip, contacts, lead_in, lead_out, meta, derived) -> "Piece":
        """A piece from its fields and the attributes ``__post_init__`` and
        :meth:`set_body_points` derive (``derived``, by name), without deriving them again."""
        piece = object.__new__(cls)
        for k, v in (("name", name), ("category", category), ("clip", clip), ("contacts", contacts),
                     ("lead_in", lead_in), ("lead_out", lead_out), ("meta", meta), *derived.items()):
            object.__setattr__(piece, k, v)
        return piece

    def set_body_points(self, joints, every: int = 3):
        """Sample the floor projections of ``joints`` every ``every`` frames and at the last
        frame, relative to the root and its heading, so searches can check the swinging hands
        and feet (not only the root) against obstacles without running forward kinematics.
        The last row is the piece's final pose (an arrival's goal pose, which no repair moves)."""
        pos, _ = self.clip.fk()
        xy, heading = self.clip.floor_trajectory()
        frames = np.unique(np.append(np.arange(0, self.n_frames, every), self.n_frames - 1))
        rel = pos[frames][:, joints, :2] - xy[frames, None]
        z = (rel[..., 0] + 1j * rel[..., 1]) * np.exp(-1j * heading[frames])[:, None]
        object.__setattr__(self, "body_frames", frames)
        object.__setattr__(self, "body_offsets", z)          # (F, K) complex
        object.__setattr__(self, "_heading0", heading - heading[0])

    def body_points_world(self, start, r, sigma: float = 1.0):
        """World floor points (len(r), F·K, 2) of the sampled joints for placements at
        ``start`` (x, y, heading) with bends ``r`` (array) and stride ``sigma``; needs
        :meth:`set_body_points`."""
        r = np.atleast_1d(np.asarray(r, dtype=float))
        s = self._progress
        traj = sigma * self.trajectory(r, every=1)[:, self.body_frames]     # (R, F) canonical root
        head = self._heading0[self.body_frames][None] + r[:, None] * s[self.body_frames][None]
        rot0 = np.exp(1j * start[2])
        root_w = traj * rot0 + complex(start[0], start[1])
        pts = root_w[..., None] + self.body_offsets[None] * np.exp(1j * (head + start[2]))[..., None]
        pts = pts.reshape(len(r), -1)
        return np.stack([pts.real, pts.imag], -1)

    def trajectory(self, r, every: int = 3):
        """Root floor positions (complex x + iy) of every ``every``-th frame after bend ``r``: (len(r), n)."""
        r = np.asarray(r, dtype=float)
        z = np.cumsum(np.exp(1j * r[..., None] * self._s_mid) * self._d, axis=-1)
        z = np.concatenate([np.zeros(r.shape + (1,), complex), z], axis=-1)
        return z[..., ::every]

    @property
    def n_frames(self) -> int:
        return self.clip.n_frames

    @property
    def duration(self) -> float:
        return self.clip.duration

    def placed_root(self, start, r: float = 0.0, h: float = None, sigma: float = 1.0):
        """World root translation (T, 3) and root rotation (T, 4) of this piece deformed by
        bend ``r``, heading offset ``h`` (default ``r``) and stride ``sigma``
        (:func:`~.deform.deform`), with its first frame at the floor pose ``start``.
        The other joints' rotations are the piece's own, unchanged."""
        root, yaw = self.placed_root_yaw(start, r, h, sigma)
        return root, quat.mul(quat.from_yaw(yaw), self.clip.rotations[:, 0])

    def placed_root_yaw(self, start, r: float = 0.0, h: float = None, sigma: float = 1.0):
        """:meth:`placed_root` with the root rotation given as the yaw (T,) that turns the
        piece's own: the rotation is ``quat.mul(quat.from_yaw(yaw), clip.rotations[:, 0])``
        (callers placing many pieces do that product once for all)."""
        h = r if h is None else h
        if not within_bounds(r, h):
            raise DeformationError(f"piece {self.name!r}: deformation r={math.degrees(r):.1f}°, "
                                   f"h={math.degrees(h):.1f}° exceeds the bounds")
        z = np.cumsum(np.exp(1j * (start[2] + r * self._s_mid)) * self._d) * sigma
        root = np.empty((self.n_frames, 3))
        root[0, :2] = start[:2]
        root[1:, 0] = start[0] + z.real
        root[1:, 1] = start[1] + z.imag
        root[:, 2] = self.clip.root_translation[:, 2]
        return root, start[2] + h * self._progress


def leg_chains(skeleton, ankles) -> tuple:
    """``((hip, knee, ankle), ...)`` joint names for the given ankle joints (left first):
    the two-bone chains that leg IK and foot planting work on."""
    out = []
    for ankle in ankles:
        a = skeleton.index(ankle) if isinstance(ankle, str) else int(ankle)
        knee = int(skeleton.parents[a])
        hip = int(skeleton.parents[knee])
        if knee < 0 or hip < 0:
            raise LibraryError(f"ankle joint {skeleton.names[a]!r} has no knee and hip above it")
        out.append((skeleton.names[hip], skeleton.names[knee], skeleton.names[a]))
    return tuple(out)


def _touchdowns(contacts: np.ndarray) -> list:
    """Frames (> 0) where a foot lands, in time order."""
    return sorted(a for f in (LEFT, RIGHT) for a, _ in contact_runs(contacts[:, f]) if a > 0)


def _travel_dirs(clip: Clip, window_s: float = 0.33) -> np.ndarray:
    """Direction of floor travel over the ``window_s`` before each frame (after, for early frames)."""
    xy, _ = clip.floor_trajectory()
    k = max(1, int(round(window_s * clip.fps)))
    v = np.empty_like(xy)
    v[k:] = xy[k:] - xy[:-k]
    v[:k] = xy[k] - xy[0] if len(xy) > k else xy[-1] - xy[0]
    return np.arctan2(v[:, 1], v[:, 0])


def _trim(clip: Clip, contacts: np.ndarray, departure: bool, tolerance=math.radians(6.0),
          min_steps: int = 2):
    """Cut a departure after its turn is done, or an arrival just before its turn starts.

    Library departures end, and arrivals begin, with several steady steps so
    they can be joined anywhere; synthesis needs them short (paper §5: two to
    three steps of sharp turning) so the path in between is followed by walk
    steps.  The cut is at a touchdown, keeping ``min_steps`` steps.
    """
    downs = _touchdowns(contacts)
    if len(downs) <= min_steps:
        return clip, contacts
    travel = _travel_dirs(clip)
    if departure:
        final = travel[-1]
        for t in downs[min_steps - 1:]:
            if abs(wrap(travel[t] - final)) < tolerance:
                return clip[: t + 1], contacts[: t + 1]
        return clip, contacts
    first = travel[downs[0]]
    for t in reversed(downs[: len(downs) - min_steps]):
        if abs(wrap(travel[t] - first)) < tolerance:
            return clip[t:], contacts[t:]
    return clip, contacts


def _split_cycle(name, clip, contacts, meta):
    """A cycle from a touchdown to the same foot's next touchdown → two steps."""
    lead = _landing_foot(contacts, at_end=False)
    other = 1 - lead
    starts = [a for a, _ in contact_runs(contacts[:, other]) if a > 0]
    if not starts:
        return []
    mid = starts[0]
    _, heading = clip.floor_trajectory()
    meta = dict(meta, cycle_turn=float(heading[-1] - heading[0]))
    pieces = []
    for k, (a, b) in enumerate(((0, mid + 1), (mid, clip.n_frames))):
        part = clip[a:b]
        c = contacts[a:b]
        pieces.append(Piece(f"{name}/step{k}", "walk_step", canonical(part), c,
                            lead if k == 0 else other, other if k == 0 else lead, dict(meta)))
    return pieces


def _extremity_joints(skeleton, legs):
    """Joints that reach furthest from the body while walking: knees, ankles and toes, and
    each arm from the shoulder to the finger tips.  The arms are the wrists and shoulders
    :func:`~place_addon.core.importer.find_roles` finds (as the arm tuck does): picking
    them as the most lateral chains would pick a skeleton's toes when they stand out
    wider than its hands at rest (the CMU captures).  A skeleton whose arms are not found
    is screened by its legs alone."""
    leg_joints = [skeleton.index(n) for l in legs for n in l[1:]]
    # The toes reach beyond the ankle: a turning step's foot can swing into an obstacle.
    leg_joints += [int(j) for l in legs for j in skeleton.children(skeleton.index(l[2]))]
    try:
        roles = find_roles(skeleton)
    except ValueError:
        roles = None
    arms = []
    if roles is not None:
        rotating = ~np.asarray(skeleton.end_sites, bool)
        for shoulder, wrist in ((roles.left_shoulder, roles.left_wrist),
                                (roles.right_shoulder, roles.right_wrist)):
            if min(shoulder, wrist) < 0:
                continue
            chain = skeleton.chain(wrist)            # find_roles' shoulder is above its wrist
            arms += chain[chain.index(shoulder):]
            # The hand: every joint below the wrist (fingers, thumb).
            arms += [j for j in range(skeleton.n_joints)
                     if rotating[j] and j != wrist and wrist in skeleton.chain(j)]
    return np.array(sorted(set(leg_joints + arms)))


@dataclass(frozen=True, eq=False)
class LocomotionSet:
    """The pieces of a motion library, by role in synthesis."""
    departures: tuple
    arrivals: tuple
    steps: tuple
    short_range: tuple
    fps: float
    skeleton: object
    legs: tuple                 # ((hip, knee, ankle) names for left, right)
    body_joints: np.ndarray     # limb joints checked against obstacles (hands, elbows, knees, feet)

    def gait_offsets(self):
        """``(yaw, lateral)`` per foot: the root's pose at that foot's touchdown in steady walking.

        The pelvis yaws and sways through the gait cycle, so at a left
        touchdown it does not face exactly along the walking direction.  For a
        straight step ending on foot ``f``, half its heading change is
        ``yaw[f]`` (the two feet are symmetric), and half its sideways
        displacement, measured across the walking direction, is ``lateral[f]``.
        Path following aims each touchdown at ``path + these offsets``.
        """
        cache = self.__dict__.setdefault("_offsets_cache", {})
        if not cache:
            yaw, lat = np.zeros(2), np.zeros(2)
            for f in (LEFT, RIGHT):
                ends = [p for p in self.steps if p.lead_out == f]
                straight = min(ends, key=lambda p: abs(p.meta["cycle_turn"]))
                x, y, h = straight.end_pose()
                yaw[f] = 0.5 * h
                # Displacement seen from the walking direction (start heading minus its own offset).
                c, s_ = math.cos(-0.5 * h), math.sin(-0.5 * h)
                lat[f] = 0.5 * (s_ * x + c * y)
            cache["v"] = (yaw, lat)
        return cache["v"]

    def steps_for(self, foot: int):
        """Walk steps starting on ``foot``, with their end-pose tables stacked ``(P, len(BEND_TABLE))``."""
        cache = self.__dict__.setdefault("_steps_cache", {})
        if foot not in cache:
            pieces = [p for p in self.steps if p.lead_in == foot]
            cache[foot] = (pieces,
                           np.array([p.table_x for p in pieces]).reshape(len(pieces), -1),
                           np.array([p.table_y for p in pieces]).reshape(len(pieces), -1),
                           np.array([p.table_heading for p in pieces]).reshape(len(pieces), -1))
        return cache[foot]

    @classmethod
    def from_library(cls, library: MotionLibrary, legs) -> "LocomotionSet":
        """The library's locomotion pieces, read from the preparation cache (``prepcache``) when
        the same clips, skeleton, legs and code prepared them before, else built (and cached).
        Preparing (end-pose tables, body points by forward kinematics) is most of the
        planner's start-up; a cache that cannot be read is a miss, never an error."""
        library.require("departure", "arrival", "walk_cycle")
        fps = {c.clip.fps for c in library.clips if c.category in _LOCOMOTION}
        if len(fps) != 1:
            raise LibraryError(f"locomotion clips must share one frame rate, found {sorted(fps)}")
        fps = fps.pop()
        entries = [e for e in library.clips if e.category in _LOCOMOTION]
        for entry in entries:
            if entry.annotations.get("contacts") is None:
                raise LibraryError(f"clip {entry.name!r} has no foot-contact annotation")
        legs = tuple(tuple(l) for l in legs)
        key = _prepared_key(library.skeleton, entries, legs)
        cached = prepcache.load(_CACHE_KIND, key)
        built = None
        if cached is not None:
            try:
                built = cls._from_arrays(cached, library.skeleton, entries, legs, fps)
            except (KeyError, IndexError, ValueError, TypeError):
                pass                     # a file of another layout or a damaged one: build instead
        if built is None:
            built, sources = cls._build(library.skeleton, entries, legs, fps)
            prepcache.save(_CACHE_KIND, key, built._to_arrays(sources))
        built.__dict__["_prepared_key"] = key
        return built

    def prepared_key(self) -> str | None:
        """The content key :meth:`from_library` read or prepared this set under (None for a
        set made otherwise): what synthesis derives from the set alone is cached under it."""
        return self.__dict__.get("_prepared_key")

    @classmethod
    def _build(cls, skeleton, entries, legs, fps):
        """The set and, per piece in :meth:`_pieces` order, the index of its entry."""
        deps, arrs, steps, short = [], [], [], []
        source = {}                      # id(piece) -> index of its entry (meta is not cached)
        for i, entry in enumerate(entries):
            contacts = np.asarray(entry.annotations["contacts"], bool)
            if entry.category == "walk_cycle":
                split = _split_cycle(entry.name, entry.clip, contacts, entry.meta)
                source.update((id(p), i) for p in split)
                steps.extend(split)
                continue
            clip = entry.clip
            if entry.category in ("departure", "arrival"):
                clip, contacts = _trim(clip, contacts, departure=entry.category == "departure")
            piece = Piece(entry.name, entry.category, canonical(clip), contacts,
                          _landing_foot(contacts, False), _landing_foot(contacts, True), dict(entry.meta))
            source[id(piece)] = i
            {"departure": deps, "arrival": arrs, "short_range": short}[entry.category].append(piece)
        if not steps:
            raise LibraryError("motion library has walk cycles but none could be split into steps "
                               "(no touchdown of the other foot inside a cycle)")
        joints = _extremity_joints(skeleton, legs)
        for p in deps + arrs + steps + short:
            p.set_body_points(joints)
        built = cls(tuple(deps), tuple(arrs), tuple(steps), tuple(short), fps, skeleton, legs, joints)
        return built, [source[id(p)] for p in built._pieces()]

    # -- the preparation cache: every piece's arrays concatenated, one array per attribute ---------
    def _pieces(self):
        return self.departures + self.arrivals + self.steps + self.short_range

    def _to_arrays(self, sources) -> dict:
        """Plain arrays (no objects, no pickle) from which :meth:`_from_arrays` rebuilds the set;
        ``sources``: the library entry of each piece, whose meta the rebuilt piece takes."""
        pieces = self._pieces()
        cat = lambda get: np.concatenate([get(p) for p in pieces])
        return {
            "names": np.array([p.name for p in pieces], dtype=str),
            "categories": np.array([p.category for p in pieces], dtype=str),
            # Meta is not cached: the library's own, plus a step's cycle_turn (NaN otherwise).
            "entry": np.array(sources, np.int64),
            "cycle_turn": np.array([p.meta["cycle_turn"] if p.category == "walk_step" else np.nan
                                    for p in pieces], float),
            "lead": np.array([(p.lead_in, p.lead_out) for p in pieces], np.int64),
            "n_frames": np.array([p.n_frames for p in pieces], np.int64),
            "n_body": np.array([len(p.body_frames) for p in pieces], np.int64),
            "root": cat(lambda p: p.clip.root_translation),
            "rotations": cat(lambda p: p.clip.rotations),
            "contacts": cat(lambda p: p.contacts),
            "body_frames": cat(lambda p: p.body_frames),
            "body_offsets": cat(lambda p: p.body_offsets),
            "body_joints": np.asarray(self.body_joints),
            **{name: cat(lambda p, n=name: getattr(p, n)) for name in _PER_FRAME + _PER_STEP},
            **{name: np.array([getattr(p, name) for p in pieces]) for name in _SCALARS + _TABLES},
        }

    @classmethod
    def _from_arrays(cls, a, skeleton, entries, legs, fps) -> "LocomotionSet":
        n = a["n_frames"]
        P = len(n)
        if not (len(a["names"]) == len(a["n_body"]) == len(a["entry"]) == P and P > 0):
            raise ValueError("cached locomotion set: per-piece arrays disagree")
        frame_at = np.concatenate([[0], np.cumsum(n)])
        step_at = np.concatenate([[0], np.cumsum(n - 1)])
        body_at = np.concatenate([[0], np.cumsum(a["n_body"])])
        if not (len(a["root"]) == len(a["rotations"]) == len(a["contacts"]) == frame_at[-1]
                and len(a["_d"]) == step_at[-1] and len(a["body_offsets"]) == body_at[-1]):
            raise ValueError("cached locomotion set: arrays of the wrong length")
        by_role = {"departure": [], "arrival": [], "walk_step": [], "short_range": []}
        for i in range(P):
            f, s, b = slice(frame_at[i], frame_at[i + 1]), slice(step_at[i], step_at[i + 1]), \
                slice(body_at[i], body_at[i + 1])
            category = str(a["categories"][i])
            meta = dict(entries[int(a["entry"][i])].meta)
            if category == "walk_step":
                meta["cycle_turn"] = float(a["cycle_turn"][i])
            derived = {name: a[name][f] for name in _PER_FRAME}
            derived.update({name: a[name][s] for name in _PER_STEP})
            derived.update({name: float(a[name][i]) for name in _SCALARS})
            derived.update({name: a[name][i] for name in _TABLES})
            derived.update(body_frames=a["body_frames"][b], body_offsets=a["body_offsets"][b])
            clip = Clip.trusted(skeleton, fps, a["root"][f], a["rotations"][f])
            by_role[category].append(Piece.restored(
                str(a["names"][i]), category, clip, a["contacts"][f], int(a["lead"][i, 0]),
                int(a["lead"][i, 1]), meta, derived))
        return cls(tuple(by_role["departure"]), tuple(by_role["arrival"]), tuple(by_role["walk_step"]),
                   tuple(by_role["short_range"]), fps, skeleton, legs, a["body_joints"])


_LOCOMOTION = ("departure", "arrival", "walk_cycle", "short_range")
_CACHE_KIND = "locomotion-set"
# Piece attributes derived in __post_init__ / set_body_points, by how they are stored.
_PER_FRAME = ("_progress", "_heading0")                          # (T,)
_PER_STEP = ("_d", "_s_mid")                                     # (T - 1,)
_SCALARS = ("_end_heading", "length", "mean_speed", "exit_speed")
_TABLES = ("table_x", "table_y", "table_heading")                # (len(BEND_TABLE),)


def _prepared_key(skeleton, entries, legs) -> str:
    """Content key of a prepared locomotion set: the clips, their contacts, the skeleton, the
    legs, and the source of the code that prepares them (an edited algorithm is a new key)."""
    import json
    import sys
    from .. import analysis, clip as clip_module, importer, kinematics, skeleton as skeleton_module
    from . import deform
    sk = skeleton
    absent = np.zeros(0)
    parts = [tuple(sk.names), sk.parents, sk.offsets,
             absent if sk.rest_rotations is None else sk.rest_rotations,
             absent if sk.end_sites is None else np.asarray(sk.end_sites),
             np.asarray(sk.forward, float), legs,
             prepcache.source_digest(sys.modules[__name__], deform, clip_module, quat, analysis,
                                     kinematics, skeleton_module, importer)]
    for e in entries:
        parts += [e.name, e.category, json.dumps(e.meta, sort_keys=True, default=str), float(e.clip.fps),
                  e.clip.root_translation, e.clip.rotations, np.asarray(e.annotations["contacts"], bool)]
    return prepcache.digest(*parts)
