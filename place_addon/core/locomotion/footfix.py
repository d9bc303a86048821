"""Restore foot contacts after deformation and blending (paper §5: analytical leg IK).

Contract
--------
``plant_feet(clip, legs, contacts)`` returns a clip in which every contact
run of every foot keeps its ankle at one fixed world point — the ankle's
position at the middle of the run in the input, so errors are split
evenly rather than accumulated at one end — while the foot keeps its world
orientation (a planted foot does not twist).  Around each run the IK weight
ramps over ``blend_s`` seconds so swing phases join without pops.

``legs`` lists ``(hip, knee, ankle)`` joint names per foot in the same order
as the columns of ``contacts`` (T, F).  ``anchors`` (optional) is the world
FK ``(positions, rotations)`` of another version of the same motion whose
planted feet are to be kept (the importer loops a cycle, then puts its feet
back where they were); by default the clip's own.

``replant_feet(clip, legs, contacts, changed)`` is ``plant_feet`` for a clip that
was planted and then changed only on the frames of the ``changed`` mask (T,): the
span from the first to the last changed frame, widened to the whole contact runs it
reaches and their ramps, is solved as ``plant_feet`` solves it (the same targets and
anchors) and the other frames are kept.  Planting them again would not leave them as
they are: a second blend moves a swing ramp beside a contact again.
"""

from __future__ import annotations

import numpy as np

from .. import quat
from ..analysis import contact_runs
from ..clip import Clip
from ..ik import solve_chains_fk
from ..kinematics import depth_groups, fk_levels_componentwise

__all__ = ["plant_feet", "replant_feet", "contact_targets"]


def contact_targets(positions: np.ndarray, rotations: np.ndarray, mask: np.ndarray, fps: float,
                    blend_s: float = 0.1, anchors=None):
    """Per-frame ankle targets, foot rotations and IK weights for one foot.

    ``positions`` (T,3) and ``rotations`` (T,4) are the ankle's world values;
    ``mask`` (T,) its contacts.  Between runs the target follows the motion,
    pulled towards the neighbouring plant so the swing starts and ends where
    the foot is planted.  ``anchors`` ``(positions, rotations)``, when given,
    supply the planted position and rotation instead of the inputs.
    """
    anchor_pos, anchor_rot = (positions, rotations) if anchors is None else anchors
    T = len(mask)
    targets = positions.copy()
    foot_rot = rotations.copy()
    ramp = max(1, int(round(blend_s * fps)))
    fades = []
    for k in range(1, ramp + 1):
        fade = 1.0 - k / (ramp + 1)
        fades.append(fade * fade * (3.0 - 2.0 * fade))   # smoothstep
    in_contact = np.asarray(mask, bool).tolist()
    swing_weight = [0.0] * T
    carried = {}                 # swing frame -> (edge frame, mid-contact frame) of its plant
    for a, b in contact_runs(mask):
        mid = (a + b - 1) // 2
        targets[a:b] = anchor_pos[mid]
        # Keep the foot's yaw and tilt of mid-contact: planted feet do not rotate.
        foot_rot[a:b] = anchor_rot[mid]
        for k, fade in enumerate(fades, 1):
            for i, edge in ((a - k, a), (b - 1 + k, b - 1)):
                if 0 <= i < T and not in_contact[i] and fade > swing_weight[i]:
                    swing_weight[i] = fade
                    carried[i] = (edge, mid)
    weights = np.array(swing_weight)
    weights[np.asarray(mask, bool)] = 1.0
    if carried:
        # Carry the plant's correction into the swing, fading out (the swing keeps its rotation).
        frames = np.fromiter(carried, np.int64, len(carried))
        edge, mid = np.array(list(carried.values())).T
        targets[frames] = positions[frames] + (anchor_pos[mid] - positions[edge])
    return targets, foot_rot, weights


def _chains_fk(skel, root_translation, rotations, ends):
    """World positions (T, J, 3) and rotations (T, J, 4) of the joints from the root down to
    each of ``ends`` (other joints left zero): all that two-bone IK on those chains reads.
    Joints of one depth (the two legs' hips, knees, …) are done together."""
    T, J = rotations.shape[:2]
    joints = sorted({j for e in ends for j in skel.chain(int(e))})
    # Only the chains' local rotations, component-major (the FK reads no other joint's).
    R = np.zeros((4, J, T))
    R[:, joints] = rotations[:, joints].transpose(2, 1, 0)
    P, Q = np.zeros((3, J, T)), np.zeros((4, J, T))
    P[:, 0], Q[:, 0] = root_translation.T, R[:, 0]
    fk_levels_componentwise(skel, P, Q, R, depth_groups(skel, joints))
    return P.transpose(2, 1, 0), Q.transpose(2, 1, 0)


def plant_feet(clip: Clip, legs, contacts: np.ndarray, blend_s: float = 0.1, anchors=None) -> Clip:
    return _plant(clip, legs, contacts, blend_s, anchors, 0, clip.n_frames, 0, clip.n_frames)


def _plant(clip, legs, contacts, blend_s, anchors, lo, hi, fk_lo, fk_hi):
    """:func:`plant_feet` with the legs' IK solved on frames ``lo:hi`` only, the other frames
    kept; the targets are read from forward kinematics of frames ``fk_lo:fk_hi``, which hold
    ``lo:hi`` and every contact run within a ramp of them (a frame's target depends on those
    runs alone: the same numbers as from the whole clip)."""
    contacts = np.asarray(contacts, bool)
    if contacts.shape != (clip.n_frames, len(legs)):
        raise ValueError(f"contacts have shape {contacts.shape}, expected ({clip.n_frames}, {len(legs)})")
    ankles = [clip.skeleton.index(chain[2]) for chain in legs]
    # Legs are disjoint subtrees: one FK pass, of their chains only, serves them all, and
    # their IK is solved together.
    fk_frames = slice(fk_lo, fk_hi)
    pos, rot = _chains_fk(clip.skeleton, clip.root_translation[fk_frames], clip.rotations[fk_frames], ankles)
    solved = [contact_targets(pos[:, a], rot[:, a], contacts[fk_frames, f], clip.fps, blend_s,
                              None if anchors is None else (anchors[0][fk_frames, a], anchors[1][fk_frames, a]))
              for f, a in enumerate(ankles)]
    solved_frames = slice(lo - fk_lo, hi - fk_lo)
    targets, foot_rot, weights = (np.stack(v, 1)[solved_frames] for v in zip(*solved))
    pos, rot = pos[solved_frames], rot[solved_frames]
    # Foot orientation blends with the same weights as the position.
    end_rot = quat.slerp(rot[:, ankles], foot_rot, weights)
    part = solve_chains_fk(clip.skeleton, clip.rotations[lo:hi], pos, rot, legs, targets,
                           weights=weights, end_rotations=end_rot)
    # Only the legs' joints were solved: the other joints and frames are the clip's.
    solved_joints = sorted({clip.skeleton.index(j) for chain in legs for j in chain})
    part[:, solved_joints] = quat.normalize(part[:, solved_joints])
    if part.shape[0] == clip.n_frames:
        return Clip.trusted(clip.skeleton, clip.fps, clip.root_translation, part)
    rots = clip.rotations.copy()
    rots[lo:hi] = part
    return Clip.trusted(clip.skeleton, clip.fps, clip.root_translation, rots)


def replant_feet(clip: Clip, legs, contacts: np.ndarray, changed: np.ndarray, blend_s: float = 0.1) -> Clip:
    contacts = np.asarray(contacts, bool)
    if contacts.shape != (clip.n_frames, len(legs)):
        raise ValueError(f"contacts have shape {contacts.shape}, expected ({clip.n_frames}, {len(legs)})")
    at = np.flatnonzero(changed)
    if not len(at):
        return clip
    ramp = max(1, int(round(blend_s * clip.fps)))
    first, last = max(0, int(at[0]) - ramp), min(clip.n_frames, int(at[-1]) + 1 + ramp)
    # A changed run has a new anchor: all of it is solved again, and its ramps.
    runs = [run for f in range(len(legs)) for run in contact_runs(contacts[:, f])]
    lo, hi = first, last
    for a, b in runs:
        if a < last and b > first:
            lo, hi = min(lo, a - ramp), max(hi, b + ramp)
    lo, hi = max(0, lo), min(clip.n_frames, hi)
    # The solved frames' targets read the runs within a ramp of them (anchors, edges).
    fk_lo, fk_hi = max(0, lo - ramp), min(clip.n_frames, hi + ramp)
    for a, b in runs:
        if a < hi + ramp and b > lo - ramp:
            fk_lo, fk_hi = min(fk_lo, a), max(fk_hi, b)
    return _plant(clip, legs, contacts, blend_s, None, lo, hi, fk_lo, fk_hi)
