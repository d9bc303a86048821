"""Timing to speech and moving targets (issue 11): accuracy, motion quality and cost.

Part 1 — the living room planned for a sweep of requested stroke times: outcome,
stroke error in frames on the event timeline and on the motion (the frame showing the
natural plan's stroke pose), walking speed, wait, foot skate, and the largest
frame-to-frame change of root speed and joint angular velocity against the natural
plan's; the cost of retiming against the plan it retimes (same run, ratio).

Part 2 — sample_scenes/moving_target.json (the target slides 2.4 m along a counter in
the first 3 s of a 6 m approach), its variants with a moving observer and with a
stroke time: re-plan checks and re-plans, prediction error, pointing error against the
moved target at the stroke frame, the join metrics at the re-plan cuts against the same
figures inside clips, foot skate; the planning time against the static plan of the
same scene (target where it ends), medians over ``--repeats`` runs.

    PYTHONPATH=. python bench/bench_timing.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from place_addon.core import quat  # noqa: E402
from place_addon.core.pipeline import Task, plan, task_from_dict  # noqa: E402
from place_addon.core.scene import Target, scene_from_dict  # noqa: E402

SAMPLES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "sample_scenes")


def load(name):
    with open(os.path.join(SAMPLES, name)) as fh:
        data = json.load(fh)
    sc = scene_from_dict(data)
    return data, sc, task_from_dict(data, sc)


def jumps(clip):
    speed = np.linalg.norm(np.diff(clip.root_translation[:, :2], axis=0), axis=1) * clip.fps
    q = quat.make_continuous(clip.rotations, axis=0)
    omega = quat.log(quat.mul(quat.inv(q[:-1]), q[1:])) * clip.fps
    return float(np.max(np.abs(np.diff(speed)))), float(np.max(np.linalg.norm(np.diff(omega, axis=0), axis=-1)))


def timed(fn, repeats):
    out, times = None, []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append((time.perf_counter() - t) * 1e3)
    return out, float(np.median(times))


def part_timing(repeats):
    _, sc, task = load("living_room.json")
    natural, t_nat = timed(lambda: plan(sc, task), repeats)
    f0 = natural.steps[0].metrics["stroke_frame"]
    ref, _ = natural.clip[f0].fk()
    js0, jw0 = jumps(natural.clip)
    fps = natural.clip.fps
    print(f"living room, natural stroke at {natural.steps[0].timeline['stroke']:.3f} s (frame {f0}), "
          f"skate mean/max {natural.metrics['foot_skate_cm_mean']:.2f}/{natural.metrics['foot_skate_cm_max']:.2f} cm, "
          f"speed jump {js0:.3f} m/s, angular jump {jw0:.1f} rad/s; plan {t_nat:.0f} ms")
    print(f"{'request':>8} {'status':>8} {'stroke':>7} {'err tl':>7} {'err mo':>7} {'speed':>6} {'wait':>5} "
          f"{'skate':>11} {'speed jump':>10} {'ang jump':>8} {'retime ms':>9} {'plan ms':>7}")
    for t in (0.5, 3.0, 3.4, 3.8, 4.0, 4.2, 5.0, 7.0, 10.0):
        d, t_plan = timed(lambda: plan(sc, replace(task, stroke_time=t)), repeats)
        st = d.metrics["stroke_timing"]
        goal = st["achieved"] if st["status"] == "earliest" else t
        pos, _ = d.clip.fk()
        shown = int(np.argmin(np.max(np.linalg.norm(pos - ref, axis=-1), axis=-1)))
        js, jw = jumps(d.clip)
        print(f"{t:8.2f} {st['status']:>8} {st['achieved']:7.3f} {abs(d.steps[0].timeline['stroke'] - goal) * fps:6.2f}f "
              f"{abs(shown / fps - goal) * fps:6.2f}f {st['speed']:6.3f} {st['idle_s']:5.2f} "
              f"{d.metrics['foot_skate_cm_mean']:5.2f}/{d.metrics['foot_skate_cm_max']:4.2f} "
              f"{js:10.3f} {jw:8.1f} {d.timings_ms['timing']:9.1f} {t_plan:7.0f}")


def part_moving(repeats):
    data, sc, task = load("moving_target.json")
    end = task.target_motion.points[-1]
    static_task = Task((Target(task.targets[0].name, end),), task.action, task.preferred_distance, task.hand)
    static, t_static = timed(lambda: plan(sc, static_task), repeats)
    e = data["observer"]["eye"]
    observer = replace(task, target_motion=None, observer_motion=type(task.target_motion)(
        np.array([0.0, 3.0]), np.array([[e[0] - 1.0, e[1], e[2]], [e[0] + 1.0, e[1], e[2]]])))
    cases = [("moving target", task), ("moving observer", observer),
             ("moving target, stroke at 9 s", replace(task, stroke_time=9.0))]
    print(f"static plan of the same scene (target where it ends): {t_static:.0f} ms, "
          f"placement {static.steps[0].placement.position.round(2).tolist()}")
    for label, tk in cases:
        d, t_ms = timed(lambda: plan(sc, tk), repeats)
        mv = d.metrics["moving"]
        n = sum(c["replanned"] for c in mv["replans"])
        extra = (f", prediction error {mv['prediction_error_m'] * 100:.1f} cm, pointing vs the moved target "
                 f"{mv['pointing_error_deg']:.2f}°") if "pointing_error_deg" in mv else \
            f", gaze error {d.metrics['gaze_error_deg']:.2f}°"
        print(f"{label}: ok {d.ok}, {len(mv['replans'])} checks, {n} re-plans at "
              f"{[round(c['time'], 2) for c in mv['replans'] if c['replanned']]} s{extra}")
        print(f"    joins at re-plans: root speed jump {mv['root_speed_jump']:.3f} m/s (inside clips "
              f"{mv['root_speed_jump_inside']:.3f}), angular velocity jump {mv['angular_velocity_jump']:.1f} rad/s "
              f"(inside {mv['angular_velocity_jump_inside']:.1f}); skate median/max {mv['skate_cm']:.2f}/"
              f"{mv['skate_max_cm']:.2f} cm; played frames changed from "
              f"{[s['frame'] - s['prefix_changed_from'] for s in mv['splices']]} frames before each cut")
        print(f"    planning {t_ms:.0f} ms median = {t_ms / t_static:.1f}× the static plan "
              f"(stages: {', '.join(f'{k} {v:.0f}' for k, v in d.timings_ms.items() if v >= 20)})")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; medians of {args.repeats} runs")
    print("== timing to speech ==")
    part_timing(args.repeats)
    print("== moving targets and observers ==")
    part_moving(args.repeats)
    print(f"load average {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
