"""experiments.comparative and `cict experiment`: the statistics over seeds against
hand-worked values, the rows a dataset can feed, the errors, and table1 end to end on
synthetic_driving/tiny (its rows against an independent evaluation, the files, resuming)."""

import json

import numpy as np
import pytest

from cict_jax import cli
from experiments import comparative, table1, table3


def run(model, seed, ade, params=1000, wall=10.0):
    metrics = {name: 1.0 for name in comparative.COLUMNS}
    metrics["ADE"] = ade
    return {"model": model, "seed": seed, "metrics": metrics, "num_params": params,
            "train_wall_s": wall}


RUNS = [run("CI+CT", 0, 0.60), run("CI+CT", 1, 0.64), run("CI+CT", 2, 0.62),
        run("CI+DT", 0, 1.5)]


def test_summary_is_mean_and_sample_std_over_seeds():
    summary = comparative.summarize(RUNS)
    ade = summary["CI+CT"]["ADE"]
    assert ade["mean"] == pytest.approx(0.62)
    assert ade["std"] == pytest.approx(0.02)  # sqrt(((-0.02)^2 + 0.02^2) / 2)
    assert (ade["min"], ade["max"], ade["n"]) == (0.60, 0.64, 3)
    assert summary["CI+DT"]["ADE"] == {"mean": 1.5, "std": 0.0, "min": 1.5, "max": 1.5, "n": 1}


def test_markdown_has_a_row_per_model_then_the_untrained_rows_and_the_skipped_ones():
    result = {"table": "table1", "dataset": "d/c", "dataset_version": "1.0.0", "split": "test",
              "num_test_samples": 12, "budget": "tiny", "num_steps": 6, "batch_size": 4,
              "seeds": 3, "runs": RUNS, "summary": comparative.summarize(RUNS),
              "untrained": {"CTRV": {name: 2.0 for name in comparative.COLUMNS}},
              "skipped": {"NI+DT": "the dataset has no past_images"}}
    table = comparative.markdown(result)
    assert "| CI+CT | 3 | 0.620 ± 0.020 | 1.000 ± 0.000 |" in table
    assert "| CI+DT | 1 | 1.500 ± 0.000 |" in table
    assert "| CTRV | - | 2.000 |" in table
    assert "Not run: NI+DT (the dataset has no past_images)." in table


def test_model_names_become_directory_names():
    assert comparative.slug("CI+DT+RNN") == "ci_dt_rnn"
    assert comparative.slug("w/o intention") == "w_o_intention"
    names = [*table1.MODELS, *table3.MODELS]
    assert len({comparative.slug(n) for n in names}) == len(set(names))


def test_camera_rows_are_left_out_of_a_dataset_without_camera_frames():
    features = {"past_maps", "v0", "trajectory"}  # kitti_odometry's kind
    chosen, skipped = comparative.select_models("table1", table1.MODELS, None, "kitti", features)
    assert chosen == ["CI+CT", "CI+Poly", "CI+DT", "CI+DT+RNN", *comparative.UNTRAINED_ROWS]
    assert set(skipped) == {"NI+DT", "NI+DT+RNN", "DI+DT", "DI+CT", "VTGNet"}
    assert "past_images" in skipped["NI+DT"] and "command" in skipped["DI+DT"]
    assert skipped["VTGNet"] == "the dataset has no past_images, command, motion_history"
    # On a build with camera frames and commands but no motion history (before 1.1.0) only
    # VTGNet is left out, and the reason says how to get the feature.
    old = features | {"past_images", "command"}
    chosen, skipped = comparative.select_models("table1", table1.MODELS, None,
                                                "synthetic_driving/tiny", old)
    assert set(skipped) == {"VTGNet"} and "DI+CT" in chosen
    assert "no motion_history; builds from version 1.1.0 on record 'motion_history': rebuild " \
        "it with `cict build-dataset synthetic_driving --config tiny" in skipped["VTGNet"]


def test_asking_for_a_row_the_dataset_cannot_feed_or_an_unknown_row_is_an_error():
    features = {"past_maps", "v0", "trajectory"}
    with pytest.raises(ValueError, match="dataset 'kitti' has no 'past_images'"):
        comparative.select_models("table1", table1.MODELS, ["NI+DT"], "kitti", features)
    with pytest.raises(ValueError, match=r"unknown model 'CI\+XX' for table1"):
        comparative.select_models("table1", table1.MODELS, ["CI+XX"], "kitti", features)


def test_every_row_is_a_valid_config_and_differs_from_ci_ct_only_by_its_switches():
    budget = comparative.BUDGETS["quick"]
    base = comparative.run_config({}, budget, "synthetic_driving/small", 0)
    for models in (table1.MODELS, table3.MODELS):
        for overrides in models.values():
            config = comparative.run_config(overrides, budget, "synthetic_driving/small", 0)
            assert (config.num_steps, config.batch_size, config.optimizer) == (
                base.num_steps, base.batch_size, base.optimizer)
            assert config.model.conv_features == base.model.conv_features
    ablation = comparative.run_config(table3.MODELS["w/o HOS"], budget, "d/c", 1)
    assert (ablation.loss.lambda_velocity, ablation.loss.lambda_acceleration) == (0.0, 0.0)
    assert ablation.seed == 1


def test_unknown_budget_and_no_seeds_are_refused(tmp_path):
    with pytest.raises(ValueError, match="--budget: unknown budget 'huge'"):
        comparative.run_table("table1", table1.MODELS, tmp_path, budget="huge")
    with pytest.raises(ValueError, match="--seeds: expected an integer >= 1"):
        comparative.run_table("table1", table1.MODELS, tmp_path, budget="tiny", seeds=0)
    with pytest.raises(ValueError, match="--split: expected validation or test, got 'train'"):
        comparative.run_table("table1", table1.MODELS, tmp_path, budget="tiny", split="train",
                              data_dir=tmp_path / "no_data")


def test_cli_names_the_unknown_model(tmp_path, synthetic_tiny_dir, capsys):
    rc = cli.main(["experiment", "table3", "--budget", "tiny", "--out", str(tmp_path / "x"),
                   "--data-dir", str(synthetic_tiny_dir), "--models", "w/o cos,CI+DT",
                   "--no-progress"])
    assert rc == 2
    assert "unknown model 'CI+DT' for table3" in capsys.readouterr().err


def constant_velocity_ade(source, limit):
    """ADE of v0 * t straight ahead, computed here from the decoded labels."""
    from cict_jax.io.input_pipeline import decode_trajectory_example

    errors = []
    for i in range(min(limit, len(source))):
        ex = decode_trajectory_example(source[i])
        valid = np.asarray(ex["valid"], bool)
        t = np.asarray(ex["times"])[valid]
        predicted = np.stack([float(ex["v0"]) * t, np.zeros_like(t)], -1)
        errors.append(np.linalg.norm(predicted - np.asarray(ex["positions"])[valid], axis=-1)
                      .mean())
    return float(np.mean(errors))


def test_table1_runs_end_to_end_on_tiny_and_resumes(tmp_path, synthetic_tiny_dir, capsys):
    from data_pipelines import build

    out = tmp_path / "table1"
    args = ["experiment", "table1", "--budget", "tiny", "--out", str(out), "--data-dir",
            str(synthetic_tiny_dir), "--models", "CI+CT,CI+DWA,constant velocity",
            "--no-progress"]
    assert cli.main(args) == 0
    printed = capsys.readouterr().out
    saved = json.loads((out / "results.json").read_text())
    assert [(r["model"], r["seed"], r["step"]) for r in saved["runs"]] == [("CI+CT", 0, 6)]
    entry = saved["runs"][0]
    assert entry["config"]["dataset"] == "synthetic_driving/tiny"
    assert entry["config"]["model"]["conv_features"] == [8, 16, 32, 32]
    assert saved["dataset_version"] and saved["machine"]["cores"] >= 1
    assert "git_commit" in saved
    assert set(saved["untrained"]) == {"CI+DWA", "constant velocity"}
    # The model's row is what `cict eval` of its workdir reports on the same examples.
    assert cli.main(["eval", "--workdir", entry["workdir"], "--data-dir",
                     str(synthetic_tiny_dir), "--split", "test", "--no-progress"]) == 0
    capsys.readouterr()
    evaluated = json.loads((out / "runs" / "ci_ct_seed0" / "eval_test.json").read_text())
    for name in comparative.COLUMNS:
        assert entry["metrics"][name] == pytest.approx(evaluated["metrics"]["CICT (CT)"][name],
                                                       rel=1e-5)
    test = build.data_source("synthetic_driving/tiny", "test", synthetic_tiny_dir)
    assert saved["untrained"]["constant velocity"]["ADE"] == pytest.approx(
        constant_velocity_ade(test, 16), rel=1e-4)
    table = (out / "table.md").read_text()
    assert table == printed and "| CI+CT | 1 |" in table and "| CI+DWA | - |" in table
    assert (out / "predictions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # A second run finds the finished run and trains nothing.
    metrics_log = (out / "runs" / "ci_ct_seed0" / "metrics.jsonl").read_text()
    assert cli.main(args) == 0
    assert (out / "runs" / "ci_ct_seed0" / "metrics.jsonl").read_text() == metrics_log
    again = json.loads((out / "results.json").read_text())
    assert again["runs"][0]["metrics"] == entry["metrics"]


def test_the_vtgnet_row_trains_and_tests_on_tiny(tmp_path, synthetic_tiny_dir):
    out = tmp_path / "vtgnet"
    assert cli.main(["experiment", "table1", "--budget", "tiny", "--out", str(out),
                     "--data-dir", str(synthetic_tiny_dir), "--models", "VTGNet",
                     "--no-progress"]) == 0
    saved = json.loads((out / "results.json").read_text())
    (entry,) = saved["runs"]
    assert (entry["model"], entry["step"]) == ("VTGNet", 6)
    model = entry["config"]["model"]
    assert (model["encoder"], model["motion_input"], model["branches"]) == (
        "lstm", "history", "command")
    assert all(np.isfinite(entry["metrics"][c]) for c in comparative.COLUMNS)
    assert "| VTGNet | 1 |" in (out / "table.md").read_text()


@pytest.mark.slow  # nine trainings of the variants plus six ablations: ~5 minutes on 2 cores
@pytest.mark.parametrize("name", ["table1", "table3"])
def test_every_row_of_the_tables_trains_and_tests_on_tiny(name, tmp_path, synthetic_tiny_dir):
    out = tmp_path / name
    assert cli.main(["experiment", name, "--budget", "tiny", "--out", str(out), "--data-dir",
                     str(synthetic_tiny_dir), "--no-progress"]) == 0
    saved = json.loads((out / "results.json").read_text())
    models = {"table1": table1.MODELS, "table3": table3.MODELS}[name]
    assert [r["model"] for r in saved["runs"]] == list(models)
    assert set(saved["untrained"]) == set(comparative.UNTRAINED_ROWS)
    for entry in saved["runs"]:
        assert all(np.isfinite(entry["metrics"][c]) for c in comparative.COLUMNS)
