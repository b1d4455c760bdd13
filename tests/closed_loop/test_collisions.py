"""Collision types from hand-placed boxes: which sides touch and what that makes the collision,
independent of where the scene is and how it is turned."""

import math

import numpy as np
import pytest

from cict_jax.closed_loop import collisions
from cict_jax.sim import scene

L, W = 4.6, 1.9  # a car body


def car(x, y, yaw_deg, length=L, width=W):
    return np.array([x, y, 0.0, math.radians(yaw_deg), length, width, 1.5])


EGO = car(0.0, 0.0, 0.0)
# (other box, its speed, expected type, ego side, other side); the ego at the origin heading +x.
CASES = [
    (car(4.3, 0.2, 0.0), 5.0, "rear_end", "front", "rear"),
    (car(-4.3, -0.2, 5.0), 8.0, "struck_from_behind", "rear", "front"),
    (car(4.4, 0.3, 180.0), 6.0, "head_on", "front", "front"),
    (car(3.1, 0.4, 90.0), 6.0, "ego_into_side", "front", "left"),
    (car(0.3, -3.0, 90.0), 6.0, "struck_in_side", "right", "front"),
    (car(0.0, 1.7, 2.0), 6.0, "sideswipe", "left", "right"),
    (car(4.3, 0.0, 0.0), 0.1, "stopped_car", "front", "rear"),
]


@pytest.mark.parametrize(("other", "speed", "kind", "ego_side", "other_side"), CASES)
def test_collision_types_of_hand_placed_cars(other, speed, kind, ego_side, other_side):
    rec = collisions.describe(EGO, 7.0, other[None], np.array([scene.KIND_CAR]),
                              np.array([speed]))
    assert (rec["type"], rec["ego_side"], rec["other_side"]) == (kind, ego_side, other_side)
    assert rec["type"] in collisions.TYPES
    assert rec["ego_speed"] == 7.0 and rec["other_speed"] == speed


@pytest.mark.parametrize("turn_deg", [0.0, 37.0, 90.0, 181.0, -123.0])
@pytest.mark.parametrize(("other", "speed", "kind", "ego_side", "other_side"), CASES)
def test_the_type_does_not_depend_on_where_the_scene_is_or_how_it_is_turned(
    other, speed, kind, ego_side, other_side, turn_deg
):
    a = math.radians(turn_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    shift = np.array([123.4, -56.7])

    def moved(box):
        out = box.copy()
        out[:2] = rot @ box[:2] + shift
        out[3] = box[3] + a
        return out

    rec = collisions.describe(moved(EGO), 7.0, moved(other)[None], np.array([scene.KIND_CAR]),
                              np.array([speed]))
    assert rec["type"] == kind
    turned = (math.degrees(other[3]) + 180.0) % 360.0 - 180.0
    assert rec["heading_gap_deg"] == pytest.approx(abs(turned), abs=1e-6)


def test_contact_point_is_the_mean_of_the_corners_inside_the_other_box():
    # 0.6 m of overlap: the other car's rear corners (x = 1.7) lie inside the ego and the
    # ego's front corners (x = 2.3) inside the other car; their mean is (2.0, 0).
    other = car(2.0 - 0.3 + L / 2, 0.0, 0.0)
    np.testing.assert_allclose(collisions.contact_point(EGO, other), [2.0, 0.0], atol=1e-9)
    # Crossed edges with no corner inside either box: the midpoint of the centres.
    long_thin = np.array([0.0, 0.0, 0.0, 0.0, 10.0, 0.2, 1.0])
    cross = np.array([0.0, 0.0, 0.0, math.pi / 2, 10.0, 0.2, 1.0])
    np.testing.assert_allclose(collisions.contact_point(long_thin, cross), [0.0, 0.0],
                               atol=1e-9)


@pytest.mark.parametrize(("point", "side"), [((2.0, 0.5), "front"), ((-2.2, -0.9), "rear"),
                                               ((0.5, 0.9), "left"), ((-0.5, -0.94), "right"),
                                               ((2.3, 0.95), "front")])
def test_contact_side_scales_by_the_half_length_and_half_width(point, side):
    assert collisions.contact_side(EGO, np.array(point)) == side


def test_other_kinds_and_the_most_severe_box_is_described():
    ped = np.array([2.4, 0.0, 0.0, math.pi / 2, 0.5, 0.6, 1.75])
    building = np.array([3.0, 0.0, 0.0, 0.0, 2.0, 10.0, 6.0])
    parked = car(4.2, 0.0, 0.0)
    for box, kind, expected in [(ped, scene.KIND_PEDESTRIAN, "pedestrian"),
                                (building, scene.KIND_BUILDING, "static"),
                                (parked, scene.KIND_PARKED_CAR, "parked_car")]:
        rec = collisions.describe(EGO, 3.0, box[None], np.array([kind]), np.array([0.0]))
        assert rec["type"] == expected
    both = collisions.describe(EGO, 3.0, np.stack([building, ped]),
                               np.array([scene.KIND_BUILDING, scene.KIND_PEDESTRIAN]),
                               np.array([0.0, 1.2]))
    assert both["type"] == "pedestrian" and both["other_speed"] == 1.2


def test_no_box_is_no_collision_and_bad_input_is_named():
    assert collisions.describe(EGO, 3.0, np.zeros((0, 7)), np.zeros(0), np.zeros(0)) is None
    with pytest.raises(ValueError, match="kinds, speeds: expected 1 values"):
        collisions.describe(EGO, 3.0, car(4.0, 0.0, 0.0)[None], np.array([1, 1]),
                            np.array([0.0]))
    with pytest.raises(ValueError, match="other_kind"):
        collisions.collision_type("front", "rear", 0.0, 99, 3.0)
