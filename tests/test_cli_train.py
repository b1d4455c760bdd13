"""`cict train`, `cict eval` and `cict plan` on synthetic_driving/tiny: logs, sample panels and
checkpoints are written; a run stopped and resumed ends exactly like one that never stopped;
the hierarchical table has the model, the oracle-map and the constant-velocity rows plus the
intention IoU; a plan's velocities are the derivatives of its positions; bad inputs and another
model config give clear errors and write nothing."""

import json
import re

import cv2
import jax
import numpy as np
import pytest

from cict_jax import cli
from cict_jax import config as config_lib
from cict_jax.config import preset
from cict_jax.io import checkpoints, writers
from cict_jax.pipeline import load_cict_checkpoint
from cict_jax.train import loop
from data_pipelines import build

NAME = "synthetic_driving/tiny"
STEPS = 4


@pytest.fixture(scope="module")
def data_dir(synthetic_tiny_dir):
    return synthetic_tiny_dir


@pytest.fixture(scope="module")
def trained(tiny_cict_workdir):
    """`cict train --preset tiny --set num_steps=4 --set checkpoint_every=2 --set
    sample_every=2 --set intention.loss.unpaired_route=False` (tests/conftest.py)."""
    return tiny_cict_workdir


def _config():
    return config_lib.replace(
        preset("tiny"), {"num_steps": STEPS, "checkpoint_every": 2, "sample_every": 2,
                         "intention.loss.unpaired_route": False}
    )


def test_set_values_are_saved_with_their_types(trained):
    # "False" was once kept as a (truthy) string and trained with unpaired routes.
    saved = json.loads((trained / "config.json").read_text())
    assert saved["intention"]["loss"]["unpaired_route"] is False
    assert saved["num_steps"] == STEPS and saved["checkpoint_every"] == 2
    assert config_lib.from_dict(config_lib.CICTTrainConfig, saved) == _config()


def test_train_writes_logs_samples_and_checkpoints(trained):
    rows = writers.read_jsonl(trained / "metrics.jsonl")
    train_rows = [r for r in rows if "g_l1" in r]
    assert train_rows and train_rows[-1]["step"] == STEPS
    for key in ("d_loss", "g_l1", "traj_loss", "samples_per_s"):
        assert np.isfinite(train_rows[-1][key])
    assert any(trained.glob("**/events.out.tfevents*"))
    panels = sorted((trained / "samples").glob("step_*.png"))
    assert [p.name for p in panels] == ["step_000002.png", "step_000004.png"]
    panel = cv2.imread(str(panels[-1]))
    assert panel is not None and panel.shape[0] > 300 and panel.shape[1] > 300
    assert not list((trained / "samples").glob("*.tmp*"))
    assert checkpoints.latest_step(trained) == STEPS
    step, saved, meta = checkpoints.read_json_items(trained)
    assert meta["model"] == "cict" and meta["data_position"] == STEPS
    assert saved == config_lib.to_dict(_config())


def test_sample_panels_go_to_tensorboard_beside_the_png_files(trained):
    images = writers.read_tensorboard_images(trained / "tensorboard" / "validation")
    shots = images[loop.SAMPLE_IMAGE_TAG]
    assert [step for step, _ in shots] == [2, 4]
    for step, png in shots:
        from_events = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        from_file = cv2.imread(str(trained / "samples" / f"step_{step:06d}.png"))
        np.testing.assert_array_equal(from_events, from_file)


def test_stopped_and_resumed_run_equals_an_uninterrupted_one(trained, tmp_path, data_dir):
    first = loop.train_and_evaluate(_config(), tmp_path, data_dir=data_dir,
                                         progress=False, stop_after=2)
    assert first["step"] == 2
    second = loop.train_and_evaluate(_config(), tmp_path, data_dir=data_dir,
                                          progress=False)
    assert second["start_step"] == 2 and second["step"] == STEPS
    _, resumed, _ = load_cict_checkpoint(tmp_path)
    _, straight, _ = load_cict_checkpoint(trained)
    for a, b in zip(jax.tree.leaves(resumed), jax.tree.leaves(straight), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_another_model_config_in_the_workdir_is_an_error(trained, data_dir):
    other = config_lib.replace(_config(), {"trajectory.gru_hidden": 16})
    with pytest.raises(checkpoints.CheckpointError, match="differs"):
        loop.train_and_evaluate(other, trained, data_dir=data_dir, progress=False)


def test_eval_table_has_model_oracle_baseline_and_iou(trained, data_dir, capsys, tmp_path):
    figure = tmp_path / "figure.png"
    rc = cli.main(["eval", "--workdir", str(trained), "--data-dir", str(data_dir),
                   "--batch-size", "4", "--figure", str(figure)])
    assert rc == 0
    image = cv2.imread(str(figure))  # --figure is written for a hierarchical model too
    assert image is not None and image.shape[0] > 200 and image.shape[1] > 600
    captured = capsys.readouterr()
    out = captured.out
    assert "| CICT (CI+CT) |" in out and "| constant velocity |" in out and "IoU" in out
    assert "| E_v | S | B_y | IoU |" in out
    result = json.loads((trained / "eval_test.json").read_text())
    rows = result["metrics"]
    assert set(rows) == {"CICT (CI+CT)", "CT on I_gt maps", "constant velocity",
                         "constant acceleration", "CTRV", "CTRA"}
    test_size = len(build.data_source(NAME, "test", data_dir))
    # The progress bar counts samples (the last batch's padding excluded), rate in samples/s.
    assert f"{test_size}/{test_size}" in captured.err and "samples/s" in captured.err
    for row in rows.values():
        assert row["num_samples"] == test_size
        assert row["ADE"] >= 0 and row["FDE"] >= 0
        # the signed mean of each sample's lateral errors is no larger than their mean size
        assert abs(row["B_y"]) <= row["E_y"] + 1e-6
    assert 0.0 <= rows["CICT (CI+CT)"]["IoU"] <= 1.0
    assert (trained / "eval_test.md").read_text().count("|") > 10


def test_eval_of_an_older_step_writes_its_own_table(trained, data_dir, capsys):
    from cict_jax.evaluate import evaluate_cict

    rc = cli.main(["eval", "--workdir", str(trained), "--data-dir", str(data_dir), "--step", "2",
                   "--limit", "4", "--batch-size", "4", "--no-progress"])
    assert rc == 0
    assert "step 2," in capsys.readouterr().out
    result = json.loads((trained / "eval_test_step2.json").read_text())
    assert result["step"] == 2
    config, params, step = load_cict_checkpoint(trained, 2)
    assert step == 2
    expected = evaluate_cict(params, config, build.data_source(NAME, "test", data_dir),
                             batch_size=4, limit=4, progress=False)
    assert result["metrics"]["CICT (CI+CT)"]["ADE"] == pytest.approx(
        expected["CICT (CI+CT)"]["ADE"], rel=1e-6)
    rc = cli.main(["eval", "--workdir", str(trained), "--data-dir", str(data_dir), "--step", "3",
                   "--limit", "4", "--no-progress"])
    assert rc == 2
    assert "checkpoint step 3 not found" in capsys.readouterr().err


def _check_plan(path):
    plan = json.loads((path / "plan.json").read_text())
    t = np.asarray(plan["times"])
    pos, vel = np.asarray(plan["positions"]), np.asarray(plan["velocities"])
    acc = np.asarray(plan["accelerations"])
    assert t.shape == (33,) and pos.shape == vel.shape == acc.shape == (33, 2)
    assert np.asarray(plan["jerk"]).shape == (33, 2)
    # Exact derivatives agree with finite differences of the planned positions.
    fd = np.gradient(pos, t, axis=0)
    scale = np.abs(vel).max() + 1e-3
    assert np.abs(fd[1:-1] - vel[1:-1]).max() < 0.05 * scale
    assert cv2.imread(str(path / "plan.png")) is not None
    return plan


def test_plan_on_a_sample_and_on_saved_files(trained, data_dir, tmp_path, capsys):
    rc = cli.main(["plan", "--workdir", str(trained), "--sample", "test:1", "--data-dir",
                   str(data_dir), "--out", str(tmp_path / "a"), "--precision", "float32"])
    assert rc == 0
    reference = _check_plan(tmp_path / "a")
    # A bfloat16 G: the same plan to within 1 cm.
    rc = cli.main(["plan", "--workdir", str(trained), "--sample", "test:1", "--data-dir",
                   str(data_dir), "--out", str(tmp_path / "a16"), "--precision", "bfloat16"])
    assert rc == 0
    fast = _check_plan(tmp_path / "a16")
    assert (reference["generator_compute"], fast["generator_compute"]) == ("float32", "bfloat16")
    assert (reference["precision"], fast["precision"]) == ("float32", "bfloat16")
    np.testing.assert_allclose(fast["positions"], reference["positions"], atol=0.01)
    ex = build.data_source(NAME, "test", data_dir)[1]
    cv2.imwrite(str(tmp_path / "v.png"), ex["image"][..., ::-1])
    cv2.imwrite(str(tmp_path / "r.png"), ex["route_map"][..., ::-1])
    np.save(tmp_path / "l.npy", ex["lidar"])
    args = ["plan", "--workdir", str(trained), "--camera", str(tmp_path / "v.png"), "--route",
            str(tmp_path / "r.png"), "--lidar", str(tmp_path / "l.npy"), "--v0",
            str(float(ex["v0"]))]
    assert cli.main([*args, "--out", str(tmp_path / "b")]) == 0
    _check_plan(tmp_path / "b")
    # LiDAR with NaN rows: an error naming them, nothing written.
    bad = np.array(ex["lidar"])
    bad[[3, 7], 1] = np.nan
    np.save(tmp_path / "l.npy", bad)
    assert cli.main([*args, "--out", str(tmp_path / "c")]) != 0
    assert re.search(r"lidar.*not finite.*\[3, 7\]", capsys.readouterr().err)
    assert not (tmp_path / "c" / "plan.json").exists()
    # A camera image of the wrong size.
    cv2.imwrite(str(tmp_path / "v.png"), ex["image"][:64, :, ::-1])
    np.save(tmp_path / "l.npy", ex["lidar"])
    assert cli.main([*args, "--out", str(tmp_path / "d")]) != 0
    assert re.search(r"camera.*\(128, 256, 3\)", capsys.readouterr().err)
    assert not (tmp_path / "d" / "plan.json").exists()
    # An acceleration at t0 for a model that does not read it (not anchored at a0).
    cv2.imwrite(str(tmp_path / "v.png"), ex["image"][..., ::-1])
    assert cli.main([*args, "--accel0", "0.5", "0", "--out", str(tmp_path / "e")]) != 0
    assert re.search(r"accel0.*does not read", capsys.readouterr().err)
    assert reference["accel0"] is None


def test_eval_of_a_trajectory_only_checkpoint_keeps_its_table(toy_data_dir, tmp_path, capsys):
    from cict_jax.config import TrajectoryTrainConfig
    from cict_jax.train import loop

    config = config_lib.replace(TrajectoryTrainConfig(), {
        "dataset": "toy_trajectories/tiny", "batch_size": 4, "num_steps": 2,
        "checkpoint_every": 2, "eval_every": 0, "model.gru_layers": 1, "model.gru_hidden": 32,
        "model.conv_features": [8, 16, 32, 32], "model.head_hidden": [32, 32, 32],
        "model.basis_width": 16,
    })
    loop.train_and_evaluate(config, tmp_path, data_dir=toy_data_dir, progress=False)
    assert cli.main(["eval", "--workdir", str(tmp_path), "--data-dir", str(toy_data_dir),
                     "--batch-size", "4", "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "| CICT (CT) |" in captured.out and "samples/s" not in captured.err
    rows = json.loads((tmp_path / "eval_test.json").read_text())["metrics"]
    assert set(rows) == {"CICT (CT)", "constant velocity", "constant acceleration", "CTRV",
                         "CTRA"}


def test_drive_runs_the_trained_model(trained, tmp_path):
    # The shortest routes allowed (31 m: 35 m straight routes for seed 0, a 22 s time limit):
    # the barely trained model mostly stands still, so every episode lasts its time limit.
    out = tmp_path / "drive"
    rc = cli.main(["drive", "--workdir", str(trained), "--suite", "carla", "--tasks",
                   "straight", "--episodes", "2", "--route-length", "31", "--batch-size", "2",
                   "--videos", "1", "--failed-videos", "0", "--no-progress", "--out", str(out)])
    assert rc == 0
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert [r["policy"] for r in records] == ["cict", "cict"]
    for r in records:
        # Planned at 10 Hz from the first instant on, every plan finite.
        assert r["plans"] == pytest.approx(10 * r["time_s"], abs=1.5) and r["nan_plans"] == 0
    # The default precision is "auto", resolved for this machine and recorded as resolved.
    from cict_jax.pipeline import planner

    assert json.loads((out / "run.json").read_text())["precision"] == \
        planner.resolve_precision("auto")
    assert list((out / "videos").glob("*.mp4")) or list((out / "videos").glob("*.gif"))

    # --intention oracle builds the oracle policy and records it (its planning is tested in
    # tests/closed_loop/test_policies.py; building compiles nothing).
    from cict_jax.commands import drive as drive_command

    args = cli.make_parser().parse_args(["drive", "--workdir", str(trained), "--intention",
                                          "oracle", "--batch-size", "1", "--out",
                                          str(tmp_path / "oracle")])
    policy, settings, _ = drive_command.make_policy(args)
    assert policy.name == "cict_oracle_intention" and settings["intention"] == "oracle"



def test_the_latency_study_runs_both_trackers_at_every_latency(trained, tmp_path):
    # The checkpoint names the towns; a constant-velocity planner keeps it cheap (the CICT
    # model at latency is `cict drive`'s, above).
    from cict_jax.closed_loop import policies
    from experiments import latency_study

    study = latency_study.run_study(trained, tmp_path / "latency", latencies=(0.0, 200.0),
                                    episodes=1, suite="carla", task="straight", batch_size=1,
                                    route_length=31.0, progress=False,
                                    policy=policies.ConstantVelocityPolicy(1))
    assert set(study["curves"]) == {"async", "sync"}
    for points in study["curves"].values():
        assert [p["latency_ms"] for p in points] == [0.0, 200.0]
        assert all(p["success_rate"] == 100.0 for p in points)  # a straight route
    run = json.loads((tmp_path / "latency" / "sync_200ms" / "run.json").read_text())
    assert (run["policy"], run["tracker"], run["latency_ms"]) == ("constant_velocity", "sync",
                                                                  200.0)
    assert (tmp_path / "latency" / "latency.png").stat().st_size > 1000
    saved = json.loads((tmp_path / "latency" / "latency.json").read_text())
    assert saved["curves"] == study["curves"]
    with pytest.raises(ValueError, match="needs a planner"):
        latency_study.run_study(trained, tmp_path / "expert", episodes=1,
                                policy=policies.ExpertPolicy())
