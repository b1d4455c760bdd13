"""The paper's appendix runtime table (``cict experiment runtime``): per-plan latency and
parameter count of every trajectory model of Table I on this machine.

    cict experiment runtime --budget full --out runs/runtime [--models CI+CT,...]

A plan is what the closed loop asks of a model at every planning tick, at batch 1: encode
the K = 10 past frames (potential maps, or camera frames for NI / DI / VTGNet; VTGNet also
the motion history) and v0, then query the
trajectory at 33 times in [0, 3] s with velocity, acceleration and jerk (the discrete and
polynomial heads answer the same queries from their outputs). Jitted; the median of
``repeats`` calls after two warm-up calls (which include compilation), timed with the
harness of ``cict bench`` (``plan_latency_ms`` there is the CI+CT row at the paper's size).
CI+DWA is timed as one ``baselines.dwa.plan`` on the current map. The budget sets the
networks (``full``: the paper's; ``quick`` and ``tiny``: the narrower ones those budgets
train), so the rows compare like with like. Writes ``OUT/results.json`` and ``OUT/table.md``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

PLAN_QUERIES = 33


def plan_inputs(model, seed: int = 1) -> dict[str, Any]:
    """Random inputs of one plan for ``model`` (a TrajectoryConfig): frames, v0, command,
    (``motion_input="history"``) the motion history and (``anchor="origin_acceleration"``)
    the acceleration at t0."""
    import jax.numpy as jnp

    rng = np.random.default_rng(seed)
    low = 0.0 if model.inputs == "camera" else -1.0
    frames = rng.uniform(low, 1.0, (1, model.num_frames, *model.frame_shape))
    command = None if model.branches == "none" else jnp.asarray([1], jnp.int32)
    history = None
    if model.motion_input == "history":
        history = jnp.asarray(rng.uniform(-1.0, 1.0, (1, model.num_frames, 4)), jnp.float32)
    accel0 = None
    if model.reads_accel0:
        accel0 = jnp.asarray([[0.5, 0.2]], jnp.float32)
    return {"frames": jnp.asarray(frames, jnp.float32), "v0": jnp.asarray([5.0], jnp.float32),
            "command": command, "history": history, "accel0": accel0}


def make_plan(model):
    """plan(params, frames, v0, command, history, accel0) -> Kinematics at PLAN_QUERIES times,
    orders 0-3; jitted."""
    import jax
    import jax.numpy as jnp

    from cict_jax.models import trajectory_api as traj

    t = jnp.linspace(0.0, model.max_t, PLAN_QUERIES)[None]

    @jax.jit
    def plan(params, frames, v0, command, history=None, accel0=None):
        cond = traj.encode(params, frames, v0, model, history=history, accel0=accel0)
        return traj.batch_kinematics(params, cond, t, model, order=3, command=command)

    return plan


def time_model(model, *, repeats: int) -> dict[str, float]:
    """Parameter count and median plan latency (ms) of ``model`` with fresh parameters (the
    time does not depend on their values)."""
    import jax

    from cict_jax.benchmarks.common import block, median_seconds
    from cict_jax.models import trajectory_api as traj

    params = traj.init(jax.random.key(0), model)
    inputs = plan_inputs(model)
    plan = make_plan(model)
    seconds = median_seconds(
        lambda: block(plan(params, inputs["frames"], inputs["v0"], inputs["command"],
                           inputs["history"], inputs["accel0"])),
        repeats=repeats, warmup=2)
    return {"num_params": int(traj.num_params(params)), "plan_ms": 1e3 * seconds}


def time_dwa(*, repeats: int) -> dict[str, float]:
    """Median latency (ms) of one DWA plan on a random potential map."""
    import jax.numpy as jnp

    from cict_jax.baselines import dwa
    from cict_jax.benchmarks.common import block, median_seconds

    rng = np.random.default_rng(1)
    cmap = jnp.asarray(rng.integers(0, 256, (200, 400)).astype(np.uint8))
    config = dwa.DWAConfig()
    seconds = median_seconds(lambda: block(dwa.plan(cmap, 5.0, config)), repeats=repeats,
                             warmup=2)
    return {"num_params": 0, "plan_ms": 1e3 * seconds}


def markdown(result: dict) -> str:
    lines = [f"Per-plan latency at batch 1 (encode {result['num_frames']} frames + "
             f"{PLAN_QUERIES} queries of orders 0-3; median of {result['repeats']}), budget "
             f"{result['budget']} networks, on {result['machine']['cpu']} "
             f"({result['machine']['cores']} cores, {result['machine']['backend']}).", "",
             "| model | parameters | plan (ms) |", "|---|---|---|"]
    for name, row in result["rows"].items():
        lines.append(f"| {name} | {row['num_params']:,} | {row['plan_ms']:.2f} |")
    return "\n".join(lines) + "\n"


def run(models: Mapping[str, Mapping[str, Any]], out: str | Path, *, budget: str = "full",
        names: Sequence[str] | None = None, repeats: int = 20,
        progress: bool = True) -> dict:
    """Times every row of ``models`` (name -> ``--set`` overrides, Table I's) and CI+DWA at
    ``budget``'s network sizes; writes ``results.json`` and ``table.md``."""
    from tqdm import tqdm

    from cict_jax.benchmarks.common import machine
    from cict_jax.io import files
    from experiments import comparative
    from experiments.provenance import git_commit

    if budget not in comparative.BUDGETS:
        raise ValueError(f"--budget: unknown budget {budget!r}; expected one of "
                         f"{', '.join(comparative.BUDGETS)}")
    known = [*models, comparative.DWA_ROW]
    chosen = known if names is None else list(names)
    unknown = [n for n in chosen if n not in known]
    if unknown:
        raise ValueError(f"--models: unknown model {', '.join(map(repr, unknown))} for "
                         f"runtime; expected a comma-separated subset of {', '.join(known)}")
    out = files.check_output_dir(out, "--out (the experiment writes its results there)")
    spec = comparative.BUDGETS[budget]
    rows: dict[str, dict] = {}
    num_frames = None
    for name in tqdm([n for n in known if n in chosen], desc="runtime", disable=not progress):
        if name == comparative.DWA_ROW:
            rows[name] = time_dwa(repeats=repeats)
            continue
        model = comparative.run_config(models[name], spec, spec.dataset, 0).model
        num_frames = model.num_frames
        rows[name] = time_model(model, repeats=repeats)
    result = {"budget": budget, "repeats": repeats, "num_frames": num_frames or 10,
              "queries": PLAN_QUERIES, "rows": rows, "git_commit": git_commit(),
              "machine": machine()}
    files.write_json(out / "results.json", result)
    files.write_text(out / "table.md", markdown(result))
    return result
