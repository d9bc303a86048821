"""TriangleBVH against brute force on seeded random meshes."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core.geometry import (
    TriangleBVH,
    closest_point_on_triangle,
    segment_segment_distance,
    segment_triangle_distance,
    segment_triangle_intersect,
)

TOL = 1e-9  # metres: kernels are exact up to round-off


def soup(seed, n=300, spread=4.0, size=0.6):
    """Random triangles of mixed sizes, plus a few big ones (walls) and degenerate ones."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, spread, (n, 3))
    tri = a[:, None, :] + rng.normal(scale=size, size=(n, 3, 3)) * rng.uniform(0.05, 1.0, (n, 1, 1))
    big = rng.uniform(-1, spread + 1, (6, 3, 3))
    line = np.repeat(rng.uniform(0, spread, (3, 1, 3)), 3, axis=1)
    line[:, 2] += 1.0  # collinear: a zero-area sliver
    line[:, 1] = (line[:, 0] + line[:, 2]) / 2
    tris = np.concatenate([tri, big, line])
    return tris.reshape(-1, 3), np.arange(3 * len(tris)).reshape(-1, 3)


def brute_closest(p, v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    _, d = closest_point_on_triangle(p[:, None], a[None], b[None], c[None])
    return d.min(axis=1), d.argmin(axis=1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closest_points_match_brute_force(seed):
    v, f = soup(seed)
    bvh = TriangleBVH(v, f)
    p = np.random.default_rng(seed + 10).uniform(-1, 5, (400, 3))
    got = bvh.closest_points(p)
    want, _ = brute_closest(p, v, f)
    assert_allclose(got.distance, want, atol=TOL)
    # the reported point lies on the reported triangle at the reported distance
    a, b, c = v[f[got.triangle, 0]], v[f[got.triangle, 1]], v[f[got.triangle, 2]]
    _, d_on = closest_point_on_triangle(got.point, a, b, c)
    assert_allclose(d_on, 0.0, atol=1e-7)
    assert_allclose(np.linalg.norm(got.point - p, axis=1), want, atol=TOL)


def test_closest_points_respect_max_distance():
    v, f = soup(3)
    bvh = TriangleBVH(v, f)
    p = np.random.default_rng(4).uniform(-3, 7, (300, 3))
    want, _ = brute_closest(p, v, f)
    got = bvh.closest_points(p, max_distance=0.3)
    near = want <= 0.3
    assert near.any() and (~near).any()
    assert_allclose(got.distance[near], want[near], atol=TOL)
    assert np.all(np.isinf(got.distance[~near])) and np.all(got.triangle[~near] == -1)


@pytest.mark.parametrize("seed,split", [(0, 0.0), (5, 0.0), (6, 1.0 / 24.0)])
def test_segment_hits_are_exactly_the_brute_force_hits(seed, split):
    v, f = soup(seed)
    bvh = TriangleBVH(v, f, split_fraction=split)
    rng = np.random.default_rng(seed + 20)
    p0 = rng.uniform(-1, 5, (300, 3))
    p1 = rng.uniform(-1, 5, (300, 3))
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    hit, t = segment_triangle_intersect(p0[:, None], p1[:, None], a[None], b[None], c[None])
    seg, tri = np.nonzero(hit)
    got = bvh.segment_hits(p0, p1)
    assert hit.sum() > 100
    assert sorted(zip(got.segment.tolist(), got.triangle.tolist())) == sorted(zip(seg.tolist(), tri.tolist()))
    order_got = np.lexsort((got.triangle, got.segment))
    order_want = np.lexsort((tri, seg))
    assert_allclose(got.t[order_got], t[seg, tri][order_want], atol=TOL)


@pytest.mark.parametrize("seed,split", [(1, 0.0), (6, 1.0 / 24.0)])
def test_bundle_hits_are_exactly_the_brute_force_hits(seed, split):
    """Bundles of 7 rays from an eye to a disc of radius 0.05..0.3 around a target: the
    hits found walking the tree once per bundle are every segment/triangle hit."""
    v, f = soup(seed)
    bvh = TriangleBVH(v, f, split_fraction=split)
    rng = np.random.default_rng(seed + 40)
    nb, per = 60, 7
    eye, tgt = rng.uniform(-1, 5, (nb, 3)), rng.uniform(-1, 5, (nb, 3))
    pad = rng.uniform(0.05, 0.3, nb)
    u = (tgt - eye) / np.linalg.norm(tgt - eye, axis=1, keepdims=True)
    e1 = np.cross(u, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(u, e1)
    ang = rng.uniform(0, 2 * np.pi, (nb, per))
    rad = pad[:, None] * rng.uniform(0.0, 1.0, (nb, per))
    off = rad[..., None] * (np.cos(ang)[..., None] * e1[:, None] + np.sin(ang)[..., None] * e2[:, None])
    p0 = np.repeat(eye, per, axis=0)
    p1 = (tgt[:, None] + off).reshape(-1, 3)
    bundle = np.repeat(np.arange(nb), per)
    shuffle = rng.permutation(len(p0))             # members need not be contiguous
    p0, p1, bundle = p0[shuffle], p1[shuffle], bundle[shuffle]
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    hit, t = segment_triangle_intersect(p0[:, None], p1[:, None], a[None], b[None], c[None])
    seg, tri = np.nonzero(hit)
    got = bvh.bundle_hits(eye, tgt, pad, p0, p1, bundle)
    assert hit.sum() > 100
    assert sorted(zip(got.segment.tolist(), got.triangle.tolist())) == sorted(zip(seg.tolist(), tri.tolist()))
    order_got = np.lexsort((got.triangle, got.segment))
    assert_allclose(got.t[order_got], t[seg, tri][np.lexsort((tri, seg))], atol=TOL)


def test_ray_first_hit_is_nearest_hit():
    v, f = soup(7)
    bvh = TriangleBVH(v, f)
    rng = np.random.default_rng(8)
    o = rng.uniform(0, 4, (200, 3))
    d = rng.normal(size=(200, 3))
    got = bvh.ray_first_hit(o, d)
    far = o + d / np.linalg.norm(d, axis=1, keepdims=True) * 100.0
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    hit, t = segment_triangle_intersect(o[:, None], far[:, None], a[None], b[None], c[None])
    any_hit = hit.any(axis=1)
    assert_allclose(got.hit, any_hit)
    assert_allclose(got.distance[any_hit], t.min(axis=1)[any_hit] * 100.0, atol=1e-7)
    assert_allclose(np.linalg.norm(got.point[any_hit] - o[any_hit], axis=1), got.distance[any_hit], atol=1e-9)


def test_segments_distance_and_overlaps_match_brute_force():
    v, f = soup(9)
    bvh = TriangleBVH(v, f)
    rng = np.random.default_rng(10)
    p0 = rng.uniform(-1, 5, (250, 3))
    p1 = p0 + rng.normal(scale=0.5, size=(250, 3))
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    want = segment_triangle_distance(p0[:, None], p1[:, None], a[None], b[None], c[None]).min(axis=1)
    got = bvh.segments_distance(p0, p1, 0.4)
    near = want <= 0.4
    assert near.any() and (~near).any()
    assert_allclose(got[near], want[near], atol=TOL)
    assert np.all(np.isinf(got[~near]))
    r = rng.uniform(0.05, 0.5, 250)
    assert_allclose(bvh.capsules_overlap(p0, p1, r), want <= r)
    dp, _ = brute_closest(p0, v, f)
    assert_allclose(bvh.spheres_overlap(p0, r), dp <= r)


def test_segment_triangle_distance_matches_dense_sampling():
    """Independent check of the kernel: sample both shapes densely."""
    rng = np.random.default_rng(11)
    u = np.linspace(0, 1, 41)
    bu, bv = np.meshgrid(u, u)
    inside = bu + bv <= 1
    bu, bv = bu[inside], bv[inside]
    for _ in range(20):
        a, b, c = rng.normal(size=(3, 3))
        p0, p1 = rng.normal(size=(2, 3)) * 1.5
        tri_pts = a + bu[:, None] * (b - a) + bv[:, None] * (c - a)
        seg_pts = p0 + u[:, None] * (p1 - p0)
        sampled = np.linalg.norm(tri_pts[:, None] - seg_pts[None], axis=2).min()
        exact = segment_triangle_distance(p0, p1, a, b, c)
        # sampling can only overestimate, by at most the sample spacing
        step = max(np.linalg.norm(b - a), np.linalg.norm(c - a), np.linalg.norm(p1 - p0)) / 40
        assert exact <= sampled + 1e-12
        assert sampled - exact <= 1.5 * step


def test_segment_segment_distance_matches_sampling():
    rng = np.random.default_rng(12)
    u = np.linspace(0, 1, 401)
    for _ in range(30):
        p0, p1, q0, q1 = rng.normal(size=(4, 3))
        s = p0 + u[:, None] * (p1 - p0)
        t = q0 + u[:, None] * (q1 - q0)
        sampled = np.linalg.norm(s[:, None] - t[None], axis=2).min()
        exact = segment_segment_distance(p0, p1, q0, q1)
        assert exact <= sampled + 1e-12 and sampled - exact < 0.02
    # degenerate segments are points
    assert_allclose(segment_segment_distance(np.zeros(3), np.zeros(3), np.array([1.0, -1, 0]), np.array([1.0, 1, 0])), 1.0)


def test_flat_and_degenerate_triangles_on_a_plane():
    """Floor-plane use (navigation): zero-area triangles act as their segment."""
    v = np.array([[0, 0, 0], [2, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 2, 0.0]])
    f = np.array([[0, 1, 2], [3, 4, 5]])  # a segment y=0, x in [0,2], and a filled triangle
    bvh = TriangleBVH(v, f)
    p = np.array([[1.0, -0.5, 0], [3.0, 0, 0], [0.2, 1.2, 0], [1.0, 2.0, 0]])
    d = bvh.closest_points(p).distance
    assert_allclose(d, [0.5, 1.0, 0.0, np.sqrt(0.5)], atol=1e-12)
    # rays never hit a zero-area triangle
    assert not bvh.segment_hits(np.array([[1.0, 0, 1]]), np.array([[1.0, 0, -1]])).segment.size


def test_empty_mesh_answers_nothing():
    bvh = TriangleBVH(np.zeros((0, 3)), np.zeros((0, 3), int))
    p = np.ones((3, 3))
    assert np.all(np.isinf(bvh.closest_points(p).distance))
    assert not bvh.ray_first_hit(p, p).hit.any()
    assert not bvh.capsules_overlap(p, p + 1, 0.5).any()


def test_big_mesh_builds_and_answers_like_brute_force_on_a_sample():
    rng = np.random.default_rng(13)
    n = 50_000
    base = rng.uniform(0, 20, (n, 1, 3))
    tris = base + rng.normal(scale=0.05, size=(n, 3, 3))
    v, f = tris.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3)
    bvh = TriangleBVH(v, f)
    p = rng.uniform(0, 20, (20, 3))
    want, _ = brute_closest(p, v, f)
    assert_allclose(bvh.closest_points(p).distance, want, atol=TOL)


def _clip_reference(tri, zlo, zhi):
    """Sutherland-Hodgman against the two planes, one triangle at a time (plain Python)."""
    poly = [np.asarray(p, dtype=float) for p in tri]
    for inside, z0 in ((lambda p: p[2] >= zlo, zlo), (lambda p: p[2] <= zhi, zhi)):
        out = []
        for i, p in enumerate(poly):
            q = poly[(i + 1) % len(poly)]
            if inside(p):
                out.append(p)
            if inside(p) != inside(q):
                out.append(p + (q - p) * (z0 - p[2]) / (q[2] - p[2]))
        poly = out
        if not poly:
            break
    return np.array([p[:2] for p in poly]).reshape(-1, 2)


def _shoelace(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_clip_to_slab_matches_polygon_clipping():
    """Every triangle's part in the slab, projected: same area and same corner points as
    Sutherland-Hodgman clipping; parts touching the slab in a point or a segment stay."""
    from place_addon.core.geometry import clip_to_slab_2d
    rng = np.random.default_rng(7)
    zlo, zhi = 0.05, 1.8
    tris = rng.uniform([0, 0, -0.5], [3, 3, 2.5], (400, 3, 3))
    tris[:40, :, 2] = rng.uniform(0.2, 1.5, (40, 3))           # wholly inside
    tris[40:60, :, 2] = rng.uniform(1.9, 2.5, (20, 3))         # wholly above: dropped
    tris[60:70, 1:, :2] = tris[60:70, :1, :2]                  # vertical: projects to a segment
    tris[70:75, :, 2] = [zhi, 2.0, 2.4]                        # touches the slab in one vertex
    tris[75:80, :, 2] = [-0.3, -0.2, zlo]
    out = clip_to_slab_2d(tris, zlo, zhi)
    # the fan triangles of a convex part do not overlap: their areas add up to the part's
    want_area = sum(_shoelace(ref) for ref in (_clip_reference(t, zlo, zhi) for t in tris) if len(ref) >= 3)
    e1, e2 = out[:, 1] - out[:, 0], out[:, 2] - out[:, 0]
    assert_allclose(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum(), want_area, rtol=1e-12)
    # the corner points: every reference corner appears in the output and vice versa
    ref_pts = np.concatenate([_clip_reference(t, zlo, zhi) for t in tris])
    key = lambda p: {tuple(np.round(q, 9)) for q in p}  # noqa: E731
    assert key(ref_pts) == key(out.reshape(-1, 2))
    # one triangle at a time: the touching and vertical ones are kept, the ones above are not
    for i in (0, 45, 62, 72, 77):
        one = clip_to_slab_2d(tris[i:i + 1], zlo, zhi)
        ref = _clip_reference(tris[i], zlo, zhi)
        assert key(one.reshape(-1, 2)) == key(ref)
    assert len(clip_to_slab_2d(np.zeros((0, 3, 3)), zlo, zhi)) == 0


def test_segment_triangle_distance_batched_is_its_definition():
    """The batched segment → triangle distance (both ends in one call, the three edges in
    one) gives exactly, bit for bit, its definition written out one query at a time:
    crossing, touching, parallel and degenerate (needle and point) triangles and
    zero-length segments among them, and broadcast shapes."""
    from place_addon.core import geometry
    from place_addon.core.geometry import (closest_point_on_triangle, segment_segment_distance,
                                           segment_triangle_intersect)
    rng = np.random.default_rng(5)
    n = 400
    p0 = rng.normal(size=(n, 3))
    p1 = p0 + rng.normal(scale=0.7, size=(n, 3))
    p1[:20] = p0[:20]                                  # points
    a, b, c = (rng.normal(size=(n, 3)) for _ in range(3))
    c[20:40] = a[20:40] + 0.5 * (b[20:40] - a[20:40])  # needles
    b[40:50] = c[40:50] = a[40:50]                     # points
    p1[50:70, 2] = p0[50:70, 2]                        # segments parallel to ...
    a[50:70, 2] = b[50:70, 2] = c[50:70, 2] = p0[50:70, 2] + 0.1   # ... a horizontal triangle
    want = np.minimum(closest_point_on_triangle(p0, a, b, c)[1], closest_point_on_triangle(p1, a, b, c)[1])
    for u, v in ((a, b), (b, c), (c, a)):
        want = np.minimum(want, segment_segment_distance(p0, p1, u, v))
    want = np.where(segment_triangle_intersect(p0, p1, a, b, c)[0], 0.0, want)
    got = segment_triangle_distance(p0, p1, a, b, c)
    assert (want == 0.0).sum() >= 5 and np.array_equal(got, want)
    # Beyond the batched size the same definition, one query at a time.
    many = np.tile(np.stack([p0, p1, a, b, c]), (1, 6, 1))
    assert many.shape[1] > geometry._BATCHED_PAIRS
    assert np.array_equal(segment_triangle_distance(*many), np.tile(want, 6))
    grid = segment_triangle_distance(p0[:30, None], p1[:30, None], a[None, :20], b[None, :20], c[None, :20])
    assert grid.shape == (30, 20) and np.array_equal(grid[7], segment_triangle_distance(
        np.broadcast_to(p0[7], (20, 3)), np.broadcast_to(p1[7], (20, 3)), a[:20], b[:20], c[:20]))
    assert segment_triangle_distance(p0[0], p1[0], a[0], b[0], c[0]).shape == ()
    # The crossing test of flat (n, 3) batches (component rows) is its elementwise definition too.
    rows = segment_triangle_intersect(p0, p1, a, b, c)
    each = segment_triangle_intersect(*(v[:, None] for v in (p0, p1, a, b, c)))
    assert rows[0].sum() >= 5 and np.array_equal(rows[0], each[0][:, 0]) and np.array_equal(rows[1], each[1][:, 0])
