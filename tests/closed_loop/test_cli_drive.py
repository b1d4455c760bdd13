"""`cict drive` end to end with the expert on the tiny dataset's towns, and its input errors."""

import json

import pytest

from cict_jax import cli
from cict_jax.io import checkpoints


def _drive(tmp_path, *extra):
    return cli.main(["drive", "--policy", "expert", "--suite", "carla", "--tasks", "straight",
                     "--episodes", "1", "--route-length", "40", "--dataset",
                     "synthetic_driving/tiny", "--no-progress", "--out", str(tmp_path / "out"),
                     *extra])


def test_drive_with_the_expert_writes_the_run(tmp_path, capsys):
    assert _drive(tmp_path) == 0
    printed = capsys.readouterr().out
    assert "| straight |" in printed and "100.0" in printed
    out = tmp_path / "out"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tasks"]["straight"]["success_rate"] == 100.0
    run = json.loads((out / "run.json").read_text())
    assert run["policy"] == "expert" and run["dataset"] == "synthetic_driving/tiny"
    assert "gnss_noise_scale" not in run  # the sensors' own noise
    assert (out / "report.html").exists() and list((out / "videos").iterdir())


@pytest.mark.parametrize("args,message", [
    (["--suite", "nocrsh"], "suite: expected one of"),
    (["--latency-ms", "-10"], "latency: expected >= 0 ms"),
    (["--towns", "test"], "towns: expected one of"),
    (["--episodes", "0"], "episodes: expected >= 1"),
    (["--preview-s", "-0.1"], "--preview-s: expected seconds in [0, 1)"),
    (["--preview-s", "1.5"], "--preview-s: expected seconds in [0, 1)"),
    (["--preview-s", "nan"], "--preview-s"),
    (["--dataset", "kitti_raw/default"], "built-in world"),
    (["--intention", "oracle"], "only for --policy cict"),
    (["--intention", "lidar"], "--intention: invalid choice"),
    (["--gnss-noise-scale", "-1"], "--gnss-noise-scale: expected a number >= 0"),
])
def test_bad_arguments_are_one_line_errors(tmp_path, capsys, args, message):
    assert _drive(tmp_path, *args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_checkpoint_of_another_model_is_refused(tmp_path, capsys):
    workdir = tmp_path / "traj"
    with checkpoints.create_manager(workdir) as manager:
        checkpoints.save(manager, 1, {"w": 0.0}, {"model": {}}, {"model": "trajectory"})
    code = cli.main(["drive", "--workdir", str(workdir), "--out", str(tmp_path / "out")])
    assert code == 2
    assert "holds a 'trajectory' model" in capsys.readouterr().err


def test_cict_policy_needs_a_checkpoint(tmp_path, capsys):
    code = cli.main(["drive", "--policy", "cict", "--out", str(tmp_path / "out")])
    assert code == 2 and "needs --workdir" in capsys.readouterr().err


def test_expert_plan_takes_no_workdir(tmp_path, capsys):
    code = cli.main(["drive", "--policy", "expert_plan", "--workdir", str(tmp_path),
                     "--out", str(tmp_path / "out")])
    assert code == 2 and "--policy expert_plan: takes no --workdir" in capsys.readouterr().err


def test_a_gnss_noise_ablation_is_recorded_and_not_resumed_under_other_noise(tmp_path, capsys):
    assert _drive(tmp_path, "--gnss-noise-scale", "0", "--videos", "0") == 0
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["gnss_noise_scale"] == 0.0
    capsys.readouterr()
    assert _drive(tmp_path, "--videos", "0") == 2
    assert "gnss_noise_scale" in capsys.readouterr().err
