"""Seeded mutations shared by the fuzz tests (tests/core/test_fuzz_*.py).

``mutate_json(doc, rng)`` changes one node of a JSON document: deletes it, replaces it
with a value of another type or an extreme number, empties or duplicates it.  Every
mutation is reproducible from the seed of ``rng`` and described by a short label for the
assertion message.
"""

import copy

GARBAGE = [None, True, False, "", "x", -1, 0, 7, 1e308, -1e308, 1e-300, float("nan"),
           float("inf"), -float("inf"), [], {}, [1, "a"], {"a": 1}, [[0.0, 0.0, 0.0]], 10 ** 30]


def json_paths(node, path=()):
    """Every path (tuple of keys and indices) below the root, parents before children."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, child in items:
        yield path + (key,)
        yield from json_paths(child, path + (key,))


def _at(doc, path):
    for key in path:
        doc = doc[key]
    return doc


def mutate_json(doc, rng, paths=None):
    """``(mutated copy, label)``; ``paths`` limits the choice (default: every node)."""
    d = copy.deepcopy(doc)
    paths = list(json_paths(d)) if paths is None else paths
    path = paths[int(rng.integers(len(paths)))]
    parent, key = _at(d, path[:-1]), path[-1]
    value = parent[key]
    op = int(rng.integers(6))
    if op == 0:
        del parent[key]
        label = "delete"
    elif op == 1 or (op == 4 and not isinstance(value, (int, float))):
        parent[key] = copy.deepcopy(GARBAGE[int(rng.integers(len(GARBAGE)))])
        label = f"replace with {parent[key]!r}"
    elif op == 2:
        parent[key] = [] if isinstance(value, list) else {} if isinstance(value, dict) else str(value)
        label = "empty / to string"
    elif op == 3 and isinstance(parent, list):
        parent.insert(key, copy.deepcopy(value))
        label = "duplicate"
    elif op == 4:
        factor = [1e9, -1.0, 0.0, 1e-9, float("nan")][int(rng.integers(5))]
        parent[key] = value * factor if not isinstance(value, bool) else not value
        label = f"scale by {factor}"
    else:
        parent[key] = [copy.deepcopy(value)]
        label = "wrap in a list"
    return d, f"{'/'.join(map(str, path))}: {label}"


def one_clear_line(message: str) -> bool:
    """One non-empty line of reasonable length (no dumped arrays) and no traceback."""
    lines = [ln for ln in str(message).splitlines() if ln.strip()]
    return len(lines) == 1 and "Traceback" not in message and len(message) < 500
