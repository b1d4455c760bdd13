"""Matplotlib figures (impure edge: writes files)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from cict_jax import potential_map as pm
from cict_jax import trajectory as traj
from cict_jax.config import TrajectoryConfig
from cict_jax.io.input_pipeline import decode_trajectory_example


def trajectory_figure(
    params, config: TrajectoryConfig, source: Sequence, path: str | Path, *, num: int = 4
) -> None:
    """Predicted (dense, 0-3 s) and ground-truth trajectories over each sample's current
    potential map, with speed profiles underneath."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    num = min(num, len(source))
    fig, axes = plt.subplots(2, num, figsize=(4 * num, 6.5), squeeze=False)
    t = jnp.linspace(0.0, config.max_t, 61)
    for i in range(num):
        ex = decode_trajectory_example(source[i])
        maps = jnp.asarray(pm.to_network_input(ex["maps"]))[None]
        cond = traj.encode(params, maps, jnp.asarray([ex["v0"]]), config)[0]
        kin = traj.kinematics(params, cond, t, config, order=1)
        pred_rc = pm.ego_to_pixel(np.asarray(kin.position))
        true_rc = pm.ego_to_pixel(ex["positions"][ex["valid"]])
        ax = axes[0, i]
        ax.imshow(ex["maps"][-1], cmap="gray", vmin=0, vmax=255)
        ax.plot(true_rc[:, 1], true_rc[:, 0], "g.", ms=4, label="ground truth")
        ax.plot(pred_rc[:, 1], pred_rc[:, 0], "r-", lw=1.5, label="CICT")
        ax.set_xlim(-0.5, pm.MAP_WIDTH - 0.5)
        ax.set_ylim(pm.MAP_HEIGHT - 0.5, -0.5)
        ax.set_title(f"v0 = {ex['v0']:.1f} m/s")
        ax.set_xticks([])
        ax.set_yticks([])
        if i == 0:
            ax.legend(loc="upper left", fontsize=7)
        ax = axes[1, i]
        ax.plot(
            ex["times"][ex["valid"]], np.linalg.norm(ex["velocities"], axis=-1)[ex["valid"]], "g."
        )
        ax.plot(np.asarray(t), np.linalg.norm(np.asarray(kin.velocity), axis=-1), "r-")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("speed (m/s)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)
