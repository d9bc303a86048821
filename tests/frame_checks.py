"""Arithmetic for checking RESULT.json's raw frames independently of the planner's own code."""

import math

import numpy as np


def angle_deg(u, v) -> float:
    """Angle between two vectors, degrees."""
    c = np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v))
    return math.degrees(math.acos(np.clip(c, -1.0, 1.0)))


def rotate(q, v):
    """Vector ``v`` rotated by the unit quaternion ``q`` = (w, x, y, z)."""
    w, x, y, z = q
    u = np.array([x, y, z])
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)
