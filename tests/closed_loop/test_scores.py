"""Scores: the leaderboard's penalty products, route completion and the per-task summary,
against hand-worked values."""

import pytest

from cict_jax.closed_loop import scores
from cict_jax.sim import scene


def test_infraction_score_is_the_product_of_the_penalties():
    assert scores.infraction_score({"vehicle": 2}) == pytest.approx(0.36)
    assert scores.infraction_score({"pedestrian": 1, "static": 1}) == pytest.approx(0.5 * 0.65)
    assert scores.infraction_score({}) == 1.0
    with pytest.raises(ValueError, match="unknown kind 'tree'"):
        scores.infraction_score({"tree": 1})


def test_collision_class_takes_the_most_severe_kind():
    assert scores.collision_class([]) is None
    assert scores.collision_class([scene.KIND_BUILDING]) == "static"
    assert scores.collision_class([scene.KIND_PARKED_CAR, scene.KIND_BUILDING]) == "vehicle"
    assert scores.collision_class([scene.KIND_CAR, scene.KIND_PEDESTRIAN]) == "pedestrian"


def test_route_completion_subtracts_the_distance_driven_off_the_lane():
    assert scores.route_completion(50.0, 200.0, 0.0) == pytest.approx(25.0)
    assert scores.route_completion(200.0, 200.0, 20.0) == pytest.approx(90.0)
    assert scores.route_completion(250.0, 200.0, 0.0) == 100.0
    assert scores.route_completion(-3.0, 200.0, 0.0) == 0.0
    with pytest.raises(ValueError, match="route_to_drive"):
        scores.route_completion(1.0, 0.0, 0.0)


def _episode(task, success, rc, collisions=None, failure=None):
    coll = {"vehicle": 0, "pedestrian": 0, "static": 0, **(collisions or {})}
    inf = scores.infraction_score(coll)
    return {"task": task, "success": success, "failure": failure, "route_completion": rc,
            "infraction_score": inf, "driving_score": rc * inf, "collisions": coll,
            "lane_departures": 1, "time_s": 10.0, "max_abs_jerk": 2.0,
            "max_abs_lateral_accel": 1.0, "nan_plans": 0}


def test_summary_per_task():
    eps = [_episode("empty", True, 100.0), _episode("empty", False, 40.0, {"vehicle": 1},
                                                    "collision_vehicle"),
           _episode("dense", False, 10.0, failure="timeout")]
    out = scores.summarize(eps)
    assert out["empty"]["success_rate"] == 50.0
    assert out["empty"]["driving_score"] == pytest.approx((100.0 + 40.0 * 0.6) / 2)
    assert out["empty"]["collisions"] == {"pedestrian": 0, "vehicle": 1, "static": 0}
    assert out["empty"]["failures"] == {"collision_vehicle": 1}
    assert out["dense"]["failures"] == {"timeout": 1} and out["dense"]["episodes"] == 1


def test_summary_counts_collision_types_and_reads_old_records():
    hit = _episode("dense", False, 30.0, {"vehicle": 1}, "collision_vehicle")
    eps = [{**hit, "collision_detail": {"type": "rear_end"}},
           {**hit, "collision_detail": {"type": "rear_end"}},
           {**hit, "collision_detail": {"type": "head_on"}},
           {**_episode("dense", True, 100.0), "collision_detail": None},
           _episode("empty", True, 100.0)]  # written before collision_detail existed
    out = scores.summarize(eps)
    assert out["dense"]["collision_types"] == {"rear_end": 2, "head_on": 1}
    assert out["empty"]["collision_types"] == {}


def test_the_lane_side_is_weighted_by_moving_time_and_skips_old_records():
    base = _episode("regular", False, 20.0)
    eps = [{**base, "moving_time_s": 10.0, "left_of_lane_s": 4.0, "right_of_lane_s": 0.0,
            "lane_offset_mean_m": 0.6},
           {**base, "moving_time_s": 30.0, "left_of_lane_s": 0.0, "right_of_lane_s": 6.0,
            "lane_offset_mean_m": -0.2},
           {**base, "moving_time_s": 0.0, "left_of_lane_s": 0.0, "right_of_lane_s": 0.0,
            "lane_offset_mean_m": None},  # never moved
           base]  # written before these fields existed
    side = scores.summarize(eps)["regular"]["lane_side"]
    assert side["moving_time_s"] == 40.0
    assert side["left_pct"] == pytest.approx(10.0) and side["right_pct"] == pytest.approx(15.0)
    assert side["mean_offset_m"] == pytest.approx((0.6 * 10 - 0.2 * 30) / 40)
    assert scores.summarize([base])["regular"]["lane_side"] is None
