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
