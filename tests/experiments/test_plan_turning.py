"""experiments.plan_turning: the medians over turning plans hand-worked, and a closed-loop run
of a policy that never turns against the expert's rollouts from the same states."""

import json

import numpy as np
import pytest

from cict_jax.closed_loop import episodes, policies
from cict_jax.sim import suites
from cict_jax.sim import town as town_lib
from experiments import plan_turning


def _row(speed, expert, plan):
    """expert / plan: (curvature, heading) at every probe time."""
    row = {"time": 0.0, "speed": speed}
    for t in plan_turning.PROBE_TIMES:
        row[f"expert_curvature_{t}"], row[f"expert_heading_{t}"] = expert
        row[f"plan_curvature_{t}"], row[f"plan_heading_{t}"] = plan
    return row


def test_summary_medians_over_turning_plans_signed_along_the_turn():
    rows = [
        _row(5.0, (0.06, 0.3), (0.02, 0.1)),     # a left turn
        _row(5.0, (-0.10, -0.5), (-0.05, -0.2)),  # a right turn: signs flipped
        _row(5.0, (0.08, 0.4), (0.09, 0.5)),
        _row(5.0, (0.01, 0.0), (0.5, 0.5)),      # straight: not a turning plan
        _row(1.0, (0.2, 0.1), (0.5, 0.5)),       # too slow
    ]
    summary = plan_turning.summarize(rows, min_curvature=0.03, min_speed=2.0)
    assert summary["plans"] == 5 and summary["turning"] == 3
    entry = summary["times"]["0.8"]
    assert entry["curvature"] == {"expert": pytest.approx(0.08), "plan": pytest.approx(0.05)}
    assert entry["heading"] == {"expert": pytest.approx(0.4), "plan": pytest.approx(0.2)}
    table = plan_turning.markdown(summary)
    assert "3 of 5 plans" in table and "| 0.8 | 0.080 / 0.050 | 0.400 / 0.200 |" in table
    assert plan_turning.summarize(rows[3:])["times"] == {}
    with pytest.raises(ValueError, match="min-curvature"):
        plan_turning.summarize(rows, min_curvature=0.0)


def test_a_policy_that_never_turns_against_the_expert_in_closed_loop():
    specs = suites.episode_specs("carla", "train", 1, (100_001,), tasks=("one_turn",),
                                 route_length=60.0)
    small = town_lib.TownConfig(num_blocks_x=2, num_blocks_y=2, link_removal=0.0)
    policy = plan_turning.ExpertComparison(policies.ConstantVelocityPolicy(1))
    records = episodes.run_episodes(specs, policy, town_config=small, batch_size=1)
    assert records[0]["plans"] >= len(policy.rows) > 0
    rows = policy.rows
    for t in plan_turning.PROBE_TIMES:
        assert all(r[f"plan_curvature_{t}"] == 0.0 and r[f"plan_heading_{t}"] == 0.0
                   for r in rows)
    # The expert's rollout starts at the car, heading along it.
    assert all(r[f"expert_heading_{plan_turning.PROBE_TIMES[0]}"] == pytest.approx(0.0, abs=1e-9)
               for r in rows)
    # The car runs straight on past the route's turn; from there the expert turns back to
    # the route (its steering rate-limited from the car's straight wheels).
    heading = np.array([abs(r["expert_heading_1.5"]) for r in rows])
    curvature = np.array([abs(r["expert_curvature_0.3"]) for r in rows])
    assert heading.max() > 0.2 and curvature.max() > 0.03
    with pytest.raises(ValueError, match="planner policy"):
        plan_turning.ExpertComparison(policies.ExpertPolicy())


def test_validation_rows_take_the_expert_from_the_labels(tiny_cict_workdir, synthetic_tiny_dir,
                                                         tmp_path):
    from cict_jax.pipeline import checkpoint
    from data_pipelines import build

    config, params, _ = checkpoint.load_cict_checkpoint(tiny_cict_workdir)
    source = build.data_source(config.dataset, "validation", synthetic_tiny_dir)
    rows = plan_turning.validation_rows(config, params, source, limit=5, batch_size=4)
    assert len(rows) == 5
    for b, row in enumerate(rows):
        example = source[b]
        trajectory = example["trajectory"]
        times = np.asarray(trajectory["times"])
        assert row["speed"] == pytest.approx(float(example["v0"]))
        for t in plan_turning.PROBE_TIMES:
            i = int(np.argmin(np.abs(times - t)))
            (vx, vy), (ax, ay) = trajectory["velocities"][i], trajectory["accelerations"][i]
            speed = np.hypot(vx, vy)
            assert row[f"expert_heading_{t}"] == pytest.approx(np.arctan2(vy, vx), abs=1e-5)
            assert row[f"expert_curvature_{t}"] == pytest.approx(
                (vx * ay - vy * ax) / speed**3, rel=1e-4, abs=1e-5)
            assert np.isfinite(row[f"plan_curvature_{t}"])
    # --validation from the command line writes the same examples (its batches are larger, so
    # the model's outputs may differ in the last bits).
    out = tmp_path / "out"
    assert plan_turning.main(["--workdir", str(tiny_cict_workdir), "--validation", "5",
                              "--data-dir", str(synthetic_tiny_dir), "--out", str(out)]) == 0
    written = [json.loads(line) for line in (out / "plans.jsonl").read_text().splitlines()]
    expert_columns = [{k: v for k, v in r.items() if not k.startswith("plan_")} for r in rows]
    assert [{k: v for k, v in r.items() if not k.startswith("plan_")}
            for r in written] == expert_columns
    assert json.loads((out / "summary.json").read_text())["plans"] == 5
