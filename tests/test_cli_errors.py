"""What a careless user can do to the ``cict`` commands: each case ends in one line naming what
is wrong and where, exit status 2, no traceback, and nothing written or built."""

import contextlib
import re
import subprocess

import pytest

from cict_jax import cli
from data_pipelines import build


@contextlib.contextmanager
def mounted(target, source=None, options="size=1m,ro"):
    """``target`` as a mount: an empty tmpfs with ``options`` (default read-only), or
    ``source`` bound there read-only. Skips the test where mounting is not allowed (not root,
    no CAP_SYS_ADMIN)."""
    target.mkdir(parents=True, exist_ok=True)
    if source is None:
        cmds = [["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)]]
    else:
        cmds = [["mount", "--bind", str(source), str(target)],
                ["mount", "-o", "remount,bind,ro", str(target)]]
    mounted = False
    try:
        for cmd in cmds:
            if subprocess.run(cmd, capture_output=True).returncode:
                pytest.skip(f"cannot mount read-only here ({' '.join(cmd)})")
            mounted = True
        yield target
    finally:
        if mounted:
            subprocess.run(["umount", str(target)], check=True)


PROGRESS = re.compile(r"\d+%\||[\d.?]+ \w+/s\]")  # a tqdm bar (tfds's build bars)


def run_cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    # Progress bars redraw with carriage returns and cursor-up codes: what they leave between
    # their redraws is not a line of the error.
    pieces = (p.strip() for p in re.split(r"[\r\n]|\x1b\[A", err))
    lines = [p for p in pieces if p and not PROGRESS.search(p)]
    assert len(lines) == 1, err
    return rc, lines[0]


@pytest.fixture
def places(tmp_path):
    (tmp_path / "a_file").write_text("x")
    return tmp_path


@pytest.mark.parametrize(
    "argv, message",
    [
        # --data-dir that is a file, or under one
        (["build-dataset", "toy_trajectories/tiny", "--data-dir", "{file}"],
         r"--data-dir: \S*a_file: exists and is not a directory"),
        (["build-dataset", "toy_trajectories/tiny", "--data-dir", "{file}/sub"],
         r"--data-dir: \S*a_file/sub: has \S*a_file in its path, which is not a directory"),
        (["train", "--preset", "tiny", "--workdir", "{tmp}/w", "--data-dir", "{file}"],
         r"--data-dir: \S*a_file: exists and is not a directory"),
        (["show-sample", "--dataset", "toy_trajectories/tiny", "--out", "{tmp}/x.png",
          "--data-dir", "{file}"], r"--data-dir: \S*a_file: exists and is not a directory"),
        # a workdir that is a file (the trainers used to build the dataset first)
        (["train-trajectory", "--preset", "tiny", "--workdir", "{file}", "--data-dir",
          "{tmp}/data"], r"--workdir: \S*a_file: exists and is not a directory"),
        (["eval", "--workdir", "{file}"], r"--workdir: \S*a_file: exists and is not a directory"),
        (["plan", "--workdir", "{file}", "--sample", "test:0"],
         r"--workdir: \S*a_file: exists and is not a directory"),
        # typed overrides and counts
        (["train", "--preset", "tiny", "--workdir", "{tmp}/w", "--set", "seed=abc"],
         r"--set seed: expected int, got 'abc'"),
        (["train-trajectory", "--preset", "tiny", "--workdir", "{tmp}/w", "--set", "seed=abc"],
         r"--set seed: expected int, got 'abc'"),
        (["eval", "--workdir", "{tmp}", "--limit", "0"], r"--limit: expected an integer >= 1"),
        (["eval", "--workdir", "{tmp}", "--batch-size", "0"],
         r"--batch-size: expected an integer >= 1"),
        (["train-trajectory", "--preset", "tiny", "--workdir", "{tmp}/w", "--batch-size", "0"],
         r"--batch-size: expected an integer >= 1"),
        (["demo", "--workdir", "{tmp}/w", "--batch-size", "0"],
         r"--batch-size: expected an integer >= 1"),
        (["drive", "--policy", "expert", "--out", "{tmp}/o", "--batch-size", "0"],
         r"--batch-size: expected an integer >= 1"),
        (["collect-takeovers", "--workdir", "{tmp}", "--out", "{tmp}/o", "--relabel",
          "--max-offset", "1", "--hold-s", "4"],
         r"--max-offset, --hold-s: takeover settings; --relabel makes no takeover"),
        # found by the suite: trained for minutes, then failed at the first checkpoint; built
        # a dataset, then found it has no camera images
        (["train", "--preset", "tiny", "--workdir", "{tmp}", "--data-dir", "{tmp}/data"],
         r"checkpoint directory \S*/checkpoints: exists and is not a directory"),
        (["train", "--preset", "tiny", "--workdir", "{tmp}/w", "--data-dir", "{tmp}/data",
          "--set", "dataset=toy_trajectories/tiny"],
         r"dataset 'toy_trajectories/tiny' has no 'image', 'intention', 'route_map' feature"),
    ],
)
def test_bad_arguments_are_one_line_exit_2_and_write_nothing(argv, message, places, capsys):
    (places / "checkpoints").write_text("not a directory")
    before = sorted(places.rglob("*"))
    argv = [a.format(file=places / "a_file", tmp=places) for a in argv]
    rc, line = run_cli(argv, capsys)
    assert rc == 2 and re.search(message, line), line
    assert line.startswith(f"cict {argv[0]}: error: ")
    assert sorted(places.rglob("*")) == before


def test_a_read_only_data_dir_or_workdir_is_named_before_any_work(places, capsys):
    with mounted(places / "ro") as ro:
        rc, line = run_cli(["build-dataset", "toy_trajectories/tiny", "--data-dir", ro], capsys)
        assert rc == 2
        assert re.search(r"dataset build directory of toy_trajectories/tiny \S*ro/"
                         r"toy_trajectories/tiny: not writable, on a read-only file system "
                         r"\(its parent \S*ro is not writable\)", line), line
        rc, line = run_cli(["train-trajectory", "--preset", "tiny", "--workdir", ro / "w",
                            "--data-dir", places / "data"], capsys)
        assert rc == 2
        assert re.search(r"--workdir: \S*ro/w: not writable, on a read-only file system", line)
        assert not (places / "data").exists()  # the dataset was not built first
        # Commands that write into a directory they read say so before their work.
        for argv, flag in [(["eval", "--workdir", ro], "--workdir"),
                           (["plan", "--workdir", ro, "--sample", "test:0"], "--workdir"),
                           (["drive", "--policy", "expert", "--out", ro / "o"], "--out"),
                           (["show-sample", "--dataset", "toy_trajectories/tiny", "--out",
                             ro / "x.png"], "--out")]:
            rc, line = run_cli(argv, capsys)
            assert rc == 2 and flag in line and "read-only file system" in line, line


def test_a_built_dataset_on_a_read_only_data_dir_is_served(toy_data_dir, places, capsys):
    with mounted(places / "ro", source=toy_data_dir) as ro:
        assert build.build("toy_trajectories/tiny", ro).data_dir.startswith(str(ro))
        assert len(build.data_source("toy_trajectories/tiny", "test", ro, build_missing=True))
        rc = cli.main(["build-dataset", "toy_trajectories/tiny", "--data-dir", str(ro)])
        assert rc == 0 and "built toy_trajectories/tiny" in capsys.readouterr().out


def test_a_full_disk_is_one_line_and_leaves_no_partial_dataset(places, capsys):
    with mounted(places / "small", options="size=64k") as small:
        rc, line = run_cli(["build-dataset", "toy_trajectories/tiny", "--data-dir", small],
                           capsys)
        assert rc == 2
        assert "toy_trajectories/tiny: no space left on the device of" in line, line
        config_dir = small / "toy_trajectories" / "tiny"
        assert not build.is_built("toy_trajectories/tiny", small)
        assert not list(config_dir.glob("incomplete.*"))


@pytest.mark.parametrize("dataset", ["kitti_raw/default", "robotcar/default",
                                     "kitti_odometry", "cict_recording"])
def test_a_missing_real_dataset_is_never_built_or_downloaded(dataset, places, monkeypatch):
    def no_build(*args, **kwargs):
        raise AssertionError("build() called for a dataset of downloaded files")

    monkeypatch.setattr(build, "build", no_build)
    with pytest.raises(FileNotFoundError) as err:
        build.data_source(dataset, "test", places / "data", build_missing=True)
    message = str(err.value)
    assert f"dataset '{dataset}' is not built under" in message
    assert f"cict build-dataset {dataset} --manual-dir DOWNLOADED_FILES --data-dir" in message
    assert not (places / "data").exists()
