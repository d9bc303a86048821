"""A floor path as a curve: arc length, projection, smoothed tangents.

Any-angle paths from the navigation module have corners; the walker follows
a tangent averaged over a window (about a step) so it rounds them like a
person instead of pivoting on the spot.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

__all__ = ["PathCurve"]

_FEW_SEGMENTS = 4       # project_xy compares up to this many segments one by one
_FEW_POINTS = 4         # and projects up to this many points in plain arithmetic


class PathCurve:
    def __init__(self, points, smoothing: float = 0.35):
        pts = np.asarray(points, dtype=float)[:, :2]
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a path needs two distinct points")
        self.points = pts
        seg = np.diff(pts, axis=0)
        self._seg_len = np.linalg.norm(seg, axis=1)
        self._inv_len2 = 1.0 / self._seg_len ** 2
        self.s = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self.length = float(self.s[-1])
        self.smoothing = float(smoothing)
        # Per segment, as flat component arrays: the searches gather from these thousands of
        # times per path, and 1-D takes are far cheaper than row gathers of (n, 2) arrays.
        self._ax, self._ay = np.ascontiguousarray(pts[:-1, 0]), np.ascontiguousarray(pts[:-1, 1])
        self._sx, self._sy = np.ascontiguousarray(seg[:, 0]), np.ascontiguousarray(seg[:, 1])
        # xy_at's per-segment values as rows, gathered in one take; the breakpoints between
        # segments, whose count below an arc length is its segment.
        self._at_table = np.stack([self.s[:-1], self._seg_len, self._ax, self._sx, self._ay, self._sy])
        self._inner = self.s[1:-1].copy()
        self._s_list = self.s.tolist()
        # The segments as tuples of floats (start, direction, 1/length², start's arc length,
        # length) for plain arithmetic over a few of them (farthest_in_box, _nearest_few: asked
        # on every step of a walk).
        self._seg_rows = list(zip(*(a.tolist() for a in (self._ax, self._ay, self._sx, self._sy, self._inv_len2,
                                                        self.s[:-1], self._seg_len))))
        self._aim = None                      # aim_frames' table, built on first use
        self._chord_rows = None               # chord_line's, as floats

    def __setstate__(self, state):
        # Unpickled (a bench's recorded calls): rebuilt from the points, so a curve pickled
        # by another version of this class, with other derived tables, loads too.
        self.__init__(state["points"], state["smoothing"])

    def xy_at(self, s):
        """:meth:`point_at` as two arrays ``(x, y)`` of the shape of ``s``."""
        s = np.minimum(np.maximum(np.asarray(s, dtype=float), 0.0), self.length)
        if len(self._ax) == 1:
            t = s / self._seg_len[0]
            return self._ax[0] + t * self._sx[0], self._ay[0] + t * self._sy[0]
        s0, seg_len, ax, sx, ay, sy = self._at_table.take(self._inner.searchsorted(s, side="right"), axis=1)
        t = (s - s0) / seg_len
        return ax + t * sx, ay + t * sy

    def point_at(self, s):
        x, y = self.xy_at(s)
        return np.stack([x, y], -1)

    def aim_frames(self, s):
        """The path point at arc lengths ``s`` (in 0 … length) and the chord that
        :meth:`tangent_at` takes the heading of, in one lookup: ``(qx, qy, vx, vy)``, the
        point and ``point_at(s + smoothing) - point_at(s - smoothing)`` (both clamped to
        the path), arrays of the shape of ``s``.

        Both are piecewise linear in ``s`` (the chord changes slope where either of its ends
        crosses a corner), so one table of their values and slopes between all those
        breakpoints gives them exactly, with one search instead of :meth:`xy_at`'s three."""
        if self._aim is None:
            w, length = self.smoothing, self.length
            b = np.unique(np.clip(np.concatenate([self.s, self.s - w, self.s + w]), 0.0, length))
            qx, qy = self.xy_at(b)
            ax, ay = self.xy_at(b - w)
            bx, by = self.xy_at(b + w)
            values = np.stack([qx, qy, bx - ax, by - ay])
            slopes = np.diff(values, axis=1) / np.diff(b)
            rows = np.empty((9, len(b) - 1))
            rows[0], rows[1::2], rows[2::2] = b[:-1], values[:, :-1], slopes
            self._aim = (b[1:-1].copy(), rows, rows[[0, 5, 6, 7, 8]].copy())
        inner, rows, _ = self._aim
        s = np.asarray(s, dtype=float)
        b0, qx, dqx, qy, dqy, vx, dvx, vy, dvy = rows.take(inner.searchsorted(s, side="right"), axis=1)
        d = s - b0
        return qx + d * dqx, qy + d * dqy, vx + d * dvx, vy + d * dvy

    def chords_at(self, s):
        """:meth:`aim_frames`' chords ``(vx, vy)`` alone (its table's chord rows)."""
        if self._aim is None:
            self.aim_frames(0.0)
        inner, _, rows = self._aim
        s = np.asarray(s, dtype=float)
        b0, vx, dvx, vy, dvy = rows.take(inner.searchsorted(s, side="right"), axis=1)
        d = s - b0
        return vx + d * dvx, vy + d * dvy

    def chord_line(self, s_lo, s_hi):
        """:meth:`chords_at` over the arc lengths ``s_lo`` … ``s_hi`` as one line, when no
        breakpoint of its table lies between them (a walk step's touchdowns span a few
        decimetres of path): floats ``(b0, vx, dvx, vy, dvy)``, the chord at ``s`` being
        ``(vx + (s - b0) * dvx, vy + (s - b0) * dvy)`` as chords_at computes it (both slopes 0
        on a straight stretch); None when a breakpoint lies between."""
        if self._aim is None:
            self.aim_frames(0.0)
        if self._chord_rows is None:
            self._chord_rows = (self._aim[0].tolist(), self._aim[2].T.tolist())
        inner, rows = self._chord_rows
        k = bisect.bisect_right(inner, s_lo)
        return rows[k] if k == bisect.bisect_right(inner, s_hi) else None

    def tangent_at(self, s):
        """Heading (rad) of the path direction averaged over ±``smoothing`` metres."""
        s = np.asarray(s, dtype=float)
        a = self.point_at(np.maximum(s - self.smoothing, 0.0))
        b = self.point_at(np.minimum(s + self.smoothing, self.length))
        v = b - a
        return np.arctan2(v[..., 1], v[..., 0])

    def project(self, points, window=None):
        """Arc length of the closest path point and the distance to it, for points (..., 2).

        ``window`` ``(s_lo, s_hi)`` restricts the search to the path between those arc
        lengths, so a walker's per-step projection costs the same on any path length.
        """
        pts = np.asarray(points, dtype=float)
        return self.project_xy(pts[..., 0], pts[..., 1], window)

    def segments_in(self, window=None):
        """The segments ``lo … hi - 1`` that :meth:`project` searches for ``window``
        (at least one; all without a window)."""
        n = len(self._ax)
        if window is None:
            return 0, n
        # bisect on the arc lengths as floats: np.searchsorted's answer for one value, without
        # its per-call cost (searched thousands of times per path).
        lo = min(max(bisect.bisect_right(self._s_list, window[0]) - 1, 0), n - 1)
        return lo, min(max(bisect.bisect_left(self._s_list, window[1]), lo + 1), n)

    def project_xy(self, x, y, window=None):
        """:meth:`project` of points given as coordinate arrays ``x``, ``y`` (same shape)."""
        return self._nearest(x, y, window, False)

    def nearest_xy(self, x, y, window=None):
        """:meth:`project_xy` and the closest path points themselves: ``(s, distance, qx, qy)``
        (the points are ``xy_at(s)``, found without looking them up again)."""
        return self._nearest(x, y, window, True)

    def offsets_xy(self, x, y, window=None):
        """:meth:`project_xy`'s arc lengths and the points' offsets from their closest path
        points, ``(s, x - qx, y - qy)`` (a walker's search needs no distance)."""
        return self._nearest(x, y, window, "offsets")

    def _nearest(self, x, y, window, points):
        """``(s, distance)``, with ``points`` ``(s, distance, qx, qy)``, with ``points`` "offsets"
        ``(s, x - qx, y - qy)``."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        lo, hi = self.segments_in(window)
        if x.size <= _FEW_POINTS:
            return self._nearest_few(x, y, lo, hi, points)
        if hi - lo == 1:
            # One segment: no search over segments (most windows a step ahead of a walker).
            sx, sy = self._sx[lo], self._sy[lo]
            rx, ry = x - self._ax[lo], y - self._ay[lo]
            t = np.minimum(np.maximum((rx * sx + ry * sy) * self._inv_len2[lo], 0.0), 1.0)
            dx, dy = rx - t * sx, ry - t * sy
            s = self.s[lo] + t * self._seg_len[lo]
            if points == "offsets":
                return s, dx, dy
            dist = np.sqrt(dx * dx + dy * dy)
            return (s, dist, x - dx, y - dy) if points else (s, dist)
        # Component arithmetic on (segments, N) arrays: this runs thousands of times per path,
        # and the few segments as rows keep every operation (the argmin too) a long run.
        shape = x.shape
        px, py = x.reshape(1, -1), y.reshape(1, -1)
        ax, ay = self._ax[lo:hi, None], self._ay[lo:hi, None]
        sx, sy = self._sx[lo:hi, None], self._sy[lo:hi, None]
        rx, ry = px - ax, py - ay
        t = np.minimum(np.maximum((rx * sx + ry * sy) * self._inv_len2[lo:hi, None], 0.0), 1.0)
        dx, dy = rx - t * sx, ry - t * sy
        d2 = dx * dx + dy * dy
        s = self.s[lo:hi, None] + t * self._seg_len[lo:hi, None]
        if hi - lo > _FEW_SEGMENTS:
            k = np.argmin(d2, axis=0)
            cols = np.arange(len(k))
            near, best = d2[k, cols], s[k, cols]
            if points:
                bx, by = dx[k, cols], dy[k, cols]
        else:
            # A walker's window spans a few segments: the nearest by running comparison (the
            # first of equals, as argmin), cheaper than argmin along the short axis and gathers.
            near, best = d2[0], s[0]
            bx, by = dx[0], dy[0]
            for j in range(1, hi - lo):
                closer = d2[j] < near
                best = np.where(closer, s[j], best)
                if points:
                    bx, by = np.where(closer, dx[j], bx), np.where(closer, dy[j], by)
                near = np.minimum(near, d2[j])
        if not points:
            return best.reshape(shape), np.sqrt(near).reshape(shape)
        if points == "offsets":
            return best.reshape(shape), bx.reshape(shape), by.reshape(shape)
        return (best.reshape(shape), np.sqrt(near).reshape(shape),
                x - bx.reshape(shape), y - by.reshape(shape))

    def _nearest_few(self, x, y, lo, hi, points):
        """:meth:`_nearest` of a few points (a walker's own pose, asked every step) in plain
        arithmetic over the segments ``lo … hi - 1``: the same operations in the same order
        as the array code, so the same answers bit for bit, without its per-call cost."""
        rows = self._seg_rows[lo:hi]
        found = []
        for px, py in zip(x.ravel().tolist(), y.ravel().tolist()):
            near, best, bx, by = _nearest_on(rows, px, py)
            found.append((best, math.sqrt(near), bx, by) if points != "offsets" else (best, bx, by))
        shape = x.shape
        cols = [np.array(c, dtype=float).reshape(shape) for c in zip(*found)] if found else \
            [np.empty(shape) for _ in range(3 if points == "offsets" else 4)]
        if points == "offsets":
            return tuple(cols)
        s, dist, bx, by = cols
        return (s, dist, x - bx, y - by) if points else (s, dist)

    def arc_length_at(self, x: float, y: float, window=None) -> float:
        """:meth:`project`'s arc length of the one point ``(x, y)`` (floats), the same bit for
        bit, as a float (a walker asks it for its own pose every step)."""
        lo, hi = self.segments_in(window)
        return _nearest_on(self._seg_rows[lo:hi], x, y)[1]

    def farthest_in_box(self, x_lo, y_lo, x_hi, y_hi, window=None) -> float:
        """An upper bound of :meth:`project`'s distance (with ``window``) over the box
        ``[x_lo, x_hi] × [y_lo, y_hi]``: the least, over the searched segments, of the farthest
        box corner's distance to the segment (a point's distance to a segment is convex, so
        over a box it is largest at a corner, and the path's is the least over segments)."""
        lo, hi = self.segments_in(window)
        least = math.inf
        # A handful of segments and four corners: plain arithmetic beats array calls.
        for ax, ay, sx, sy, inv, _, _ in self._seg_rows[lo:hi]:
            farthest = 0.0
            for cx, cy in ((x_lo, y_lo), (x_hi, y_lo), (x_lo, y_hi), (x_hi, y_hi)):
                rx, ry = cx - ax, cy - ay
                t = min(max((rx * sx + ry * sy) * inv, 0.0), 1.0)
                dx, dy = rx - t * sx, ry - t * sy
                farthest = max(farthest, dx * dx + dy * dy)
            least = min(least, farthest)
        return math.sqrt(least)


def _nearest_on(rows, px, py):
    """The nearest of the segments ``rows`` (rows of :class:`PathCurve`'s ``_seg_rows``) to
    the point ``(px, py)``, in plain arithmetic: ``(squared distance, arc length, px - qx,
    py - qy)`` of its closest point q, the first of equals as argmin takes it."""
    near = None
    for ax, ay, sx, sy, inv, s_a, length in rows:
        rx, ry = px - ax, py - ay
        t = (rx * sx + ry * sy) * inv
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t            # clamped, as min(max(t, 0), 1)
        dx, dy = rx - t * sx, ry - t * sy
        d2 = dx * dx + dy * dy
        if near is None or d2 < near:
            near, best, bx, by = d2, s_a + t * length, dx, dy
    return near, best, bx, by


class GridClearance:
    """Distance to the nearest walking obstacle, bilinear in a navigation grid's clearance raster.

    ``grid`` needs ``origin`` (world xy of cell [0, 0]'s centre), ``cell`` and
    ``clearance`` (ny, nx) with exact centre clearances, inf beyond a cap (the
    navigation grid computes them only up to ``clearance_cap``, a little over the
    body radius) — :class:`~place_addon.core.navigation.NavGrid` has them.  Beyond
    the grid's cap the clearance is continued as the cap plus the distance to the
    cells within it (exact for a distance field, less one cell for the grid: never
    more than the truth), so the field stays a distance — 1-Lipschitz — up to
    ``cap``.  Interpolation is within ``cell / √2`` of the truth: good for scoring
    candidates and for corridor margins; exact checks are the caller's job.
    """

    def __init__(self, grid, cap: float = 2.0):
        from scipy.ndimage import distance_transform_edt
        self.origin = np.asarray(grid.origin, dtype=float)
        self.cell = float(grid.cell)
        c = np.asarray(grid.clearance, dtype=float)
        beyond = ~np.isfinite(c)
        if beyond.any() and not beyond.all():
            known = float(np.max(c[~beyond]))
            grid_cap = float(getattr(grid, "clearance_cap", known))
            extra = distance_transform_edt(beyond, sampling=self.cell) - self.cell
            c = np.where(beyond, max(grid_cap, known) + np.maximum(extra, 0.0), c)
        self.field = np.where(np.isfinite(c), np.minimum(c, cap), cap)
        self._derive()

    def __setstate__(self, state):
        # Unpickled (a bench's recorded calls): the lookup tables rebuilt from the field, so
        # a field pickled by another version of this class loads too.
        self.origin, self.cell, self.field = state["origin"], state["cell"], state["field"]
        self._derive()

    def _derive(self):
        self._flat = self.field.ravel()
        # Each cell corner's four bilinear corners (rows: it, the next in x, in y, in both),
        # gathered in one take (every corner index _cells gives has all four).
        f, nx = self._flat, self.field.shape[1]
        self._corners = np.stack([f[:-nx - 1], f[1:-nx], f[nx:-1], f[nx + 1:]])
        self._diff = None

    def _cells(self, points):
        """Flat index of each point's cell corner, its fractions, whether it lies outside,
        and its grid coordinates."""
        pts = np.asarray(points, dtype=float)
        return self._cells_xy(pts[..., 0], pts[..., 1])

    def _cells_xy(self, x, y):
        """:meth:`_cells` of points given as coordinate arrays."""
        inv = 1.0 / self.cell
        px = (x - self.origin[0]) * inv
        py = (y - self.origin[1]) * inv
        ny, nx = self.field.shape
        x = np.minimum(np.maximum(px, 0.0), nx - 1.001)
        y = np.minimum(np.maximum(py, 0.0), ny - 1.001)
        ix, iy = x.astype(np.intp), y.astype(np.intp)
        # Clipped points are the candidates; the last thousandth of a cell is still inside.
        outside = (x != px) | (y != py)
        if outside.any():
            outside &= (px < 0) | (py < 0) | (px > nx - 1) | (py > ny - 1)
        return iy * nx + ix, x - ix, y - iy, outside, px, py

    def __call__(self, points) -> np.ndarray:
        pts = np.asarray(points, dtype=float)
        return self.at_xy(pts[..., 0], pts[..., 1])

    def at_xy(self, x, y) -> np.ndarray:
        """The field at points given as coordinate arrays ``x``, ``y`` (same shape)."""
        idx, fx, fy, outside, _, _ = self._cells_xy(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        v00, v01, v10, v11 = self._corners.take(idx, axis=1)
        top = v00 + fx * (v01 - v00)
        bottom = v10 + fx * (v11 - v10)
        out = top + fy * (bottom - top)
        if out.ndim == 0:
            return np.where(outside, 0.0, out)
        if outside.any():
            out[outside] = 0.0
        return out

    def lowest_in(self, x_lo, y_lo, x_hi, y_hi) -> float:
        """A lower bound of the field over the box ``[x_lo, x_hi] × [y_lo, y_hi]``: the least
        raster value among the cells its points interpolate from (a bilinear value is a
        convex blend of its cell's corners), 0 when the box reaches the grid's border (points
        there may read as outside)."""
        inv = 1.0 / self.cell
        ny, nx = self.field.shape
        x0, x1 = (x_lo - self.origin[0]) * inv, (x_hi - self.origin[0]) * inv
        y0, y1 = (y_lo - self.origin[1]) * inv, (y_hi - self.origin[1]) * inv
        if not (x0 >= 0.0 and y0 >= 0.0 and x1 <= nx - 1.001 and y1 <= ny - 1.001):
            return 0.0
        return float(self.field[int(y0):int(y1) + 2, int(x0):int(x1) + 2].min())

    def _central_differences(self):
        """Flat tables of the field's differences across two cells in x and in y: the
        difference ``self(p + cell) − self(p − cell)`` along an axis is the bilinear blend of
        its table at p's cell (the shifted points share p's fractions), away from the border."""
        if self._diff is None:
            f = self.field
            dx, dy = np.zeros(f.shape), np.zeros(f.shape)
            dx[:, 1:-1] = f[:, 2:] - f[:, :-2]
            dy[1:-1] = f[2:] - f[:-2]
            self._diff = (dx.ravel(), dy.ravel())
        return self._diff

    def gradient(self, points) -> np.ndarray:
        """Unit direction (…, 2) in which clearance grows fastest (central differences over
        one cell either side)."""
        p = np.asarray(points, dtype=float)[..., :2]
        idx, fx, fy, _, px, py = self._cells(p)
        ny, nx = self.field.shape
        g = np.empty(p.shape)
        for axis, table in enumerate(self._central_differences()):
            v00 = table.take(idx)
            top = v00 + fx * (table.take(idx + 1) - v00)
            v10 = table.take(idx + nx)
            bottom = v10 + fx * (table.take(idx + (nx + 1)) - v10)
            g[..., axis] = top + fy * (bottom - top)
        # Near the border a shifted point is clipped or outside: difference the field itself.
        edge = (px < 1.0) | (py < 1.0) | (px > nx - 2.001) | (py > ny - 2.001)
        if np.any(edge):
            q, h = p[edge], self.cell
            ex, ey = np.array([h, 0.0]), np.array([0.0, h])
            g[edge] = np.stack([self(q + ex) - self(q - ex), self(q + ey) - self(q - ey)], -1)
        n = np.sqrt(g[..., 0] * g[..., 0] + g[..., 1] * g[..., 1])[..., None]
        return np.where(n > 1e-9, g / np.maximum(n, 1e-9), 0.0)
