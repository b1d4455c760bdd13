"""Matplotlib figures (impure edge: writes files)."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cict_jax import potential_map as pm
from cict_jax.config import CICTTrainConfig, TrajectoryConfig
from cict_jax.io import files, input_pipeline
from cict_jax.io.input_pipeline import decode_model_example
from cict_jax.models import trajectory_api as traj
from cict_jax.models.inputs import batch_command
from cict_jax.pipeline.models import CICTParams
from cict_jax.pipeline.predict import batch_from_host, make_cict_predict


def _draw_samples(samples: list[tuple[np.ndarray, dict, Any]], t: np.ndarray,
                  path: str | Path) -> None:
    """One column per (uint8 map (200, 400), label dict of ``decode_trajectory_example``,
    predicted Kinematics at ``t`` (S,) s): the trajectories on the map, speeds underneath."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    num = len(samples)
    fig, axes = plt.subplots(2, num, figsize=(4 * num, 6.5), squeeze=False)
    for i, (cmap, ex, kin) in enumerate(samples):
        valid = np.asarray(ex["valid"], bool)
        pred_rc = pm.ego_to_pixel(np.asarray(kin.position))
        true_rc = pm.ego_to_pixel(np.asarray(ex["positions"])[valid])
        ax = axes[0, i]
        ax.imshow(cmap, cmap="gray", vmin=0, vmax=255)
        ax.plot(true_rc[:, 1], true_rc[:, 0], "g.", ms=4, label="ground truth")
        ax.plot(pred_rc[:, 1], pred_rc[:, 0], "r-", lw=1.5, label="CICT")
        ax.set_xlim(-0.5, pm.MAP_WIDTH - 0.5)
        ax.set_ylim(pm.MAP_HEIGHT - 0.5, -0.5)
        ax.set_title(f"v0 = {float(ex['v0']):.1f} m/s")
        ax.set_xticks([])
        ax.set_yticks([])
        if i == 0:
            ax.legend(loc="upper left", fontsize=7)
        ax = axes[1, i]
        ax.plot(np.asarray(ex["times"])[valid],
                np.linalg.norm(np.asarray(ex["velocities"]), axis=-1)[valid], "g.")
        ax.plot(t, np.linalg.norm(np.asarray(kin.velocity), axis=-1), "r-")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("speed (m/s)")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    files.write_bytes(path, buffer.getvalue())


def trajectory_figure(
    params, config: TrajectoryConfig, source: Sequence, path: str | Path, *, num: int = 4
) -> None:
    """Predicted (dense, 0-3 s) and ground-truth trajectories of a trajectory model over each
    of the first ``num`` samples' current potential map, with speed profiles underneath."""
    t = jnp.linspace(0.0, config.max_t, 61)
    samples = []
    for i in range(min(num, len(source))):
        ex = decode_model_example(source[i], config)
        batch = batch_from_host({k: np.asarray(v)[None] for k, v in ex.items()})
        cond = traj.encode_batch(params, batch, config)[0]
        command = batch_command(batch, config)
        kin = traj.kinematics(params, cond, t, config, order=1,
                              command=None if command is None else command[0])
        samples.append((ex["maps"][-1], ex, kin))
    _draw_samples(samples, np.asarray(t), path)


def cict_trajectory_figure(
    params: CICTParams, config: CICTTrainConfig, source: Sequence, path: str | Path, *,
    num: int = 4,
) -> None:
    """As :func:`trajectory_figure` for a hierarchical model: the trajectories planned from G's
    intention, drawn on the potential map C(t0) made from that intention."""
    num = min(num, len(source))
    size = (config.intention.image_height, config.intention.image_width)
    host = next(input_pipeline.eval_batches(source, num, limit=num, image_size=size,
                                            model=config.trajectory))
    t = np.linspace(0.0, config.trajectory.max_t, 61, dtype=np.float32)
    predict = jax.jit(make_cict_predict(config))
    out = jax.device_get(predict(params.generator, params.trajectory, host,
                                 np.broadcast_to(t, (num, t.size))))
    samples = [(pm.from_network_output(out["maps"][i]),
                {k: v[i] for k, v in host.items()},
                jax.tree.map(lambda x, i=i: x[i], out["kinematics"])) for i in range(num)]
    _draw_samples(samples, t, path)
