"""Benchmark of the motion library (issue 3): generate, write, load, size.

    python bench/bench_library.py [--repeat N]

Each figure is the median of N runs on this machine.  Targets: load ≤ 50 ms,
file ≤ 5 MB.  Add further timings (e.g. the CMU import) as functions returning
``(label, seconds)`` and list them in ``BENCHES``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from place_addon.core import builtin_library, library  # noqa: E402


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_generate(repeat: int):
    return "generate built-in library", _median_time(builtin_library.build_builtin_library, repeat)


def bench_write(repeat: int):
    lib = builtin_library.build_builtin_library()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "lib.npz")
        return "write (save_library)", _median_time(lambda: library.save_library(lib, path), repeat)


def bench_load(repeat: int):
    path = builtin_library.DEFAULT_PATH
    library.load_library(path)            # warm the OS file cache
    return "load built-in library (target <= 0.050 s)", _median_time(lambda: library.load_library(path), repeat)


BENCHES = [bench_generate, bench_write, bench_load]


def file_figures() -> dict:
    path = builtin_library.DEFAULT_PATH
    lib = library.load_library(path)
    return {"size_mb": os.path.getsize(path) / 1e6, "clips": len(lib.clips),
            "frames": sum(c.clip.n_frames for c in lib.clips), "categories": lib.categories()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    for bench in BENCHES:
        label, seconds = bench(args.repeat)
        print(f"{label:45s} {seconds * 1000:9.1f} ms")
    f = file_figures()
    print(f"{'built-in library file (target <= 5 MB)':45s} {f['size_mb']:9.2f} MB "
          f"({f['clips']} clips, {f['frames']} frames)")
    print("categories:", ", ".join(f"{k} {v}" for k, v in sorted(f["categories"].items())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
