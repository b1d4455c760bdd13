"""How much do a policy's plans turn, against the expert's from the same states? At every
planning step of a closed-loop run, the expert takes over the car as it is (its current steering
and acceleration, ``ExpertPlanPolicy.takeover_memory``) and is rolled forward with the world;
the curvature and heading of the policy's plan and of that rollout are compared at a few times
into the plan, over the plans made while the car turns.

    python -m experiments.plan_turning --workdir runs/cict_drive [--tasks empty] \
        [--episodes 5] [--preview-s 0.8] [--out DIR]
    python -m experiments.plan_turning --workdir runs/cict_drive --validation 512 \
        [--data-dir D]     # open loop: the model against the recorded labels

A plan "turns" when the expert's rollout starts with a curvature above ``--min-curvature``
(1/m) at more than ``--min-speed`` m/s; curvatures and headings are signed along that turn
(> 0: turning the expert's way), headings relative to the car's at the plan's instant. Prints a
markdown table; ``--out`` also writes ``plans.jsonl`` (one row per plan), ``summary.json`` and
``summary.md``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

PROBE_TIMES = (0.0, 0.3, 0.8, 1.5)  # seconds into each plan


class ExpertComparison:
    """A planner policy that drives as ``policy`` does and records, for every plan it makes,
    the plan's and the expert's curvature and heading at ``PROBE_TIMES`` (:attr:`rows`)."""

    kind = "planner"

    def __init__(self, policy):
        from cict_jax.closed_loop import policies

        if policy.kind != "planner":
            raise ValueError(f"policy: expected a planner policy, got {policy.name!r}")
        self.policy = policy
        self.name = policy.name
        self.batch_size = policy.batch_size
        self._expert = policies.ExpertPlanPolicy(policy.batch_size, horizon=max(PROBE_TIMES))
        self._inner_observe = getattr(policy, "observe", None)
        self.rows: list[dict] = []

    def observe(self, state) -> dict:
        from cict_jax.sim import world as world_lib

        observe = self._inner_observe or world_lib.observe
        return {**observe(state), "state": state}

    def reset_slot(self, slot: int) -> None:
        self.policy.reset_slot(slot)

    def query(self, plans, t):
        return self.policy.query(plans, t)

    def plan(self, observations):
        from cict_jax.control import tracking

        plans = self.policy.plan(observations)
        # (len(plans), len(PROBE_TIMES)) curvature and heading of every plan
        probed = [self.policy.query(plans, np.full(len(plans), t))[1:] for t in PROBE_TIMES]
        plan_k, plan_h = _curvature_heading(np.stack([v for v, _ in probed], 1),
                                            np.stack([a for _, a in probed], 1))
        for slot, obs in enumerate(observations):
            if obs is None:
                continue
            state = obs["state"]
            times, kinematics, _ = self._expert.rollout(
                state, self._expert.takeover_memory(state))
            if times[-1] < max(PROBE_TIMES):
                continue  # the expert's rollout collides: no plan to compare with
            _, vel, acc = tracking.SampledPlan(times, *kinematics).kinematics(
                np.asarray(PROBE_TIMES))
            expert_k, expert_h = _curvature_heading(vel, acc)
            self.rows.append(_row(float(state.time), float(state.ego.v), expert_k, expert_h,
                                  plan_k[slot], plan_h[slot]))
        return plans


def _curvature_heading(velocity: np.ndarray, acceleration: np.ndarray):
    """(curvature 1/m, heading rad) of (..., 2) velocities and accelerations."""
    from cict_jax.control import controller as ctl

    ref = ctl.reference_from_kinematics(np.zeros_like(velocity), velocity, acceleration)
    return ref.curvature, ref.heading


def _row(time: float, speed: float, expert_k, expert_h, plan_k, plan_h) -> dict:
    """One plan's row from its values at ``PROBE_TIMES`` (each (len(PROBE_TIMES),))."""
    row = {"time": time, "speed": speed}
    for j, t in enumerate(PROBE_TIMES):
        row[f"expert_curvature_{t}"] = float(expert_k[j])
        row[f"expert_heading_{t}"] = float(expert_h[j])
        row[f"plan_curvature_{t}"] = float(plan_k[j])
        row[f"plan_heading_{t}"] = float(plan_h[j])
    return row


def validation_rows(config, params, source, limit: int | None = None,
                    batch_size: int = 16) -> list[dict]:
    """The same rows open loop, on recorded examples: ``expert_*`` from the labels (the
    expert's recorded future), ``plan_*`` from the model's prediction on the example. Examples
    whose labels end before the last probe time are left out."""
    import jax
    import jax.numpy as jnp

    from cict_jax.io import input_pipeline
    from cict_jax.pipeline.predict import make_cict_predict

    predict = jax.jit(make_cict_predict(config))
    size = (config.intention.image_height, config.intention.image_width)
    rows = []
    for batch in input_pipeline.eval_batches(source, batch_size, limit=limit, image_size=size,
                                             model=config.trajectory):
        device = jax.tree.map(jnp.asarray, batch)
        times = np.asarray(batch["times"], np.float64)
        probe = jnp.asarray(np.broadcast_to(np.asarray(PROBE_TIMES, np.float32),
                                            (times.shape[0], len(PROBE_TIMES))))
        kin = jax.tree.map(np.asarray, predict(params.generator, params.trajectory, device,
                                               probe)["kinematics"])
        plan_k, plan_h = _curvature_heading(kin.velocity, kin.acceleration)
        label_k, label_h = _curvature_heading(np.asarray(batch["velocities"]),
                                              np.asarray(batch["accelerations"]))
        valid = np.asarray(batch["valid"], bool)
        for b in range(times.shape[0]):
            # the labels' 0.1 s grid holds every probe time
            index = [int(np.argmin(np.abs(times[b] - t))) for t in PROBE_TIMES]
            if not valid[b, index].all():
                continue  # padding, or a drive that ends within the probe times
            rows.append(_row(0.0, float(batch["v0"][b]), label_k[b, index], label_h[b, index],
                             plan_k[b], plan_h[b]))
    return rows


def summarize(rows: list[dict], min_curvature: float = 0.03, min_speed: float = 2.0) -> dict:
    """Medians over the turning plans of the signed curvature (1/m) and heading (rad) of the
    expert's rollout and of the plan at each probe time."""
    if not min_curvature > 0:
        raise ValueError(f"--min-curvature: expected > 0 1/m, got {min_curvature}")
    start = np.array([r[f"expert_curvature_{PROBE_TIMES[0]}"] for r in rows], np.float64)
    speed = np.array([r["speed"] for r in rows], np.float64)
    turning = (np.abs(start) > min_curvature) & (speed > min_speed)
    sign = np.sign(start[turning])
    out = {"plans": len(rows), "turning": int(turning.sum()), "min_curvature": min_curvature,
           "min_speed": min_speed, "times": {}}
    if not turning.any():
        return out
    for t in PROBE_TIMES:
        entry = {}
        for quantity in ("curvature", "heading"):
            values = {}
            for who in ("expert", "plan"):
                a = np.array([r[f"{who}_{quantity}_{t}"] for r in rows], np.float64)
                values[who] = float(np.median(a[turning] * sign))
            entry[quantity] = values
        out["times"][str(t)] = entry
    return out


def markdown(summary: dict) -> str:
    lines = [
        f"{summary['turning']} of {summary['plans']} plans made while the car turned "
        f"(the expert's curvature at the start above {summary['min_curvature']} 1/m, speed "
        f"above {summary['min_speed']} m/s); medians, signed along the expert's turn:",
        "",
        "| time into the plan (s) | curvature: expert / plan (1/m) "
        "| heading: expert / plan (rad) |",
        "| --- | --- | --- |",
    ]
    for t, entry in summary["times"].items():
        c, h = entry["curvature"], entry["heading"]
        lines.append(f"| {t} | {c['expert']:.3f} / {c['plan']:.3f} | "
                     f"{h['expert']:.3f} / {h['plan']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", required=True, help="a `cict train` checkpoint")
    parser.add_argument("--suite", default="nocrash")
    parser.add_argument("--tasks", default="empty", help="comma-separated (default empty)")
    parser.add_argument("--towns", default="train", choices=("train", "new"))
    parser.add_argument("--episodes", type=int, default=5, help="per task (default 5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--preview-s", type=float, default=0.8)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--precision", default="float32", choices=("float32", "bfloat16"))
    parser.add_argument("--min-curvature", type=float, default=0.03)
    parser.add_argument("--min-speed", type=float, default=2.0)
    parser.add_argument("--validation", type=int, default=None, metavar="N",
                        help="instead of driving: the first N validation examples of the "
                             "model's dataset, open loop (the labels as the expert's plans)")
    parser.add_argument("--dataset", default=None,
                        help="--validation's dataset (default: the model's)")
    parser.add_argument("--data-dir", default=None, help="where the dataset is built")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)

    from cict_jax.closed_loop import episodes, policies
    from cict_jax.commands.drive import dataset_towns
    from cict_jax.control import controller as ctl
    from cict_jax.io import files
    from cict_jax.pipeline import checkpoint
    from cict_jax.sim import suites

    config, params, _ = checkpoint.load_cict_checkpoint(args.workdir)
    if args.validation is not None:
        from data_pipelines import build

        source = build.data_source(args.dataset or config.dataset, "validation",
                                   args.data_dir)
        rows = validation_rows(config, params, source, limit=args.validation)
    else:
        train_towns, every_town, town_config = dataset_towns(config.dataset)
        specs = suites.episode_specs(args.suite, args.towns, args.episodes, train_towns,
                                     seed=args.seed, tasks=tuple(args.tasks.split(",")))
        suites.check_new_conditions(specs, every_town)
        policy = ExpertComparison(policies.CICTPolicy(config, params, args.batch_size,
                                                      precision=args.precision))
        clock = episodes.ClockConfig(controller=ctl.ControllerConfig(preview=args.preview_s))
        episodes.run_episodes(specs, policy, town_config=town_config, clock=clock,
                              batch_size=args.batch_size)
        rows = policy.rows
    summary = summarize(rows, args.min_curvature, args.min_speed)
    table = markdown(summary)
    print(table)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        files.write_text(out / "plans.jsonl", "".join(json.dumps(r) + "\n" for r in rows))
        files.write_json(out / "summary.json", summary)
        files.write_text(out / "summary.md", table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
