"""Lets tfds' example shuffler spill to disk without TensorFlow.

``tfds.core.shuffle.Shuffler`` (tfds 4.9.10) keeps a split's serialised examples in memory up
to ``MAX_MEM_BUFFER_SIZE`` (1 GB) and then moves them into 1000 temporary bucket files that it
opens with ``tf.io.gfile``. Without TensorFlow installed that fails with
``ModuleNotFoundError: No module named 'tensorflow'`` as soon as a split passes 1 GB, so a
large split could not be built at all, and a smaller one is held in memory whole.
:func:`install` replaces the shuffler's ``tf`` handle by a stand-in that offers the four
``tf.io.gfile`` calls it makes, on local files (the bucket format is unchanged), and raises the
open-file limit for the 1000 buckets. It does nothing when TensorFlow is importable.
"""

from __future__ import annotations

import os
import resource

from tensorflow_datasets.core import shuffle as tfds_shuffle

BUCKET_FILES = tfds_shuffle.BUCKETS_NUMBER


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
    """Makes the shuffler's disk buckets work without TensorFlow; returns True if it had to."""
    if isinstance(tfds_shuffle.tf, _LocalTf):
        return True
    if _tensorflow_available():
        return False
    tfds_shuffle.tf = _LocalTf()
    _raise_open_file_limit(BUCKET_FILES + 512)
    return True
