"""Cameras and top-down view on hand-built straight-road scenes with known answers.

Scene: highway-env's straight 3-lane road (lane i centred at world y = 4 i, 4 m wide, x in [0, 10000]); the ego
drives lane 1 at x = 200 with heading 0, so world y smaller = the driver's left.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from highway_env.road.road import RoadNetwork

from editwm_env.render.cameras import GRASS, MARKING, ROAD, VIEW_NAMES, CameraConfig, CameraRig, ground_classes
from editwm_env.core.roadmap import RoadMap
from editwm_env.core.scene import Boxes
from editwm_env.render.topdown import compose, render_topdown, score_colours

FRONT, LEFT, RIGHT, REAR = (VIEW_NAMES.index(v) for v in ("front", "left", "right", "rear"))
EGO = np.array([200.0, 4.0, 0.0])


def make_boxes(xy, kind=None, heading=None) -> Boxes:
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    m = len(xy)
    kind = np.zeros(m, dtype=np.int64) if kind is None else np.asarray(kind, dtype=np.int64)
    size = np.where(kind == 1, 2.0, 5.0), np.where(kind == 1, 2.0, 2.0)  # highway-env: vehicle 5 x 2, obstacle 2 x 2
    heading = np.zeros(m) if heading is None else np.asarray(heading, dtype=np.float64)
    return Boxes(xy, heading, size[0], size[1], np.full(m, 20.0), kind)


@pytest.fixture(scope="module")
def roadmap() -> RoadMap:
    return RoadMap.from_network(RoadNetwork.straight_road_network(3))


@pytest.fixture(scope="module")
def rig(roadmap) -> CameraRig:
    return CameraRig(CameraConfig(), roadmap)


@pytest.fixture(scope="module")
def empty(rig) -> np.ndarray:
    return rig.render(EGO, Boxes.empty())


def changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., H, W) bool: pixels that differ between two renders."""
    return (a != b).any(axis=-1)


def near_colour(px: np.ndarray, colour, tol: float) -> np.ndarray:
    return (np.abs(px.astype(float) - np.asarray(colour, dtype=float)) <= tol).all(axis=-1)


# -- basics ------------------------------------------------------------------------------------------------------
def test_shape_dtype_and_config(roadmap, empty):
    assert empty.shape == (4, 64, 128, 3) and empty.dtype == np.uint8
    small = CameraRig(CameraConfig(height=24, width=40), roadmap).render(EGO, make_boxes([[215, 4]]))
    assert small.shape == (4, 24, 40, 3) and small.dtype == np.uint8


@pytest.mark.parametrize(
    "field, value", [("fov_deg", 180.0), ("fov_deg", 0.0), ("height", 0), ("width", -3), ("mount_height", 0.0),
                     ("fog_start", 500.0), ("grass", (0, 0, 300)), ("mount_offsets", ((0.0, 0.0),))]
)
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        CameraConfig(**{field: value})


def test_render_rejects_bad_pose(rig):
    with pytest.raises(ValueError, match="ego_pose"):
        rig.render(np.array([0.0, np.nan, 0.0]), Boxes.empty())
    with pytest.raises(ValueError, match="ego_pose"):
        rig.render(np.zeros(2), Boxes.empty())


def test_deterministic_and_inputs_unchanged(roadmap, rig):
    boxes = make_boxes([[215, 4], [196, 0], [185, 4], [240, 8]], kind=[0, 0, 0, 1])
    pose = EGO.copy()
    before = {f.name: getattr(boxes, f.name).copy() for f in dataclasses.fields(boxes)}
    a = rig.render(pose, boxes)
    b = rig.render(pose, boxes)
    c = CameraRig(CameraConfig(), roadmap).render(pose, boxes)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(pose, EGO)
    for name, value in before.items():
        np.testing.assert_array_equal(getattr(boxes, name), value)


def test_sky_on_top_road_at_the_bottom(rig, empty):
    cfg = rig.config
    top = empty[FRONT, :4].reshape(-1, 3).astype(int)
    assert (top[:, 2] > top[:, 0] + 40).all(), "top rows of the front view should be blue sky"
    bottom_centre = empty[FRONT, -6:, 56:72].reshape(-1, 3)
    assert near_colour(bottom_centre, cfg.asphalt, tol=cfg.texture * 255 + 2).all()


# -- where boxes appear ------------------------------------------------------------------------------------------
def test_vehicle_ahead_is_in_the_front_centre_only(rig, empty):
    img = rig.render(EGO, make_boxes([[215.0, 4.0]]))
    diff = changed(img, empty)
    assert diff[FRONT].sum() > 20
    assert not diff[REAR].any() and not diff[LEFT].any() and not diff[RIGHT].any()
    rows, cols = np.nonzero(diff[FRONT])
    assert abs(cols.mean() - 63.5) < 2.0
    assert diff[FRONT, 32, 64], "the centre pixel should see the vehicle 15 m ahead"
    assert img[FRONT, 32, 64, 2] > img[FRONT, 32, 64, 0], "vehicles are drawn bluish"


def test_vehicle_behind_is_in_the_rear_view_only(rig, empty):
    diff = changed(rig.render(EGO, make_boxes([[185.0, 4.0]])), empty)
    assert diff[REAR].sum() > 20 and diff[REAR, 32, 64]
    assert not diff[FRONT].any() and not diff[LEFT].any() and not diff[RIGHT].any()


def test_left_and_right_views_are_the_drivers_left_and_right(rig, empty):
    # world y smaller = lower lane index = the driver's left
    left = changed(rig.render(EGO, make_boxes([[200.0, 0.0]])), empty)
    right = changed(rig.render(EGO, make_boxes([[200.0, 8.0]])), empty)
    assert left[LEFT].sum() > 200 and not left[RIGHT].any()
    assert right[RIGHT].sum() > 200 and not right[LEFT].any()
    # and within the front view: ahead-left on the image's left half, ahead-right on its right half
    ahead_left = changed(rig.render(EGO, make_boxes([[225.0, 0.0]])), empty)[FRONT]
    ahead_right = changed(rig.render(EGO, make_boxes([[225.0, 8.0]])), empty)[FRONT]
    assert np.nonzero(ahead_left)[1].max() < 64 < np.nonzero(ahead_right)[1].min()
    # in the rear view, the driver's left is on the image's right
    behind_left = changed(rig.render(EGO, make_boxes([[175.0, 0.0]])), empty)[REAR]
    assert np.nonzero(behind_left)[1].min() > 64


def test_a_narrow_front_view_magnifies_the_vehicle_ahead_and_leaves_the_other_views(roadmap, rig, empty):
    boxes = make_boxes([[250.0, 4.0], [200.0, 0.0], [185.0, 8.0]])  # 50 m ahead, beside on the left, behind right
    wide = rig.render(EGO, boxes)
    same = CameraRig(CameraConfig(front_fov_deg=90.0), roadmap).render(EGO, boxes)  # 90 = fov_deg: the default
    np.testing.assert_array_equal(same, wide)
    narrow_rig = CameraRig(CameraConfig(front_fov_deg=40.0), roadmap)
    narrow, narrow_empty = narrow_rig.render(EGO, boxes), narrow_rig.render(EGO, Boxes.empty())
    # left, right and rear keep their 90 deg (also the rows above their horizon, which a narrower front view brings
    # into the rig's ground block, stay their sky)
    np.testing.assert_array_equal(narrow[1:], wide[1:])
    np.testing.assert_array_equal(narrow_empty[1:], empty[1:])
    # the vehicle's 2 m wide rear face 47.5 m ahead, by hand: focal 64 / tan(45 deg) = 64 px -> 2.7 px wide;
    # focal 64 / tan(20 deg) = 175.8 px -> 7.4 px wide (its side faces are hidden straight ahead)
    for img, bare, px in ((wide, empty, 2.7), (narrow, narrow_empty, 7.4)):
        cols = np.unique(np.nonzero(changed(img, bare)[FRONT])[1])
        assert abs(len(cols) - px) <= 1.5, (len(cols), px)
        assert abs(cols.mean() - 63.5) < 1.0
    # the horizon, pitched 5 deg down: 64 tan(5 deg) = 5.6 px above the centre at 90 deg, 15.4 px at 40 deg
    for img, horizon in ((empty, 32 - 5.6), (narrow_empty, 32 - 15.4)):
        blue = img[FRONT, ..., 2].astype(int) - img[FRONT, ..., 0]  # sky: >= 30 (its horizon colour); ground: < 20
        assert (blue[: int(horizon) - 1] > 25).all(), "sky above the horizon"
        assert (blue[int(horizon) + 4 :] < 20).all(), "ground (fogged towards the horizon) below it"


def test_boxes_beyond_max_distance_are_not_drawn(rig, empty):
    far = rig.render(EGO, make_boxes([[200.0 + rig.config.max_distance + 5.0, 4.0]]))
    np.testing.assert_array_equal(far, empty)


def test_rotating_the_world_and_the_ego_together_changes_nothing():
    cfg = CameraConfig(texture=0.0)  # the texture is fixed to world cells: switch it off for this invariance
    straight = RoadMap.from_network(RoadNetwork.straight_road_network(3))
    turned = RoadMap.from_network(RoadNetwork.straight_road_network(3, angle=0.7))
    boxes = make_boxes([[215.0, 4.0], [200.0, 0.0], [190.0, 8.0]])
    a = CameraRig(cfg, straight).render(EGO, boxes)
    lane = turned.lanes[1]
    s, r = np.array([200.0, 215.0, 200.0, 190.0]), np.array([0.0, 0.0, -4.0, 4.0])  # ego, then the boxes
    xy = lane.position(s, r)
    moved = make_boxes(xy[1:], heading=np.full(3, lane.heading))
    b = CameraRig(cfg, turned).render(np.array([*xy[0], lane.heading]), moved)
    assert (a == b).all(axis=-1).mean() > 0.995
    # facing backwards: the front view shows what the rear view showed, left and right swap (the light is fixed
    # to the ego, so compare with flat-lit boxes)
    flat = dataclasses.replace(cfg, ambient=1.0)
    a = CameraRig(flat, straight).render(EGO, boxes)
    c = CameraRig(flat, straight).render(np.array([*EGO[:2], np.pi]), boxes)
    for v, w in ((FRONT, REAR), (LEFT, RIGHT), (RIGHT, LEFT), (REAR, FRONT)):
        assert (a[v] == c[w]).all(axis=-1).mean() > 0.995


@pytest.mark.parametrize("near_kind, far_kind", [(0, 1), (1, 0)])
def test_nearest_box_wins(roadmap, near_kind, far_kind):
    rig = CameraRig(CameraConfig(obstacle_height=2.0), roadmap)  # a tall near obstacle can hide a far vehicle
    near_xy, far_xy = [211.0, 4.0], [226.0, 4.0]
    empty = rig.render(EGO, Boxes.empty())
    near = rig.render(EGO, make_boxes([near_xy], kind=[near_kind]))
    far = rig.render(EGO, make_boxes([far_xy], kind=[far_kind]))
    both = rig.render(EGO, make_boxes([far_xy, near_xy], kind=[far_kind, near_kind]))
    swapped = rig.render(EGO, make_boxes([near_xy, far_xy], kind=[near_kind, far_kind]))  # order must not matter
    overlap = changed(near, empty) & changed(far, empty)
    assert overlap[FRONT].sum() > 5
    np.testing.assert_array_equal(both[overlap], near[overlap])
    np.testing.assert_array_equal(swapped, both)
    assert (both[overlap] != far[overlap]).any(axis=-1).all()
    px = both[FRONT][overlap[FRONT]].astype(int)  # vehicles bluish, obstacles orange
    assert ((px[:, 2] > px[:, 0]) if near_kind == 0 else (px[:, 0] > px[:, 2])).all()


# -- ground ------------------------------------------------------------------------------------------------------
def test_ground_classes_follow_line_types(roadmap):
    # lane 0: (CONTINUOUS_LINE, STRIPED->NONE); lane 1: (STRIPED, NONE); lane 2: (STRIPED, CONTINUOUS_LINE)
    pts = np.array([
        [101.0, -2.0],  # lane 0 outer edge, solid
        [104.0, -2.0],  # solid: painted in the gap of the dashes too
        [101.0, 2.0],  # lane 0 | 1 boundary, STRIPED: dash (s mod 9 < 3)
        [104.0, 2.0],  # ... gap
        [101.0, 6.0],  # lane 1 | 2 boundary, STRIPED: dash
        [107.0, 6.0],  # ... gap
        [104.0, 10.0],  # lane 2 outer edge, solid
        [104.0, 4.0],  # lane 1 centre: road
        [104.0, 10.3],  # just outside the road
        [-0.5, 4.0],  # before the road starts (strict longitudinal bounds)
    ])
    expected = [MARKING, MARKING, MARKING, ROAD, MARKING, ROAD, MARKING, ROAD, GRASS, GRASS]
    np.testing.assert_array_equal(ground_classes(roadmap.lanes, pts, 0.15), expected)


def test_paved_areas_are_painted_as_road_where_dac_counts_them_drivable(roadmap):
    """A junction's box (RoadMap.areas) is asphalt in the cameras and the top-down view, as it is drivable for DAC;
    lane markings inside it stay markings, and the ground beyond it stays grass."""
    area = np.array([[120.0, 12.0, 130.0, 20.0]])  # beside the road's left edge (y = 10)
    pts = np.array([[125.0, 15.0], [120.0, 12.0], [130.0, 20.0], [125.0, 21.0], [119.0, 15.0],
                    [104.0, 10.0]])  # inside, both corners (borders included), beyond it twice, a solid line
    expected = [ROAD, ROAD, ROAD, GRASS, GRASS, MARKING]
    np.testing.assert_array_equal(ground_classes(roadmap.lanes, pts, 0.15, areas=area), expected)
    assert ground_classes(roadmap.lanes, pts[:1], 0.15)[0] == GRASS  # without the area: grass
    paved = RoadMap(roadmap.lanes, areas=area)
    assert paved.drivable(pts[:3]).all() and not paved.drivable(pts[3:5]).any()  # the same rule as DAC's
    cfg = CameraConfig()
    look_at_area = np.array([110.0, 16.0, 0.0])  # the ego 10 m before the area, looking along it
    front = CameraRig(cfg, paved).render(look_at_area, Boxes.empty())[FRONT]
    plain = CameraRig(cfg, roadmap).render(look_at_area, Boxes.empty())[FRONT]
    grass_now = near_colour(front, cfg.grass, tol=40).sum()
    assert grass_now < near_colour(plain, cfg.grass, tol=40).sum()  # the area took grass pixels...
    assert near_colour(front, cfg.asphalt, tol=40).sum() > near_colour(plain, cfg.asphalt, tol=40).sum()  # ...as road
    top = render_topdown(paved, look_at_area, Boxes.empty())
    top_plain = render_topdown(roadmap, look_at_area, Boxes.empty())
    assert (top != top_plain).any()


def test_lane_markings_are_visible_in_the_front_view(rig, empty):
    marking = near_colour(empty[FRONT], rig.config.marking, tol=10)
    rows, cols = np.nonzero(marking[40:])
    assert (cols < 64).sum() > 5 and (cols >= 64).sum() > 5, "the ego lane's striped boundaries on both sides"
    # the dashes are 3 m on / 6 m off: moving the ego 4.5 m (half a period) moves them
    moved = near_colour(rig.render(EGO + np.array([4.5, 0.0, 0.0]), Boxes.empty())[FRONT], rig.config.marking, 10)
    assert (moved[40:] != marking[40:]).sum() > 10


def test_off_road_shows_grass(rig):
    img = rig.render(EGO + np.array([0.0, 30.0, 0.0]), Boxes.empty())
    bottom = img[FRONT, -16:].reshape(-1, 3).astype(int)
    green = (bottom[:, 1] > bottom[:, 0] + 20) & (bottom[:, 1] > bottom[:, 2] + 20)
    assert green.mean() > 0.95


# -- top-down and composite ------------------------------------------------------------------------------------
def test_topdown_layout_and_candidates(roadmap):
    boxes = make_boxes([[200.0, 0.0], [225.0, 4.0]])
    base = render_topdown(roadmap, EGO, Boxes.empty())
    assert base.shape == (256, 512, 3) and base.dtype == np.uint8
    td = render_topdown(roadmap, EGO, boxes)
    rows, cols = np.nonzero(changed(td, base))
    ego_col, ego_row = 0.25 * 512, 128
    left = cols < ego_col + 20  # the box beside the ego, left of the one ahead
    assert rows[left].max() < ego_row, "the driver's left is up"
    assert cols[~left].min() > ego_col + 20, "forward is to the right"

    t = np.arange(1, 9) * 0.5
    plans = np.zeros((3, 8, 3))
    plans[:, :, 0] = 15.0 * t
    plans[:, :, 1] = np.array([-4.0, 0.0, 4.0])[:, None] * (t / 4.0)[None]
    grey = render_topdown(roadmap, EGO, Boxes.empty(), plans)
    scored = render_topdown(roadmap, EGO, Boxes.empty(), plans, scores=np.array([0.0, 0.5, 1.0]))
    rescored = render_topdown(roadmap, EGO, Boxes.empty(), plans, scores=np.array([1.0, 0.5, 0.0]))
    chosen = render_topdown(roadmap, EGO, Boxes.empty(), plans, np.array([0.0, 0.5, 1.0]), chosen=plans[2],
                            expert=plans[0])
    assert changed(grey, base).sum() > 100
    assert changed(scored, grey).sum() > 100 and changed(rescored, scored).sum() > 100
    assert changed(chosen, scored).sum() > 100
    np.testing.assert_array_equal(score_colours(np.array([0.0, 1.0]))[:, [0, 1]] > 100, [[True, False], [False, True]])
    with pytest.raises(ValueError, match="scores"):
        render_topdown(roadmap, EGO, Boxes.empty(), plans, scores=np.zeros(2))


def test_compose_shapes(rig, roadmap, empty):
    td = render_topdown(roadmap, EGO, Boxes.empty())
    out = compose(td, empty)
    assert out.dtype == np.uint8 and out.shape == (256 + 2 + 64, 512, 3)
    titled = compose(td, empty, title="step 3 score 0.75")
    assert titled.shape[0] > out.shape[0] and titled.shape[1] == 512
    big = compose(np.zeros((100, 1024, 3), np.uint8), empty)  # cameras are enlarged 2x to fill the width
    assert big.shape == (100 + 2 + 128, 1024, 3)
    with pytest.raises(ValueError, match="cameras"):
        compose(td, empty[:3])


# -- the road users' depth image ------------------------------------------------------------------------------------
def test_depth_image_known_answer(rig, empty):
    """A 5 m vehicle 15 m ahead: its rear face is 12.5 m ahead of the camera (mounted at the ego centre), so the
    ray through the front view's centre (pitched down 5 degrees, aimed 0.5 px off the axis) meets it after
    12.5 / cos(5 deg) = 12.55 m; the depth is finite exactly on the pixels the vehicle changes, and the image is
    the one rendered without depth."""
    boxes = make_boxes([[215.0, 4.0]])
    cfg = rig.config
    assert cfg.mount_offsets[FRONT] == (0.0, 0.0) and cfg.pitch_deg == 5.0  # the constants of the known answer
    img, depth = rig.render(EGO, boxes, depth=True)
    assert np.array_equal(img, rig.render(EGO, boxes))
    assert depth.shape == (4, cfg.height, cfg.width) and depth.dtype == np.float32
    assert depth[FRONT, 32, 64] == pytest.approx(12.5 / np.cos(np.radians(5.0)), rel=5e-3)
    np.testing.assert_array_equal(np.isfinite(depth), changed(img, empty))
    assert np.all(depth[np.isfinite(depth)] >= 12.5)


def test_depth_image_without_road_users_is_empty(rig):
    img, depth = rig.render(EGO, Boxes.empty(), depth=True)
    assert np.isinf(depth).all() and np.array_equal(img, rig.render(EGO, Boxes.empty()))
    far = make_boxes([[200.0 + 400.0, 4.0]])  # beyond max_distance: not drawn, no depth
    assert np.isinf(rig.render(EGO, far, depth=True)[1]).all()


@pytest.mark.parametrize("env_id", ["EditWM/Merge-v0", "EditWM/Intersection-v0", "EditWM/Roundabout-v0"])
def test_per_lane_bounds_change_no_pixel(env_id, monkeypatch):
    """The rig evaluates each lane only at the points within its box: every image equals the one painted with
    every lane at every point, on the curved and sine lanes too, near and far from the road, with wide lines."""
    import gymnasium as gym

    from editwm_env.render import cameras

    env = gym.make(env_id, config={"camera": {"height": 48, "width": 96, "marking_max_width": 2.5}})
    env.reset(seed=0)
    roadmap = env.unwrapped.roadmap
    rigs = [CameraRig(env.unwrapped.config.camera, roadmap), CameraRig(CameraConfig(height=24, width=48), roadmap)]
    env.close()
    lanes = roadmap.lanes
    rng = np.random.default_rng(0)
    poses = []
    for lane in rng.choice(len(lanes), 6, replace=False):  # on lanes, off them, and anywhere near the network
        s = rng.uniform(0.0, lanes[lane].length)
        for r in (0.0, 6.0):
            xy = lanes[lane].position(np.array(s), np.array(r))
            poses.append([*xy, float(lanes[lane].heading_at(np.array(s))) + rng.normal(0.0, 0.3)])
    ground = cameras.ground_classes
    no_bounds = lambda *a, bounds=None, **k: ground(*a, **k)  # noqa: E731
    for rig in rigs:
        for pose in poses:
            pose = np.array(pose)
            fast = rig.render(pose, make_boxes(np.zeros((0, 2))))
            with monkeypatch.context() as m:
                m.setattr(cameras, "ground_classes", no_bounds)
                full = rig.render(pose, make_boxes(np.zeros((0, 2))))
            np.testing.assert_array_equal(fast, full)
    assert ground(lanes[:1], np.zeros((2, 2)), bounds=np.array([[50.0, 50.0, 60.0, 60.0]])).tolist() == [0, 0]
    with pytest.raises(ValueError, match=r"bounds must be \(len\(lanes\), 4\) = \(1, 4\)"):
        ground(lanes[:1], np.zeros((2, 2)), bounds=np.zeros((2, 4)))
