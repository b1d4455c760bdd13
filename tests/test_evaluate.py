"""cict_jax.evaluate.evaluate_dwa on an in-memory source: the CI+DWA row is the mean of the
per-sample metrics of the planner over the examples, the padded rows of the last batch left
out."""

import numpy as np
import pytest

from cict_jax import metrics as metrics_lib
from cict_jax import potential_map as pm
from cict_jax.baselines import dwa, kinematic
from cict_jax.evaluate import evaluate_dwa

CONFIG = dwa.DWAConfig(num_speeds=3, num_yaw_rates=5, num_arc_points=31)


def example(v: float, yaw_rate: float, t: np.ndarray) -> dict:
    label = kinematic.constant_turn_rate(np.array([v]), np.array([yaw_rate]), t[None])
    cmap = pm.render_potential_map(label.position[0])
    return {
        "past_maps": [np.full(cmap.shape + (1,), pm.FREE, np.uint8), cmap[..., None]],
        "v0": np.float32(v),
        "trajectory": {"times": t, "positions": label.position[0],
                       "velocities": label.velocity[0], "accelerations": label.acceleration[0],
                       "valid": np.ones(len(t), bool)},
    }


def test_the_dwa_row_averages_the_planner_over_every_example_once():
    t = np.linspace(0.0, 3.0, 31, dtype=np.float32)
    source = [example(4.0, 0.1, t), example(6.0, -0.2, t), example(3.0, 0.0, t)]
    rows = evaluate_dwa(source, CONFIG, batch_size=2)
    assert list(rows) == ["CI+DWA"] and rows["CI+DWA"]["num_samples"] == 3
    per_sample = []
    for ex in source:
        batch = {"maps": np.stack([m[..., 0] for m in ex["past_maps"]])[None],
                 "v0": np.array([ex["v0"]]),
                 **{k: v[None] for k, v in ex["trajectory"].items()}}
        per_sample.append(dwa.dwa_metrics(batch, CONFIG))
    expected = metrics_lib.aggregate(per_sample)
    for name in metrics_lib.METRIC_NAMES:
        assert rows["CI+DWA"][name] == pytest.approx(expected[name], rel=1e-5, abs=1e-6)
    assert evaluate_dwa(source, CONFIG, batch_size=2, limit=1)["CI+DWA"]["num_samples"] == 1
