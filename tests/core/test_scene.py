"""Scene model: validation messages, walking slab, sight attenuation, support edge."""
import copy
import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from place_addon.core import scene_builders as sb
from place_addon.core.scene import SceneError, load_scene, scene_from_dict


def tiny():
    return {
        "floor_z": 0.0,
        "objects": [sb.box_object("a", [0, 0, 0], [1, 1, 1]), sb.box_object("b", [2, 0, 0], [3, 1, 1])],
        "target": {"name": "t", "position": [0.5, 0.5, 1.1]},
        "observer": {"name": "o", "eye": [3, 3, 1.6]},
        "demonstrator": {"position": [-1, -1], "heading_deg": 90},
    }


def error_of(mutate):
    d = tiny()
    mutate(d)
    with pytest.raises(SceneError) as ei:
        scene_from_dict(d)
    return str(ei.value)


@pytest.mark.parametrize(
    "mutate,prefix",
    [
        (lambda d: d["objects"][1]["triangles"].__setitem__(7, [0, 1, 12]), "objects[1].triangles[7]: index 12 out of range (object has 8 vertices)"),
        (lambda d: d["objects"][0]["vertices"].__setitem__(3, [0, "x", 0]), "objects[0].vertices[3][1]: expected a number, got str"),
        (lambda d: d["objects"][0]["vertices"].__setitem__(2, [0, float("nan"), 0]), "objects[0].vertices[2][1]: not finite"),
        (lambda d: d["objects"][0]["vertices"].__setitem__(2, [0, 1]), "objects[0].vertices[2]: expected a list of 3 numbers"),
        (lambda d: d["objects"][0]["vertices"].__setitem__(2, [0, True, 1]), "objects[0].vertices[2][1]: expected a number, got bool"),
        (lambda d: d["objects"][0]["triangles"].__setitem__(0, [0, 1.5, 2]), "objects[0].triangles[0][1]: expected an integer index"),
        (lambda d: d["objects"][1].__setitem__("walk", "maybe"), "objects[1].walk: expected 'block' or 'free'"),
        (lambda d: d["objects"][1].__setitem__("sight", 1.5), "objects[1].sight: 1.5 is above the maximum 1.0"),
        (lambda d: d["objects"][1].__setitem__("support", "yes"), "objects[1].support: expected true or false"),
        (lambda d: d["objects"][1].__setitem__("name", "a"), "objects[1].name: duplicate name 'a'"),
        (lambda d: d["objects"][0].pop("triangles"), "objects[0].triangles: missing"),
        (lambda d: d.__setitem__("objects", {"a": 1}), "objects: expected a list"),
        (lambda d: d.pop("objects"), "objects: missing"),
        (lambda d: d.__setitem__("floor_z", float("inf")), "floor_z: not finite"),
        (lambda d: d["target"].__setitem__("position", [1, 2]), "target.position: expected a list of 3 numbers"),
        (lambda d: d["observer"].pop("eye"), "observer.eye: missing"),
        (lambda d: d["demonstrator"].__setitem__("heading_deg", "north"), "demonstrator.heading_deg: expected a number, got str"),
        (lambda d: d.__setitem__("action", {"preferred_distance": -1}), "action.preferred_distance: -1.0 is below the minimum"),
    ],
)
def test_bad_input_names_the_field(mutate, prefix):
    assert error_of(mutate).startswith(prefix)


def test_scene_error_is_a_value_error_and_top_level_type_checked():
    with pytest.raises(ValueError, match=r"^scene: expected a JSON object"):
        scene_from_dict([1, 2])


def test_degenerate_triangles_are_dropped_with_a_warning():
    d = tiny()
    d["objects"][0]["triangles"].append([0, 0, 1])  # repeated index
    d["objects"][0]["vertices"].append([0.5, 0, 0])  # collinear with vertices 0 and 1
    d["objects"][0]["triangles"].append([0, 1, 8])
    s = scene_from_dict(d)
    assert len(s.objects[0].triangles) == 12
    assert s.warnings == (
        "objects[0].triangles[12]: zero-area triangle dropped",
        "objects[0].triangles[13]: zero-area triangle dropped",
    )


def test_defaults_and_heading_convention():
    d = tiny()
    for k in ("walk", "sight", "support"):
        del d["objects"][0][k]
    del d["floor_z"]
    s = scene_from_dict(d)
    o = s.objects[0]
    assert (o.walk, o.sight, o.support, s.floor_z) == ("block", 1.0, False, 0.0)
    assert_allclose(s.demonstrator.heading, math.pi / 2)  # heading_deg 90 faces +Y
    assert s.objects[0].closed


def test_load_scene_reports_bad_json(tmp_path):
    p = tmp_path / "s.json"
    p.write_text('{"objects": [}')
    with pytest.raises(SceneError, match=r"invalid JSON at line 1"):
        load_scene(p)
    with pytest.raises(SceneError, match=r"cannot read"):
        load_scene(tmp_path / "missing.json")
    p.write_text(json.dumps(tiny()))
    assert load_scene(p).objects[1].name == "b"


def footprint_area_near(scene, xy, radius=0.05):
    """Does the walking footprint cover a point? (distance to the 2D triangles)"""
    from place_addon.core.geometry import closest_point_on_triangle

    fp = scene.walk_obstacles_2d()
    if len(fp) == 0:
        return False
    t3 = np.concatenate([fp, np.zeros(fp.shape[:2] + (1,))], axis=2)
    _, d = closest_point_on_triangle(np.array([*xy, 0.0]), t3[:, 0], t3[:, 1], t3[:, 2])
    return bool(d.min() <= radius)


def test_walking_slab_table_blocks_rug_and_lamp_do_not():
    objs = [
        sb.table_object("table", (0, 0), (1.0, 0.6)),
        sb.box_object("rug", [2, -1, 0], [4, 1, 0.01], walk="block"),
        sb.box_object("lamp", [-3, -0.2, 2.0], [-2.6, 0.2, 2.4]),
        sb.box_object("ghost", [5, 0, 0], [6, 1, 1], walk="free"),
        sb.box_object("wardrobe", [7, 0, 0], [8, 1, 2.2]),
    ]
    s = scene_from_dict(sb.scene_dict(objs))
    assert footprint_area_near(s, (0.0, 0.0))  # under the middle of the table top
    assert not footprint_area_near(s, (3.0, 0.0))  # rug: below step height
    assert not footprint_area_near(s, (-2.8, 0.0))  # lamp: above body height
    assert not footprint_area_near(s, (5.5, 0.5))  # walk: free
    assert footprint_area_near(s, (7.0, 0.5))  # wardrobe side walls
    # body height is a parameter: a 2.5 m giant hits the lamp
    fp = s.walk_obstacles_2d(height=2.5)
    assert np.any(np.all((fp[:, :, 0] > -3.01) & (fp[:, :, 0] < -2.59), axis=1))


def test_transmission_multiplies_opacity_of_distinct_objects():
    objs = [
        sb.box_object("plant1", [1, -0.5, 0], [1.5, 0.5, 2], sight=0.5),
        sb.box_object("plant2", [2, -0.5, 0], [2.5, 0.5, 2], sight=0.5),
        sb.box_object("wall", [4, -0.5, 0], [4.2, 0.5, 2], sight=1.0),
        sb.box_object("glass", [0.4, 2, 0], [0.5, 3, 2], sight=0.0),
    ]
    s = scene_from_dict(sb.scene_dict(objs))
    p0 = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 2.5, 1], [0, 0, 1]])
    p1 = np.array([[1.75, 0, 1], [3, 0, 1], [5, 0, 1], [1, 2.5, 1], [0, 0, 1.5]])
    # each plant is crossed through two faces but attenuates once
    assert_allclose(s.transmission(p0, p1), [0.5, 0.25, 0.0, 1.0, 1.0], atol=1e-12)
    assert_allclose(s.transmission(p0[1:2], p1[1:2], exclude=("plant2",)), [0.5])


def test_visibility_fraction_of_a_partially_covered_bundle():
    # an opaque post covering the upper half of the target disc
    objs = [sb.box_object("post", [1.0, -1, 1.0], [1.1, 1, 3])]
    s = scene_from_dict(sb.scene_dict(objs))
    eye = np.array([[0, 0, 1.0]])
    tgt = np.array([[2, 0, 1.0]])
    v = s.visibility(eye, tgt, target_radius=0.1, eye_radius=0.1, n_rays=9)
    # centre ray grazes z = 1.0 (blocked, on the face), ring rays above blocked, below free
    assert 0.3 < v[0] < 0.7
    from place_addon.core.scene import Occluders

    occ = Occluders(p0=np.array([[1.0, 0, 0]]), p1=np.array([[1.0, 0, 2]]), radius=np.array([0.3]),
                    owner=np.array([0]), opacity=np.array([1.0]))
    s2 = scene_from_dict(sb.scene_dict([]))
    assert_allclose(s2.visibility(eye, tgt, target_radius=0.05, n_rays=5, occluders=occ), [0.0])
    assert_allclose(s2.visibility(eye + [0, 1, 0], tgt + [0, 1, 0], target_radius=0.05, n_rays=5, occluders=occ), [1.0])


def test_support_edge_is_closest_edge_with_inward_normal():
    s = scene_from_dict(sb.scene_dict([sb.table_object("table", (0, 0), (1.2, 0.8))]))
    e = s.support_edge([0.0, -0.1, 0.8])  # 0.3 from the near edge y = -0.4
    assert e.object_name == "table"
    assert_allclose(e.height, 0.75, atol=1e-6)
    assert_allclose(e.inward_normal, [0, 1], atol=1e-12)
    assert_allclose(e.distance, 0.3, atol=1e-9)
    e = s.support_edge([0.5, 0.1, 0.8])  # 0.1 from the right edge x = 0.6
    assert_allclose(e.inward_normal, [-1, 0], atol=1e-12)
    assert s.support_edge([2.0, 0, 0.8]) is None  # nothing underneath


def test_support_edge_of_rotated_table():
    yaw = math.radians(30)
    top = sb.box_mesh([-0.6, -0.4, 0.71], [0.6, 0.4, 0.75], yaw=yaw)
    s = scene_from_dict(sb.scene_dict([sb.mesh_object("desk", top, support=True)]))
    local = np.array([0.0, -0.3])  # near the local -y edge
    c, si = math.cos(yaw), math.sin(yaw)
    world = np.array([c * local[0] - si * local[1], si * local[0] + c * local[1]])
    e = s.support_edge([*world, 0.9])
    assert_allclose(e.inward_normal, [-si, c], atol=1e-6)
    assert_allclose(e.distance, 0.1, atol=1e-6)


def test_objects_containing_uses_closed_meshes_only():
    objs = [sb.box_object("box", [0, 0, 0], [1, 1, 1]), {"name": "sheet", "vertices": [[3, 0, 0], [4, 0, 0], [4, 1, 0]], "triangles": [[0, 1, 2]]}]
    s = scene_from_dict(sb.scene_dict(objs))
    got = s.objects_containing(np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [3.8, 0.2, -0.1]]))
    assert got == [["box"], [], []]
    assert s.objects_containing(np.array([[0.5, 0.5, 0.5]]), exclude=("box",)) == [[]]


def test_closed_welds_equal_vertices_and_finds_a_missing_face():
    # every triangle with its own three corners, off by < 1e-8 m (an exporter splitting normals)
    box = sb.box_object("box", [0, 0, 0], [1, 1, 1])
    corners = np.asarray(box["vertices"], float)[np.asarray(box["triangles"])].reshape(-1, 3)
    corners += np.random.default_rng(3).uniform(-1e-8, 1e-8, corners.shape)
    split = np.arange(len(corners)).reshape(-1, 3)
    s = scene_from_dict(sb.scene_dict([{"name": "split", "vertices": corners, "triangles": split},
                                       {"name": "open", "vertices": corners, "triangles": split[1:]}]))
    assert s.objects[0].closed
    assert not s.objects[1].closed
    assert s.objects_containing(np.array([[0.5, 0.5, 0.5]])) == [["split"]]


def test_welded_groups_equal_rows_like_unique_rows():
    from place_addon.core.scene import _welded

    rng = np.random.default_rng(4)
    v = np.round(rng.uniform(-50, 50, (300, 3)), 3)[rng.integers(0, 300, 2000)]
    want = np.unique(np.round(v, 6), axis=0, return_inverse=True)[1].reshape(-1)
    assert np.array_equal(_welded(v), want)


def test_sample_scene_files_match_their_builders():
    import os

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    for name, build in (("living_room.json", sb.living_room_scene), ("narrow_passage.json", sb.narrow_passage_scene)):
        with open(os.path.join(root, "sample_scenes", name)) as fh:
            assert json.load(fh) == json.loads(json.dumps(build()))
        s = load_scene(os.path.join(root, "sample_scenes", name))
        assert s.warnings == () and s.target is not None


def test_task_copies_share_the_geometry_caches():
    """A tour plans each leg on ``with_task`` copies of one scene: what is derived from the
    geometry alone (support edges, the action's obstacle spheres and triangles, the metrics'
    walking triangles) is built once for all of them, even when first asked for on a copy."""
    from place_addon.core import action, metrics
    from place_addon.core.scene import Demonstrator, Target
    scene = scene_from_dict(sb.open_table_scene(observer_xy=(2.0, 2.5)))
    a = scene.with_task(target=Target("a", np.array([0.1, 0.0, 0.8])))
    b = a.with_task(demonstrator=Demonstrator(np.array([1.0, -2.0]), 0.5))
    assert a.geometry_cache is scene.geometry_cache and b.geometry_cache is scene.geometry_cache
    edge = a.support_edge(np.array([0.1, 0.0, 0.8]))
    assert edge is not None and b.support_edge(np.array([0.1, 0.0, 0.8])) is edge
    assert action._obstacles_for(b, 0.04) is action._obstacles_for(scene, 0.04)
    assert action._scene_triangles(a) is action._scene_triangles(scene)
    assert metrics._walk_triangles(b) is metrics._walk_triangles(scene)
    # a scene of other geometry has its own
    other = scene_from_dict(sb.open_table_scene(observer_xy=(2.0, 2.5)))
    assert other.geometry_cache is not scene.geometry_cache


def test_ray_bundle_frames_are_numpys_cross_products():
    """The bundle's ring axes come from a row-wise cross product: bit for bit
    ``np.cross`` (signed zeros too), for lines of sight in every direction."""
    from place_addon.core.scene import _cross_rows

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(400, 3)), rng.normal(size=(400, 3))
    a[::9] = 0.0
    b[::4, 2] = -0.0
    b[1::5] = [0.0, 0.0, 1.0]          # the bundle's helper axes
    assert np.array_equal(_cross_rows(a, b).view(np.int64), np.cross(a, b).view(np.int64))
