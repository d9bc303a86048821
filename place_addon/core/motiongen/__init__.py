"""Procedural, footstep-driven motion generator that authors the built-in motion library.

What it is
----------
A deterministic function from a *footstep plan* to whole-body motion on the
built-in humanoid (:mod:`place_addon.core.humanoid`), at 30 fps (the library's
rate; the planner resamples to the scene's).  No randomness except what the
caller seeds (:mod:`place_addon.core.builtin_library` varies step length, arm
swing and head pitch by a few per cent per clip from a fixed seed), no clock.

Stages (each module documents its contract)
-------------------------------------------
1. :mod:`.steps`, :mod:`.plans` — where and when each foot lands: departures
   that turn sharply on their first steps, arrivals that turn into their final
   heading and close the feet, steady and turning walks (cut into cycles from a
   foot's touchdown to its next), 2–4 step short-range repositioning, standing.
2. :mod:`.feet` — each foot's trajectory: flat stance, a brisk push-off rolling
   about the ball of the foot, a swing with clearance that lands flat with a
   firm deceleration.
3. :mod:`.body` — centre of mass from the linear inverted pendulum driven by
   the zero-moment point under the loaded foot; pelvis height from leg reach;
   pelvis rotation/drop and trunk counter-rotation; analytic two-bone leg IK to
   the feet; a stabilised head looking ahead; arms swinging with the opposite
   foot.
4. :mod:`.gesture` — idle standing with a weight shift, and pointing gestures
   (preparation, stroke hold, retraction) solved so the index ray hits the target.
5. :mod:`.annotate` — gait phase, root trajectory, arm-swing direction, cyclic
   mismatch, mirrored metadata.

Why it looks like a person
--------------------------
The parts people notice are driven by mechanics rather than keyed curves: the
CoM's lateral sway (±2–3 cm) and smooth forward speed come out of the
inverted pendulum, the pelvis bob (≈ 5–6 cm, lowest at double support) out of
leg length, the feet never slide because the legs are solved to them, and the
arms counter the legs because they follow the opposite foot.  Gait figures sit
in human ranges (1.16–1.40 m/s at 112–120 steps/min, 0.62–0.70 m steps) and
are *measured* on the output by ``tests/core/test_builtin_library.py`` with
the same contact and skate definitions as imported motion capture
(:mod:`place_addon.core.library_quality`).

What it does not model: ground reaction forces beyond the pendulum, heel-first
contact (feet land flat), finger motion other than the index finger's, or
individual style; it is a clean, plausible default, and users bring capture
for anything else.
"""

from .annotate import arm_swing, cyclic_mismatch, gait_phase, mirror_meta, root_xyh
from .body import BodyInfo, BodyStyle, lipm_com, synthesize, two_bone_ik
from .gesture import idle_clip, minimum_jerk, pointing_clip
from .plans import (REST_HEADING, arrival_plan, cycle_plan, departure_plan, idle_plan, short_range_plan,
                    start_pose)
from .steps import LEFT, RIGHT, Footstep, Gait, GaitPlan

__all__ = [
    "arm_swing", "cyclic_mismatch", "gait_phase", "mirror_meta", "root_xyh",
    "BodyInfo", "BodyStyle", "lipm_com", "synthesize", "two_bone_ik",
    "idle_clip", "minimum_jerk", "pointing_clip",
    "REST_HEADING", "arrival_plan", "cycle_plan", "departure_plan", "idle_plan", "short_range_plan",
    "start_pose", "LEFT", "RIGHT", "Footstep", "Gait", "GaitPlan",
]
