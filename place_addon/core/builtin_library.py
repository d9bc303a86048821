"""The built-in motion library: authored by :mod:`.motiongen`, shipped as ``data/builtin_library.npz``.

Contract
--------
* :func:`build_builtin_library` is the source of truth.  It is deterministic
  (a fixed seed feeds the small per-clip variations; no clock, no global
  random state), so two builds give identical arrays.  The committed file is a
  cache of it; ``tests/core/test_builtin_library.py`` rebuilds and compares
  (float32 storage: rotations and root positions agree to ``FILE_TOLERANCE``).
* Clips are 30 fps on the :mod:`.humanoid` skeleton, start at the world origin
  and (except for mirrored turns) face −Y at frame 0.  Every category holds
  originals and their mirror images (``Clip.mirrored``), named ``…_m``.
* Annotations (arrays, one row per frame): ``contacts`` (T,2) bool left/right
  foot planted (any part of it, from the footstep plan), ``phase`` (T,) gait
  phase (0 = left touchdown, 0.5 = right), ``root_xyh`` (T,3) root floor
  position and unwrapped heading.  Metadata (JSON) per category is listed in
  :data:`META_KEYS`; figures named ``measured_*`` are measured on the final
  motion, the others are what the generator planned.
* Walk cycles run from a foot's touchdown to the same foot's next touchdown
  inclusive: the last frame repeats the first gait state (drop it when
  chaining).  Their cyclic mismatch is stored in ``meta["cyclic_mismatch_m"]``.

Coverage (originals; mirrored doubles it): departures towards 0…180° every 20°,
arrivals ending turned 0…180° every 20°, straight walk cycles at three speeds
and turning cycles of 10, 20, 35 and 50° per cycle, short-range clips
displacing 0.5/1.0/1.5 m forward/sideways/back with turns of −180…180° plus
on-the-spot turns, two idle clips, 15 right-hand pointing gestures (azimuth
−90…90° × floor/table/above-head height).
"""

from __future__ import annotations

import math
import os

import numpy as np

from . import humanoid
from .clip import Clip
from .library import LibraryClip, MotionLibrary, load_library, save_library
from .motiongen import annotate, body, gesture, plans
from .motiongen.steps import Gait

__all__ = [
    "GENERATOR_VERSION", "SEED", "FPS", "FILE_TOLERANCE", "DEFAULT_PATH", "META_KEYS", "GRID",
    "build_builtin_library", "write_builtin_library", "load_builtin_library", "contact_sheet_selection",
]

GENERATOR_VERSION = "1.0.0"
SEED = 20240531
FPS = 30.0
#: Largest difference between a fresh build and the committed file (float32 storage).
FILE_TOLERANCE = 1e-5
DEFAULT_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data",
                            "builtin_library.npz")

#: Nominal gait: 120 steps/min, 0.64 m steps → 1.28 m/s.
NOMINAL = (15, 0.64)
GRID = {
    "departure_deg": list(range(0, 181, 20)),
    "arrival_deg": list(range(0, 181, 20)),
    "cycle_straight": [(16, 0.62), (15, 0.64), (15, 0.70)],      # (frames per step, step length)
    "cycle_turn_deg": [10, 20, 35, 50],
    "short_distance_m": [0.5, 1.0, 1.5],
    "short_direction_deg": [0, 90, 180],
    "short_turn_deg": [-180, -90, 0, 90, 180],
    "short_spot_turn_deg": [90, 180],
    "short_step_frames": 16,
    "idle": [(6.0, 0.03, 4.5), (5.0, 0.045, 5.0)],                 # (duration s, sway m, period s)
    "point_azimuth_deg": [-90, -45, 0, 45, 90],
    "point_height_m": [0.0, 1.0, 2.1],
    "point_distance_m": 1.6,
}

META_KEYS = {
    "departure": ("direction_deg", "measured_direction_deg", "speed", "cadence", "turning_steps",
                  "lead_foot", "end_foot", "arm_swing_end"),
    "arrival": ("relative_heading_deg", "measured_relative_heading_deg", "speed", "cadence",
                "turning_steps", "start_foot", "arm_swing_end"),
    "walk_cycle": ("turn_deg", "measured_turn_deg", "speed", "cadence", "start_foot", "cyclic_mismatch_m"),
    "short_range": ("displacement", "distance", "direction_deg", "turn_deg", "steps", "lead_foot",
                    "cadence"),
    "idle": ("sway_m", "period_s"),
    "action:point": ("hand", "target", "azimuth_deg", "elevation_deg", "gesture_start_frame",
                     "stroke_frame", "stroke_end_frame", "gesture_end_frame", "stroke_hold_s",
                     "pointing_error_deg", "arm_swing"),
}


def _variation(index: int) -> np.random.Generator:
    """Per-clip random stream: depends only on the seed and the clip's index."""
    return np.random.default_rng([SEED, index])


def _style(rng) -> body.BodyStyle:
    # Small person-to-person differences in arm swing and pelvis motion (±10 %).
    f = 1.0 + 0.1 * rng.uniform(-1.0, 1.0, size=3)
    base = body.BodyStyle()
    return body.BodyStyle(**{**base.__dict__, "arm_gain": base.arm_gain * f[0],
                             "pelvis_yaw_gain": base.pelvis_yaw_gain * f[1],
                             "head_pitch": base.head_pitch * f[2]})


def _canonical(clip: Clip, heading0: float) -> Clip:
    """Move a cut clip so it starts at the origin with body heading −π/2."""
    yaw = -0.5 * math.pi - heading0
    q_xy = clip.root_translation[0, :2]
    c, s = math.cos(yaw), math.sin(yaw)
    rotated = np.array([c * q_xy[0] - s * q_xy[1], s * q_xy[0] + c * q_xy[1]])
    return clip.transformed(yaw, -rotated)


def _locomotion(skeleton, plan, cut, style):
    clip, info = body.synthesize(skeleton, plan, style)
    a, b = cut
    part = _canonical(clip[a:b + 1], float(info.heading[a]))
    contacts = info.stance[a:b + 1].copy()
    touchdowns = [(s.land - a, s.foot) for s in plan.steps if a <= s.land <= b]
    # Touchdowns just outside the cut still pin the phase at the ends.
    before = [(s.land - a, s.foot) for s in plan.steps if s.land < a][-1:]
    after = [(s.land - a, s.foot) for s in plan.steps if s.land > b][:1]
    phase = annotate.gait_phase(before + touchdowns + after, part.n_frames)
    return part, contacts, phase, info


def _unwrapped_travel(xy, h, a, b):
    """Direction of travel between frames ``a`` and ``b``, on the branch of the unwrapped
    heading ``h`` (averaged over the span, which cancels the pelvis's oscillation)."""
    d = xy[b] - xy[a]
    hm = float(np.mean(h[a:b + 1]))
    return hm + math.remainder(math.atan2(d[1], d[0]) - hm, 2 * math.pi)


def _deg(x):
    return float(math.degrees(x))


def _speed(xy, a, b, fps):
    return float(np.linalg.norm(xy[b] - xy[a]) / ((b - a) / fps))


def _build_originals(skeleton):
    """``[(name, category, clip, contacts, phase, meta), ...]`` before mirroring."""
    out = []
    index = 0

    def nxt():
        nonlocal index
        index += 1
        return _variation(index)

    frames, length = NOMINAL
    for deg in GRID["departure_deg"]:
        rng = nxt()
        L = length * (1.0 + 0.03 * rng.uniform(-1, 1))
        gait = Gait(frames, fps=FPS)
        plan, cut, meta = plans.departure_plan(math.radians(deg), gait, L)
        clip, contacts, phase, info = _locomotion(skeleton, plan, cut, _style(rng))
        xy, h = clip.floor_trajectory()
        T = clip.n_frames
        last_cycle = T - 1 - 2 * frames
        meta.update(speed=_speed(xy, last_cycle, T - 1, FPS), cadence=gait.cadence,
                    measured_direction_deg=_deg(_unwrapped_travel(xy, h, last_cycle, T - 1) - h[0]),
                    arm_swing_end=annotate.arm_swing(clip, T - 1 - frames, T - 1))
        out.append((f"departure_{deg:03d}", "departure", clip, contacts, phase, meta))
    for deg in GRID["arrival_deg"]:
        rng = nxt()
        L = length * (1.0 + 0.03 * rng.uniform(-1, 1))
        gait = Gait(frames, fps=FPS)
        plan, cut, meta = plans.arrival_plan(math.radians(deg), gait, L)
        clip, contacts, phase, info = _locomotion(skeleton, plan, cut, _style(rng))
        xy, h = clip.floor_trajectory()
        last_land = plan.steps[-1].land - cut[0]
        meta.update(speed=_speed(xy, 0, 2 * frames, FPS), cadence=gait.cadence,
                    measured_relative_heading_deg=_deg(h[-1] - _unwrapped_travel(xy, h, 0, 2 * frames)),
                    arm_swing_end=annotate.arm_swing(clip, last_land - frames, last_land))
        out.append((f"arrival_{deg:03d}", "arrival", clip, contacts, phase, meta))
    cycles = [(f, L, 0) for f, L in GRID["cycle_straight"]]
    cycles += [(frames, length, d) for d in GRID["cycle_turn_deg"]]
    for f, L, deg in cycles:
        rng = nxt()
        gait = Gait(f, fps=FPS)
        plan, cut, meta = plans.cycle_plan(math.radians(deg), gait, L)
        clip, contacts, phase, info = _locomotion(skeleton, plan, cut, _style(rng))
        xy, h = clip.floor_trajectory()
        meta.update(speed=_speed(xy, 0, clip.n_frames - 1, FPS), cadence=gait.cadence,
                    measured_turn_deg=_deg(h[-1] - h[0]), cyclic_mismatch_m=annotate.cyclic_mismatch(clip))
        out.append((f"walk_cycle_{'turn%03d' % deg if deg else 'straight'}_{gait.cadence:.0f}spm_{L:.2f}m",
                    "walk_cycle", clip, contacts, phase, meta))
    # Stepping on the spot spends longer on one foot than walking does (pivots need the time).
    sr_gait = Gait(GRID["short_step_frames"], double_support=0.15, fps=FPS)
    shorts = [(0.0, 0, t) for t in GRID["short_spot_turn_deg"]]
    for d in GRID["short_distance_m"]:
        for phi in GRID["short_direction_deg"]:
            for psi in GRID["short_turn_deg"]:
                if psi < 0 and phi in (0, 180):
                    continue          # the mirror image of a positive turn
                shorts.append((d, phi, psi))
    for d, phi, psi in shorts:
        rng = nxt()
        plan, cut, meta = plans.short_range_plan(d, math.radians(phi), math.radians(psi), sr_gait)
        clip, contacts, phase, info = _locomotion(skeleton, plan, cut, _style(rng))
        meta.update(cadence=sr_gait.cadence)
        out.append((f"short_d{int(round(d * 100)):03d}_dir{phi:+04d}_turn{psi:+04d}", "short_range",
                    clip, contacts, phase, meta))
    for k, (dur, sway, period) in enumerate(GRID["idle"]):
        rng = nxt()
        clip, info = gesture.idle_clip(skeleton, dur, FPS, sway, period, _style(rng))
        out.append((f"idle_{k}", "idle", clip, info.stance.copy(), np.zeros(clip.n_frames),
                    {"sway_m": sway, "period_s": period}))
    r = GRID["point_distance_m"]
    for az in GRID["point_azimuth_deg"]:
        for hgt in GRID["point_height_m"]:
            rng = nxt()
            a = plans.REST_HEADING + math.radians(az)
            target = np.array([r * math.cos(a), r * math.sin(a), hgt])
            clip, info, meta = gesture.pointing_clip(skeleton, target, "right", FPS, _style(rng))
            out.append((f"point_az{az:+04d}_h{int(round(hgt * 100)):03d}", "action:point", clip,
                        info.stance.copy(), np.zeros(clip.n_frames), meta))
    return out


def build_builtin_library() -> MotionLibrary:
    """Generate the whole built-in library (originals and mirror images)."""
    skeleton = humanoid.humanoid_skeleton()
    clips = []
    for name, category, clip, contacts, phase, meta in _build_originals(skeleton):
        meta = {**meta, "mirrored": False}
        clips.append(LibraryClip(name, category, clip,
                                 {"contacts": contacts, "phase": phase, "root_xyh": annotate.root_xyh(clip)},
                                 meta))
        m = clip.mirrored()
        mmeta = {**annotate.mirror_meta(meta), "mirrored": True, "mirror_of": name}
        clips.append(LibraryClip(name + "_m", category, m,
                                 {"contacts": contacts[:, ::-1].copy(), "phase": np.mod(phase + 0.5, 1.0),
                                  "root_xyh": annotate.root_xyh(m)}, mmeta))
    provenance = {
        "generator": "place_addon.core.motiongen", "generator_version": GENERATOR_VERSION,
        "seed": SEED, "fps": FPS, "skeleton": "place_addon.core.humanoid (35 joints, 1.75 m)",
        "grid": GRID, "nominal_gait": {"step_frames": NOMINAL[0], "step_length_m": NOMINAL[1]},
        "roles": humanoid.roles(), "role_forward": humanoid.role_forward_axes(),
        "body_radius_m": humanoid.body_radius(skeleton),
    }
    return MotionLibrary(skeleton, clips, provenance)


def write_builtin_library(path: str = DEFAULT_PATH) -> MotionLibrary:
    """Build and write the library atomically (``save_library``); returns what was written."""
    lib = build_builtin_library()
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    save_library(lib, path)
    return lib


def load_builtin_library(path: str = DEFAULT_PATH) -> MotionLibrary:
    return load_library(path)


def contact_sheet_selection(library: MotionLibrary, per_category: int = 8) -> dict:
    """Category → clip names to render on a contact sheet: evenly spread over the
    category's originals, plus the mirror image of the first, so both sides are seen."""
    out = {}
    for category in sorted(library.categories()):
        originals = [c.name for c in library.category(category) if not c.meta.get("mirrored")]
        n = min(per_category, len(originals))
        pick = [originals[int(round(i))] for i in np.linspace(0, len(originals) - 1, n)] if n else []
        names = list(dict.fromkeys(pick))
        if names and library.categories()[category] > len(originals):
            names.append(names[0] + "_m")
        out[category] = names
    return out


if __name__ == "__main__":     # python -m place_addon.core.builtin_library [PATH]
    import sys
    target = sys.argv[1] if len(sys.argv) > 1 else DEFAULT_PATH
    lib = write_builtin_library(target)
    print(f"wrote {len(lib.clips)} clips to {target} ({os.path.getsize(target) / 1e6:.2f} MB)")
