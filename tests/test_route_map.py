import math

import numpy as np
import pytest

from cict_jax import route_map as rm


def l_route():
    """East along y = 0 from x = 0 to 100, then north to y = 100 (a left turn)."""
    a = np.stack([np.linspace(0, 100, 201), np.zeros(201)], 1)
    b = np.stack([np.full(200, 100.0), np.linspace(0.5, 100, 200)], 1)
    return np.concatenate([a, b])


@pytest.fixture(scope="module")
def raster():
    return rm.route_raster(l_route(), bounds=(-40, -40, 140, 140))


def route_mask(img):
    assert img.shape == (128, 256, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img[..., 0], img[..., 1])
    return img[..., 0] > 127


def test_raster_resolution_and_width(raster):
    assert raster.resolution == pytest.approx(1 / 12)
    # Across the straight part the line is 2.5 m = 30 px wide.
    col = int(round((50 - raster.origin[0]) / raster.resolution))
    on = np.flatnonzero(raster.image[:, col] > 127)
    assert abs(len(on) - 30) <= 2
    centre_row = (0 - raster.origin[1]) / raster.resolution
    assert abs(on.mean() - centre_row) < 1


def test_crop_heading_up_vehicle_at_bottom_centre(raster):
    # On the route, heading east: the route runs straight up the middle of R.
    img = rm.crop_route_map(raster, np.array([50.0, 0.0]), 0.0)
    mask = route_mask(img)
    cols = np.flatnonzero(mask[64])
    # 2.5 m of 25 m across 256 columns: ~25.6 columns, centred on column 127.5.
    assert abs(len(cols) - 25.6) <= 2 and abs(cols.mean() - 127.5) < 1
    assert mask[:, 127].all()
    # Offset 3 m to the right of the route (y = -3): the route appears 3 m to the left.
    img = rm.crop_route_map(raster, np.array([50.0, -3.0]), 0.0)
    cols = np.flatnonzero(route_mask(img)[64])
    assert abs(cols.mean() - (127.5 - 3 * 256 / 25)) < 1


def test_crop_rotates_with_yaw_and_shows_the_turn(raster):
    # 10 m before the corner heading east: the route turns left 10 m ahead.
    mask = route_mask(rm.crop_route_map(raster, np.array([90.0, 0.0]), 0.0))
    row_turn = int(round(128 - 10 * 128 / 20))  # 10 m ahead
    # The northbound leg is a band across R at 10 m ahead, from the centre to the left edge.
    assert mask[row_turn, :120].all()
    assert not mask[row_turn - 10:row_turn + 10, 150:].any()
    # The route does not go on straight past the corner.
    assert not mask[: row_turn - 12, 120:136].any()
    assert mask[row_turn:, 127].all()
    # Same place, heading north (yaw = pi/2): the eastbound leg behind-left is now below the
    # bottom edge except near the corner, and the northbound leg 10 m to the right runs up.
    mask_n = route_mask(rm.crop_route_map(raster, np.array([90.0, 0.0]), math.pi / 2))
    col = int(round(127.5 + 10 * 256 / 25))
    assert mask_n[:100, col - 2:col + 3].any(axis=1).all()


def test_draw_route_map_matches_the_raster_crop(raster):
    rng = np.random.default_rng(0)
    for _ in range(5):
        gps = np.array([rng.uniform(20, 100), rng.uniform(-3, 3)])
        yaw = rng.uniform(-0.5, 0.5)
        a = route_mask(rm.crop_route_map(raster, gps, yaw))
        b = route_mask(rm.draw_route_map(l_route(), gps, yaw))
        union = (a | b).sum()
        assert union > 500 and (a & b).sum() / union > 0.95


def test_road_network_is_drawn_under_the_route():
    roads = (np.array([[0.0, 8.0], [100.0, 8.0]]),)  # 7 m wide, 8 m to the left
    img = rm.draw_route_map(l_route(), np.array([50.0, 0.0]), 0.0, roads=roads)
    values = set(np.unique(img[64]))
    assert rm.ROAD_VALUE in values and 255 in values


def test_far_route_gives_an_empty_map_and_bad_inputs():
    assert not rm.draw_route_map(l_route(), np.array([500.0, 500.0]), 0.0).any()
    with pytest.raises(ValueError, match="route_xy"):
        rm.draw_route_map(np.zeros((3, 3)), np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="gps_xy and yaw"):
        rm.draw_route_map(l_route(), np.array([np.nan, 0.0]), 0.0)
    with pytest.raises(ValueError, match="bounds"):
        rm.route_raster(l_route(), bounds=(10, 0, 0, 10))
