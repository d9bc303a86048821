"""Animated targets/observers and stroke markers read from Blender, as SCENE.json fields (issue 11).

Contract
--------
The demonstration's time 0 is the frame it is baked from (``frame_start``, default the
scene's start frame); times are seconds at the scene's frame rate (``fps / fps_base``).

``sample_motion(scene, obj, point, frame_start=None, frame_end=None, step=None) -> list | None``
    ``point(matrix_world (4, 4) ndarray) -> (3,)`` is the object's task point (a target's
    point, an observer's eye) for a world matrix.  The object is evaluated (drivers,
    constraints, parents and fcurves, via ``scene.frame_set``) every ``step`` frames
    (default: a tenth of a second) from ``frame_start`` to ``frame_end`` (default the
    scene's end frame) and at ``frame_end``; returns core's ``"motion"`` samples
    ``[{"t": s, "position": [x, y, z]}, ...]``, or None when the point moves less than
    ``STILL_M`` over the range (not animated).  The scene's current frame is restored.

``marker_stroke_time(scene, name, frame_start=None) -> float``
    Seconds from ``frame_start`` to the timeline marker ``name`` (e.g. a word of a speech
    track); :class:`ValueError` naming the marker when there is none or it lies before
    ``frame_start``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["sample_motion", "marker_stroke_time", "STILL_M"]

STILL_M = 1e-3          # m: a point moving less than this over the range is not animated


def _fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def sample_motion(scene, obj, point, frame_start=None, frame_end=None, step=None):
    start = int(scene.frame_start if frame_start is None else frame_start)
    end = int(scene.frame_end if frame_end is None else frame_end)
    fps = _fps(scene)
    step = max(1, int(round(fps / 10.0)) if step is None else int(step))
    frames = list(range(start, end + 1, step))
    if not frames or frames[-1] != end:
        frames.append(end)
    original = scene.frame_current, scene.frame_subframe
    points = []
    try:
        import bpy
        for f in frames:
            scene.frame_set(f)
            depsgraph = bpy.context.evaluated_depsgraph_get()
            m = np.array(obj.evaluated_get(depsgraph).matrix_world, dtype=float)
            points.append(np.asarray(point(m), dtype=float))
    finally:
        scene.frame_set(original[0], subframe=original[1])
    pts = np.array(points)
    if len(pts) < 2 or float(np.max(np.linalg.norm(pts - pts[0], axis=1))) < STILL_M:
        return None
    return [{"t": (f - start) / fps, "position": [float(v) for v in p]} for f, p in zip(frames, pts)]


def marker_stroke_time(scene, name: str, frame_start=None) -> float:
    marker = scene.timeline_markers.get(name)
    if marker is None:
        raise ValueError(f"stroke marker {name!r}: no timeline marker of that name")
    start = int(scene.frame_start if frame_start is None else frame_start)
    if marker.frame < start:
        raise ValueError(f"stroke marker {name!r}: at frame {marker.frame}, before the demonstration's "
                         f"first frame {start}")
    return (marker.frame - start) / _fps(scene)
