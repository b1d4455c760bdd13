"""data_pipelines.build: default configs as tfds resolves them, and the clean-up of the
temporary directories that killed builds leave behind."""

from pathlib import Path

import pytest

from data_pipelines import build


@pytest.mark.parametrize("name", sorted(build.BUILDERS))
def test_a_bare_name_builds_the_declared_default(name):
    cls = build.builder_class(name)
    # tfds reads DEFAULT_BUILDER_CONFIG_NAME; any other spelling is silently ignored, and the
    # first config is built instead.
    assert not hasattr(cls, "DEFAULT_CONFIG_NAME"), f"{name}: declares an attribute tfds ignores"
    declared = cls.DEFAULT_BUILDER_CONFIG_NAME
    assert declared in [c.name for c in cls.BUILDER_CONFIGS]
    assert build.get_builder(name).builder_config.name == declared


def test_the_intended_defaults():
    defaults = {n: build.builder_class(n).DEFAULT_BUILDER_CONFIG_NAME for n in build.BUILDERS}
    assert defaults == {
        "toy_trajectories": "tiny",
        "kitti_odometry": "default",
        "cict_recording": "default",
        "synthetic_driving": "small",
        "kitti_raw": "default",
        "robotcar": "default",
    }


def test_a_build_removes_stale_incomplete_directories_of_its_config(tmp_path, capsys):
    data_dir = tmp_path / "data"
    builder = build.get_builder("toy_trajectories/tiny", data_dir)
    version = Path(builder.data_dir).name
    config_dir = Path(builder.data_dir).parent
    # What a build killed while writing leaves (tfds: incomplete.<6 of A-Z0-9>_<version>).
    stale = [config_dir / f"incomplete.{tag}_{version}" for tag in ("K1LLED", "ZZ0099")]
    for leftover in stale:
        (leftover / "sub").mkdir(parents=True)
        (leftover / "sub" / "toy_trajectories-train.array_record-00000-of-00001").write_bytes(b"x")
    # Not a leftover of this config's version: another version, another config, a name tfds
    # does not make, a file, and a user's folder.
    kept = [
        config_dir / "incomplete.K1LLED_0.9.0",
        config_dir / f"incomplete.k1lled_{version}",
        config_dir / f"incomplete.K1LLEDX_{version}",
        config_dir / "notes",
        config_dir.parent / "small" / f"incomplete.K1LLED_{version}",
    ]
    for folder in kept:
        folder.mkdir(parents=True)
    a_file = config_dir / f"incomplete.F1LE00_{version}"
    a_file.write_text("not a directory")

    build.build("toy_trajectories/tiny", data_dir)
    out = capsys.readouterr().out
    assert not any(p.exists() for p in stale)
    assert all(p.is_dir() for p in kept) and a_file.is_file()
    for leftover in stale:
        assert f"removed {leftover}" in out
    assert "incomplete.K1LLED_0.9.0" not in out
    assert build.is_built("toy_trajectories/tiny", data_dir)
    # A clean config folder: nothing removed, nothing printed about it.
    build.build("toy_trajectories/tiny", data_dir)
    assert "removed" not in capsys.readouterr().out


def test_a_second_build_of_one_config_at_once_is_refused(tmp_path):
    from cict_jax.io import locks

    data_dir = tmp_path / "data"
    config_dir = Path(build.get_builder("toy_trajectories/tiny", data_dir).data_dir).parent
    stale = config_dir / "incomplete.ABC123_1.0.0"
    stale.mkdir(parents=True)  # the running build's working directory
    with locks.exclusive(config_dir):  # as a running build holds it
        with pytest.raises(locks.DirectoryLockedError, match="toy_trajectories/tiny is in use"):
            build.build("toy_trajectories/tiny", data_dir)
    assert stale.is_dir()  # the running build's files were not touched
    build.build("toy_trajectories/tiny", data_dir)  # once it is done, a build goes ahead
    assert build.is_built("toy_trajectories/tiny", data_dir)
