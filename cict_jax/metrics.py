"""Open-loop trajectory metrics (docs/conventions.md, "Metrics"; paper "Open-loop Experiments"),
pure.

Per sample, over the valid label times of the horizon [0, T]:
  ADE  mean L2 distance between generated and ground-truth positions matched by time (m)
  FDE  L2 distance at the last valid ground-truth time (m)
  E_x  mean absolute longitudinal error (ego x of t0, m)
  E_y  mean absolute lateral error (ego y of t0, m)
  B_y  mean signed lateral error, prediction minus label (m; > 0: left of the label): a
       steady sideways offset that E_y cannot tell from scatter (a plan 0.3 m right of the
       lane centre on every frame drives into parked cars; one that scatters 0.3 m either side
       does not)
  E_v  mean absolute speed error | |v_gen| - |v_gt| | (m/s)
  S    mean absolute jerk |j| of the generated trajectory (m/s^3): exact third derivative for
       continuous models, third finite difference for discrete ones (``jerk_method`` says
       which).

Each function returns per-sample values (B,) and ``valid`` (B,) (a sample with no valid label
time has no value); :func:`aggregate` averages the valid samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax.datatypes import Kinematics, TrajectoryLabels

METRIC_NAMES = ("ADE", "FDE", "E_x", "E_y", "E_v", "S")  # the paper's table
BIAS_NAMES = ("B_y",)  # signed, in the JSON of every table; `cict eval` prints it


def masked_mean(values: jax.Array, valid: jax.Array, axis: int | None = -1) -> jax.Array:
    """Mean of ``values`` where ``valid`` over ``axis`` (None: all axes); 0 where nothing is
    valid."""
    valid = valid.astype(values.dtype)
    return jnp.sum(values * valid, axis=axis) / jnp.maximum(jnp.sum(valid, axis=axis), 1.0)


def displacement_errors(
    predicted: jax.Array, target: jax.Array, valid: jax.Array
) -> dict[str, jax.Array]:
    """ADE, FDE, E_x, E_y, B_y of positions.

    Args:
      predicted, target: (B, N, 2) metres, ego frame of t0, matched by time.
      valid: (B, N) bool.
    Returns:
      dict of (B,) arrays plus ``valid`` (B,) bool.
    """
    diff = predicted - target
    dist = jnp.linalg.norm(diff, axis=-1)
    n = valid.shape[-1]
    last = n - 1 - jnp.argmax(valid[..., ::-1], axis=-1)  # index of the last valid time
    fde = jnp.take_along_axis(dist, last[..., None], axis=-1)[..., 0]
    return {
        "ADE": masked_mean(dist, valid),
        "FDE": fde,
        "E_x": masked_mean(jnp.abs(diff[..., 0]), valid),
        "E_y": masked_mean(jnp.abs(diff[..., 1]), valid),
        "B_y": masked_mean(diff[..., 1], valid),
        "valid": jnp.any(valid, axis=-1),
    }


def speed_error(predicted: jax.Array, target: jax.Array, valid: jax.Array) -> jax.Array:
    """E_v (B,): mean | |v_pred| - |v_true| | over valid times; velocities (B, N, 2) m/s."""
    err = jnp.abs(jnp.linalg.norm(predicted, axis=-1) - jnp.linalg.norm(target, axis=-1))
    return masked_mean(err, valid)


def smoothness(jerk: jax.Array, valid: jax.Array) -> jax.Array:
    """S (B,): mean |jerk| (m/s^3) over valid times; jerk (B, N, 2)."""
    return masked_mean(jnp.linalg.norm(jerk, axis=-1), valid)


def finite_difference_jerk(positions: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Third finite difference of positions for discrete trajectories.

    Args:
      positions: (..., N, 2) metres at uniformly spaced ``times`` (..., N) seconds, N >= 4.
    Returns:
      (..., N - 3, 2) m/s^3.
    """
    positions = np.asarray(positions)
    times = np.asarray(times)
    if positions.shape[-2] < 4:
        raise ValueError(f"positions: need at least 4 times for a jerk, got {positions.shape}")
    dt = np.diff(times, axis=-1).mean(axis=-1)[..., None, None]
    d3 = positions[..., 3:, :] - 3 * positions[..., 2:-1, :] + 3 * positions[..., 1:-2, :]
    return (d3 - positions[..., :-3, :]) / dt**3


def trajectory_metrics(predicted: Kinematics, labels: TrajectoryLabels) -> dict[str, jax.Array]:
    """All the metrics (docs/conventions.md, "Metrics") per sample of a model whose
    Kinematics carry the jerk: exact for the neural trajectory, analytic for the polynomial
    head, the third finite difference of the positions for the discrete head.

    Args:
      predicted: Kinematics (B, N, 2) at ``labels.times`` with velocity and jerk.
      labels: TrajectoryLabels (B, N).
    Returns:
      ``ADE FDE E_x E_y B_y E_v S`` (B,) and ``valid`` (B,).
    """
    out = displacement_errors(predicted.position, labels.positions, labels.valid)
    out["E_v"] = speed_error(predicted.velocity, labels.velocities, labels.valid)
    out["S"] = smoothness(predicted.jerk, labels.valid)
    return out


def aggregate(per_sample: list[dict] | dict) -> dict[str, float]:
    """Mean of each metric over the valid samples of one or more per-sample dicts."""
    if isinstance(per_sample, dict):
        per_sample = [per_sample]
    if not per_sample:
        raise ValueError("aggregate: no metric batches given")
    valid = np.concatenate([np.asarray(p["valid"], bool) for p in per_sample])
    out = {}
    for name in per_sample[0]:
        if name == "valid":
            continue
        values = np.concatenate([np.asarray(p[name], np.float64) for p in per_sample])
        out[name] = float(values[valid].mean()) if valid.any() else float("nan")
    out["num_samples"] = int(valid.sum())
    return out


def markdown_table(rows: dict[str, dict[str, float]], names=METRIC_NAMES) -> str:
    """A markdown table: one row per method, one column per metric (3 decimals)."""
    lines = ["| method | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for method, values in rows.items():
        cells = [f"{values[n]:.3f}" if n in values else "-" for n in names]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
