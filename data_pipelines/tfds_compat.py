"""Lets tfds' example shuffler spill to disk without TensorFlow.

``tfds.core.shuffle.Shuffler`` (tfds 4.9.10) keeps a split's serialised examples in memory up
to ``MAX_MEM_BUFFER_SIZE`` (1 GB) and then moves them into 1000 temporary bucket files that it
opens with ``tf.io.gfile``. Without TensorFlow installed that fails with
``ModuleNotFoundError: No module named 'tensorflow'`` as soon as a split passes 1 GB, so a
large split could not be built at all, and a smaller one is held in memory whole.
:func:`install` replaces the shuffler's ``tf`` handle by a stand-in that offers the four
``tf.io.gfile`` calls it makes, on local files (the bucket format is unchanged), and raises the
open-file limit for the 1000 buckets. It does nothing when TensorFlow is importable.

The stand-in depends on private internals of tfds (the module-level ``tf`` handle of
``tfds.core.shuffle`` and the calls it makes on it), so :func:`install` refuses a tfds outside
``TESTED_TFDS_VERSIONS`` with an error that names the installed version, the tested range and
the two ways out (install TensorFlow, or a tested tfds); ``pyproject.toml`` pins the same range.
"""

from __future__ import annotations

import os
import re
import resource

import tensorflow_datasets as tfds
from tensorflow_datasets.core import shuffle as tfds_shuffle

BUCKET_FILES = tfds_shuffle.BUCKETS_NUMBER

# [lowest, first untested): the tfds releases whose shuffler this stand-in was checked against
# (the same bounds as the tensorflow-datasets requirement in pyproject.toml).
TESTED_TFDS_VERSIONS = ((4, 9, 7), (4, 10, 0))


class UnsupportedTfdsVersionError(RuntimeError):
    """The installed tensorflow-datasets is outside the range the shuffler patch was tested on."""


def _release(version: str) -> tuple[int, int, int]:
    """(major, minor, patch) of a version string such as ``"4.9.10"`` or ``"4.10.0rc1"``."""
    match = re.match(r"(\d+)\.(\d+)(?:\.(\d+))?", version)
    if match is None:
        raise UnsupportedTfdsVersionError(
            f"tensorflow-datasets version {version!r}: expected MAJOR.MINOR[.PATCH]"
        )
    return int(match[1]), int(match[2]), int(match[3] or 0)


def check_tfds_version(version: str | None = None) -> None:
    """Raises :class:`UnsupportedTfdsVersionError` unless ``version`` (default: the installed
    tensorflow-datasets) lies in ``TESTED_TFDS_VERSIONS``."""
    version = tfds.__version__ if version is None else version
    low, high = TESTED_TFDS_VERSIONS
    if not low <= _release(version) < high:
        tested = f">={'.'.join(map(str, low))},<{'.'.join(map(str, high))}"
        raise UnsupportedTfdsVersionError(
            f"tensorflow-datasets {version} is installed, but the patch of its example "
            f"shuffler (data_pipelines/tfds_compat.py, needed to build datasets without "
            f"TensorFlow) was tested on tensorflow-datasets{tested} only; install "
            f"'tensorflow-datasets{tested}', or install TensorFlow (then no patch is needed)"
        )


class _ResourceExhaustedError(Exception):
    """Never raised: local ``open`` reports a full file table as ``OSError``."""


class _Gfile:
    GFile = staticmethod(open)
    exists = staticmethod(os.path.exists)
    remove = staticmethod(os.remove)


class _Io:
    gfile = _Gfile


class _Errors:
    ResourceExhaustedError = _ResourceExhaustedError


class _LocalTf:
    """The part of the TensorFlow API that ``tfds.core.shuffle`` uses, on local files."""

    io = _Io
    errors = _Errors


def _tensorflow_available() -> bool:
    try:
        import tensorflow  # noqa: F401
    except ImportError:
        return False
    return True


def _raise_open_file_limit(needed: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = needed if hard == resource.RLIM_INFINITY else min(needed, hard)
    if soft != resource.RLIM_INFINITY and soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))


def install() -> bool:
    """Makes the shuffler's disk buckets work without TensorFlow; returns True if it had to.

    Raises:
      UnsupportedTfdsVersionError: TensorFlow is absent and the installed tensorflow-datasets
        is outside ``TESTED_TFDS_VERSIONS``.
    """
    if isinstance(tfds_shuffle.tf, _LocalTf):
        return True
    if _tensorflow_available():
        return False
    check_tfds_version()
    tfds_shuffle.tf = _LocalTf()
    _raise_open_file_limit(BUCKET_FILES + 512)
    return True
