"""The shuffler patch: its version guard, and that a patched shuffler spills to disk buckets
and gives back every example without TensorFlow."""

from __future__ import annotations

import pytest
from tensorflow_datasets.core import shuffle as tfds_shuffle

from data_pipelines import tfds_compat


@pytest.mark.parametrize("version", ["4.9.7", "4.9.10", "4.9.10.dev0", "4.9.99"])
def test_tested_versions_pass(version):
    tfds_compat.check_tfds_version(version)


# "4.9" is 4.9.0, below the tested range.
@pytest.mark.parametrize("version", ["4.9", "4.9.6", "4.10.0", "4.10.0rc1", "5.0.0"])
def test_untested_versions_fail_naming_the_version_and_the_range(version):
    with pytest.raises(tfds_compat.UnsupportedTfdsVersionError) as err:
        tfds_compat.check_tfds_version(version)
    message = str(err.value)
    assert f"tensorflow-datasets {version} is installed" in message
    assert ">=4.9.7,<4.10.0" in message
    assert "TensorFlow" in message


def test_a_garbled_version_is_named():
    with pytest.raises(tfds_compat.UnsupportedTfdsVersionError, match="'nightly'"):
        tfds_compat.check_tfds_version("nightly")


def test_the_installed_tfds_is_in_the_tested_range():
    # The pin in pyproject.toml and the guard agree for the environment the suite runs in.
    tfds_compat.check_tfds_version()


def test_install_refuses_an_untested_tfds(monkeypatch):
    monkeypatch.setattr(tfds_compat, "_tensorflow_available", lambda: False)
    monkeypatch.setattr(tfds_compat.tfds, "__version__", "4.11.0")
    monkeypatch.setattr(tfds_shuffle, "tf", object())  # not yet patched
    with pytest.raises(tfds_compat.UnsupportedTfdsVersionError, match="4.11.0"):
        tfds_compat.install()


def test_a_patched_shuffler_spills_to_disk_and_returns_every_example(tmp_path, monkeypatch):
    if tfds_compat._tensorflow_available():
        pytest.skip("TensorFlow is installed: the patch is not used")
    monkeypatch.setattr(tfds_shuffle, "tf", tfds_shuffle.tf)  # restored after the test
    monkeypatch.setattr(tfds_shuffle, "MAX_MEM_BUFFER_SIZE", 100)  # spill after 100 bytes
    assert tfds_compat.install()
    shuffler = tfds_shuffle.Shuffler(tmp_path, hash_salt="split")
    records = {i: f"example {i:04d}".encode() for i in range(200)}
    for key, data in records.items():
        shuffler.add(key, data)
    assert not shuffler._in_memory  # it went to the bucket files
    assert any(p.name.startswith("bucket_") for p in tmp_path.iterdir())
    returned = [data for _, data in shuffler]
    assert sorted(returned) == sorted(records.values())
    assert not any(tmp_path.iterdir())  # buckets are deleted once read
