"""Fresh worker processes of a baseline checkout and this tree, in turns.

Shared by the benches' ``--baseline`` comparisons: alternating the two trees round by round
lets load changes on a shared machine hit both alike.
"""
import json
import os
import subprocess


def alternate(baseline, here, rounds, command):
    """Run ``command(tree)`` (an argv list) ``rounds`` times in each tree, old then new in
    even rounds and new then old in odd ones (a drift in the machine's speed over a round
    then favours neither), with the tree as working directory and ``PYTHONPATH``; each run
    prints one JSON document.
    Returns ``(trees, results, loads)``: the two absolute tree paths by label ("old",
    "new"), the parsed results per label, and the load average before every run."""
    trees = {"old": os.path.abspath(baseline), "new": os.path.abspath(here)}
    results = {label: [] for label in trees}
    loads = []
    for r in range(rounds):
        for label in (("old", "new") if r % 2 == 0 else ("new", "old")):
            root = trees[label]
            loads.append(os.getloadavg()[0])
            p = subprocess.run(command(root), cwd=root, capture_output=True, text=True,
                               env={**os.environ, "PYTHONPATH": root})
            if p.returncode:
                lines = p.stderr.strip().splitlines() or ["(no message)"]
                raise SystemExit(f"{label} ({root}): {lines[-1]}")
            results[label].append(json.loads(p.stdout))
    return trees, results, loads
