"""Every flag of every ``cict`` subcommand, given an invalid value, ends in exit status 2 with
one line naming the flag, and writes nothing. The flags are enumerated from the parser, so a
new flag fails :func:`test_every_flag_has_an_invalid_value` until it gets a case here."""

import argparse

import pytest

from cict_jax import cli
from cict_jax.commands import arguments, average_checkpoints, collect_takeovers, drive

NUMERIC_TYPES = (arguments.positive_int, arguments.non_negative_int, arguments.finite_float,
                 arguments.positive_float, arguments.non_negative_float, arguments.fraction,
                 drive._latency,
                 drive._episodes, drive._route_length, drive._preview,
                 collect_takeovers._positive, collect_takeovers._hold, collect_takeovers._seed,
                 average_checkpoints._at_least_two)

# dest of a flag -> an invalid value. "{file}" is an existing file, "{dir}" an existing
# directory, "{missing}" a path that does not exist.
INVALID = {
    "accel0": "nan",
    "batch_size": "0",
    "budget": "huge",
    "camera": "{missing}",
    "config": "no_such_config",
    "data_dir": "{file}",
    "dataset_config": "drive",
    "dataset": "no_such_dataset/tiny",
    "drive_episodes": "-1",
    "episodes": "0",
    "eval_limit": "0",
    "failed_videos": "-1",
    "figure": "{dir}",
    "generator": "{missing}",
    "gnss_noise_scale": "-0.5",
    "hold_s": "2.5",
    "discriminator": "{missing}",
    "index": "-1",
    "intention": "telepathy",
    "iterations": "0",
    "latency_jitter_ms": "nan",
    "last": "1",
    "latency_ms": "-5",
    "lidar": "{dir}",
    "limit": "0",
    "lr_decay": "linear",
    "manual_dir": "{missing}",
    "max_offset": "0",
    "mode": "sideways",
    "models": "CI+XX",
    "only": "no_such_benchmark",
    "out": "{file}",
    "policy": "autopilot",
    "precision": "float8",
    "preview_s": "-0.2",
    "preset": "huge",
    "random_gap": "6,2",
    "retrain": "everything",
    "route": "{missing}",
    "route_command": "north",
    "route_length": "10",
    "sample": "test:first",
    "seed": "-1",
    "seeds": "0",
    "set": "seed=abc",
    "split": "tain",
    "steps": "0",
    "stopped_cars": "1.5",
    "suite": "no_such_suite",
    "tasks": "no_such_task",
    "towns": "old",
    "tracker": "psychic",
    "trajectory": "{missing}",
    "step": "-1",
    "trainer": "nobody",
    "v0": "inf",
    "videos": "-2",
    "workdir": "{file}",
}
# Per command where the value above would be valid there or the command reads the flag
# differently (drive's --dataset must be a synthetic_driving config).
INVALID_FOR = {
    ("drive", "dataset"): "kitti_raw",
    ("collect-takeovers", "seed"): "0",
    ("eval", "workdir"): "{missing}",
    ("plan", "workdir"): "{missing}",
    ("show-sample", "out"): "{dir}",
}
# Positional arguments: the message names the value instead of the flag.
INVALID_POSITIONAL = {("build-dataset", "dataset"): "no_such_dataset",
                      ("config", "show", "name"): "huge",
                      ("experiment", "name"): "table9"}
# What each command needs besides the flag under test, all valid.
REQUIRED = {
    ("build-dataset",): ["toy_trajectories", "--data-dir", "{tmp}/data"],
    ("train",): ["--preset", "tiny", "--workdir", "{tmp}/w", "--data-dir", "{tmp}/data"],
    ("train-trajectory",): ["--preset", "tiny", "--workdir", "{tmp}/w", "--data-dir",
                            "{tmp}/data"],
    ("eval",): ["--workdir", "{dir}", "--data-dir", "{tmp}/data"],
    ("plan",): ["--workdir", "{dir}", "--data-dir", "{tmp}/data"],
    ("drive",): ["--policy", "expert", "--out", "{tmp}/out"],
    ("collect-takeovers",): ["--workdir", "{dir}", "--out", "{tmp}/out"],
    ("dagger",): ["--workdir", "{dir}", "--out", "{tmp}/out"],
    ("experiment",): ["table1", "--out", "{tmp}/out", "--budget", "tiny", "--data-dir",
                      "{tmp}/data"],
    ("show-sample",): ["--dataset", "toy_trajectories/tiny", "--out", "{tmp}/x.png",
                       "--data-dir", "{tmp}/data"],
    ("config", "show"): ["tiny"],
    ("demo",): ["--workdir", "{tmp}/w", "--data-dir", "{tmp}/data"],
    ("demo-pipeline",): ["--workdir", "{tmp}/w", "--data-dir", "{tmp}/data"],
    ("bench",): [],
    ("import-torch",): ["--trajectory", "{file}", "--workdir", "{tmp}/w"],
    ("export-torch",): ["--workdir", "{dir}", "--out", "{tmp}/out"],
    ("average-checkpoints",): ["--workdir", "{dir}", "--last", "2", "--out", "{tmp}/out"],
    ("compose",): ["--generator", "{dir}", "--trajectory", "{dir}", "--out", "{tmp}/out"],
}


def _commands(parser: argparse.ArgumentParser, path=()):
    """(command path, its parser) of every leaf subcommand."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, sub in subs[0].choices.items():
        yield from _commands(sub, (*path, name))


def _cases():
    for path, parser in _commands(cli.make_parser()):
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
                continue
            if not action.option_strings:
                yield path, action, INVALID_POSITIONAL.get((*path, action.dest))
                continue
            flag = action.option_strings[-1]
            if action.nargs == 0:  # store_true: a value is invalid
                yield path, action, f"{flag}=yes"
                continue
            value = INVALID_FOR.get((path[0], action.dest), INVALID.get(action.dest))
            yield path, action, None if value is None else [flag, value]
            if action.type in NUMERIC_TYPES or action.type is int or action.type is float:
                yield path, action, [flag, "abc"]


CASES = list(_cases())


def test_every_flag_has_an_invalid_value():
    missing = [(" ".join(p), a.option_strings or a.dest) for p, a, v in CASES if v is None]
    assert not missing, f"add invalid values for {missing}"
    assert {p for p, _, _ in CASES} == set(REQUIRED)


def _fill(args, tmp_path):
    return [a.format(file=tmp_path / "a_file", dir=tmp_path / "a_dir",
                     missing=tmp_path / "missing", tmp=tmp_path) for a in args]


@pytest.mark.parametrize(
    "path, action, invalid", CASES,
    ids=[" ".join((*p, *(v if isinstance(v, list) else [str(v)]))) for p, _, v in CASES],
)
def test_an_invalid_value_is_exit_2_naming_the_flag(path, action, invalid, tmp_path, capsys):
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "a_dir").mkdir()
    before = sorted(tmp_path.rglob("*"))
    required = list(REQUIRED[path])
    if not action.option_strings:  # a positional: replace the valid one
        argv = [*path, invalid, *required[1:]]
    elif isinstance(invalid, str):
        argv = [*path, *required, invalid]
    else:
        flag = invalid[0]
        if flag in required:  # replace the valid value of a required flag
            i = required.index(flag)
            del required[i:i + 2]
        argv = [*path, *required, *invalid]
    argv = _fill(argv, tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    named = invalid if not action.option_strings else action.option_strings[-1]
    lines = err.strip().splitlines()
    assert named in lines[-1], err
    assert lines[-1].startswith(f"cict {path[0]}")
    assert "Traceback" not in err
    assert sorted(tmp_path.rglob("*")) == before  # nothing built, nothing written
