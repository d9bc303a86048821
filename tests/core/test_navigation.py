"""Navigation: clearance paths verified independently against the 3D obstacle triangles."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core import scene_builders as sb
from place_addon.core.geometry import closest_point_on_triangle, segment_triangle_distance
from place_addon.core.navigation import build_nav_grid, nav_grid_for_scene, plan_path, reach_from
from place_addon.core.scene import scene_from_dict

R = 0.25
STEP, HEIGHT = 0.05, 1.8


@pytest.fixture(scope="module")
def passage():
    scene = scene_from_dict(sb.narrow_passage_scene(gap=0.6))
    return scene, nav_grid_for_scene(scene, body_radius=R)


def blocking_triangles(scene):
    tris = [o.vertices[o.triangles] for o in scene.objects if o.walk == "block"]
    return np.concatenate(tris)


def body_clearance_along(scene, points, spacing=0.01):
    """Smallest distance from the body axis (a vertical segment over the walking slab)
    to the scene's blocking triangles, sampled along a polyline. Brute force."""
    tris = blocking_triangles(scene)
    samples = []
    for a, b in zip(points[:-1], points[1:]):
        n = max(int(np.ceil(np.linalg.norm(b - a) / spacing)), 1)
        samples.append(a + np.linspace(0, 1, n + 1)[:, None] * (b - a))
    s = np.concatenate(samples)
    lo = np.c_[s, np.full(len(s), STEP)]
    hi = np.c_[s, np.full(len(s), HEIGHT)]
    best = np.inf
    for chunk in range(0, len(s), 200):
        d = segment_triangle_distance(lo[chunk:chunk + 200, None], hi[chunk:chunk + 200, None],
                                      tris[None, :, 0], tris[None, :, 1], tris[None, :, 2])
        best = min(best, float(d.min()))
    return best


def test_narrow_passage_is_found_with_clearance(passage):
    scene, grid = passage
    start, goal = np.array([2.0, 1.0]), np.array([2.0, 3.9])
    path = plan_path(grid, start, goal)
    assert path.ok, path.reason
    assert_allclose(path.points[0], start)
    assert_allclose(path.points[-1], goal)
    # it must go through the gap at x = 6.3 (the wall spans y 2.9 .. 3.1): every point
    # of the polyline inside the wall's band lies in the gap
    dense = np.concatenate([a + np.linspace(0, 1, 200)[:, None] * (b - a)
                            for a, b in zip(path.points[:-1], path.points[1:])])
    cross = dense[(dense[:, 1] >= 2.9) & (dense[:, 1] <= 3.1)]
    assert len(cross) and np.all(np.abs(cross[:, 0] - 6.3) < 0.06)
    independent = body_clearance_along(scene, path.points)
    assert independent >= R - 1e-6
    assert path.min_clearance >= R - 1e-9
    seg = np.linalg.norm(np.diff(path.points, axis=0), axis=1)
    assert_allclose(path.length, seg.sum())
    # near-shortest: detour via the gap is about 2 * hypot(4.3, 1.95)
    assert path.length < 2 * np.hypot(4.3, 2.0) * 1.05


def test_passage_narrower_than_the_body_is_unreachable():
    scene = scene_from_dict(sb.narrow_passage_scene(gap=0.45))
    grid = nav_grid_for_scene(scene, body_radius=R)
    path = plan_path(grid, [2.0, 1.0], [2.0, 3.9])
    assert not path.ok
    assert path.reason == "not connected to the start with enough clearance"
    assert path.points.shape == (0, 2) and np.isinf(path.length)
    # a thinner body fits
    thin = nav_grid_for_scene(scene, body_radius=0.2)
    ok = plan_path(thin, [2.0, 1.0], [2.0, 3.9])
    assert ok.ok and body_clearance_along(scene, ok.points) >= 0.2 - 1e-6


def test_one_field_answers_all_goals_consistently_with_single_paths(passage):
    scene, grid = passage
    field = reach_from(grid, [2.0, 1.0])
    rng = np.random.default_rng(0)
    goals = rng.uniform([0.2, 0.2], [9.8, 5.8], (40, 2))
    reach = field.query(goals)
    assert reach.reachable.any() and (~reach.reachable).any()
    for g, ok, est, why in zip(goals, reach.reachable, reach.length, reach.reason):
        p = plan_path(grid, [2.0, 1.0], g)
        assert p.ok == ok and (why == "") == ok
        if ok:
            # estimate: 8-connected block metric, a little above the smoothed length
            assert p.length <= est + 0.15
            assert est <= 1.12 * p.length + 0.3
            assert p.min_clearance >= R - 1e-9
        else:
            assert p.reason == why
    # the caller's own body test (placement's) stands in for the field's: the same answers
    given = field.query(goals, clear=grid.points_clear(goals))
    assert np.array_equal(given.reachable, reach.reachable) and np.array_equal(given.length, reach.length)
    assert given.reason == reach.reason and np.array_equal(given.node, reach.node)


def test_bad_start_and_goals_are_reported_not_raised(passage):
    scene, grid = passage
    inside_wall = [6.0, 3.0]
    f = reach_from(grid, inside_wall)
    assert not f.ok and f.reason.startswith("start position is in collision (clearance 0.00 m")
    p = plan_path(grid, [2.1, 2.8], [2.0, 1.0])  # 0.1 m from the divider
    assert not p.ok and "start position is in collision" in p.reason
    f = reach_from(grid, [2.0, 1.0])
    r = f.query(np.array([[6.0, 3.0], [50.0, 50.0], [2.0, 2.8]]))
    assert not r.reachable.any()
    assert r.reason[0].startswith("too close to a walking obstacle")
    assert r.reason[1] == "outside the navigation area"
    assert r.reason[2].startswith("too close to a walking obstacle (clearance 0.10 m")


def test_enclosed_goal_is_unreachable():
    objs = sb.walls_objects((0, 0), (6, 4)) + sb.walls_objects((3.5, 1.0), (5.0, 3.0), prefix="closet")
    scene = scene_from_dict(sb.scene_dict(objs))
    grid = nav_grid_for_scene(scene)
    r = reach_from(grid, [1.0, 2.0]).query(np.array([[4.25, 2.0], [2.5, 2.0]]))
    assert r.reachable.tolist() == [False, True]
    assert r.reason[0] == "not connected to the start with enough clearance"


def test_open_floor_gives_straight_paths():
    scene = scene_from_dict(sb.scene_dict(sb.walls_objects((0, 0), (8, 8))))
    grid = nav_grid_for_scene(scene)
    p = plan_path(grid, [1.0, 1.3], [6.7, 5.1])
    assert p.ok and len(p.points) == 2
    assert_allclose(p.length, np.hypot(5.7, 3.8), rtol=1e-12)


def test_clearance_grid_is_exact_at_cell_centres(passage):
    scene, grid = passage
    fp = scene.walk_obstacles_2d(STEP, HEIGHT)
    t3 = np.concatenate([fp, np.zeros(fp.shape[:2] + (1,))], axis=2)
    rng = np.random.default_rng(1)
    iy = rng.integers(0, grid.shape[0], 400)
    ix = rng.integers(0, grid.shape[1], 400)
    c = grid.centers(iy, ix)
    _, d = closest_point_on_triangle(np.c_[c, np.zeros(len(c))][:, None], t3[None, :, 0], t3[None, :, 1], t3[None, :, 2])
    want = d.min(axis=1)
    got = grid.clearance[iy, ix]
    near = want <= grid.clearance_cap
    assert near.sum() > 50
    assert_allclose(got[near], want[near], atol=1e-9)
    assert np.all(np.isinf(got[~near]) | (got[~near] >= grid.clearance_cap))
    assert np.all(grid.free == (grid.clearance >= R + grid.free_margin))


def test_segment_and_point_checks_agree_with_exact_distances(passage):
    scene, grid = passage
    fp = scene.walk_obstacles_2d(STEP, HEIGHT)
    t3 = np.concatenate([fp, np.zeros(fp.shape[:2] + (1,))], axis=2)
    rng = np.random.default_rng(2)
    p0 = rng.uniform([0, 0], [10, 6], (300, 2))
    p1 = p0 + rng.normal(scale=1.0, size=(300, 2))
    z = np.zeros((300, 1))
    d = segment_triangle_distance(np.c_[p0, z][:, None], np.c_[p1, z][:, None], t3[None, :, 0], t3[None, :, 1], t3[None, :, 2]).min(axis=1)
    # points outside the grid are judged exactly too; skip only razor-thin ties
    decided = np.abs(d - R) > 1e-7
    assert_allclose(grid.segments_clear(p0, p1)[decided], (d >= R)[decided])
    _, dp = closest_point_on_triangle(np.c_[p0, z][:, None], t3[None, :, 0], t3[None, :, 1], t3[None, :, 2])
    assert_allclose(grid.points_clear(p0), dp.min(axis=1) >= R)


def test_build_nav_grid_without_obstacles():
    grid = build_nav_grid(np.zeros((0, 3, 2)), [0, 0], [2, 2])
    assert grid.free.all()
    p = plan_path(grid, [0.1, 0.1], [1.9, 1.7])
    assert p.ok and np.isinf(p.min_clearance)


def test_narrow_passage_is_crossed_straight_through():
    """An oblique any-angle path through a gap turns on its corners; the walkable version
    runs along the passage's axis before and after the gap, still keeping the clearance."""
    from place_addon.core.navigation import straighten_narrow_passages
    from place_addon.core.scene import scene_from_dict
    from place_addon.core.scene_builders import narrow_passage_scene
    scene = scene_from_dict(narrow_passage_scene(gap=0.6))
    grid = nav_grid_for_scene(scene, body_radius=0.28)
    raw = plan_path(grid, (2.0, 1.0), (4.5, 4.6))
    assert raw.ok
    walkable = straighten_narrow_passages(grid, raw)
    assert walkable.ok and walkable.min_clearance >= 0.28 - 1e-9
    pts = walkable.points
    # Crossing the wall (y from 2.9 to 3.1) happens on a straight run along the gap's axis
    # (x = 6.3), starting and ending well clear of the wall.
    on_axis = np.flatnonzero(np.abs(pts[:, 0] - 6.3) < 0.02)
    assert len(on_axis) >= 2 and np.all(np.diff(on_axis) == 1)
    ys = pts[on_axis, 1]
    assert ys.min() < 2.9 - 0.35 and ys.max() > 3.1 + 0.35
    # Nothing narrow: the path is returned unchanged.
    open_path = plan_path(grid, (1.0, 1.0), (3.0, 1.5))
    assert straighten_narrow_passages(grid, open_path) is open_path


def test_a_replan_inside_a_path_is_the_plan_between_its_ends(passage):
    """The straightening's re-plans take a clear straight segment without a field: that is
    what the string pull returns then too (the goal is its first shortcut); otherwise
    the plan itself, point for point (tolerance: none)."""
    from place_addon.core.navigation import _replanned
    scene, grid = passage
    rng = np.random.default_rng(5)
    pts = rng.uniform([0.2, 0.2], [9.8, 5.8], (60, 2))
    pts = pts[grid.points_clear(pts)]
    straight = 0
    for a, b in zip(pts[::2], pts[1::2]):
        planned = plan_path(grid, a, b)
        got = _replanned(grid, a, b)
        if not planned.ok:
            assert got is None
            continue
        np.testing.assert_array_equal(got, planned.points)
        straight += len(got) == 2
    assert 0 < straight < len(pts) // 2             # both kinds occur


@pytest.mark.parametrize("seed", [0, 1])
def test_a_clear_straight_path_is_taken_without_reading_the_block_path(seed):
    """``path_to`` returns the straight segment when it is clear without reading the block
    path back: the string pull over that block path returns exactly the same (its first
    shortcut is the goal); blocked goals get the string pull (tolerance: none)."""
    data = sb.random_room_scene(seed)
    grid = nav_grid_for_scene(scene_from_dict(data), 0.3)
    rng = np.random.default_rng(seed)
    pts = rng.uniform(grid.origin + 0.5, grid.origin + (np.array(grid.shape[::-1]) - 10) * grid.cell, (80, 2))
    pts = pts[grid.points_clear(pts)]
    kinds = {"straight": 0, "pulled": 0}
    for start in pts[:4]:
        field = reach_from(grid, start)
        for goal in pts[4:]:
            fast, why = field._polyline_to(goal)
            full, why_full = field._polyline_to(goal, straight_known_blocked=True)
            assert why == why_full
            if full is None:
                assert fast is None
                continue
            np.testing.assert_array_equal(fast, full)
            kinds["straight" if len(full) == 2 else "pulled"] += 1
    assert kinds["straight"] > 0 and kinds["pulled"] > 0          # both kinds occur


@pytest.mark.parametrize("seed", [0, 1])
def test_paths_far_from_obstacles_skip_the_straightening_samples(seed):
    """The straightening returns a path unchanged at once when one exact segment test finds
    it more than body_radius + narrow from the footprint all along: then every sample the
    straightening would measure (each 5 cm) is that far too, so it would find nothing
    narrow either (tolerance: none; both kinds of path occur)."""
    from place_addon.core.navigation import straighten_narrow_passages
    data = sb.random_room_scene(seed)
    grid = nav_grid_for_scene(scene_from_dict(data), 0.3)
    rng = np.random.default_rng(seed)
    starts = rng.uniform(grid.origin + 0.5, grid.origin + (np.array(grid.shape[::-1]) - 10) * grid.cell, (60, 2))
    goals = starts + rng.uniform(-1.5, 1.5, starts.shape)        # near ones too: open floor between
    clear = grid.points_clear(starts) & grid.points_clear(goals)
    thr = grid.body_radius + 0.12
    kinds = {"wide": 0, "narrow": 0}
    for a, b in zip(starts[clear], goals[clear]):
        path = plan_path(grid, a, b)
        if not path.ok:
            continue
        wide = grid._outside_segments_clear(path.points[:-1], path.points[1:], radius=thr * (1.0 + 1e-6)).all()
        seg = np.diff(path.points, axis=0)
        n = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / 0.01).astype(int), 1)
        samples = np.concatenate([p + np.linspace(0.0, 1.0, k + 1)[:, None] * d for p, d, k in zip(path.points, seg, n)])
        exact = grid.point_clearance(samples, thr + 0.01)
        if wide:
            assert exact.min() > thr
            assert straighten_narrow_passages(grid, path) is path
        kinds["wide" if exact.min() > thr else "narrow"] += 1
    assert kinds["wide"] > 0 and kinds["narrow"] > 0


def test_a_path_measures_its_clearance_when_read(passage):
    """``min_clearance`` is measured on first read (the planner never reads the raw path a
    straightening replaces): the exact polyline clearance, raw or straightened."""
    from place_addon.core.navigation import straighten_narrow_passages
    scene, _ = passage
    grid = nav_grid_for_scene(scene, body_radius=0.28)        # the gap is narrow for it
    field = reach_from(grid, [2.0, 1.0])
    for goal, narrow in (([4.5, 4.6], True), ([3.0, 1.5], False)):     # through the gap, then not
        raw = field.path_to(goal)
        walkable = straighten_narrow_passages(grid, raw, field=field)
        assert (walkable is not raw) == narrow
        assert "min_clearance" not in raw.__dict__ and "min_clearance" not in walkable.__dict__  # not yet
        for p in (raw, walkable):
            assert p.min_clearance == grid.polyline_clearance(p.points)
            assert p.min_clearance >= 0.28 - 1e-9
    failed = field.path_to([6.0, 3.0])                         # inside the wall
    assert not failed.ok and failed.min_clearance == 0.0


def test_exact_checks_agree_with_brute_force_in_a_cluttered_room():
    """Segment checks and polyline clearance (grid bounds + exact edge distances in the
    band) against brute-force distances to every footprint triangle; segments are drawn
    near obstacles so that most of them graze the radius."""
    scene = scene_from_dict(sb.random_room_scene(seed=3, n_obstacles=30))
    grid = nav_grid_for_scene(scene)
    fp = scene.walk_obstacles_2d(STEP, HEIGHT)
    t3 = np.concatenate([fp, np.zeros(fp.shape[:2] + (1,))], axis=2)
    rng = np.random.default_rng(4)
    free = np.argwhere(grid.free & (grid.clearance < R + 0.08))
    pick = free[rng.integers(0, len(free), 400)]
    p0 = grid.centers(pick[:, 0], pick[:, 1])
    p1 = p0 + rng.normal(scale=0.6, size=(400, 2))
    z = np.zeros((400, 1))
    d = np.concatenate([
        segment_triangle_distance(np.c_[p0, z][i:i + 50, None], np.c_[p1, z][i:i + 50, None],
                                  t3[None, :, 0], t3[None, :, 1], t3[None, :, 2]).min(axis=1)
        for i in range(0, 400, 50)])
    decided = np.abs(d - R) > 1e-7
    want = d >= R
    assert 0.2 < want.mean() < 0.8  # both outcomes well represented
    assert np.array_equal(grid.segments_clear(p0, p1)[decided], want[decided])
    # a few at a time (from clear starts the outline decides them without the prefilter)
    few = np.concatenate([grid.segments_clear(p0[i:i + 3], p1[i:i + 3]) for i in range(0, 400, 3)])
    assert np.array_equal(few[decided], want[decided])
    _, dp = closest_point_on_triangle(np.c_[p1, z][:, None], t3[None, :, 0], t3[None, :, 1], t3[None, :, 2])
    dp = dp.min(axis=1)
    near = np.abs(dp - R) > 1e-7
    assert np.array_equal(grid.points_clear(p1)[near], (dp >= R)[near])
    cap = R + 2 * grid.cell
    for i in range(0, 40, 2):  # two-segment polylines
        got = grid.polyline_clearance(np.array([p0[i], p1[i], p1[i + 1]]))
        ref = min(d[i], float(segment_triangle_distance(
            np.r_[p1[i], 0.0][None], np.r_[p1[i + 1], 0.0][None], t3[:, 0], t3[:, 1], t3[:, 2]).min()))
        if ref <= cap:
            assert abs(got - ref) < 1e-9
        else:
            assert got > cap - 1e-9


def uv_sphere(center, radius, n_lat=9, n_lon=14):
    """Closed UV sphere as a triangle soup with shared vertices (v[f])."""
    lat = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    v = np.c_[np.sin(la.ravel()) * np.cos(lo.ravel()), np.sin(la.ravel()) * np.sin(lo.ravel()), np.cos(la.ravel())]
    v = np.vstack([[0, 0, 1], v, [0, 0, -1]]) * radius + center
    ring = lambda i, j: 1 + i * n_lon + j % n_lon  # noqa: E731
    f = [(0, ring(0, j), ring(0, j + 1)) for j in range(n_lon)]
    for i in range(n_lat - 2):
        for j in range(n_lon):
            f += [(ring(i, j), ring(i + 1, j), ring(i, j + 1)), (ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1))]
    f += [(len(v) - 1, ring(n_lat - 2, j + 1), ring(n_lat - 2, j)) for j in range(n_lon)]
    return v[np.array(f)]


def cluttered_footprint(seed):
    """The walking footprint of a random cluttered 3 m x 3 m patch: closed spheres cut by
    the step plane (shared edges to cull), tilted triangles from 1 mm to 4 m, partly in the
    slab, some crossing both planes, vertical ones (segments), some above the slab."""
    from place_addon.core.geometry import clip_to_slab_2d
    rng = np.random.default_rng(seed)
    parts = [uv_sphere(np.r_[rng.uniform(0.5, 2.5, 2), z], r)
             for z, r in ((0.15, 0.3), (0.9, 0.2), (0.02, 0.12))]
    size = np.exp(rng.uniform(np.log(1e-3), np.log(0.6), (100, 1, 1)))
    tilted = rng.uniform([0, 0, -0.3], [3, 3, 2.2], (100, 1, 3)) + rng.normal(size=(100, 3, 3)) * size
    # huge and steep: only a strip of each lies in the slab
    huge = np.array([[[-1.0, 0.2, -2.0], [4.0, 0.6, -2.0], [1.5, 1.0, 4.0]],
                     [[0.3, -1.0, 3.5], [0.9, 4.0, 3.5], [1.1, 1.5, -3.0]],
                     [[-0.5, 3.5, 6.0], [3.5, 3.5, 6.0], [1.5, 1.0, -2.0]]])
    vertical = rng.uniform([0, 0, 0], [3, 3, 1.0], (20, 1, 3)) + np.zeros((20, 3, 3))
    vertical[:, 1, :2] += rng.normal(scale=0.4, size=(20, 2))
    vertical[:, 2] = (vertical[:, 0] + vertical[:, 1]) / 2
    vertical[:, 2, 2] += 0.5
    parts += [tilted, huge, vertical]
    return clip_to_slab_2d(np.concatenate(parts), STEP, HEIGHT)


def _square_overlaps_triangle(cx, cy, half, tri):
    """Brute force, a formulation apart from the separating axis test: a closed square and
    a triangle meet iff a corner of one lies in the other or two of their edges cross."""
    corners = np.stack([cx - half, cy - half, cx + half, cy - half, cx + half, cy + half, cx - half, cy + half],
                       axis=-1).reshape(cx.shape + (4, 2))
    a, b, c = (tri[..., i, :] for i in range(3))

    def cross(o, p, q):
        return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - (p[..., 1] - o[..., 1]) * (q[..., 0] - o[..., 0])

    def in_tri(p):
        d1, d2, d3 = cross(a[..., None, :], b[..., None, :], p), cross(b[..., None, :], c[..., None, :], p), \
            cross(c[..., None, :], a[..., None, :], p)
        return (((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))).any(axis=-1)

    vx, vy = tri[..., 0], tri[..., 1]
    in_sq = ((np.abs(vx - cx[..., None]) <= half) & (np.abs(vy - cy[..., None]) <= half)).any(axis=-1)
    hit = in_tri(corners) | in_sq
    for i in range(3):
        p, q = tri[..., i, :], tri[..., (i + 1) % 3, :]
        for k in range(4):
            s0, s1 = corners[..., k, :], corners[..., (k + 1) % 4, :]
            hit |= ((cross(p, q, s0) * cross(p, q, s1) <= 0) & (cross(s0, s1, p) * cross(s0, s1, q) <= 0))
    return hit


@pytest.fixture(scope="module")
def cluttered():
    fp = cluttered_footprint(11)
    return fp, build_nav_grid(fp, [0.0, 0.0], [4.5, 3.5], body_radius=R, cell=0.05)


def test_coverage_raster_marks_exactly_the_cells_brute_force_finds(cluttered):
    """Every filled footprint piece is listed in exactly the cells whose closed squares
    it meets (a brute-force overlap test of every piece against every cell)."""
    fp, grid = cluttered
    filled = grid.pieces[:grid.n_filled]
    assert grid.n_filled > 300
    ny, nx = grid.shape
    iy, ix = np.divmod(np.arange(ny * nx), nx)
    c = grid.centers(iy, ix)
    want = set()
    for i in range(0, len(filled), 40):
        chunk = filled[i:i + 40]
        hit = _square_overlaps_triangle(c[None, :, 0], c[None, :, 1], grid.cell / 2,
                                        np.broadcast_to(chunk[:, None], (len(chunk), len(c), 3, 2)))
        want |= {(int(cell), i + int(t)) for t, cell in zip(*np.nonzero(hit))}
    cells = np.repeat(np.arange(ny * nx), np.diff(grid.cover_ptr))
    got = set(zip(cells.tolist(), grid.cover_pieces.tolist()))
    assert got == want
    blocked = np.zeros(ny * nx, bool)
    blocked[[cell for cell, _ in want]] = True
    assert 0.05 < blocked.mean() < 0.7


def test_clearance_field_and_point_queries_are_exact_in_clutter(cluttered):
    """Every cell centre's clearance, and exact distances and nearest points of random
    floor points, against brute force over all footprint triangles: 0 inside one with
    area, else the distance to the nearest edge of any."""
    from place_addon.core.navigation import _point_segment_distance_2d
    fp, grid = cluttered
    ny, nx = grid.shape
    iy, ix = np.divmod(np.arange(ny * nx), nx)
    c = grid.centers(iy, ix)

    def brute(p):
        """0 inside any footprint triangle, else the distance to the nearest of all their edges."""
        a, b, c3 = (fp[None, :, i] for i in range(3))
        area2 = (b - a)[..., 0] * (c3 - a)[..., 1] - (b - a)[..., 1] * (c3 - a)[..., 0]
        out = []
        for q in np.array_split(p, max(len(p) // 100, 1)):
            q = q[:, None]
            d = np.min([_point_segment_distance_2d(q, u, v) for u, v in ((a, b), (b, c3), (c3, a))], axis=0)

            def cross(o, t):
                return (t - o)[..., 0] * (q - o)[..., 1] - (t - o)[..., 1] * (q - o)[..., 0]

            s1, s2, s3 = cross(a, b), cross(b, c3), cross(c3, a)
            inside = ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))
            inside &= area2 != 0.0
            out.append(np.where(inside, 0.0, d).min(axis=1))
        return np.concatenate(out)

    want = brute(c)
    got = grid.clearance.reshape(-1)
    near = want <= grid.clearance_cap
    assert near.mean() > 0.3 and (want == 0).mean() > 0.05 and (~near).sum() > 50
    assert_allclose(got[near], want[near], atol=1e-9)
    assert np.all(np.isinf(got[~near]))
    # the outline index stands in for the footprint for points outside it; its tables are
    # built on the first query that needs them (a build alone leaves them out)
    assert len(grid.edges) < 0.5 * 3 * grid.n_filled
    # (the fixture's grid, built afresh: the queries below build the tables)
    grid = build_nav_grid(fp, [0.0, 0.0], [4.5, 3.5], body_radius=R, cell=0.05)
    assert "ptr" not in vars(grid.outline)
    rng = np.random.default_rng(5)
    # on the grid, next to footprint vertices, and off the grid (near and far)
    p = np.concatenate([rng.uniform(0, 3, (600, 2)), fp[rng.integers(0, len(fp), 200), 0]
                        + rng.normal(scale=1e-3, size=(200, 2)), rng.uniform(-1.5, 6.0, (200, 2))])
    ref = brute(p)
    for cap in (grid.clearance_cap, 0.9):
        d, q = grid.closest(p, cap)
        inside = ref <= cap
        assert_allclose(d[inside], ref[inside], atol=1e-9)
        assert np.all(np.isinf(d[~inside]))
        assert_allclose(np.linalg.norm(q[inside] - p[inside], axis=1), d[inside], atol=1e-9)
        assert_allclose(brute(q[inside]), 0.0, atol=1e-9)  # the nearest point is on the footprint
    assert (ref == 0).sum() > 50
    off = ~grid.inside(grid.cell_of(p))
    assert (off & (ref <= 0.9)).sum() > 5 and (off & (ref > 0.9)).sum() > 20


def test_band_lists_hold_every_outline_edge_within_reach(cluttered):
    """For every band cell, the listed edges are exactly the outline edges within
    body_radius + band of its centre (brute force over all outline edges)."""
    from place_addon.core.navigation import _band, _point_segment_distance_2d
    fp, grid = cluttered
    reach = R + _band(grid.cell)
    nx = grid.shape[1]
    cells = np.nonzero(np.diff(grid.band_ptr))[0]
    assert len(cells) > 200
    flat = grid.clearance.reshape(-1)
    band = np.nonzero((flat >= R - _band(grid.cell)) & (flat < reach))[0]
    assert np.array_equal(cells, band)
    e = grid.edges
    for f in cells:
        c = grid.centers(*divmod(f, nx))
        d = _point_segment_distance_2d(np.broadcast_to(c, (len(e), 2)), e[:, 0], e[:, 1])
        listed = grid.band_edges[grid.band_ptr[f]:grid.band_ptr[f + 1]]
        assert set(listed.tolist()) == set(np.nonzero(d <= reach)[0].tolist())


def _grid_fields_equal(a, b):
    """Every field of two NavGrids holds the same values (the outline index attribute-wise)."""
    import dataclasses

    def same(x, y):
        if isinstance(x, np.ndarray):
            return x.shape == y.shape and np.array_equal(x, y)
        if hasattr(x, "toarray"):
            return x.shape == y.shape and (x != y).nnz == 0
        if isinstance(x, list):
            return len(x) == len(y) and all(same(u, v) for u, v in zip(x, y))
        if hasattr(x, "__dict__"):
            return vars(x).keys() == vars(y).keys() and all(same(vars(x)[k], vars(y)[k]) for k in vars(x))
        return x == y

    return [f.name for f in dataclasses.fields(a) if not same(getattr(a, f.name), getattr(b, f.name))]


def test_grids_of_several_radii_sharing_one_footprint_equal_their_own_builds(cluttered):
    """The pipeline's tracking margins build grids of decreasing radii over one footprint:
    the ones that read the shared footprint part are field for field the grids a build of
    their own gives; a larger radius (a larger cap) than the shared part serves builds anew."""
    fp, _ = cluttered
    shared = {}
    for radius in (0.30, 0.29, 0.25, 0.31):
        got = build_nav_grid(fp, [0.0, 0.0], [4.5, 3.5], body_radius=radius, cell=0.05, shared=shared)
        want = build_nav_grid(fp, [0.0, 0.0], [4.5, 3.5], body_radius=radius, cell=0.05)
        assert _grid_fields_equal(got, want) == [], radius
        assert len(shared) == 1
    (part,) = shared.values()
    assert part.cap == pytest.approx(0.31 + 0.05**2 / (4 * 0.31) + 0.1)
    # another rectangle over the same footprint is its own grid, not the shared one's
    other = build_nav_grid(fp, [0.5, 0.0], [4.5, 3.5], body_radius=0.30, cell=0.05, shared=shared)
    assert _grid_fields_equal(other, build_nav_grid(fp, [0.5, 0.0], [4.5, 3.5], body_radius=0.30)) == []


def test_outline_measures_from_outside_the_footprint_are_exact_in_clutter(cluttered):
    """The queries that measure against the outline edges alone (a point or segment start
    known outside the footprint: the path stage's string pull and narrow-passage probes)
    against brute force over all footprint triangles, near the radius and off the grid.
    Tolerance: 1e-9 m on distances; segment ties within 1e-7 m of the radius are skipped."""
    fp, grid = cluttered
    t3 = np.concatenate([fp, np.zeros(fp.shape[:2] + (1,))], axis=2)
    rng = np.random.default_rng(8)
    band = np.argwhere(grid.free & (grid.clearance < R + 0.1))
    p = np.concatenate([grid.centers(*band[rng.integers(0, len(band), 300)].T) + rng.normal(scale=0.03, size=(300, 2)),
                        rng.uniform(-1.0, 5.5, (300, 2))])
    z = np.zeros((len(p), 1))
    _, dp = closest_point_on_triangle(np.c_[p, z][:, None], t3[None, :, 0], t3[None, :, 1], t3[None, :, 2])
    ref = dp.min(axis=1)
    lower = grid._bounds(p)[0]
    assert (lower > 0).sum() > 300 and (lower <= 0).sum() > 20   # both routes taken
    for cap in (R + 0.12, 0.5, 0.7):    # within the tiles' reach, and beyond it (boxes)
        caps = np.full(len(p), cap)
        caps[::3] = 0.5 * cap           # one cap per point
        d, q = grid._clearance_within(p, lower, caps)
        within = ref <= caps
        assert 0.2 < within.mean() < 0.95
        assert_allclose(d[within], ref[within], atol=1e-9)
        assert np.all(np.isinf(d[~within]))
        assert_allclose(np.linalg.norm(q[within] - p[within], axis=1), d[within], atol=1e-9)
    # segments from clear starts, grazing the radius
    start = p[:300][grid.points_clear(p[:300])]
    end = start + rng.normal(scale=0.8, size=start.shape)
    d = segment_triangle_distance(np.c_[start, z[:len(start)]][:, None], np.c_[end, z[:len(start)]][:, None],
                                  t3[None, :, 0], t3[None, :, 1], t3[None, :, 2]).min(axis=1)
    decided = np.abs(d - R) > 1e-7
    assert 0.2 < (d >= R).mean() < 0.8
    assert np.array_equal(grid._outside_segments_clear(start, end)[decided], (d >= R)[decided])
    assert np.array_equal(grid.segments_clear(start, end)[decided], (d >= R)[decided])
