"""Clearance-aware floor navigation: one field from the start, exact-clearance paths.

Contract
--------
The character is a vertical cylinder of radius ``body_radius`` (default 0.25 m) that
must keep at least that distance from the floor footprint of the walking obstacles
(``SceneModel.walk_obstacles_2d``: the blocking geometry between step height and body
height, projected to the floor). Distances to the footprint are exact.

``build_nav_grid(obstacles_2d, lo, hi, body_radius, cell) -> NavGrid`` (one-time, per
scene and radius), or ``nav_grid_for_scene(scene, ...)``.
    A grid of cell centres over [lo, hi]. A cell is free when the exact clearance of
    its centre is at least ``body_radius + cell**2 / (4 * body_radius)``. The extra
    margin is the sagitta of a chord of length cell*sqrt(2) on a circle of radius
    ``body_radius``: it guarantees that the straight step between two adjacent free
    centres keeps the full clearance, so every grid path is collision-free as drawn.
    Free cells are grouped into 2x2 blocks joined 8-connected into a graph for
    Dijkstra. The footprint's outline edges near the "band" (cells whose centre
    clearance is within about a cell of ``body_radius``) are listed per cell.

    How the one-time build stays linear in the footprint (cost per triangle, then
    per cell): the outline is the pieces' edges minus those shared by two pieces on
    opposite sides (a closed mesh keeps little more than its silhouette); a coverage
    raster lists the filled pieces meeting each cell (inside tests); every outline
    edge measures the cell centres within the field's cap of it, which gives the
    field and the band lists exactly. For later queries the outline edges are
    bucketed by cell and an exact Euclidean distance transform of the buckets bounds
    every point's distance, so a query measures only the edges in a thin ring of
    buckets (``_OutlineIndex``, built on the first query that needs it). ``NavGrid.closest`` answers exact point queries from
    the same structures; the footprint BVH (``obstacles``) is built only when a query
    leaves the grid or its reach. All of that but the free cells, the band lists and
    the graph is independent of the radius: grids of several radii over one footprint
    (the pipeline's tracking margins) share it (``build_nav_grid``'s ``shared``).

``reach_from(grid, start_xy) -> ReachField`` (one query per start).
    One Dijkstra from the start over 2x2 blocks of free cells (a quarter of the
    nodes; every pair of cells in a block is adjacent, so block connectivity is
    exactly cell connectivity): reachability, geodesic length and the shortest
    block path to every free cell. Never raises for a bad start: ``ok`` is False
    and ``reason`` says why.
``ReachField.query(points) -> Reachability``
    For all goals at once: reachable, path length estimate (8-connected block
    metric: a few percent plus about one block above the true shortest length)
    and a reason for every unreachable goal.
``ReachField.path_to(goal) -> PathResult`` and ``plan_path(grid, start, goal)``
    The field's block path read back as a chain of adjacent free cells, then
    string-pulled into an any-angle polyline: every shortcut is accepted only
    after an exact segment-clearance check, so ``PathResult.min_clearance >=
    body_radius`` whenever ``ok``.

Exact segment checks (``NavGrid.segments_clear``): the cell under a point or piece
bounds its clearance (clearance is 1-Lipschitz). Points 8 cells apart reject most
blocked segments by their upper bounds; pieces of 2 cells reject more and clear
every piece far from the footprint by their lower bounds; the pieces left open are
cut into half-cell pieces, which the bounds decide outside the band, and pieces in
the band are measured exactly against that cell's outline edges. No BVH walk, no
sampling tolerance: a segment is clear exactly when all its pieces are.

Unreachable goals are results (``ok = False`` with a reason), not exceptions.
Points are floor (x, y) in metres, world frame.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field as dc_field
from functools import cached_property, lru_cache

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .geometry import TriangleBVH

__all__ = [
    "NavGrid",
    "ReachField",
    "Reachability",
    "PathResult",
    "build_nav_grid",
    "nav_grid_for_scene",
    "reach_from",
    "plan_path",
    "straighten_narrow_passages",
]

_NEIGHBOURS = ((0, 1), (1, 0), (1, 1), (1, -1))  # each undirected 8-neighbour step once
# Square tiles listing the outline edges near them, for exact clearance of many points
# (NavGrid._edge_tiles): the tile side, and how far from a tile its edges may lie.
_TILE = 0.25
_TILE_PAD = 0.5
# Segment x outline edge box tests one exact segment test may make at most
# (NavGrid._outside_segments_clear); beyond, the piece-based test runs instead.
_OUTLINE_BOX_TESTS = 200_000
# Segments up to which segments_clear tests starts outside the footprint exactly at once.
_FEW_SEGMENTS = 4
# the four cell centres around a point, from the one below and left of it (NavGrid._bounds)
_CORNER_X = np.array([[0, 1, 0, 1]])
_CORNER_Y = np.array([[0, 0, 1, 1]])


def _xyz(p):
    p = np.atleast_2d(np.asarray(p, dtype=np.float64))
    return np.c_[p[:, :2], np.zeros(len(p))]


@dataclass(frozen=True)
class PathResult:
    ok: bool
    reason: str  # empty when ok
    points: np.ndarray  # (n, 2) polyline from start to goal; empty when not ok
    length: float  # metres, inf when not ok
    grid: "NavGrid | None" = dc_field(default=None, repr=False, compare=False)  # the grid it was planned on

    @cached_property
    def min_clearance(self) -> float:
        """Exact smallest distance to the footprint along the polyline, computed up to
        body_radius + 2 cells (inf when the whole path is farther; 0 when not ok).
        Measured on first read: a path the planner replaces (a narrow passage
        straightened) or never reads costs no measurement."""
        if not self.ok or self.grid is None:
            return 0.0
        return self.grid.polyline_clearance(self.points)


@dataclass(frozen=True)
class Reachability:
    reachable: np.ndarray  # (k,) bool
    length: np.ndarray  # (k,) metres (grid-metric estimate), inf when unreachable
    reason: tuple  # (k,) str, "" when reachable
    node: np.ndarray  # (k,) grid node the goal connects to, -1 when unreachable


@dataclass(frozen=True, eq=False)
class NavGrid:
    origin: np.ndarray  # (2,) world xy of the centre of cell [0, 0]
    cell: float
    shape: tuple  # (ny, nx); cell [iy, ix] is centred at origin + (ix, iy) * cell
    body_radius: float
    clearance: np.ndarray  # (ny, nx) exact centre clearance, inf beyond clearance_cap
    clearance_cap: float
    free: np.ndarray  # (ny, nx) bool
    labels: np.ndarray  # (ny, nx) int connected component of free cells, 0 where blocked
    pieces: np.ndarray  # (k, 3, 2) footprint: n_filled filled triangles, then segments (a, b, b)
    n_filled: int
    cover_ptr: np.ndarray  # (ny * nx + 1,) CSR rows over flat cells into cover_pieces
    cover_pieces: np.ndarray  # the filled pieces overlapping each cell's (closed) square
    outline: "_OutlineIndex | None"  # outline edges bucketed by cell; None without footprint
    node_of: np.ndarray  # (ny, nx) int graph node, -1 where blocked
    node_cells: np.ndarray  # (N, 2) int (iy, ix) of each node
    coarse_of_node: np.ndarray  # (N,) 2x2-block node of each fine node
    coarse_centers: np.ndarray  # (Nc, 2) world xy of each block's centre
    coarse_graph: csr_matrix  # (Nc, Nc) block adjacency, centre-to-centre lengths
    coarse_offset: np.ndarray  # (N,) distance from each cell centre to its block centre
    coarse_pair_key: np.ndarray  # (M,) sorted u * Nc + v of every adjacent block pair
    coarse_pair_cells: np.ndarray  # (M, 2) fine nodes (in u, in v) joining that pair by one step
    edges: np.ndarray  # (E, 2, 2) footprint outline segments
    band_ptr: np.ndarray  # (ny * nx + 1,) CSR rows over flat cells into band_edges
    band_edges: np.ndarray  # edges within body_radius + 0.96 cell of a band cell's centre

    @cached_property
    def obstacles(self) -> TriangleBVH:
        """The footprint pieces on z = 0 as a BVH, built on first use: the fallback for
        queries off the grid or farther than the outline index reaches."""
        pieces = _split_segments(self.pieces, self.n_filled, max_len=0.5)
        verts = np.c_[pieces.reshape(-1, 2), np.zeros(3 * len(pieces))]
        return TriangleBVH(verts, np.arange(3 * len(pieces)).reshape(-1, 3))

    @cached_property
    def _box(self) -> np.ndarray:
        """(2, 2) lower and upper corner of the footprint's bounding box (empty: inverted)."""
        if len(self.pieces) == 0:
            return np.array([[np.inf, np.inf], [-np.inf, -np.inf]])
        x, y = self.pieces[:, :, 0], self.pieces[:, :, 1]     # per axis: far faster than axis=0
        return np.array([[x.min(), y.min()], [x.max(), y.max()]])

    @property
    def _outline_decides(self) -> bool:
        """True when no piece in a band cell can touch the footprint: its centre clearance
        is at least body_radius - band and the piece is within band of the centre."""
        return self.body_radius > 2.0 * _band(self.cell)

    @property
    def free_margin(self) -> float:
        return self.cell**2 / (4.0 * self.body_radius)

    def centers(self, iy, ix) -> np.ndarray:
        return self.origin + np.stack([np.asarray(ix), np.asarray(iy)], axis=-1) * self.cell

    def cell_of(self, points) -> np.ndarray:
        """(k, 2) int (iy, ix) of the cell containing each point (may lie outside)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, :2]
        ij = np.floor((p - self.origin) / self.cell + 0.5).astype(np.int64)
        return ij[:, ::-1]

    def inside(self, cells) -> np.ndarray:
        return (cells[:, 0] >= 0) & (cells[:, 0] < self.shape[0]) & (cells[:, 1] >= 0) & (cells[:, 1] < self.shape[1])

    def point_clearance(self, points, cap: float | None = None) -> np.ndarray:
        """Exact distance from floor points to the footprint (inf beyond ``cap``)."""
        return self.closest(points, cap)[0]

    def closest(self, points, cap: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Exact distance from floor points to the footprint and the nearest footprint
        point ((k,), (k, 2); inf and nan beyond ``cap``).

        On the grid: 0 inside a filled piece listed for the point's cell, else the nearest
        outline edge from the outline index. Off the grid, or beyond the index's reach,
        the footprint BVH answers."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, :2]
        cap = self.clearance_cap if cap is None else float(cap)
        dist = np.full(len(p), np.inf)
        near = np.full((len(p), 2), np.nan)
        cells = self.cell_of(p)
        on = self.inside(cells) & (self.outline is None or cap <= self.outline.reach)
        # off the grid, a point farther than cap from the footprint's box needs no BVH
        gap = np.maximum(np.maximum(self._box[0] - p, p - self._box[1]), 0.0)
        off = np.nonzero(~on & (np.hypot(gap[:, 0], gap[:, 1]) <= cap))[0]
        if off.size:
            c = self.obstacles.closest_points(_xyz(p[off]), max_distance=cap)
            dist[off], near[off] = c.distance, c.point[:, :2]
        on = np.nonzero(on)[0]
        flat = cells[on, 0] * self.shape[1] + cells[on, 1]
        inside = self._inside_footprint(p[on], flat)
        dist[on[inside]] = 0.0
        near[on[inside]] = p[on[inside]]
        rest = ~inside
        if rest.any() and self.outline is not None:
            dist[on[rest]], near[on[rest]] = self.outline.closest(p[on[rest]], flat[rest], cap)
        return dist, near

    def _inside_footprint(self, points, flat) -> np.ndarray:
        """Points inside (or on) a filled footprint piece, from the pieces listed for
        their cells (flat indices)."""
        cnt = self.cover_ptr[flat + 1] - self.cover_ptr[flat]
        row, j = _expand(cnt)
        t = self.cover_pieces[self.cover_ptr[flat][row] + j]
        out = np.zeros(len(points), dtype=bool)
        out[row[_in_triangles(points[row, 0], points[row, 1], self.pieces[t])]] = True
        return out

    def _bounds(self, points):
        """Lower and upper bounds on the exact clearance of points, from the grid.

        Clearance is 1-Lipschitz, so the exact value c at a cell centre brackets it
        within the distance to that centre; the best of the four surrounding centres
        is used. Points with no surrounding centre in the grid get (-inf, inf).
        """
        rel = (points[:, :2] - self.origin) / self.cell
        base = np.floor(rel).astype(np.int64)
        ny, nx = self.shape
        # the four surrounding centres of every point at once, as (k, 4) arrays
        ix = base[:, :1] + _CORNER_X
        iy = base[:, 1:] + _CORNER_Y
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        c = self.clearance.reshape(-1)[np.where(ok, iy * nx + ix, 0)]
        off = np.hypot(rel[:, :1] - ix, rel[:, 1:] - iy) * self.cell
        lb = np.where(ok, np.minimum(c, self.clearance_cap) - off, -np.inf).max(axis=1)
        ub = np.where(ok, c + off, np.inf).min(axis=1)
        return lb, ub

    def points_clear(self, points) -> np.ndarray:
        """True where a point keeps at least ``body_radius`` clearance (exact).

        The grid bounds decide most points; an undecided point's own cell is then in
        the band (its bounds from that cell alone are undecided too), so the outline
        edges listed there measure it exactly (as in ``segments_clear``)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, :2]
        return self._points_clear_within(p, *self._bounds(p))

    def _points_clear_within(self, p, lb, ub) -> np.ndarray:
        """``points_clear`` of floor points ``p`` whose grid bounds are ``lb``, ``ub``."""
        r = self.body_radius
        ok = lb >= r
        unsure = np.nonzero(~ok & (ub >= r))[0]
        if unsure.size:
            q = p[unsure]
            cells = self.cell_of(q)
            inside = self.inside(cells) & self._outline_decides
            flat = cells[:, 0] * self.shape[1] + cells[:, 1]
            res = np.zeros(unsure.size, dtype=bool)
            if inside.any():
                res[inside] = ~self._pieces_blocked(q[inside], q[inside], flat[inside])
            if (~inside).any():
                res[~inside] = self.point_clearance(q[~inside], r) >= r * (1.0 - 1e-9)
            ok[unsure] = res
        return ok

    def _pieces(self, p0, p1, length: float | None = None):
        """Cut segments into pieces at most ``length`` (default half a cell) long and bound the clearance
        over every piece from the cell holding its midpoint.

        Clearance is 1-Lipschitz: over a piece it is at least the centre's value minus
        (midpoint-to-centre distance + half the piece), and at the midpoint at most the
        centre's value plus the midpoint-to-centre distance. Returns a dict of per-piece
        arrays: ``seg``, ``a``, ``b``, ``flat`` (cell, -1 outside the grid), ``lb``, ``ub``.
        """
        h = self.cell
        ny, nx = self.shape
        d = p1 - p0
        length = 0.5 * h if length is None else length
        n = np.maximum(np.ceil(np.linalg.norm(d, axis=1) / length).astype(np.int64), 1)
        seg = np.repeat(np.arange(len(p0)), n)
        j = np.arange(seg.size) - np.repeat(np.cumsum(n) - n, n)
        step = d / n[:, None]
        a = p0[seg] + step[seg] * j[:, None]
        b = a + step[seg]
        mid = a + 0.5 * step[seg]
        cells = np.floor((mid - self.origin) / h + 0.5).astype(np.int64)
        inside = (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)
        flat = np.where(inside, cells[:, 1] * nx + cells[:, 0], -1)
        c = self.clearance.reshape(-1)[np.maximum(flat, 0)]
        off = np.linalg.norm(mid - (self.origin + cells * h), axis=1)
        half = 0.5 * np.linalg.norm(step, axis=1)[seg]
        lb = np.where(inside, np.minimum(c, self.clearance_cap) - off - half, -np.inf)
        ub = np.where(inside, c + off, np.inf)
        return dict(seg=seg, a=a, b=b, flat=flat, lb=lb, ub=ub)

    def _sampled_blocked(self, p0, p1, spacing: float) -> np.ndarray:
        """Segments with a point closer than body_radius to the footprint among points
        ``spacing`` apart along them, by the grid's upper bound alone (the cell centre's
        clearance plus the distance to it): True only where the segment is blocked."""
        # in cell units from the grid's origin: a sample's cell is its rounded position
        q0 = (p0 - self.origin) * (1.0 / self.cell)
        d = (p1 - p0) * (1.0 / self.cell)
        dx, dy = d[:, 0], d[:, 1]
        n = np.maximum(np.ceil(np.sqrt(dx * dx + dy * dy) * (self.cell / spacing)).astype(np.int64), 1)
        seg, j = _expand(n)
        u = q0[seg] + d[seg] * ((j + 0.5) / n[seg])[:, None]
        cells = np.floor(u + 0.5).astype(np.int64)
        u -= cells
        ny, nx = self.shape
        ix, iy = cells[:, 0], cells[:, 1]
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        c = self.clearance.reshape(-1)[np.where(inside, iy * nx + ix, 0)]
        off = np.sqrt((u * u).sum(axis=1)) * self.cell
        blocked = np.zeros(len(p0), dtype=bool)
        blocked[seg[inside & (c + off < self.body_radius)]] = True
        return blocked

    def _pieces_blocked(self, a, b, flat) -> np.ndarray:
        """Exactly: does a piece (inside one band cell) come closer than body_radius to
        the footprint? Measured against the outline edges listed for its cell."""
        r = self.body_radius * (1.0 - 1e-9)
        cnt = self.band_ptr[flat + 1] - self.band_ptr[flat]
        owner = np.repeat(np.arange(len(flat)), cnt)
        j = np.arange(owner.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        e = self.edges[self.band_edges[self.band_ptr[flat][owner] + j]]
        # the piece's midpoint decides most pairs: the piece is within half its length of it
        mid = 0.5 * (a + b)[owner]
        half = 0.5 * np.linalg.norm(b - a, axis=1)[owner]
        dm = _point_segment_distance_2d(mid, e[:, 0], e[:, 1])
        hit = dm < r
        close = ~hit & (dm - half < r)
        if close.any():
            c = np.nonzero(close)[0]
            hit[c] = _segment_segment_distance_2d(a[owner[c]], b[owner[c]], e[c, 0], e[c, 1]) < r
        out = np.zeros(len(flat), dtype=bool)
        out[owner[hit]] = True
        return out

    def polyline_clearance(self, points) -> float:
        """Exact smallest clearance along a polyline, up to body_radius + 2 cells
        (inf beyond). Exact distances are taken only where the grid bounds say the
        minimum can be, against the outline edges near those pieces (a piece touches
        the footprint only where its lower bound is <= 0; the footprint BVH measures
        then)."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, :2]
        cap = self.body_radius + 2.0 * self.cell
        if len(pts) == 1:
            return float(self.point_clearance(pts, cap)[0])
        pc = self._pieces(pts[:-1], pts[1:])
        cand = np.nonzero(pc["lb"] <= min(float(pc["ub"].min()), cap))[0]
        if cand.size == 0:
            return np.inf
        a, b = pc["a"][cand], pc["b"][cand]
        if pc["lb"][cand].min() <= 0.0 or not np.all(pc["flat"][cand] >= 0) or len(self.edges) == 0:
            return float(np.min(self.obstacles.segments_distance(_xyz(a), _xyz(b), cap)))
        # the answer is at most the smallest upper bound: only edges that close matter
        reach = min(float(pc["ub"].min()), cap)
        pl, ph = np.minimum(a, b) - reach, np.maximum(a, b) + reach
        el, eh = np.minimum(self.edges[:, 0], self.edges[:, 1]), np.maximum(self.edges[:, 0], self.edges[:, 1])
        lo, hi = pl.min(axis=0), ph.max(axis=0)
        keep = np.nonzero((eh[:, 0] >= lo[0]) & (el[:, 0] <= hi[0]) & (eh[:, 1] >= lo[1]) & (el[:, 1] <= hi[1]))[0]
        e, el, eh = self.edges[keep], el[keep], eh[keep]
        # piece x edge pairs whose boxes come within reach of each other
        near = ((el[None, :, 0] <= ph[:, None, 0]) & (eh[None, :, 0] >= pl[:, None, 0])
                & (el[None, :, 1] <= ph[:, None, 1]) & (eh[None, :, 1] >= pl[:, None, 1]))
        pi, ei = np.nonzero(near)
        if pi.size == 0:
            return np.inf
        d = float(np.min(_segment_segment_distance_2d(a[pi], b[pi], e[ei, 0], e[ei, 1])))
        return d if d <= cap else np.inf

    def segments_clear(self, p0, p1) -> np.ndarray:
        """True where the whole segment keeps at least ``body_radius`` clearance (exact).

        A few segments whose starts the grid bounds put outside the footprint go straight
        to the outline (``_outside_segments_clear``). Otherwise samples 8 cells apart
        reject most crossing segments by the grid's upper bounds.
        A segment whose start the grid bounds put outside the footprint is then decided
        by the outline edges near it (``_outside_segments_clear``). The others are cut
        into pieces whose cell bounds decide most of them; pieces they leave open lie in
        cells whose centre clearance is within 0.96 cell of the radius (the band) and
        are measured exactly against the outline edges listed for that cell. Outline
        distances are footprint distances for pieces outside the footprint, and no piece
        in a band cell touches the footprint when body_radius > 2 band
        (``_outline_decides``); otherwise, and for segments leaving the grid, the
        footprint BVH measures.
        """
        p0 = np.atleast_2d(np.asarray(p0, dtype=np.float64))[:, :2]
        p1 = np.atleast_2d(np.asarray(p1, dtype=np.float64))[:, :2]
        k = len(p0)
        if k == 0:
            return np.zeros(0, dtype=bool)
        if k <= _FEW_SEGMENTS:
            # a few segments from outside the footprint: the exact test costs what the
            # prefilter below would
            outside = self._bounds(p0)[0] > 0.0
            if outside.all():
                return self._outside_segments_clear(p0, p1)
        # points 8 cells apart find most crossing segments by their upper bounds alone (a
        # point near an obstacle)
        ok = ~self._sampled_blocked(p0, p1, 8.0 * self.cell)
        live = np.nonzero(ok)[0]
        # a start the grid bounds put outside the footprint lets the outline decide exactly
        outside = self._bounds(p0[live])[0] > 0.0
        ok[live[outside]] = self._outside_segments_clear(p0[live[outside]], p1[live[outside]])
        rest = live[~outside]
        if rest.size:
            ok[rest] = self._unsampled_segments_clear(p0[rest], p1[rest])
        return ok

    @cached_property
    def _edge_columns(self) -> tuple:
        """The outline edges as columns (ax, ay, bx, by) and their boxes (xmin, ymin, xmax, ymax),
        (E,) each: what the exact segment test reads for every query."""
        e = self.edges.reshape(-1, 4)
        ax, ay, bx, by = (np.ascontiguousarray(e[:, i]) for i in range(4))
        return ax, ay, bx, by, np.minimum(ax, bx), np.minimum(ay, by), np.maximum(ax, bx), np.maximum(ay, by)

    def _outside_segments_clear(self, p0, p1, radius: float | None = None) -> np.ndarray:
        """``segments_clear`` of segments whose start ``p0`` is known to lie outside the
        footprint, exactly, against the outline edges whose boxes come within body_radius
        of the segment's box.

        A segment that stays body_radius from the outline does not touch it, so it lies
        wholly outside the footprint (its start does) or wholly inside; outside the
        footprint the outline distance is the footprint distance (``_outline_edges``).
        ``radius`` (at least body_radius) instead of body_radius: True where the segment
        keeps that clearance; False also where a footprint of very many edges leaves it
        untold."""
        k = len(p0)
        if len(self.edges) == 0:
            return np.ones(k, dtype=bool)
        if k * len(self.edges) > _OUTLINE_BOX_TESTS:
            # a footprint of very many edges: the pieces' cell bounds and band lists scale better
            return self._unsampled_segments_clear(p0, p1) if radius is None else np.zeros(k, dtype=bool)
        r = self.body_radius if radius is None else float(radius)
        ax, ay, bx, by, exl, eyl, exh, eyh = self._edge_columns
        x0, y0, x1, y1 = p0[:, 0:1], p0[:, 1:2], p1[:, 0:1], p1[:, 1:2]
        near = ((exl <= np.maximum(x0, x1) + r) & (exh >= np.minimum(x0, x1) - r)
                & (eyl <= np.maximum(y0, y1) + r) & (eyh >= np.minimum(y0, y1) - r))
        si, ei = np.nonzero(near)
        if si.size == 0:
            return np.ones(k, dtype=bool)
        hit = _segments_within(p0[si, 0], p0[si, 1], p1[si, 0], p1[si, 1], ax[ei], ay[ei], bx[ei], by[ei],
                               r * (1.0 - 1e-9))
        ok = np.ones(k, dtype=bool)
        ok[si[hit]] = False
        return ok

    @cached_property
    def _edge_tiles(self) -> tuple:
        """The outline edges listed per square tile of ``_TILE`` metres over the grid, each in
        every tile its box comes within ``_TILE_PAD`` of: (corner, (tny, tnx), ptr, edge),
        CSR over flat tiles. Every edge within ``_TILE_PAD`` of a point is listed in the
        point's tile."""
        ax, ay, bx, by, exl, eyl, exh, eyh = self._edge_columns
        corner = self.origin - 0.5 * self.cell
        tnx, tny = (int(np.ceil(n * self.cell / _TILE)) for n in self.shape[::-1])
        x0 = np.maximum(np.floor((exl - _TILE_PAD - corner[0]) / _TILE), 0).astype(np.int64)
        x1 = np.minimum(np.floor((exh + _TILE_PAD - corner[0]) / _TILE), tnx - 1).astype(np.int64)
        y0 = np.maximum(np.floor((eyl - _TILE_PAD - corner[1]) / _TILE), 0).astype(np.int64)
        y1 = np.minimum(np.floor((eyh + _TILE_PAD - corner[1]) / _TILE), tny - 1).astype(np.int64)
        wx, wy = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
        edge, j = _expand(wx * wy)
        tile = (y0[edge] + j // wx[edge]) * tnx + x0[edge] + j % wx[edge]
        order = np.argsort(tile, kind="stable")
        ptr = np.zeros(tnx * tny + 1, dtype=np.int64)
        np.cumsum(np.bincount(tile, minlength=tnx * tny), out=ptr[1:])
        return corner, (tny, tnx), ptr, edge[order]

    def _clearance_within(self, points, lower, cap):
        """``closest(points, cap)`` of floor points whose clearance is at least ``lower``
        (``cap``: a number, or one per point).

        Points with ``lower`` > 0 lie outside the footprint, where the outline distance is
        the footprint distance: they are measured against the outline edges listed in their
        tile (``_edge_tiles``; when cap <= ``_TILE_PAD``) or else whose boxes come within
        cap of them, without the outline index's ring walk (far cheaper per point). The
        others go to ``closest``."""
        k = len(points)
        dist = np.full(k, np.inf)
        near = np.full((k, 2), np.nan)
        out = np.flatnonzero(lower > 0.0)
        rest = np.flatnonzero(~(lower > 0.0))
        cap = np.broadcast_to(np.asarray(cap, dtype=np.float64), (k,))
        if rest.size:       # rare: off the grid or near the footprint
            dist[rest], near[rest] = self.closest(points[rest], float(cap[rest].max()))
            beyond = rest[dist[rest] > cap[rest]]
            dist[beyond], near[beyond] = np.inf, np.nan
        if out.size == 0 or len(self.edges) == 0:
            return dist, near
        corner, (tny, tnx), ptr, tile_edge = self._edge_tiles
        q = points[out]
        tx, ty = (np.floor((q - corner) / _TILE).astype(np.int64)).T
        tiled = (tx >= 0) & (tx < tnx) & (ty >= 0) & (ty < tny) & (cap[out] <= _TILE_PAD)
        if tiled.any():
            i = out[tiled]
            t = ty[tiled] * tnx + tx[tiled]
            row, j = _expand(ptr[t + 1] - ptr[t])
            self._nearest_edges(points, cap, i, row, tile_edge[ptr[t][row] + j], dist, near)
        if not tiled.all():
            ax, ay, bx, by, exl, eyl, exh, eyh = self._edge_columns
            i = out[~tiled]
            px, py, c = points[i, 0:1], points[i, 1:2], cap[i, None]
            row, e = np.nonzero((exl <= px + c) & (exh >= px - c) & (eyl <= py + c) & (eyh >= py - c))
            self._nearest_edges(points, cap, i, row, e, dist, near)
        return dist, near

    def _nearest_edges(self, points, cap, idx, row, e, dist, near):
        """Write into ``dist`` and ``near`` the nearest of the outline edges ``e[m]`` to
        ``points[idx[row[m]]]`` (rows ascending), where it lies within that point's cap."""
        if row.size == 0:
            return
        ax, ay, bx, by = (c[e] for c in self._edge_columns[:4])
        px, py = points[idx, 0][row], points[idx, 1][row]
        ux, uy = bx - ax, by - ay
        den = ux * ux + uy * uy
        t = np.minimum(np.maximum(((px - ax) * ux + (py - ay) * uy) / np.where(den > 0.0, den, 1.0), 0.0), 1.0)
        nx_, ny_ = ax + t * ux, ay + t * uy
        d = np.sqrt((px - nx_) ** 2 + (py - ny_) ** 2)
        starts = np.flatnonzero(np.r_[True, row[1:] != row[:-1]])
        low = np.minimum.reduceat(d, starts)
        at = np.flatnonzero(d == np.repeat(low, np.diff(np.r_[starts, row.size])))
        first = at[np.r_[True, row[at][1:] != row[at][:-1]]]      # the first pair at its row's minimum
        first = first[d[first] <= cap[idx[row[first]]]]
        i = idx[row[first]]
        dist[i] = d[first]
        near[i, 0], near[i, 1] = nx_[first], ny_[first]

    def _unsampled_segments_clear(self, p0, p1) -> np.ndarray:
        """``segments_clear`` after the sampled pass, for segments from anywhere: pieces of
        2 cells find more crossings and clear every piece farther from the footprint than
        the grid's cap by its lower bound; the fine pass measures the pieces left open. A
        segment is clear when all its pieces are."""
        r = self.body_radius
        coarse = self._pieces(p0, p1, 2.0 * self.cell)
        seg = coarse["seg"]
        blocked = np.zeros(len(p0), dtype=bool)
        blocked[seg[coarse["ub"] < r]] = True
        open_ = np.nonzero((coarse["lb"] < r) & ~blocked[seg])[0]
        if open_.size:
            fine_ok = self._segments_clear_fine(coarse["a"][open_], coarse["b"][open_])
            blocked[seg[open_[~fine_ok]]] = True
        return ~blocked

    def _segments_clear_fine(self, p0, p1) -> np.ndarray:
        """``segments_clear`` of (short) segments on half-cell pieces: bounds, then band
        edges or the BVH."""
        k = len(p0)
        r = self.body_radius
        pc = self._pieces(p0, p1)
        seg, lb, ub, flat = pc["seg"], pc["lb"], pc["ub"], pc["flat"]
        blocked = np.zeros(k, dtype=bool)
        blocked[seg[ub < r]] = True
        outside = np.zeros(k, dtype=bool)
        outside[seg[flat < 0]] = True
        if not self._outline_decides:
            outside[:] = True
        open_ = (lb < r) & ~blocked[seg] & ~outside[seg]
        if open_.any():
            i = np.nonzero(open_)[0]
            blocked[seg[i[self._pieces_blocked(pc["a"][i], pc["b"][i], flat[i])]]] = True
        ok = ~blocked
        out = np.nonzero(outside & ~blocked)[0]
        if out.size:
            ok[out] = self.obstacles.segments_distance(_xyz(p0[out]), _xyz(p1[out]), r) >= r * (1.0 - 1e-9)
        return ok


def _footprint_pieces(tris: np.ndarray) -> tuple[np.ndarray, int]:
    """Footprint as pieces: filled triangles kept, zero-area ones turned into the
    distinct segments covering them (each one's longest edge).

    Returns (pieces (k, 3, 2), n_filled): the filled triangles come first; a segment
    piece is (a, b, b)."""
    if len(tris) == 0:
        return np.zeros((0, 3, 2)), 0
    e1x, e1y = tris[:, 1, 0] - tris[:, 0, 0], tris[:, 1, 1] - tris[:, 0, 1]
    e2x, e2y = tris[:, 2, 0] - tris[:, 0, 0], tris[:, 2, 1] - tris[:, 0, 1]
    area2 = np.abs(e1x * e2y - e1y * e2x)
    scale = np.maximum(e1x * e1x + e1y * e1y, e2x * e2x + e2y * e2y)
    filled = area2 > 1e-9 * np.maximum(scale, 1e-300)
    thin = tris[~filled]
    edges = np.stack([thin[:, [0, 1]], thin[:, [1, 2]], thin[:, [2, 0]]], axis=1)  # (t, 3, 2, 2)
    lens = np.linalg.norm(edges[:, :, 1] - edges[:, :, 0], axis=2)
    seg = edges[np.arange(len(thin)), np.argmax(lens, axis=1)] if len(thin) else np.zeros((0, 2, 2))
    flip = (seg[:, 0, 0] > seg[:, 1, 0]) | ((seg[:, 0, 0] == seg[:, 1, 0]) & (seg[:, 0, 1] > seg[:, 1, 1]))
    seg[flip] = seg[flip][:, ::-1]
    if len(seg):
        seg = np.unique(seg.reshape(-1, 4), axis=0).reshape(-1, 2, 2)
    return np.concatenate([tris[filled], seg[:, [0, 1, 1]]]), int(filled.sum())


def _split_segments(pieces: np.ndarray, n_filled: int, max_len: float) -> np.ndarray:
    """The pieces with segment pieces cut to at most ``max_len`` (small BVH leaf boxes)."""
    seg = pieces[n_filled:, :2]
    d = seg[:, 1] - seg[:, 0]
    n = np.maximum(np.ceil(np.linalg.norm(d, axis=1) / max_len).astype(np.int64), 1)
    sid, j = _expand(n)
    a = seg[sid, 0] + d[sid] * (j / n[sid])[:, None]
    b = seg[sid, 0] + d[sid] * ((j + 1) / n[sid])[:, None]
    return np.concatenate([pieces[:n_filled], np.stack([a, b, b], axis=1)])


def _outline_edges(pieces: np.ndarray, n_filled: int) -> np.ndarray:
    """(E, 2, 2) outline of the footprint: the edges of the filled pieces and the segment
    pieces, each distinct one once, except the edges shared by two filled pieces lying on
    opposite sides of them (and segments equal to such an edge).

    Such a shared edge is covered around each of its points, and so is a vertex all of
    whose edges are shared so: no point of it lies on the footprint's boundary, where
    the nearest footprint point of any point outside the footprint is. Distances to the
    outline are therefore exact distances to the footprint for points outside it.
    Edges are grouped by a hash of their end points' bits and a group is merged or
    culled only after checking that its members have identical end points; a shared
    edge whose two copies differ by round-off (clipping computes crossings from both
    sides) is merely kept twice.
    """
    filled = pieces[:n_filled]
    x = np.concatenate([filled[:, :, 0].reshape(-1), pieces[n_filled:, 0, 0]])
    y = np.concatenate([filled[:, :, 1].reshape(-1), pieces[n_filled:, 0, 1]])
    x2 = np.concatenate([np.roll(filled[:, :, 0], -1, axis=1).reshape(-1), pieces[n_filled:, 1, 0]])
    y2 = np.concatenate([np.roll(filled[:, :, 1], -1, axis=1).reshape(-1), pieces[n_filled:, 1, 1]])
    if len(x) == 0:
        return np.zeros((0, 2, 2))
    fx, fy = filled[:, :, 0], filled[:, :, 1]
    ccw = (fx[:, 1] - fx[:, 0]) * (fy[:, 2] - fy[:, 0]) - (fy[:, 1] - fy[:, 0]) * (fx[:, 2] - fx[:, 0]) > 0.0
    sided = np.r_[np.ones(3 * n_filled, bool), np.zeros(len(pieces) - n_filled, bool)]
    ccw = np.r_[np.repeat(ccw, 3), np.zeros(len(pieces) - n_filled, bool)]

    def vertex_hash(px, py):
        with np.errstate(over="ignore"):
            return px.view(np.uint64) * np.uint64(0x9E3779B97F4A7C15) ^ py.view(np.uint64)

    hu, hv = vertex_hash(x, y), vertex_hash(x2, y2)
    # each edge from its lower-hash end a to its higher b; a filled piece lies left of
    # its edges when counter-clockwise
    fwd = hu < hv
    with np.errstate(over="ignore"):
        key = np.minimum(hu, hv) * np.uint64(0xC2B2AE3D27D4EB4F) + np.maximum(hu, hv)
    order = np.argsort(key)
    key, fwd, proper, sided = key[order], fwd[order], (hu != hv)[order], sided[order]
    x, y, x2, y2 = x[order], y[order], x2[order], y2[order]
    ax, ay = np.where(fwd, x, x2), np.where(fwd, y, y2)
    bx, by = np.where(fwd, x2, x), np.where(fwd, y2, y)
    left = sided & (ccw[order] == fwd)
    right = sided & ~left
    start = np.r_[True, key[1:] != key[:-1]]
    group = np.cumsum(start) - 1
    head = np.nonzero(start)[0][group]
    same = proper & (ax == ax[head]) & (ay == ay[head]) & (bx == bx[head]) & (by == by[head])
    n = int(group[-1]) + 1
    trusted = np.bincount(group[~same], minlength=n) == 0
    interior = trusted & (np.bincount(group[left], minlength=n) > 0) & (np.bincount(group[right], minlength=n) > 0)
    # a trusted group is kept once; an untrusted one keeps every member
    keep = (start & ~interior[group]) | ~trusted[group]
    return np.stack([np.stack([ax[keep], ay[keep]], axis=1), np.stack([bx[keep], by[keep]], axis=1)], axis=1)


def _band(cell: float) -> float:
    """Half-width of the band: a piece of at most half a cell whose midpoint lies in a
    cell stays within half the cell's diagonal plus a quarter cell of its centre."""
    return cell * (np.sqrt(0.5) + 0.25) + 1e-9


def _point_segment_distance_2d(p, a, b):
    ab = b - a
    den = (ab * ab).sum(-1)
    t = np.clip(((p - a) * ab).sum(-1) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    d = p - (a + ab * t[..., None])
    return np.sqrt((d * d).sum(-1))


def _segment_segment_distance_2d(a, b, c, d):
    """Distance between floor segments a-b and c-d (0 where they cross)."""
    crossing, d2 = _segment_pairs(a[:, 0], a[:, 1], b[:, 0], b[:, 1], c[:, 0], c[:, 1], d[:, 0], d[:, 1])
    return np.where(crossing, 0.0, np.sqrt(d2))


def _segments_within(px, py, qx, qy, ax, ay, bx, by, r):
    """True where floor segments p-q and a-b come closer than ``r`` (or cross), on
    coordinate columns (elementwise)."""
    crossing, d2 = _segment_pairs(px, py, qx, qy, ax, ay, bx, by)
    return crossing | (d2 < r * r)


def _segment_pairs(px, py, qx, qy, ax, ay, bx, by):
    """Whether floor segments p-q and a-b cross, and the squared distance of their closest
    end-to-segment pair (their distance when they do not cross), on coordinate columns."""
    ux, uy, vx, vy = qx - px, qy - py, bx - ax, by - ay
    # sides of a, b against p-q and of p, q against a-b
    o1 = ux * (ay - py) - uy * (ax - px)
    o2 = ux * (by - py) - uy * (bx - px)
    o3 = vx * (py - ay) - vy * (px - ax)
    o4 = vx * (qy - ay) - vy * (qx - ax)
    # collinear pairs (all four zero) are left to the endpoint distances
    crossing = (o1 * o2 <= 0) & (o3 * o4 <= 0) & ~((o1 == 0) & (o2 == 0) & (o3 == 0) & (o4 == 0))
    # the four end-to-segment distances at once: p and q to a-b, a and b to p-q
    cat = np.concatenate
    wx, wy = cat([px - ax, qx - ax, ax - px, bx - px]), cat([py - ay, qy - ay, ay - py, by - py])
    dx, dy = cat([vx, vx, ux, ux]), cat([vy, vy, uy, uy])
    den = dx * dx + dy * dy
    t = np.minimum(np.maximum((wx * dx + wy * dy) / np.where(den > 0.0, den, 1.0), 0.0), 1.0)
    wx -= t * dx
    wy -= t * dy
    return crossing, (wx * wx + wy * wy).reshape(4, -1).min(axis=0)


def _cells_in_boxes(bmin, bmax, lo, h, shape, chunk_limit=2_000_000):
    """Yield (box index, flat cell index, iy, ix) for cell centres inside each box."""
    ny, nx = shape
    i0 = np.clip(np.ceil((bmin - lo) / h).astype(np.int64), 0, [nx, ny])
    i1 = np.clip(np.floor((bmax - lo) / h).astype(np.int64), -1, [nx - 1, ny - 1])
    wx = np.maximum(i1[:, 0] - i0[:, 0] + 1, 0)
    wy = np.maximum(i1[:, 1] - i0[:, 1] + 1, 0)
    count = wx * wy
    hit = np.nonzero(count)[0]
    count = count[hit]
    ends = np.cumsum(count)
    b0 = 0
    while b0 < len(count):
        base = ends[b0 - 1] if b0 else 0
        b1 = int(np.searchsorted(ends, base + chunk_limit, side="right"))
        b1 = max(b1, b0 + 1)
        c = count[b0:b1]
        box = np.repeat(hit[b0:b1], c)
        local = np.arange(box.size) - np.repeat(np.cumsum(c) - c, c)
        ix = i0[box, 0] + local % wx[box]
        iy = i0[box, 1] + local // wx[box]
        yield box, iy * nx + ix, iy, ix
        b0 = b1


def _segment_distance_xy(px, py, ax, ay, bx, by):
    """Distance from points to segments, on separate coordinate arrays (elementwise)."""
    dx, dy = bx - ax, by - ay
    den = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / np.where(den > 0.0, den, 1.0), 0.0, 1.0)
    ex, ey = px - ax - t * dx, py - ay - t * dy
    return np.sqrt(ex * ex + ey * ey)


def _expand(counts):
    """(owner, rank) of every item when row i has counts[i] items, rows in order."""
    owner = np.repeat(np.arange(len(counts)), counts)
    rank = np.arange(owner.size)
    rank -= (np.cumsum(counts) - counts)[owner]
    return owner, rank


class _OutlineIndex:
    """The outline edges bucketed in the cells of a raster padded by ``pad`` cells, and the
    exact Euclidean distance transform of those buckets.

    Edges are cut into pieces of at most a quarter cell; an edge is listed in the cell
    holding each piece's midpoint, so every point of it lies within ``eps`` (half a cell
    diagonal plus an eighth of a cell) of the centre of a cell listing it. For a cell
    centre p whose nearest listing cell is at distance D (the transform), every outline
    point is at least D - eps away; a point at distance d is listed by a cell within
    d + eps. So the edges of the cells in the ring D <= |offset| <= d_max + eps hold
    every edge within d_max of p, and that ring is a contiguous run of the offsets
    sorted by length.
    """

    #: The tables the queries read, built on the first query: a plan seldom asks (its exact
    #: clearances come from the band lists and ``NavGrid._edge_tiles``), and they cost a few
    #: ms per footprint, the first Plan's in Blender.
    _TABLES = ("_ends", "bucket_edge", "ptr", "listed", "dist2", "nearest", "off_r2", "off_flat")

    def __init__(self, edges, lo, shape, h, reach):
        pad = int(np.ceil(reach / h)) + 2
        self.edges, self.lo, self.h, self.pad, self.shape = edges, lo, h, pad, tuple(shape)
        # farthest distance answered: a ring runs to it plus eps plus a point's offset
        # from its cell centre (under 2 cells), and the padding must hold the ring
        self.reach = (pad - 2) * h
        self.wide = shape[1] + 2 * pad
        self.eps = h * (np.sqrt(0.5) + 0.125)

    def __getattr__(self, name):
        # only for attributes not set yet: the tables, before the first query
        if name not in _OutlineIndex._TABLES:
            raise AttributeError(name)
        self._build()
        return self.__dict__[name]

    def _build(self):
        edges, lo, h, pad = self.edges, self.lo, self.h, self.pad
        ny, nx = self.shape
        ends = [np.ascontiguousarray(edges[:, i, j]) for i in (0, 1) for j in (0, 1)]
        d = edges[:, 1] - edges[:, 0]
        n = np.maximum(np.ceil(np.linalg.norm(d, axis=1) / (0.25 * h)).astype(np.int64), 1)
        edge, j = _expand(n)
        mid = edges[edge, 0] + d[edge] * ((j + 0.5) / n[edge])[:, None]
        ij = np.floor((mid - lo) / h + 0.5).astype(np.int64) + pad
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < nx + 2 * pad) & (ij[:, 1] >= 0) & (ij[:, 1] < ny + 2 * pad)
        # pieces beyond the padding are farther than the caller's cap from every grid cell
        key = np.unique((ij[ok, 1] * self.wide + ij[ok, 0]) * len(edges) + edge[ok])
        bucket, bucket_edge = np.divmod(key, len(edges))
        size = (ny + 2 * pad) * self.wide
        ptr = np.zeros(size + 1, dtype=np.int64)
        np.cumsum(np.bincount(bucket, minlength=size), out=ptr[1:])
        listed = (ptr[1:] > ptr[:-1])
        empty = ~listed.reshape(ny + 2 * pad, self.wide)
        if empty.all():
            dist2 = np.full((ny, nx), np.iinfo(np.int64).max // 4)
            nearest = np.zeros((ny, nx), dtype=np.int64)
        else:
            ty, tx = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
            gy, gx = np.mgrid[pad:pad + ny, pad:pad + nx]
            ty, tx = ty[pad:pad + ny, pad:pad + nx], tx[pad:pad + ny, pad:pad + nx]
            dist2 = (ty - gy) ** 2 + (tx - gx) ** 2  # squared, in cells: exact
            nearest = ty * self.wide + tx
        r = pad
        oy, ox = np.mgrid[-r:r + 1, -r:r + 1]
        r2 = (oy * oy + ox * ox).ravel()
        order = np.argsort(r2, kind="stable")
        # set last, all at once (a query on another thread meanwhile builds its own copy)
        self.__dict__.update(_ends=ends, bucket_edge=bucket_edge, ptr=ptr, listed=listed, dist2=dist2,
                             nearest=nearest, off_r2=r2[order], off_flat=(oy.ravel() * self.wide + ox.ravel())[order])

    def measure(self, px, py, buckets):
        """Exact distances from points (px, py) to the edges listed in their cells
        ``buckets``: (point index, edge, distance), point-major."""
        first = self.ptr[buckets]
        row, j = _expand(self.ptr[buckets + 1] - first)
        edge = self.bucket_edge[first[row] + j]
        ax, ay, bx, by = (c[edge] for c in self._ends)
        return row, edge, _segment_distance_xy(px[row], py[row], ax, ay, bx, by)

    def near_edges(self, cells, points, within):
        """(row, edge, distance) for the listed edges that may lie within ``within[row]``
        of ``points[row]`` in grid cell ``cells[row]`` (all that do are among them),
        row-major. No listing cell is nearer the cell's centre than the transform says;
        the point's offset from that centre widens the ring's far end."""
        iy, ix = np.divmod(cells, self.dist2.shape[1])
        off = np.hypot(points[:, 0] - self.lo[0] - ix * self.h, points[:, 1] - self.lo[1] - iy * self.h)
        start = np.searchsorted(self.off_r2, self.dist2.reshape(-1)[cells], side="left")
        stop = np.searchsorted(self.off_r2, ((within + self.eps + off) / self.h) ** 2 + 1e-9, side="right")
        row, j = _expand(np.maximum(stop - start, 0))
        at = self.off_flat[start[row] + j]
        at += ((iy + self.pad) * self.wide + ix + self.pad)[row]
        hit = np.nonzero(self.listed[at])[0]
        row, at = row[hit], at[hit]
        sub, edge, d = self.measure(points[row, 0], points[row, 1], at)
        return row[sub], edge, d

    def distances(self, points, cells, cap):
        """(row, edge, distance) of candidate edges holding each point's exact nearest
        outline distance when that is <= cap (the edges of the nearest listing cell
        bound it and close the ring)."""
        row, _, d = self.measure(points[:, 0], points[:, 1], self.nearest.reshape(-1)[cells])
        return self.near_edges(cells, points, np.minimum(_row_min(row, d, len(points)), cap))

    def closest(self, points, cells, cap):
        """Exact distance to the outline and the nearest outline point, inf and nan
        beyond ``cap`` (<= reach)."""
        row, edge, d = self.distances(points, cells, cap)
        dist = np.full(len(points), np.inf)
        near = np.full((len(points), 2), np.nan)
        order = np.lexsort((d, row))
        first = order[np.r_[True, row[order][1:] != row[order][:-1]]] if order.size else order
        first = first[d[first] <= cap]
        r, e = row[first], self.edges[edge[first]]
        dist[r] = d[first]
        ab = e[:, 1] - e[:, 0]
        den = (ab * ab).sum(axis=1)
        t = np.clip(((points[r] - e[:, 0]) * ab).sum(axis=1) / np.where(den > 0.0, den, 1.0), 0.0, 1.0)
        near[r] = e[:, 0] + ab * t[:, None]
        return dist, near


def _row_min(row, values, n):
    """Per-row minimum of values grouped by ``row`` (sorted), inf for empty rows."""
    out = np.full(n, np.inf)
    if row.size:
        first = np.r_[0, np.nonzero(row[1:] != row[:-1])[0] + 1]
        out[row[first]] = np.minimum.reduceat(values, first)
    return out


def _in_triangles(px, py, tris):
    """Points (px, py) inside or on triangles tris (n, 3, 2) of either orientation."""
    ax, ay, bx, by, cx, cy = (tris[:, i, j] for i in range(3) for j in range(2))
    sgn = np.sign((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))

    def side(ux, uy, vx, vy):
        return sgn * ((vx - ux) * (py - uy) - (vy - uy) * (px - ux)) >= 0.0

    return side(ax, ay, bx, by) & side(bx, by, cx, cy) & side(cx, cy, ax, ay)


def _cover(filled, lo, h, shape):
    """Conservative coverage raster: (ptr, pieces) CSR over flat cells listing every filled
    piece that overlaps the cell's closed square, and the flat cells whose centres lie
    inside (or on) a filled piece.

    Candidates are the cells under each piece's bounding box, in bulk. A piece whose box
    meets one cell only lies in it; otherwise the separating axis test on the three edge
    normals (the box axes are the candidates' own) decides each pair exactly. Centres
    are tested against the pieces whose boxes hold them."""
    ny, nx = shape
    ptr = np.zeros(ny * nx + 1, dtype=np.int64)
    if len(filled) == 0:
        return ptr, np.zeros(0, np.int64), np.zeros(0, np.int64)
    half = 0.5 * h
    bmin = np.minimum(np.minimum(filled[:, 0], filled[:, 1]), filled[:, 2])
    bmax = np.maximum(np.maximum(filled[:, 0], filled[:, 1]), filled[:, 2])
    i0 = np.ceil((bmin - half - lo) / h).astype(np.int64)
    i1 = np.floor((bmax + half - lo) / h).astype(np.int64)
    single = ((i0[:, 0] == i1[:, 0]) & (i0[:, 1] == i1[:, 1]) & (i0[:, 0] >= 0) & (i0[:, 1] >= 0)
              & (i0[:, 0] < nx) & (i0[:, 1] < ny))
    one = np.nonzero(single)[0]
    cells, pieces = [i0[one, 1] * nx + i0[one, 0]], [one]
    many = np.nonzero(~single)[0]
    for t, flat, iy, ix in _cells_in_boxes(bmin[many] - half, bmax[many] + half, lo, h, shape):
        t = many[t]
        cx, cy = lo[0] + ix * h, lo[1] + iy * h
        tri = filled[t]
        overlap = np.ones(len(t), dtype=bool)
        for k in range(3):
            u, v, w = tri[:, k], tri[:, (k + 1) % 3], tri[:, (k + 2) % 3]
            nxk, nyk = u[:, 1] - v[:, 1], v[:, 0] - u[:, 0]
            eu = nxk * u[:, 0] + nyk * u[:, 1]
            ew = nxk * w[:, 0] + nyk * w[:, 1]
            sc = nxk * cx + nyk * cy
            rad = (np.abs(nxk) + np.abs(nyk)) * half
            overlap &= (sc + rad >= np.minimum(eu, ew)) & (sc - rad <= np.maximum(eu, ew))
        cells.append(flat[overlap])
        pieces.append(t[overlap])
    cells, pieces = np.concatenate(cells), np.concatenate(pieces)
    order = np.argsort(cells, kind="stable")
    cells, pieces = cells[order], pieces[order]
    np.cumsum(np.bincount(cells, minlength=ny * nx), out=ptr[1:])
    iy, ix = np.divmod(cells, nx)
    px, py = lo[0] + ix * h, lo[1] + iy * h
    held = np.nonzero((bmin[pieces, 0] <= px) & (px <= bmax[pieces, 0])
                      & (bmin[pieces, 1] <= py) & (py <= bmax[pieces, 1]))[0]
    inside = cells[held[_in_triangles(px[held], py[held], filled[pieces[held]])]]
    return ptr, pieces, np.unique(inside)


def _edge_cells(edges, lo, h, shape, cap):
    """(flat cell, edge, distance) for every grid centre within ``cap`` of an outline edge
    (a centre on the border of two of the edge's slabs may come twice).

    Each edge is measured against the centres of a few boxes: its span along its major
    axis grown by ``cap`` at both ends, cut into slabs of at most ``cap``; across, a slab
    holds the edge's line within ``cap / cos(angle to the major axis)`` (every point
    within ``cap`` of the edge is that close to its line), so an axis-aligned wall
    measures little more than the centres within ``cap`` of it."""
    a, d = edges[:, 0], edges[:, 1] - edges[:, 0]
    major = (np.abs(d[:, 1]) > np.abs(d[:, 0])).astype(np.int64)
    rows = np.arange(len(edges))
    du, dv = d[rows, major], d[rows, 1 - major]
    au, av = a[rows, major], a[rows, 1 - major]
    flat_edge = du == 0.0                       # a point: both components zero
    slope = np.where(flat_edge, 0.0, dv / np.where(flat_edge, 1.0, du))
    half = cap * np.sqrt(1.0 + slope * slope) * (1.0 + 1e-9) + 1e-12
    grow = cap * (1.0 + 1e-9) + 1e-12
    u0, u1 = np.minimum(au, au + du) - grow, np.maximum(au, au + du) + grow
    n = np.maximum(np.ceil((u1 - u0) / cap).astype(np.int64), 1)
    owner, j = _expand(n)
    width = (u1 - u0)[owner] / n[owner]
    s0 = u0[owner] + j * width
    s1 = np.where(j + 1 == n[owner], u1[owner], u0[owner] + (j + 1) * width)  # the next one's s0: no gap
    v0 = av[owner] + (s0 - au[owner]) * slope[owner]
    v1 = av[owner] + (s1 - au[owner]) * slope[owner]
    vlo, vhi = np.minimum(v0, v1) - half[owner], np.maximum(v0, v1) + half[owner]
    on_y = major[owner] == 1
    bmin = np.stack([np.where(on_y, vlo, s0), np.where(on_y, s0, vlo)], axis=1)
    bmax = np.stack([np.where(on_y, vhi, s1), np.where(on_y, s1, vhi)], axis=1)
    ends = [np.ascontiguousarray(edges[:, i, k]) for i in (0, 1) for k in (0, 1)]
    cells, which, dist = [], [], []
    for box, flat, iy, ix in _cells_in_boxes(bmin, bmax, lo, h, shape):
        e = owner[box]
        ax, ay, bx, by = (c[e] for c in ends)
        dd = _segment_distance_xy(lo[0] + ix * h, lo[1] + iy * h, ax, ay, bx, by)
        near = np.nonzero(dd <= cap)[0]
        cells.append(flat[near])
        which.append(e[near])
        dist.append(dd[near])
    if not cells:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(cells), np.concatenate(which), np.concatenate(dist)


class _Footprint:
    """What a grid's build derives from the footprint and the rectangle alone, for every
    body radius whose field cap is at most ``cap``: the pieces, the coverage raster, the
    outline and its index, and the exact distance field up to ``cap`` with the (cell,
    edge, distance) pairs it came from.  The pipeline's tracking margins build grids of
    several radii over one footprint; each reads this instead of measuring again."""

    def __init__(self, tris, lo, shape, h, cap):
        ny, nx = shape
        self.lo, self.shape, self.h, self.cap = lo, shape, h, cap
        self.pieces, self.n_filled = _footprint_pieces(tris)
        self.cover_ptr, self.cover_pieces, self.covered = _cover(self.pieces[:self.n_filled], lo, h, shape)
        self.edges = _outline_edges(self.pieces, self.n_filled)
        self.index = _OutlineIndex(self.edges, lo, shape, h, _index_reach(cap)) if len(self.edges) else None
        self.field = np.full(ny * nx, np.inf)
        if self.index is not None:
            self.pair_cell, self.pair_edge, self.pair_dist = _edge_cells(self.edges, lo, h, shape, cap)
            np.minimum.at(self.field, self.pair_cell, self.pair_dist)
        self.field[self.covered] = 0.0

    def serves(self, cap) -> bool:
        """True when a grid with field cap ``cap`` reads exactly what its own build would."""
        return cap <= self.cap and _index_reach(cap) == _index_reach(self.cap)


def _index_reach(cap):
    """How far the outline index answers: the field's cap, and at least a metre for queries."""
    return max(cap, 1.0)


def _distance_field(footprint, cap, body_radius, band):
    """Exact distance from every cell centre to the footprint, inf beyond ``cap`` (<=
    ``footprint.cap``), and as CSR over flat cells (ptr, edge indices) the edges within
    ``body_radius + band`` of each band cell's centre (band cells: centre clearance in
    [body_radius - band, body_radius + band); ``band`` is below ``cap - body_radius``).

    Centres inside a filled piece (among those the coverage raster lists for the cell)
    get 0; every other centre's distance is its distance to the outline
    (``_outline_edges``): the least over the edges within the cap of it, which every edge
    finds in the cells around it (``_edge_cells``: the cost is the outline's length times
    the cap, not the grid's area).  A value between ``cap`` and the footprint's cap is
    above ``body_radius + band``, so it never lists band edges.
    """
    ny, nx = footprint.shape
    field = footprint.field.copy()
    field[field > cap] = np.inf
    band_ptr = np.zeros(ny * nx + 1, dtype=np.int64)
    band_edges = np.zeros(0, np.int64)
    if footprint.index is not None:
        reach = body_radius + band
        cell, edge, d = footprint.pair_cell, footprint.pair_edge, footprint.pair_dist
        value = footprint.field[cell]
        listed = (value >= body_radius - band) & (value < reach) & (d <= reach)
        n_edges = len(footprint.edges)
        key = np.unique(cell[listed] * n_edges + edge[listed])
        cell, band_edges = np.divmod(key, n_edges)
        np.cumsum(np.bincount(cell, minlength=ny * nx), out=band_ptr[1:])
    return field.reshape(ny, nx), band_ptr, band_edges


def build_nav_grid(obstacles_2d, lo, hi, body_radius: float = 0.25, cell: float = 0.05,
                   shared: dict | None = None) -> NavGrid:
    """Clearance grid over the rectangle [lo, hi] for footprint triangles (k, 3, 2).

    ``shared``: a dict kept with the footprint (``nav_grid_for_scene``: the scene's
    geometry cache) in which the radius-independent part of the build is kept and read
    back by the next grid of the same footprint, rectangle and cell with no larger cap (a
    smaller radius: the pipeline's next tracking margin).  The grid is the same either way."""
    if not body_radius > 0.0 or not cell > 0.0:
        raise ValueError("body_radius and cell must be positive")
    tris = np.asarray(obstacles_2d, dtype=np.float64).reshape(-1, 3, 2)
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    nx = max(int(np.ceil((hi[0] - lo[0]) / cell)) + 1, 1)
    ny = max(int(np.ceil((hi[1] - lo[1]) / cell)) + 1, 1)
    need = body_radius + cell**2 / (4.0 * body_radius)
    cap = need + 2.0 * cell
    if shared is None:
        fp = _Footprint(tris, lo, (ny, nx), cell, cap)
    else:
        key = hashlib.blake2b(b"".join(np.ascontiguousarray(a).tobytes() for a in (
            tris, lo, np.array([nx, ny, cell]))), digest_size=16).digest()
        fp = shared.get(key)
        if fp is None or not fp.serves(cap):
            fp = _Footprint(tris, lo, (ny, nx), cell, cap)
            shared.clear()            # one rectangle at a time: the scene's current task
            shared[key] = fp
    pieces, n_filled = fp.pieces, fp.n_filled
    cover_ptr, cover_pieces, edges, outline = fp.cover_ptr, fp.cover_pieces, fp.edges, fp.index
    # Segment checks measure exactly only in the band of cells whose centre clearance
    # is within `band` of the radius (NavGrid._pieces: a piece's farthest point is
    # at most half a cell diagonal plus a quarter cell from its cell centre); they
    # need the outline edges that close to the centre.
    clearance, band_ptr, band_edges = _distance_field(fp, cap, body_radius, _band(cell))
    free = clearance >= need
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), dtype=int))
    node_of = np.full((ny, nx), -1, dtype=np.int64)
    node_cells = np.argwhere(free)
    node_of[free] = np.arange(len(node_cells))
    # 2x2 blocks for the distance field: all cells of a block are 8-adjacent, so
    # block connectivity equals cell connectivity, with a quarter of the nodes
    ncx = (nx + 1) // 2
    block = (node_cells[:, 0] // 2) * ncx + node_cells[:, 1] // 2
    held = np.zeros(((ny + 1) // 2) * ncx, dtype=bool)
    held[block] = True
    ublock = np.nonzero(held)[0]
    coarse_of_node = (np.cumsum(held) - 1)[block]
    nb = max(len(ublock), 1)
    cx, cy = (ublock % ncx) * 2 + 0.5, (ublock // ncx) * 2 + 0.5
    coarse_centers = lo + np.stack([cx, cy], axis=1) * cell
    coarse_cell = np.full((ny, nx), -1, dtype=np.int64)
    coarse_cell[free] = coarse_of_node
    # The 8-connected steps between free cells of two blocks, each undirected step once per
    # direction by source node, then all reversed: (fine from, fine to, block from, block
    # to, slot).  A block's 8 neighbours are slots ordered as their block indices are; the
    # block step follows from the source cell's parity.
    steps = []
    iy, ix = np.arange(ny), np.arange(nx)
    for dy, dx in _NEIGHBOURS:
        x0, x1 = max(0, -dx), nx - max(0, dx)
        src, dst = node_of[:ny - dy, x0:x1], node_of[dy:, x0 + dx:x1 + dx]
        bu, bv = coarse_cell[:ny - dy, x0:x1], coarse_cell[dy:, x0 + dx:x1 + dx]
        cross = (src >= 0) & (dst >= 0) & (bu != bv)
        dby = (iy[:ny - dy] + dy) // 2 - iy[:ny - dy] // 2
        dbx = (ix[x0:x1] + dx) // 2 - ix[x0:x1] // 2
        code = np.broadcast_to((dby[:, None] + 1) * 3 + dbx[None, :] + 1, cross.shape)[cross]
        steps.append((src[cross], dst[cross], bu[cross], bv[cross], code))
    steps += [(v, u, cv, cu, 8 - code) for u, v, cu, cv, code in steps]
    rows, cols, cu, cv, code = (np.concatenate(part) for part in zip(*steps))
    # one fine step per adjacent block pair, its first: paths are read back on the fine cells
    first = np.full(nb * 9, len(rows), dtype=np.int64)
    np.minimum.at(first, cu * 9 + code, np.arange(len(rows)))
    first = first[first < len(rows)]
    cu, cv = cu[first], cv[first]
    pair = cu * nb + cv
    pair_cells = np.stack([rows[first], cols[first]], axis=1)
    # lengths as norm() sums them (x*x + y*y), bit for bit
    ex, ey = coarse_centers[cu, 0] - coarse_centers[cv, 0], coarse_centers[cu, 1] - coarse_centers[cv, 1]
    coarse_graph = csr_matrix((np.sqrt(ex * ex + ey * ey), (cu, cv)), shape=(len(ublock), len(ublock)))
    node_xy = lo + node_cells[:, ::-1] * cell
    ex, ey = node_xy[:, 0] - coarse_centers[coarse_of_node, 0], node_xy[:, 1] - coarse_centers[coarse_of_node, 1]
    coarse_offset = np.sqrt(ex * ex + ey * ey)
    return NavGrid(
        origin=lo.copy(),
        cell=float(cell),
        shape=(ny, nx),
        body_radius=float(body_radius),
        clearance=clearance,
        clearance_cap=float(cap),
        free=free,
        labels=labels,
        pieces=pieces,
        n_filled=n_filled,
        cover_ptr=cover_ptr,
        cover_pieces=cover_pieces,
        outline=outline,
        node_of=node_of,
        node_cells=node_cells,
        coarse_of_node=coarse_of_node,
        coarse_centers=coarse_centers,
        coarse_graph=coarse_graph,
        coarse_offset=coarse_offset,
        coarse_pair_key=pair,
        coarse_pair_cells=pair_cells,
        edges=edges,
        band_ptr=band_ptr,
        band_edges=band_edges,
    )


def nav_grid_for_scene(
    scene,
    body_radius: float = 0.25,
    cell: float = 0.05,
    step_height: float = 0.05,
    height: float = 1.8,
    margin: float = 0.6,
) -> NavGrid:
    """NavGrid over the scene's floor bounding box grown by ``margin`` metres."""
    lo, hi = scene.bounds_xy()
    shared = scene.geometry_cache.setdefault(("nav_footprint", float(step_height), float(height)), {})
    return build_nav_grid(
        scene.walk_obstacles_2d(step_height, height), lo - margin, hi + margin, body_radius, cell, shared
    )


@lru_cache(maxsize=None)
def _square_offsets(radius_cells: int) -> np.ndarray:
    """(m, 2) int (dy, dx) of the cells within ``radius_cells`` along both axes, row-major."""
    off = np.arange(-radius_cells, radius_cells + 1)
    oy, ox = np.meshgrid(off, off, indexing="ij")
    out = np.stack([oy.ravel(), ox.ravel()], axis=1)
    out.flags.writeable = False
    return out


def _connect(grid: NavGrid, points: np.ndarray, radius_cells: int, dist: np.ndarray | None, lower=None):
    """For each point, the best grid node within ``radius_cells`` joined by a clear segment.

    Cost is |point - centre| plus ``dist[node]`` when given. ``lower``: the points' lower
    clearance bounds (``NavGrid._bounds``) when the caller has them. Returns (node, cost,
    had_free_cell): node -1 where no clear connection exists.
    """
    k = len(points)
    base = grid.cell_of(points)
    cells = base[:, None, :] + _square_offsets(radius_cells)[None]  # (k, m, 2)
    m = cells.shape[1]
    flat = cells.reshape(-1, 2)
    inside = grid.inside(flat)
    node = np.full(len(flat), -1, dtype=np.int64)
    node[inside] = grid.node_of[flat[inside, 0], flat[inside, 1]]
    owner = np.repeat(np.arange(k), m)
    cen = grid.centers(flat[:, 0], flat[:, 1])
    cost_geo = np.linalg.norm(cen - points[owner], axis=1)
    cost = cost_geo
    usable = node >= 0
    had_free = np.zeros(k, dtype=bool)
    had_free[owner[usable]] = True
    if dist is not None:
        usable &= np.isfinite(dist[np.maximum(node, 0)])
        cost = cost + np.where(usable, dist[np.maximum(node, 0)], 0.0)
    idx = np.nonzero(usable)[0]
    best_node = np.full(k, -1, dtype=np.int64)
    best_cost = np.full(k, np.inf)
    if idx.size == 0:
        return best_node, best_cost, had_free
    # Clearance is 1-Lipschitz: along a segment from the point to a centre it is at least
    # the larger of (the point's lower bound - distance from it) and (the centre's exact
    # value - distance from that). Where that keeps body_radius the segment is clear;
    # the others are checked exactly, and only while they are a point's cheapest option.
    lb_point = (grid._bounds(points)[0] if lower is None else lower)[owner[idx]]
    at_centre = np.minimum(grid.clearance[flat[idx, 0], flat[idx, 1]], grid.clearance_cap)
    length = cost_geo[idx]
    s = np.clip(0.5 * (lb_point - at_centre + length), 0.0, length)
    sure = np.zeros(k * m, dtype=bool)
    sure[idx] = np.maximum(lb_point - s, at_centre - length + s) >= grid.body_radius
    choice = np.full(k * m, np.inf)
    choice[idx] = cost[idx]
    # a point whose lower bound is positive lies outside the footprint: the outline decides
    # its segments exactly (``segments_clear`` would find that bound again)
    outside = np.zeros(k * m, dtype=bool)
    outside[idx] = lb_point > 0.0
    rows = np.arange(k)
    while True:
        pick = rows * m + np.argmin(choice.reshape(k, m), axis=1)   # the first on a tie
        check = pick[np.isfinite(choice[pick]) & ~sure[pick]]
        if check.size == 0:
            break
        if outside[check].all():
            clear = grid._outside_segments_clear(points[owner[check]], cen[check])
        else:
            clear = grid.segments_clear(points[owner[check]], cen[check])
        sure[check[clear]] = True
        choice[check[~clear]] = np.inf
    best_cost = choice[pick]
    found = np.isfinite(best_cost)
    best_node[found] = node[pick[found]]
    return best_node, best_cost, had_free


@dataclass(frozen=True, eq=False)
class ReachField:
    grid: NavGrid
    start: np.ndarray  # (2,)
    ok: bool
    reason: str
    start_node: int
    dist: np.ndarray  # (N,) metres from the start (block-graph estimate), inf where unreachable
    block_pred: np.ndarray  # (Nc,) previous block on the shortest block path, < 0 at the start

    def query(self, points, clear=None) -> Reachability:
        """Reachability and path length (grid-metric estimate) of every goal at once.

        ``clear``: ``grid.points_clear(points)`` when the caller has it (placement tests
        every stance's body before it asks), else it is tested here."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))[:, :2]
        k = len(pts)
        grid = self.grid
        if not self.ok:
            return Reachability(np.zeros(k, bool), np.full(k, np.inf), (self.reason,) * k, np.full(k, -1))
        reasons = [""] * k
        lb, ub = grid._bounds(pts)
        clear = grid._points_clear_within(pts, lb, ub) if clear is None else np.asarray(clear, dtype=bool)
        inside = grid.inside(grid.cell_of(pts))
        node, cost, had_free = _connect(grid, pts, 1, self.dist, lb)
        retry = np.nonzero(node < 0)[0]
        if retry.size:
            n2, c2, f2 = _connect(grid, pts[retry], 2, self.dist, lb[retry])
            node[retry], cost[retry], had_free[retry] = n2, c2, f2 | had_free[retry]
        bad = inside & ~clear
        exact = np.full(k, np.inf)
        if bad.any():
            exact[bad] = grid.point_clearance(pts[bad], grid.body_radius)
        reachable = inside & clear & (node >= 0)
        for i in np.flatnonzero(~reachable).tolist():
            if not inside[i]:
                reasons[i] = "outside the navigation area"
            elif not clear[i]:
                c = exact[i]
                reasons[i] = f"too close to a walking obstacle (clearance {c:.2f} m < body radius {grid.body_radius:.2f} m)"
            else:
                reasons[i] = "not connected to the start with enough clearance" if had_free[i] else "no free space with enough clearance around it"
        length = np.where(reachable, cost, np.inf)
        node = np.where(reachable, node, -1)
        return Reachability(reachable, length, tuple(reasons), node)

    def path_to(self, goal) -> PathResult:
        """Any-angle polyline from the start to ``goal`` with exact clearance checks."""
        smooth, reason = self._polyline_to(goal)
        if smooth is None:
            return PathResult(False, reason, np.zeros((0, 2)), np.inf)
        seg = np.diff(smooth, axis=0)
        length = float(np.linalg.norm(seg, axis=1).sum())
        return PathResult(True, "", smooth, length, self.grid)

    def _polyline_to(self, goal, straight_known_blocked=False):
        """(points, "") of ``path_to``, without measuring its clearance; (None, reason)
        when the goal is unreachable.  ``straight_known_blocked``: the caller has found the
        straight segment from the start to the goal blocked."""
        g = np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
        reach = self.query(g[None])
        if not reach.reachable[0]:
            return None, reach.reason[0]
        grid = self.grid
        # The string pull tests the goal from the start first, exactly so (the start and the
        # goal lie outside the footprint): when that segment is clear it is the whole path,
        # and the block path need not be read back.
        if not straight_known_blocked and grid._outside_segments_clear(self.start[None], g[None])[0]:
            return np.array([self.start, g]), ""
        goal_node = int(reach.node[0])
        pred = self.block_pred
        b = int(grid.coarse_of_node[goal_node])
        blocks = [b]
        while (b := pred.item(b)) >= 0:
            blocks.append(b)
        blocks = np.array(blocks[::-1])
        # start cell, then per block step the fine step joining the two blocks, then
        # the goal cell: consecutive cells share a block or a step, so they are adjacent
        nb = max(len(grid.coarse_centers), 1)
        steps = grid.coarse_pair_cells[np.searchsorted(grid.coarse_pair_key, blocks[:-1] * nb + blocks[1:])]
        chain = np.r_[self.start_node, steps.reshape(-1), goal_node]
        chain = chain[np.r_[True, chain[1:] != chain[:-1]]]
        cells = grid.node_cells[chain]
        pts = np.concatenate([self.start[None], grid.centers(cells[:, 0], cells[:, 1]), g[None]])
        return _string_pull(self.grid, pts), ""


def _string_pull(grid: NavGrid, pts: np.ndarray, stride: int = 6) -> np.ndarray:
    """Greedy farthest-visible shortcutting; every accepted segment is checked exactly.

    Shortcut targets are the grid path's turning points, every ``stride``-th point
    and the goal, tested from the current point farthest first, in batches that
    double in size, until one is clear; the next raw point is always a valid fallback
    because adjacent free cell centres are joined by clear steps. The result is the
    farthest clear target from each point, whatever prefilter removes blocked ones.
    """
    n = len(pts)
    if n <= 2:
        return pts.copy()
    d = np.diff(pts, axis=0)
    turn = np.nonzero(np.abs(d[1:, 0] * d[:-1, 1] - d[1:, 1] * d[:-1, 0]) > 1e-12)[0] + 1
    cand = np.unique(np.concatenate([turn, np.arange(0, n, stride), [1, n - 1]]))
    keep = [0]
    a = 0
    while a < n - 1:
        js = cand[cand > a]
        if js.size > 4:
            # the sampled pass of segments_clear rejects most blocked shortcuts at once
            js = js[~grid._sampled_blocked(np.repeat(pts[a][None], len(js), axis=0), pts[js], 8.0 * grid.cell)]
        # a few are tested at once (one exact test costs about what one prefilter does)
        hi, reach = len(js), a + 1
        size = 1 if hi > 4 else hi
        while hi > 0:
            lo = max(hi - size, 0)
            # every point lies outside the footprint: the start and goal are clear, the rest free centres
            ok = grid._outside_segments_clear(np.repeat(pts[a][None], hi - lo, axis=0), pts[js[lo:hi]])
            if ok.any():
                reach = int(js[lo + np.nonzero(ok)[0][-1]])
                break
            hi, size = lo, 2 * size
        a = reach
        keep.append(a)
    return pts[np.array(keep)]


def reach_from(grid: NavGrid, start) -> ReachField:
    """One Dijkstra from ``start``: the field answering all reachability queries."""
    s = np.asarray(start, dtype=np.float64).reshape(-1)[:2]

    def failed(reason):
        return ReachField(grid, s, False, reason, start_node=-1, dist=np.full(len(grid.node_cells), np.inf),
                          block_pred=np.full(len(grid.coarse_centers), -9999))

    cells = grid.cell_of(s[None])
    if not grid.inside(cells)[0]:
        return failed("start position is outside the navigation area")
    lb, ub = grid._bounds(s[None])
    if not grid._points_clear_within(s[None], lb, ub)[0]:
        c = float(grid.point_clearance(s[None], grid.body_radius)[0])
        return failed(f"start position is in collision (clearance {c:.2f} m < body radius {grid.body_radius:.2f} m)")
    node, cost, _ = _connect(grid, s[None], 3, None, lb)
    if node[0] < 0:
        return failed("start position has no free space with enough clearance around it")
    sn = int(node[0])
    cs = int(grid.coarse_of_node[sn])
    cdist, block_pred = dijkstra(grid.coarse_graph, directed=True, indices=cs, return_predecessors=True)
    # cell -> its block centre -> blocks -> start block centre -> start cell -> start
    dist = cdist[grid.coarse_of_node] + grid.coarse_offset + float(grid.coarse_offset[sn]) + cost[0]
    dist[sn] = cost[0]
    return ReachField(grid, s, True, "", sn, dist, block_pred)


def plan_path(grid: NavGrid, start, goal) -> PathResult:
    """Shortest clearance-keeping any-angle path; a result with a reason if none."""
    field = reach_from(grid, start)
    if not field.ok:
        return PathResult(False, field.reason, np.zeros((0, 2)), np.inf)
    return field.path_to(goal)


def _replanned(grid: NavGrid, start, goal, field: ReachField | None = None):
    """The points of ``plan_path(grid, start, goal)`` (read from ``field`` when given: the
    field from ``start``), None when there is no path. Re-plans inside a path need no
    clearance measure of their own."""
    start = np.asarray(start, dtype=np.float64).reshape(-1)[:2]
    goal = np.asarray(goal, dtype=np.float64).reshape(-1)[:2]
    # The string pull tries the goal first: when the straight segment is clear, that
    # segment is the plan, and no field is needed for it.
    if grid.segments_clear(start[None], goal[None])[0]:
        return np.array([start, goal])
    field = reach_from(grid, start) if field is None else field
    return field._polyline_to(goal, straight_known_blocked=True)[0] if field.ok else None


def straighten_narrow_passages(grid: NavGrid, path: PathResult, narrow: float = 0.12,
                               runs=(1.4, 1.0, 0.7, 0.4), field: ReachField | None = None) -> PathResult:
    """A walkable version of ``path``: cross every narrow passage straight through.

    Any-angle paths turn on the corners of a gap; a walking body cannot turn
    that sharply at walking speed and clips the wall.  Where the path's
    clearance drops below ``body_radius + narrow``, the passage's axis is taken
    across the direction to the nearest obstacle, and the path is re-planned to
    run along that axis for ``run`` metres before and after the narrowest point
    (the longest of ``runs`` that stays clear).  Unchanged where nothing is narrow
    or no straight crossing fits.

    ``field``: the ``ReachField`` that ``path`` was read from (optional). The re-plan
    from the path's start then reuses it instead of building the same field again;
    the result is the same either way.
    """
    if not path.ok or len(path.points) < 2:
        return path
    pts = path.points
    thr = grid.body_radius + narrow
    # A path keeping more than thr from the footprint all along crosses no narrow passage:
    # one exact test per segment says so (the samples below would each measure it).
    if grid._outside_segments_clear(pts[:-1], pts[1:], radius=thr * (1.0 + 1e-6)).all():
        return path
    seg = np.diff(pts, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    s = np.concatenate([[0.0], np.cumsum(lengths)])
    samples = np.arange(0.0, s[-1], 0.05)
    idx = np.clip(np.searchsorted(s, samples, side="right") - 1, 0, len(seg) - 1)
    xy = pts[idx] + ((samples - s[idx]) / np.maximum(lengths[idx], 1e-12))[:, None] * seg[idx]
    # Samples whose grid lower bound reaches thr are wide; the others are measured: exact
    # clearance (beyond the cap it reads inf: whether it is below is exact) and nearest
    # footprint point. The grid's cap lies below thr, so its bounds alone rarely decide.
    lb, ub = grid._bounds(xy)
    look = np.flatnonzero(lb < thr)
    if look.size == 0:
        return path
    dist, nearest = grid._clearance_within(xy[look], lb[look], thr)
    tight = ub < thr
    tight[look] |= dist < thr
    if not tight.any():
        return path
    # Four probes half a cell around every tight sample of a stretch the loop below may
    # cross (beyond the cap they read inf): the samples' own clearance less the probe
    # offset bounds theirs from below.
    edge = np.diff(np.r_[0, tight.astype(np.int8), 0])
    first, last = np.flatnonzero(edge > 0), np.flatnonzero(edge < 0) - 1
    if runs:
        # (as the loop's first test: last_s only grows from 0)
        keep = (samples[last] - runs[0] > 0.0) & (samples[first] + min(runs) < s[-1])
        at = np.concatenate([np.arange(a, b + 1) for a, b in zip(first[keep], last[keep])] or [np.zeros(0, np.int64)])
    else:
        at = np.zeros(0, np.int64)
    grad_at = np.full(len(xy), np.inf)
    near_at = np.full((len(xy), 2), np.nan)
    if at.size:
        h = 0.5 * grid.cell
        on = np.searchsorted(look, at)
        probes = np.concatenate([xy[at] + [h, 0], xy[at] - [h, 0], xy[at] + [0, h], xy[at] - [0, h]])
        # (a probe is at most h farther from the footprint than its sample: no need to look
        # farther for it)
        c4 = grid._clearance_within(probes, np.tile(dist[on] - h, 4), np.tile(
            np.minimum(dist[on] + h + 1e-9, grid.body_radius + 4 * narrow), 4))[0].reshape(4, -1)
        with np.errstate(invalid="ignore"):     # inf - inf where probes are beyond the cap
            grad = np.hypot(c4[0] - c4[1], c4[2] - c4[3]) / (2 * h)
        grad_at[at] = np.where(np.isfinite(grad), grad, np.inf)
        near_at[at] = nearest[on]
    # The narrowest sample of each tight stretch.
    out_pts = [pts[0]]
    last_s = 0.0
    k = 0
    changed = False
    while k < len(samples):
        if not tight[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(samples) and tight[j + 1]:
            j += 1
        if not runs or samples[j] - runs[0] <= last_s or samples[k] + min(runs) >= s[-1]:
            # every saddle of this stretch would be passed over below (its longest run
            # reaches back into the last crossing, or its shortest beyond the goal)
            k = j + 1
            continue
        # The passage's middle is a saddle of the clearance field (obstacles on both sides,
        # gradient ~ 0), unlike the corners the any-angle path hugs on the way in and out.
        m = k + int(np.argmin(grad_at[k:j + 1]))
        k = j + 1
        p = xy[m]
        # p is tight: its nearest footprint point lies within body_radius + narrow
        n = p - near_at[m]
        if not np.linalg.norm(n) >= 1e-6:
            continue
        axis = np.array([-n[1], n[0]]) / np.linalg.norm(n)
        travel = xy[min(m + 1, len(xy) - 1)] - xy[max(m - 1, 0)]
        if np.dot(axis, travel) < 0:
            axis = -axis
        # The longest run that stays clear, all runs checked at once; a run reaching back
        # into the last crossing (and every run after it) needs no check: it is passed over.
        stop = next((i for i, run in enumerate(runs) if samples[m] - run <= last_s), len(runs))
        if stop == 0:
            continue
        run_len = np.asarray(runs[:stop], dtype=np.float64)[:, None]
        ends = np.concatenate([p - run_len * axis, p + run_len * axis])
        # each segment from p to an end is tested from its end, which must be clear, so
        # outside the footprint: the outline decides it
        fits = grid.points_clear(ends) & grid._outside_segments_clear(ends, np.repeat(p[None], len(ends), axis=0))
        fits = fits[:stop] & fits[stop:]
        if not fits.any():
            continue
        run = runs[int(np.argmax(fits))]
        a, b = p - run * axis, p + run * axis
        if samples[m] + run >= s[-1]:
            continue
        reuse = not changed and field is not None and np.array_equal(field.start, pts[0])
        before = _replanned(grid, out_pts[-1], a, field if reuse else None)
        if before is None:
            continue
        out_pts = out_pts[:-1] + list(before) + [p, b]
        last_s = samples[m] + run
        changed = True
    if not changed:
        return path
    after = _replanned(grid, out_pts[-1], pts[-1])
    if after is None:
        return path
    new = np.array(out_pts[:-1] + list(after))
    keep = np.concatenate([[True], np.linalg.norm(np.diff(new, axis=0), axis=1) > 1e-9])
    new = new[keep]
    length = float(np.sum(np.linalg.norm(np.diff(new, axis=0), axis=1)))
    return PathResult(True, "", new, length, grid)

