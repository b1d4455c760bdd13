"""The heading-up top view: where the ego, a building and the plan land, worked out by hand."""

import dataclasses

import numpy as np
import pytest

from cict_jax.closed_loop import top_view
from cict_jax.sim import scene as scene_lib
from cict_jax.sim import town as town_lib
from cict_jax.sim import vehicle as vehicle_lib
from cict_jax.sim import world as world_lib

SIZE, METRES = 320, 60.0
PPM = SIZE / METRES  # 5.33 pixels per metre


@pytest.fixture(scope="module")
def empty_world():
    town = town_lib.generate_town(
        3, town_lib.TownConfig(num_blocks_x=2, num_blocks_y=2, link_removal=0.0)
    )
    return world_lib.reset(town, 0, world_lib.WorldConfig(density="empty", route_min_length=100))


def _place_ego(state, x, y, yaw):
    ego = vehicle_lib.VehicleState(x=float(x), y=float(y), yaw=float(yaw), v=0.0)
    return dataclasses.replace(state, ego=ego)


def _expected_pixel(x_fwd, y_left):
    """Ego-frame metres -> (row, col): the rear axle at (0.65 * 320, 160), ego +x up, +y left."""
    return 0.65 * SIZE - PPM * x_fwd, SIZE / 2 - PPM * y_left


def _at(image, row, col):
    return tuple(int(v) for v in image[int(round(row)), int(round(col))])


@pytest.mark.parametrize("yaw", [0.0, 0.4, -2.5])
def test_ego_box_is_drawn_heading_up_at_the_rear_axle_anchor(empty_world, yaw):
    state = _place_ego(empty_world, 500.0, 500.0, yaw)  # far from the town: nothing else drawn
    image = top_view.render_top_view(state, np.zeros((0, 2)), size=SIZE, metres=METRES)
    assert image.shape == (SIZE, SIZE, 3) and image.dtype == np.uint8
    vp = state.static.config.vehicle
    centre = vp.length / 2 - vp.rear_overhang  # body centre, metres ahead of the rear axle
    # Inside the body: its centre, 0.5 m inside its front and side edges (clear of the
    # anti-aliased outline).
    for x_fwd, y_left in [(centre, 0.0), (centre + vp.length / 2 - 0.5, 0.0),
                          (centre, vp.width / 2 - 0.5), (centre, -(vp.width / 2 - 0.5))]:
        assert _at(image, *_expected_pixel(x_fwd, y_left)) == top_view.EGO_COLOR
    # Outside: 0.5 m beyond the front, the rear and each side (the long axis is vertical
    # whatever the world yaw).
    for x_fwd, y_left in [(centre + vp.length / 2 + 0.5, 0.0), (centre - vp.length / 2 - 0.5, 0.0),
                          (centre, vp.width / 2 + 0.5), (centre, -(vp.width / 2 + 0.5))]:
        assert _at(image, *_expected_pixel(x_fwd, y_left)) == top_view.BACKGROUND_COLOR


def test_building_lands_where_its_ego_frame_position_says(empty_world):
    town = empty_world.static.town
    buildings = np.nonzero(town.static_kinds == scene_lib.KIND_BUILDING)[0]
    b = buildings[np.argmax(town.static_boxes[buildings, 4] * town.static_boxes[buildings, 5])]
    bx, by = town.static_boxes[b, :2]
    yaw, ahead, left = 0.4, 12.0, 8.0
    # Put the ego so that the building centre is 12 m ahead and 8 m to its left.
    ego_x = bx - (np.cos(yaw) * ahead - np.sin(yaw) * left)
    ego_y = by - (np.sin(yaw) * ahead + np.cos(yaw) * left)
    state = _place_ego(empty_world, ego_x, ego_y, yaw)
    image = top_view.render_top_view(state, np.zeros((0, 2)), size=SIZE, metres=METRES)
    row, col = _expected_pixel(ahead, left)
    assert _at(image, row, col) == tuple(int(c) for c in town.static_colors[b])
    np.testing.assert_allclose(
        top_view.world_to_top_view(np.array([[bx, by]]), state.ego_pose, size=SIZE,
                                   metres=METRES)[0],
        [col, row], atol=1e-9)


def test_plan_and_driven_path_are_drawn_in_their_colours(empty_world):
    yaw = 1.0
    state = _place_ego(empty_world, 500.0, 500.0, yaw)
    fwd, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    origin = state.ego_pose[:2]
    # The plan: a straight segment 15 to 25 m ahead, 6 m to the right; the driven path: 5 to
    # 15 m behind, on the ego's axis.
    plan = origin + np.linspace(15, 25, 11)[:, None] * fwd - 6.0 * left
    driven = origin - np.linspace(15, 5, 11)[:, None] * fwd
    image = top_view.render_top_view(state, driven, plan, size=SIZE, metres=METRES)
    for (x_fwd, y_left), color in [((20.0, -6.0), top_view.PLAN_COLOR),
                                   ((-10.0, 0.0), top_view.DRIVEN_COLOR)]:
        row, col = _expected_pixel(x_fwd, y_left)
        window = image[int(round(row)) - 1 : int(round(row)) + 2,
                       int(round(col)) - 1 : int(round(col)) + 2].reshape(-1, 3).astype(int)
        assert np.abs(window - np.array(color)).sum(-1).min() <= 6


def test_segment_from_far_outside_is_drawn_where_it_crosses_the_view(empty_world):
    yaw = -0.7
    state = _place_ego(empty_world, 500.0, 500.0, yaw)
    fwd = np.array([np.cos(yaw), np.sin(yaw)])
    origin = state.ego_pose[:2]
    # One straight segment from 300 m behind the car to its rear axle: only its end is near.
    driven = np.stack([origin - 300.0 * fwd, origin])
    image = top_view.render_top_view(state, driven, [], size=SIZE, metres=METRES)
    row, col = _expected_pixel(-15.0, 0.0)
    assert _at(image, row, col) == top_view.DRIVEN_COLOR
    assert _at(image, row, col + 8) == top_view.BACKGROUND_COLOR


def test_bad_arguments_are_named(empty_world):
    with pytest.raises(ValueError, match="size"):
        top_view.render_top_view(empty_world, np.zeros((0, 2)), size=8)
    with pytest.raises(ValueError, match="metres"):
        top_view.render_top_view(empty_world, np.zeros((0, 2)), metres=-1.0)
    with pytest.raises(ValueError, match=r"\(M, 2\)"):
        top_view.render_top_view(empty_world, np.zeros((4, 3)))
