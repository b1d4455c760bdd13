"""The IMU's accelerometer: the ego's acceleration in its own frame (forward, left), m/s^2.

The true value is the bicycle model's: forward, the acceleration applied over the last step;
left, the centripetal v^2 tan(delta) / L of the last steering angle (a car on a circle of
curvature kappa at speed v accelerates towards its centre by v^2 kappa). It is what a
trajectory label's acceleration at t = 0 holds (``sim.drive``: heading x accel + normal x
v^2 kappa), read one world step later: the label takes the command applied after t0, the
sensor the one applied before (the car cannot measure a command that has not acted yet).

A reading adds a constant bias per drive (a consumer MEMS accelerometer's turn-on bias) and
white noise per reading; gravity is removed, as the road is flat. Pure functions of their
inputs and a NumPy generator: the same seed gives the same noise.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class ImuConfig:
    """Noise of the accelerometer.

    Attributes:
      accel_bias_sigma: standard deviation of the constant bias of a drive, per axis, m/s^2.
      accel_white: white noise per reading, per axis, m/s^2.
    """

    accel_bias_sigma: float = 0.05
    accel_white: float = 0.05

    def __post_init__(self) -> None:
        for name in ("accel_bias_sigma", "accel_white"):
            value = getattr(self, name)
            if not value >= 0:
                raise ValueError(f"ImuConfig.{name}: must be >= 0 m/s^2, got {value}")


def draw_bias(rng: np.random.Generator, config: ImuConfig = ImuConfig()) -> np.ndarray:
    """(2,) the constant accelerometer bias of one drive, m/s^2 (forward, left)."""
    return rng.normal(0.0, config.accel_bias_sigma, 2)


def true_acceleration(speed: float, accel: float, steer: float, wheelbase: float
                      ) -> np.ndarray:
    """(2,) the bicycle model's acceleration in the ego frame, m/s^2: (``accel``,
    ``speed``^2 tan(``steer``) / ``wheelbase``)."""
    if not wheelbase > 0:
        raise ValueError(f"wheelbase: expected > 0 metres, got {wheelbase}")
    return np.array([float(accel), float(speed) ** 2 * float(np.tan(steer)) / wheelbase])


def read_accelerometer(true_accel: np.ndarray, bias: np.ndarray, rng: np.random.Generator,
                       config: ImuConfig = ImuConfig()) -> np.ndarray:
    """(2,) one reading: the true acceleration plus the drive's bias plus white noise."""
    return np.asarray(true_accel, np.float64) + bias + rng.normal(0.0, config.accel_white, 2)
