"""Person-likeness measurements of library clips, from the motion alone (DESIGN §5, issue 3).

Contract
--------
``measure_clip(clip, feet, floor_offsets)`` looks only at the clip's joint
motion — never at a clip's own annotations — so generated and imported
libraries are held to the same figures:

* ``contacts`` ``(T, K)``: :func:`analysis.foot_contacts` on the foot joints
  ``feet`` (ankles first, then toes) with ``floor_offsets`` their rest heights;
* ``skate`` (m): :func:`analysis.foot_skate` per detected contact run;
* ``lowest`` (m): the lowest a foot joint goes below its rest height;
* ``touchdowns``: ``[(frame, foot), ...]`` onsets of ankle contact (feet 0/1);
* ``cadence`` (steps/min): 60 / the median interval between alternate-foot
  touchdowns (``nan`` with fewer than two);
* ``speed`` (m/s): the root's floor displacement over the clip's duration;
* ``max_angular_acceleration`` (rad/s²) per joint (:func:`analysis.angular_acceleration`);
* ``arm_leg_correlation``: Pearson correlation of each wrist's forward offset
  from the root (body frame) with the *opposite* ankle's, and with the same
  side's (walking people: positive with the opposite foot, negative with the
  same foot).
"""

from __future__ import annotations

import numpy as np

from . import analysis, quat

__all__ = ["FEET", "WRISTS", "measure_clip", "body_frame", "steady_speed", "summarise"]

FEET = ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")
WRISTS = ("LeftHand", "RightHand")


def body_frame(clip, positions=None) -> np.ndarray:
    """Joint positions relative to the root's floor point, rotated so the body faces −Y."""
    if positions is None:
        positions, _ = clip.fk()
    xy, h = clip.floor_trajectory()
    rel = positions.copy()
    rel[..., :2] -= xy[:, None]
    return quat.rotate(quat.from_yaw(-(h + 0.5 * np.pi))[:, None], rel)


def _corr(a, b) -> float:
    a = a - a.mean()
    b = b - b.mean()
    den = np.sqrt(np.sum(a * a) * np.sum(b * b))
    return float(np.sum(a * b) / den) if den > 1e-12 else float("nan")


def measure_clip(clip, feet=FEET, floor_offsets=None, wrists=WRISTS, floor_z: float = 0.0) -> dict:
    sk = clip.skeleton
    pos, _ = clip.fk()
    fj = sk.indices(feet)
    if floor_offsets is None:
        rest, _ = sk.rest_world()
        floor_offsets = rest[fj, 2] - floor_z
    floor_offsets = np.asarray(floor_offsets, float)
    contacts = analysis.foot_contacts(pos[:, fj], clip.fps, floor_offsets, floor_z)
    skate = analysis.foot_skate(pos[:, fj], contacts)
    lowest = float(np.min(pos[:, fj, 2] - floor_z - floor_offsets[None]))
    touchdowns = sorted((a, k) for k in (0, 1) for a, _ in analysis.contact_runs(contacts[:, k]) if a > 0)
    # Both feet touching down on one frame is not a step (a real shuffle can do that).
    alternate = [b[0] - a[0] for a, b in zip(touchdowns, touchdowns[1:]) if a[1] != b[1] and b[0] > a[0]]
    cadence = 60.0 * clip.fps / float(np.median(alternate)) if alternate else float("nan")
    xy, _ = clip.floor_trajectory()
    speed = float(np.linalg.norm(xy[-1] - xy[0]) / clip.duration) if clip.n_frames > 1 else 0.0
    aa = analysis.angular_acceleration(clip.rotations, clip.fps)
    rel = body_frame(clip, pos)
    fwd = -rel[..., 1]                     # forward offset from the root, body frame
    corr = {}
    for side, k in (("left", 0), ("right", 1)):
        w = fwd[:, sk.index(wrists[k])]
        corr[side] = {"opposite": _corr(w, fwd[:, fj[1 - k]]), "same": _corr(w, fwd[:, fj[k]])}
    return {"contacts": contacts, "skate": skate, "lowest": lowest, "touchdowns": touchdowns,
            "cadence": cadence, "speed": speed,
            "max_angular_acceleration": aa.max(0) if len(aa) else np.zeros(sk.n_joints),
            "arm_leg_correlation": corr}


def steady_speed(clip, category: str, window_s: float = 1.0) -> float:
    """Walking speed where a clip walks steadily: a departure's last ``window_s``, an
    arrival's first, a whole walk cycle; the whole clip otherwise (m/s)."""
    xy, _ = clip.floor_trajectory()
    n = min(len(xy) - 1, int(round(window_s * clip.fps)))
    a, b = {"departure": (len(xy) - 1 - n, len(xy) - 1), "arrival": (0, n)}.get(category, (0, len(xy) - 1))
    return float(np.linalg.norm(xy[b] - xy[a]) / max((b - a) / clip.fps, 1e-9))


def summarise(library, categories=None) -> dict:
    """Per category: speed range (whole clip and :func:`steady_speed`), cadence range, skate mean/max (cm), lowest foot (cm), max angular
    acceleration (rad/s²) and the joint it occurs at."""
    out = {}
    for cat in sorted(library.categories()) if categories is None else categories:
        clips = library.category(cat)
        ms = [measure_clip(c.clip) for c in clips]
        steady = [steady_speed(c.clip, cat) for c in clips]
        sk8 = np.concatenate([m["skate"] for m in ms]) if ms else np.zeros(0)
        aa = np.max([m["max_angular_acceleration"] for m in ms], axis=0)
        cad = [m["cadence"] for m in ms if np.isfinite(m["cadence"])]
        out[cat] = {
            "clips": len(ms),
            "speed_mps": (min(m["speed"] for m in ms), max(m["speed"] for m in ms)),
            "steady_speed_mps": (min(steady), max(steady)),
            "cadence_spm": (min(cad), max(cad)) if cad else (float("nan"), float("nan")),
            "skate_cm_mean": float(sk8.mean() * 100) if sk8.size else 0.0,
            "skate_cm_max": float(sk8.max() * 100) if sk8.size else 0.0,
            "contacts": int(sk8.size),
            "lowest_cm": min(m["lowest"] for m in ms) * 100,
            "max_ang_acc": float(aa.max()),
            "max_ang_acc_joint": library.skeleton.names[int(np.argmax(aa))],
        }
    return out
