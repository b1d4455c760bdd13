"""The runner of the paper's open-loop tables (``cict experiment table1|table3``): every model
of a table trained by ``cict train-trajectory``'s loop on the same data with the same budget,
several seeds each, evaluated by the same metrics code on the test split, beside the
kinematic baselines and the dynamic window approach.

    from experiments import comparative, table1
    result = comparative.run_table("table1", table1.MODELS, "runs/table1", budget="quick")

Each (model, seed) trains in ``OUT/runs/<model>_seed<N>`` (a killed experiment resumes: a
run whose ``result_<split>.json`` matches its config is not trained or evaluated again, an
unfinished one resumes from its last checkpoint). Writes ``OUT/results.json`` (one entry per
model and seed: the metrics, the config, the dataset and its version, the git commit, the
machine),
``OUT/table.md`` (mean +- standard deviation over seeds) and ``OUT/predictions.png`` (the
trajectories of every model on the same test samples).

Budgets (``BUDGETS``): ``tiny`` (narrow networks, a few steps on synthetic_driving/tiny: the
smoke test), ``quick`` (half-width networks, 300 steps at batch 16 on synthetic_driving/small)
and ``full`` (the paper's networks, 1,000 steps at batch 32). Every model of a table gets the
budget's networks, steps, batch, optimizer and test examples: the only differences between
rows are the model's own switches (``MODELS`` of ``table1`` / ``table3``).
"""

from __future__ import annotations

import dataclasses
import io
import json
import re
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments.seed_stats import summarize_over_seeds

COLUMNS = ("ADE", "E_x", "E_y", "FDE", "E_v", "S")
# The rows that are computed, not trained (same for every seed: evaluated once).
KINEMATIC_ROWS = ("constant velocity", "constant acceleration", "CTRV", "CTRA")
DWA_ROW = "CI+DWA"
UNTRAINED_ROWS = (DWA_ROW, *KINEMATIC_ROWS)

_TINY_NETWORK = {
    "model.conv_features": [8, 16, 32, 32],
    "model.gru_layers": 1,
    "model.gru_hidden": 32,
    "model.head_hidden": [64, 64, 64],
    "model.basis_width": 32,
}
_QUICK_NETWORK = {
    "model.conv_features": [32, 64, 128, 128],
    "model.gru_layers": 2,
    "model.gru_hidden": 128,
    "model.head_hidden": [256, 256, 256],
    "model.basis_width": 128,
}


@dataclasses.dataclass(frozen=True)
class Budget:
    """What every model of a table is trained and tested with.

    Attributes:
      overrides: ``cict train-trajectory --set`` keys applied to every model (networks,
        batch, steps).
      dataset: the default dataset (NAME/CONFIG).
      seeds: the default number of seeds.
      test_limit: test examples evaluated (None: the whole split).
    """

    overrides: Mapping[str, Any]
    dataset: str
    seeds: int
    test_limit: int | None


_COMMON = {"eval_every": 0, "eval_limit": 64, "max_to_keep": 1}
BUDGETS = {
    "tiny": Budget({**_COMMON, **_TINY_NETWORK, "batch_size": 4, "num_steps": 6,
                    "log_every": 3, "checkpoint_every": 6, "eval_limit": 8},
                   "synthetic_driving/tiny", seeds=1, test_limit=16),
    "quick": Budget({**_COMMON, **_QUICK_NETWORK, "batch_size": 16, "num_steps": 300,
                     "log_every": 50, "checkpoint_every": 100},
                    "synthetic_driving/small", seeds=1, test_limit=512),
    "full": Budget({**_COMMON, "batch_size": 32, "num_steps": 1000, "log_every": 50,
                    "checkpoint_every": 200},
                   "synthetic_driving/small", seeds=3, test_limit=None),
}


def slug(model: str) -> str:
    """A file-name form of a model name: ``"CI+DT+RNN"`` -> ``"ci_dt_rnn"``."""
    return re.sub(r"[^a-z0-9]+", "_", model.lower()).strip("_")


def select_models(table: str, models: Mapping[str, Mapping[str, Any]],
                  names: Sequence[str] | None, dataset: str, dataset_features: set[str]
                  ) -> tuple[list[str], dict[str, str]]:
    """The rows to run, in the table's order, and the table's rows left out (name -> why).

    ``names`` None: every model whose inputs the dataset has (a model of camera frames is left
    out of a dataset without them, with the reason) and the untrained rows. Names given
    explicitly are checked: an unknown one, or one that the dataset cannot feed, is a
    ValueError naming it."""
    from cict_jax import config as config_lib
    from cict_jax.io import input_pipeline

    def features_read(name: str) -> tuple[str, ...]:  # () for the untrained rows
        if name not in models:
            return ()
        model = config_lib.replace(config_lib.TrajectoryTrainConfig(), models[name]).model
        return input_pipeline.model_features(model)

    known = [*models, *UNTRAINED_ROWS]
    if names is None:
        missing = {n: [f for f in features_read(n) if f not in dataset_features] for n in known}
        skipped = {n: f"the dataset has no {', '.join(m)}"
                   + (f"; {hint}" if (hint := input_pipeline.rebuild_hint(dataset, m)) else "")
                   for n, m in missing.items() if m}
        return [n for n in known if n not in skipped], skipped
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"--models: unknown model {', '.join(map(repr, unknown))} for "
                         f"{table}; expected a comma-separated subset of {', '.join(known)}")
    for name in names:
        if name in models:  # raises naming the dataset and the feature the model lacks
            model = config_lib.replace(config_lib.TrajectoryTrainConfig(), models[name]).model
            input_pipeline.check_dataset_features(dataset, dataset_features, model)
    return [n for n in known if n in names], {}


def run_config(model_overrides: Mapping[str, Any], budget: Budget, dataset: str, seed: int,
               extra: Mapping[str, Any] | None = None):
    """The TrajectoryTrainConfig of one run: the budget, the dataset, the seed, the model's
    switches, then ``extra`` (``--set`` of the command, applied to every model)."""
    from cict_jax import config as config_lib

    overrides = {**budget.overrides, "dataset": dataset, "seed": seed, **model_overrides}
    config = config_lib.replace(config_lib.TrajectoryTrainConfig(), overrides)
    return config_lib.replace(config, dict(extra), "--set") if extra else config


def train_and_test(model: str, config, workdir: Path, *, data_dir=None, test_limit=None,
                   split: str = "test", progress: bool = False) -> tuple[dict, dict]:
    """Trains (or resumes) one run and evaluates its last checkpoint on ``split``.
    Returns (the run's record, the kinematic rows of the same examples)."""
    from cict_jax import config as config_lib
    from cict_jax.evaluate import evaluate
    from cict_jax.models import trajectory_api as traj
    from cict_jax.pipeline import load_trajectory_checkpoint
    from cict_jax.train import loop
    from data_pipelines import build

    start = time.perf_counter()
    loop.train_and_evaluate(config, workdir, data_dir=data_dir, progress=progress)
    train_s = time.perf_counter() - start
    saved, params, step = load_trajectory_checkpoint(workdir)
    test = build.data_source(config.dataset, split, data_dir)
    start = time.perf_counter()
    rows = evaluate(params, saved, test, batch_size=saved.batch_size, limit=test_limit,
                    progress=progress)
    record = {
        "model": model,
        "seed": config.seed,
        "step": int(step),
        "workdir": str(workdir),
        "config": config_lib.to_dict(saved),
        "num_params": int(traj.num_params(params)),
        "train_wall_s": train_s,
        "eval_wall_s": time.perf_counter() - start,
        "metrics": rows["CICT (CT)"],
    }
    kinematic = {name: rows[name] for name in KINEMATIC_ROWS}
    return record, kinematic


def summarize(runs: list[dict]) -> dict[str, dict[str, dict[str, float]]]:
    """``{model: {metric: {mean, std, min, max, n}}}`` over the seeds (std with ddof 1; 0 for
    one seed)."""
    return summarize_over_seeds(runs, "model", COLUMNS)


def markdown(result: dict) -> str:
    """The table of ``result`` (what ``results.json`` holds): learned models as mean +- std
    over seeds, then the untrained rows, and the rows left out with the reason."""
    head = (f"{result['table']} on {result['dataset']} {result['dataset_version']}, "
            f"{result['split']} split ({result['num_test_samples']} examples), budget "
            f"{result['budget']} ({result['num_steps']} steps at batch "
            f"{result['batch_size']}), {result['seeds']} seed(s); mean ± std over seeds. "
            "S = mean |jerk|: exact for CT and Poly, finite differences for DT, analytic for "
            "the kinematic rows and DWA.")
    lines = [head, "",
             "| model | seeds | " + " | ".join(COLUMNS) + " | parameters | train s / run |",
             "|---" * (len(COLUMNS) + 4) + "|"]
    for model, stats in result["summary"].items():
        runs = [r for r in result["runs"] if r["model"] == model]
        cells = [f"{stats[c]['mean']:.3f} ± {stats[c]['std']:.3f}" for c in COLUMNS]
        lines.append(f"| {model} | {stats[COLUMNS[0]]['n']} | " + " | ".join(cells)
                     + f" | {runs[0]['num_params']:,} | "
                     f"{np.mean([r['train_wall_s'] for r in runs]):.0f} |")
    for model, metrics in result["untrained"].items():
        cells = [f"{metrics[c]:.3f}" for c in COLUMNS]
        lines.append(f"| {model} | - | " + " | ".join(cells) + " | 0 | - |")
    if result["skipped"]:
        lines += [""] + [f"Not run: {name} ({why})." for name, why in result["skipped"].items()]
    return "\n".join(lines) + "\n"


def _read_record(path: Path, config) -> dict | None:
    """A finished run's record, if it was made with exactly ``config``."""
    from cict_jax import config as config_lib

    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if record.get("run", {}).get("config") != config_lib.to_dict(config):
        return None
    return record


def run_table(table: str, models: Mapping[str, Mapping[str, Any]], out: str | Path, *,
              budget: str = "quick", dataset: str | None = None, data_dir=None,
              names: Sequence[str] | None = None, seeds: int | None = None,
              extra: Mapping[str, Any] | None = None, split: str = "test",
              figure_samples: int = 3, progress: bool = True) -> dict:
    """Trains and tests every (model, seed) of ``models`` (name -> ``--set`` overrides) under
    ``budget``, evaluates the untrained rows, and writes ``results.json``, ``table.md`` and
    ``predictions.png`` into ``out``. Returns what ``results.json`` holds.

    Args:
      table: the table's name (in the files and the errors).
      names: the rows to run (default: every row the dataset can feed).
      seeds: seeds per learned model (default: the budget's).
      extra: ``--set`` overrides applied to every learned model after its own.
      split: the split the models are tested on (``validation`` to tune, ``test`` for the
        final table); the runs' result files are kept per split.
    """
    from cict_jax.benchmarks.common import machine
    from cict_jax.evaluate import evaluate_dwa
    from cict_jax.io import files
    from data_pipelines import build
    from experiments.provenance import git_commit

    if budget not in BUDGETS:
        raise ValueError(f"--budget: unknown budget {budget!r}; expected one of "
                         f"{', '.join(BUDGETS)}")
    if split not in ("validation", "test"):
        raise ValueError(f"--split: expected validation or test, got {split!r}")
    spec = BUDGETS[budget]
    dataset = dataset or spec.dataset
    seeds = spec.seeds if seeds is None else seeds
    if seeds < 1:
        raise ValueError(f"--seeds: expected an integer >= 1, got {seeds}")
    builder = build.get_builder(dataset, data_dir)
    features = set(builder.info.features.keys())
    chosen, skipped = select_models(table, models, names, dataset, features)
    # Every run's config is checked (the --set values among them) before anything is built.
    for model in (m for m in chosen if m in models):
        run_config(models[model], spec, dataset, 0, extra)
    out = files.check_output_dir(out, "--out (the experiment writes its results there)")
    test = build.data_source(dataset, split, data_dir, build_missing=True)
    num_test = len(test) if spec.test_limit is None else min(spec.test_limit, len(test))

    runs: list[dict] = []
    kinematic: dict | None = None
    configs = {}
    for model in (m for m in chosen if m in models):
        for seed in range(seeds):
            config = run_config(models[model], spec, dataset, seed, extra)
            configs.setdefault(model, config)
            workdir = out / "runs" / f"{slug(model)}_seed{seed}"
            record_path = workdir / f"result_{split}.json"
            saved = _read_record(record_path, config)
            if saved is None:
                run, rows = train_and_test(model, config, workdir, data_dir=data_dir,
                                           test_limit=spec.test_limit, split=split,
                                           progress=progress)
                saved = {"run": run, "kinematic": rows}
                files.write_json(record_path, saved)
            runs.append(saved["run"])
            kinematic = kinematic or saved["kinematic"]
    untrained: dict[str, dict] = {}
    if DWA_ROW in chosen:
        untrained.update(evaluate_dwa(test, limit=spec.test_limit, progress=progress))
    wanted_kinematic = [m for m in KINEMATIC_ROWS if m in chosen]
    if wanted_kinematic:
        if kinematic is None:  # no learned row: the kinematic rows from the evaluation itself
            kinematic = _kinematic_only(test, spec.test_limit)
        untrained.update({m: kinematic[m] for m in wanted_kinematic})
    first = next(iter(configs.values()), None) or run_config({}, spec, dataset, 0, extra)
    result = {
        "table": table,
        "budget": budget,
        "dataset": dataset,
        "dataset_version": str(builder.version),
        "split": split,
        "num_test_samples": num_test,
        "num_steps": first.num_steps,
        "batch_size": first.batch_size,
        "seeds": seeds,
        "runs": runs,
        "summary": summarize(runs),
        "untrained": untrained,
        "skipped": skipped,
        "git_commit": git_commit(),
        "machine": machine(),
    }
    files.write_json(out / "results.json", result)
    files.write_text(out / "table.md", markdown(result))
    if runs and figure_samples > 0:
        prediction_figure(runs, test, out / "predictions.png", num=figure_samples)
    return result


def _kinematic_only(test: Sequence, limit: int | None) -> dict:
    from cict_jax import metrics as metrics_lib
    from cict_jax.baselines import kinematic
    from cict_jax.io import input_pipeline

    rows = [kinematic.kinematic_metrics(b)
            for b in input_pipeline.eval_batches(test, 32, limit=limit)]
    return {name: metrics_lib.aggregate([r[name] for r in rows]) for name in KINEMATIC_ROWS}


def figure_indices(test: Sequence, num: int, scan: int = 64) -> list[int]:
    """Test examples to draw, the same for every model: the first example, then those with the
    largest lateral end displacement among the first ``scan`` (turns show the models apart)."""
    from cict_jax.io.input_pipeline import decode_trajectory_example

    lateral = []
    for i in range(min(scan, len(test))):
        ex = decode_trajectory_example(test[i])
        valid = np.asarray(ex["valid"], bool)
        y = np.asarray(ex["positions"])[valid, 1]
        lateral.append(abs(float(y[-1])) if y.size else 0.0)
    order = [int(i) for i in np.argsort(lateral)[::-1] if i != 0]
    return [0, *order][:num]


def predict_examples(workdir: str | Path, source: Sequence, indices: Sequence[int], *,
                     num_times: int | None = None) -> dict[str, np.ndarray]:
    """Positions and velocities (N, S, 2) of the checkpoint in ``workdir`` on the given
    examples, at each example's label times, or with ``num_times`` at that many times evenly
    over [0, max_t]; jitted, 16 examples a call."""
    import jax
    import jax.numpy as jnp

    from cict_jax.io.input_pipeline import decode_model_example
    from cict_jax.models import trajectory_api as traj
    from cict_jax.models.inputs import batch_command
    from cict_jax.pipeline import load_trajectory_checkpoint
    from cict_jax.pipeline.predict import batch_from_host

    config, params, _ = load_trajectory_checkpoint(workdir)
    cfg = config.model

    @jax.jit
    def predict(params, host):
        batch = batch_from_host(host)
        cond = traj.encode_batch(params, batch, cfg)
        times = batch.labels.times
        if num_times is not None:
            grid = jnp.linspace(0.0, cfg.max_t, num_times)
            times = jnp.broadcast_to(grid, (cond.shape[0], num_times))
        return traj.batch_kinematics(params, cond, times, cfg, order=1,
                                     command=batch_command(batch, cfg))

    positions, velocities = [], []
    for start in range(0, len(indices), 16):
        chunk = [decode_model_example(source[i], cfg) for i in indices[start:start + 16]]
        host = {k: np.stack([np.asarray(ex[k]) for ex in chunk]) for k in chunk[0]}
        kin = jax.device_get(predict(params, host))
        positions.append(np.asarray(kin.position))
        velocities.append(np.asarray(kin.velocity))
    return {"positions": np.concatenate(positions), "velocities": np.concatenate(velocities)}


def prediction_figure(runs: list[dict], test: Sequence, path: str | Path, *,
                      num: int = 3) -> None:
    """The trajectories of each learned model's first seed on the same test examples, over
    the current potential map, with the ground truth (the paper's figure of example
    predictions)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cict_jax import potential_map as pm
    from cict_jax.io import files
    from cict_jax.io.input_pipeline import decode_trajectory_example

    indices = figure_indices(test, num)
    firsts = {}
    for run in runs:
        firsts.setdefault(run["model"], run)
    predicted = {model: predict_examples(run["workdir"], test, indices, num_times=61)
                 for model, run in firsts.items()}
    fig, axes = plt.subplots(1, len(indices), figsize=(4.2 * len(indices), 3.2), squeeze=False)
    colors = plt.get_cmap("tab10")
    for col, index in enumerate(indices):
        ax = axes[0, col]
        truth = decode_trajectory_example(test[index])
        ax.imshow(truth["maps"][-1], cmap="gray", vmin=0, vmax=255)
        for k, (model, out) in enumerate(predicted.items()):
            rc = pm.ego_to_pixel(out["positions"][col])
            ax.plot(rc[:, 1], rc[:, 0], "-", color=colors(k % 10), lw=1.4, label=model)
        valid = np.asarray(truth["valid"], bool)
        rc = pm.ego_to_pixel(np.asarray(truth["positions"])[valid])
        ax.plot(rc[:, 1], rc[:, 0], "k.", ms=3, label="ground truth")
        ax.set_xlim(0, pm.MAP_WIDTH - 1)
        ax.set_ylim(pm.MAP_HEIGHT - 1, 0)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"test {index}, v0 = {float(truth['v0']):.1f} m/s", fontsize=9)
    axes[0, -1].legend(loc="upper right", fontsize=6)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90)
    plt.close(fig)
    files.write_bytes(path, buffer.getvalue())
