"""Person-likeness figures of a motion library, per category, measured from the motion.

    python bench/library_quality.py [LIBRARY.npz]     (default: the built-in library)

Steady speed: root floor displacement per second over a departure's last second, an
arrival's first second, a whole walk cycle (library_quality.steady_speed).  Cadence: from detected ankle
touchdowns.  Skate: analysis.foot_skate per contact detected by analysis.foot_contacts
on ankles and toes with their rest heights.  Angular acceleration: the largest local
joint value (rad/s², at the clip's frame rate) and where it occurs.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from place_addon.core import builtin_library, library, library_quality  # noqa: E402


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path = argv[0] if argv else builtin_library.DEFAULT_PATH
    lib = library.load_library(path)
    rows = library_quality.summarise(lib)
    print(f"{path}")
    print(f"{'category':14s} {'clips':>5s} {'steady speed m/s':>16s} {'cadence/min':>13s} {'skate cm':>15s} "
          f"{'contacts':>8s} {'lowest cm':>9s} {'max ang.acc rad/s2':>24s}")
    for cat, r in rows.items():
        print(f"{cat:14s} {r['clips']:5d} {r['steady_speed_mps'][0]:7.2f}-{r['steady_speed_mps'][1]:<8.2f} "
              f"{r['cadence_spm'][0]:6.1f}-{r['cadence_spm'][1]:<6.1f} "
              f"mean {r['skate_cm_mean']:4.2f} max {r['skate_cm_max']:4.2f} {r['contacts']:8d} "
              f"{r['lowest_cm']:9.2f} {r['max_ang_acc']:8.0f} ({r['max_ang_acc_joint']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
