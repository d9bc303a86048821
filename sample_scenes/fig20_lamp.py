"""Fig. 20 of the paper in spirit: a floor lamp in the way of the pointing arm.

The demonstrator stands at the origin facing −Y and points with the right hand at a
target beyond a floor lamp that stands right-front of the body.  The arm's way up to
the stroke and its way back down pass through the lamp shade; collision avoidance in
blending space (``place_addon.core.action``) bends both around it.  Used by
``tests/core/test_action.py``, ``bench/bench_action.py`` and ``render_fig20.py``.

    python sample_scenes/fig20_lamp.py      # writes sample_scenes/fig20_lamp.json
"""
import json
import math
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from place_addon.core import scene_builders as sb  # noqa: E402

LAMP_XY = (-0.60, -0.50)          # m: right-front of the body (left is +X, forward −Y)
SHADE_RADIUS = 0.13               # m
SHADE_Z = (0.95, 1.20)            # m: bottom and top of the shade
POLE_RADIUS = 0.015               # m
STANCE_XY = (0.0, 0.0)
STANCE_HEADING = -0.5 * math.pi   # radians CCW from +X: facing −Y
TARGET = (-0.9, -1.5, 1.0)        # m: beyond the lamp


def lamp_objects():
    shade = sb.mesh_object("lamp_shade", sb.cylinder_mesh(LAMP_XY, SHADE_RADIUS, SHADE_Z[0], SHADE_Z[1],
                                                          segments=16))
    pole = sb.mesh_object("lamp_pole", sb.cylinder_mesh(LAMP_XY, POLE_RADIUS, 0.0, SHADE_Z[0]))
    return [shade, pole]


def scene_dict():
    """The SCENE.json structure (DESIGN §4) of the Fig. 20 lamp case."""
    return sb.scene_dict(lamp_objects(), target=("target", TARGET),
                         demonstrator=(STANCE_XY, math.degrees(STANCE_HEADING)),
                         action={"type": "point"})


def stance():
    from place_addon.core.placement import Stance
    return Stance(np.array(STANCE_XY, dtype=float), STANCE_HEADING)


if __name__ == "__main__":
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fig20_lamp.json")
    with open(out, "w") as fh:
        json.dump(scene_dict(), fh)
    print(out)
