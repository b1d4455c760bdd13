"""Low-cost GPS and IMU yaw (docs/conventions.md, "Route map": the route map must tolerate their
noise).

Both errors are first-order Gauss-Markov processes, the usual model of a consumer GNSS
receiver's slowly wandering position error and of a slowly drifting yaw bias:

    e[k+1] = phi e[k] + sigma sqrt(1 - phi^2) w[k],   phi = exp(-dt / tau),   w ~ N(0, 1),

so the error is stationary with standard deviation ``sigma`` and correlation time ``tau``;
each reading adds a small white noise on top. Pure functions of an explicit state and a NumPy
generator: the same seed gives the same noise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cict_jax import geometry


@dataclasses.dataclass(frozen=True)
class GnssConfig:
    """Noise of the GPS position and the IMU yaw.

    Attributes:
      position_sigma: stationary standard deviation of the correlated position error, per
        axis, metres.
      position_tau: its correlation time, seconds.
      position_white: white noise per reading, per axis, metres.
      yaw_sigma: stationary standard deviation of the correlated yaw error, radians.
      yaw_tau: its correlation time, seconds.
      yaw_white: white noise per reading, radians.
    """

    position_sigma: float = 2.0
    position_tau: float = 20.0
    position_white: float = 0.2
    yaw_sigma: float = math.radians(1.5)
    yaw_tau: float = 30.0
    yaw_white: float = math.radians(0.3)

    def __post_init__(self) -> None:
        for name in ("position_sigma", "position_white", "yaw_sigma", "yaw_white"):
            if getattr(self, name) < 0:
                raise ValueError(f"GnssConfig.{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("position_tau", "yaw_tau"):
            value = getattr(self, name)
            if value <= 0:
                raise ValueError(f"GnssConfig.{name}: must be > 0 seconds, got {value}")


def scaled(config: GnssConfig, scale: float) -> GnssConfig:
    """``config`` with every noise level (the correlated errors' standard deviations and the
    white noises) multiplied by ``scale``; the correlation times are kept. ``scale`` 0 gives
    exact GPS and IMU yaw. A world built with it draws the same random numbers as with
    ``config``, so an ablation changes nothing else."""
    if not (math.isfinite(scale) and scale >= 0):
        raise ValueError(f"GNSS noise scale: expected a finite number >= 0, got {scale}")
    return dataclasses.replace(
        config,
        position_sigma=config.position_sigma * scale,
        position_white=config.position_white * scale,
        yaw_sigma=config.yaw_sigma * scale,
        yaw_white=config.yaw_white * scale,
    )


@dataclasses.dataclass(frozen=True)
class GnssState:
    """The correlated errors: position (2,) metres and yaw (radians)."""

    position_error: np.ndarray
    yaw_error: float


@dataclasses.dataclass(frozen=True)
class GnssReading:
    """One reading and the truth it was made from.

    Attributes:
      position: (2,) measured world (x, y), metres.
      yaw: measured yaw, radians in [-pi, pi).
      true_pose: (3,) the true (x, y, yaw).
    """

    position: np.ndarray
    yaw: float
    true_pose: np.ndarray

    @property
    def pose(self) -> np.ndarray:
        """(3,) the measured (x, y, yaw)."""
        return np.array([self.position[0], self.position[1], self.yaw])


def init_gnss(rng: np.random.Generator, config: GnssConfig = GnssConfig()) -> GnssState:
    """Draws the initial errors from the stationary distribution."""
    return GnssState(
        position_error=rng.normal(0.0, config.position_sigma, 2),
        yaw_error=float(rng.normal(0.0, config.yaw_sigma)),
    )


def step_gnss(
    state: GnssState, dt: float, rng: np.random.Generator, config: GnssConfig = GnssConfig()
) -> GnssState:
    """Advances the correlated errors by ``dt`` seconds."""
    if dt < 0:
        raise ValueError(f"dt: expected >= 0 seconds, got {dt}")
    phi_p = math.exp(-dt / config.position_tau)
    phi_y = math.exp(-dt / config.yaw_tau)
    pos = phi_p * state.position_error + config.position_sigma * math.sqrt(
        1 - phi_p**2) * rng.normal(size=2)
    yaw = phi_y * state.yaw_error + config.yaw_sigma * math.sqrt(1 - phi_y**2) * rng.normal()
    return GnssState(position_error=pos, yaw_error=float(yaw))


def read_gnss(
    state: GnssState,
    true_pose: np.ndarray,
    rng: np.random.Generator,
    config: GnssConfig = GnssConfig(),
) -> GnssReading:
    """A reading of the true pose with the current correlated error plus white noise."""
    x, y, yaw = geometry.check_pose(true_pose, "true_pose")
    pos = np.array([x, y]) + state.position_error + rng.normal(0.0, config.position_white, 2)
    meas_yaw = float(geometry.wrap_angle(yaw + state.yaw_error
                                         + rng.normal(0.0, config.yaw_white)))
    return GnssReading(position=pos, yaw=meas_yaw, true_pose=np.array([x, y, yaw]))


def measure(
    state: GnssState,
    true_pose: np.ndarray,
    dt: float,
    rng: np.random.Generator,
    config: GnssConfig = GnssConfig(),
) -> tuple[GnssState, GnssReading]:
    """Advances the errors by ``dt`` and reads: ``(new_state, reading)``."""
    state = step_gnss(state, dt, rng, config)
    return state, read_gnss(state, true_pose, rng, config)
