import pytest

from cict_jax import cli


def subcommands():
    parser = cli.make_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for name in ("demo", "build-dataset", "train-trajectory", "eval", "bench"):
        assert name in out


@pytest.mark.parametrize("name", subcommands())
def test_every_subcommand_explains_itself(name, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([name, "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: cict {name}") and len(out.splitlines()) > 4


def test_bad_input_is_a_clear_error_with_exit_code_2(capsys, tmp_path):
    assert cli.main(["train-trajectory", "--workdir", str(tmp_path), "--set", "bach_size=3"]) == 2
    assert "unknown key 'bach_size'" in capsys.readouterr().err
    assert cli.main(["build-dataset", "no_such_dataset", "--data-dir", str(tmp_path)]) == 2
    assert "unknown dataset 'no_such_dataset'" in capsys.readouterr().err
    assert cli.main(["eval", "--workdir", str(tmp_path / "empty")]) == 2
    assert "argument --workdir: " in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cli.main(["eval", "--workdir", str(tmp_path / "empty")]) == 2
    assert "no checkpoints" in capsys.readouterr().err
    assert cli.main(["bench", "--only", "nope"]) == 2
    assert "unknown benchmark" in capsys.readouterr().err


def test_build_dataset_command(tmp_path, capsys):
    assert (
        cli.main(
            ["build-dataset", "toy_trajectories", "--config", "tiny", "--data-dir", str(tmp_path)]
        )
        == 0
    )
    assert "train=48" in capsys.readouterr().out


def test_config_show_lists_every_key_with_type_default_and_help(capsys):
    from cict_jax import config as config_lib

    assert cli.main(["config", "show", "tiny"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["key", "type", "value", "default", "help"]
    rows = {line.split()[0]: line for line in lines[1:]}
    assert list(rows) == [row[0] for row in config_lib.describe(config_lib.preset("tiny"))]
    assert rows["batch_size"].split()[1:4] == ["int", "4", "32"]
    assert "use_v0" not in rows and "trajectory.use_v0" in rows
    assert cli.main(["config", "show", "tiny", "--trainer", "train-trajectory"]) == 0
    assert "toy_trajectories/tiny" in capsys.readouterr().out
    assert cli.main(["config", "show", "huge"]) == 2
    assert "unknown config 'huge'" in capsys.readouterr().err


def test_typed_overrides_on_the_command_line(capsys, tmp_path):
    args = ["train-trajectory", "--workdir", str(tmp_path)]
    assert cli.main([*args, "--set", "model.use_v0=maybe"]) == 2
    assert "use_v0: expected bool" in capsys.readouterr().err
    assert cli.main([*args, "--set", "batch_size=eight"]) == 2
    assert "batch_size: expected int, got 'eight'" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--preset", "tiny", "--workdir", "{file}"], "exists and is not a directory"),
        (["train", "--preset", "tiny", "--workdir", "{tmp}/w", "--batch-size", "0"],
         "argument --batch-size: expected an integer >= 1, got '0'"),
        (["train", "--preset", "tiny", "--workdir", "{tmp}/w", "--set", "max_to_keep=0"],
         "max_to_keep: expected a positive integer"),
        (["build-dataset", "kitti_raw", "--data-dir", "{tmp}/d"], "give their folder with "
         "--manual-dir"),
        (["build-dataset", "kitti_raw", "--data-dir", "{tmp}/d", "--manual-dir", "{tmp}/none"],
         "--manual-dir: .*none: no such directory"),
        (["build-dataset", "toy_trajectories", "--config", "tiny", "--data-dir", "{file}"],
         "--data-dir: .*a_file: exists and is not a directory"),
        (["drive", "--policy", "expert", "--out", "{file}"], "exists and is not a directory"),
    ],
)
def test_user_errors_are_one_line_with_exit_status_2(argv, message, capsys, tmp_path):
    import re

    (tmp_path / "a_file").write_text("x")
    argv = [a.format(file=tmp_path / "a_file", tmp=tmp_path) for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and "Traceback" not in err
    assert err.startswith(f"cict {argv[0]}: error: ")


def test_version_is_the_packages(capsys):
    import tomllib
    from pathlib import Path

    import cict_jax

    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert cict_jax.__version__ == project["project"]["version"]
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"cict_jax {cict_jax.__version__}"
