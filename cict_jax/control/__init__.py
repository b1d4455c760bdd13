"""Trajectory tracking by time: the paper's controller, plan interface and odometry (NumPy)."""

from cict_jax.control.controller import (
    Control,
    ControllerConfig,
    Reference,
    control,
    longitudinal_accel,
    rear_wheel_feedback_steer,
    reference_from_kinematics,
    to_current_frame,
    tracking_errors,
)
from cict_jax.control.odometry import OdometryState, init_odometry, update_odometry
from cict_jax.control.tracking import (
    ConstantVelocityPlan,
    Plan,
    SampledPlan,
    TrackStatus,
    lookahead_point,
    plan_reference,
    point_tracking_control,
    query_time,
    track,
    track_plan,
)

__all__ = [
    "ConstantVelocityPlan",
    "Control",
    "ControllerConfig",
    "OdometryState",
    "Plan",
    "Reference",
    "SampledPlan",
    "TrackStatus",
    "control",
    "init_odometry",
    "longitudinal_accel",
    "lookahead_point",
    "plan_reference",
    "point_tracking_control",
    "query_time",
    "rear_wheel_feedback_steer",
    "reference_from_kinematics",
    "to_current_frame",
    "track",
    "track_plan",
    "tracking_errors",
    "update_odometry",
]
