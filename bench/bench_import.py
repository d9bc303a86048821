"""Benchmark: import the two CMU takes into a library; print timings, size and quality figures.

Run: ``python bench/bench_import.py [--repeat 5]`` from the repository.  Reads
``../shared/mocap/cmu`` (never copied into the project).  Timings are medians
of repeated runs in this process; contacts, skate and lowest foot are measured from the
clips' FK with ``library_quality.measure_clip`` as for the built-in library, the cyclic
mismatch with ``analysis.cyclic_mismatch``.
"""

import argparse
import os
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from place_addon.core import analysis, library_quality  # noqa: E402
from place_addon.core.importer import import_bvh_folder  # noqa: E402
from place_addon.core.library import load_library  # noqa: E402

CMU = os.path.join(os.path.dirname(REPO), "shared", "mocap", "cmu")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--folder", default=CMU)
    args = ap.parse_args(argv)
    if not os.path.isfile(os.path.join(args.folder, "131_01.bvh")):
        print(f"bench_import: motion capture not found at {args.folder}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "cmu.npz")
        times, load_times = [], []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            result = import_bvh_folder(args.folder, out_path=out)
            times.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            lib = load_library(out)
            load_times.append(time.perf_counter() - t0)
        size = os.path.getsize(out)
    print(f"import 2 CMU takes (read + segment + annotate + mirror + write): "
          f"median {np.median(times) * 1000:.0f} ms over {args.repeat} runs")
    print(f"load library: median {np.median(load_times) * 1000:.1f} ms; file size {size / 1024:.0f} KiB; "
          f"{len(lib.clips)} clips: " + ", ".join(f"{v} {k}" for k, v in sorted(lib.categories().items())))
    print()
    for t in result.takes:
        print("\n".join(t.lines()))
    print()
    # The built-in library's measurement (library_quality.measure_clip, as bench/library_quality.py
    # prints it), with this library's roles and standing heights as the feet and floor offsets.
    r = lib.provenance["roles"]
    feet = (r["left_ankle"], r["right_ankle"], r["left_toe"], r["right_toe"])
    offsets = [lib.provenance["foot_floor_offsets"][n] for n in feet]
    body = np.flatnonzero(~lib.skeleton.end_sites)
    per_cat: dict = {}
    print(f"{'clip':28s} {'category':11s} {'frames':>6s} {'contacts':>8s} {'skate med':>9s} "
          f"{'max':>6s} {'lowest':>7s} {'mismatch raw → looped':>22s}")
    for c in lib.clips:
        m = library_quality.measure_clip(c.clip, feet=feet, floor_offsets=offsets,
                                         wrists=(r["left_wrist"], r["right_wrist"]))
        sk = m["skate"] * 100
        cat = per_cat.setdefault(c.category, {"skate": [], "lowest": [], "aa": []})
        cat["skate"].extend(sk.tolist())
        cat["lowest"].append(m["lowest"] * 100)
        cat["aa"].append(float(m["max_angular_acceleration"].max()))
        mm = ""
        if c.category == "walk_cycle":
            pos, _ = c.clip.fk()
            xy, h = c.clip.floor_trajectory()
            mm = (f"{c.meta['cyclic_mismatch_m'] * 100:8.1f} → "
                  f"{analysis.cyclic_mismatch(pos[:, body], xy, h) * 100:.1f} cm")
        print(f"{c.name:28s} {c.category:11s} {c.clip.n_frames:6d} {len(sk):8d} "
              f"{np.median(sk):7.2f}cm {sk.max():5.2f} {m['lowest'] * 100:6.2f}  {mm}")
    print()
    allsk = np.concatenate([np.array(v["skate"]) for v in per_cat.values()])
    for k, v in sorted(per_cat.items()):
        sk = np.array(v["skate"])
        print(f"{k:12s}: {sk.size:3d} contacts, skate median {np.median(sk):.2f} cm, max {sk.max():.2f} cm; "
              f"lowest foot {min(v['lowest']):+.2f} cm; max angular acceleration {max(v['aa']):.0f} rad/s2")
    print(f"all clips   : {allsk.size} contacts, skate median {np.median(allsk):.2f} cm, "
          f"p90 {np.percentile(allsk, 90):.2f} cm, max {allsk.max():.2f} cm "
          f"(built-in bound: 0.5 cm per contact; feet ≥ -1 cm)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
