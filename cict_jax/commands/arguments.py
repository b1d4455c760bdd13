"""Argument types of the ``cict`` subcommands: each checks one flag's value when the command
line is parsed, so that a bad value is argparse's one-line error naming the flag (exit status
2) before any dataset is built or any file is written.

    p.add_argument("--limit", type=arguments.positive_int)
    p.add_argument("--workdir", type=arguments.output_dir)
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cict_jax.io import files

# --precision of the planning commands (``pipeline.planner.PRECISIONS``, which resolves "auto").
PRECISIONS = ("auto", "bfloat16", "float32")


def integer(text: str) -> int:
    """Any integer."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def finite_float(text: str) -> float:
    """A finite number (no nan or inf)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def bounded(parse: Callable[[str], Any], accepts: Callable[[Any], bool], expected: str,
            doc: str = "") -> Callable[[str], Any]:
    """An argument type: the value ``parse`` reads, where ``accepts(value)`` holds; anything
    else is the error ``"{expected}, got '<text>'"``."""

    def check(text: str):
        value = parse(text)
        if not accepts(value):
            raise argparse.ArgumentTypeError(f"{expected}, got {text!r}")
        return value

    check.__doc__ = doc
    return check


positive_int = bounded(integer, lambda v: v >= 1, "expected an integer >= 1",
                       "An integer >= 1 (a count of steps, examples, episodes; a batch size).")
non_negative_int = bounded(integer, lambda v: v >= 0, "expected an integer >= 0",
                           "An integer >= 0 (an index; a count where 0 means none).")
positive_float = bounded(finite_float, lambda v: v > 0, "expected a number > 0",
                         "A finite number > 0 (a length, a speed).")
non_negative_float = bounded(finite_float, lambda v: v >= 0, "expected a number >= 0",
                             "A finite number >= 0 (a latency).")
fraction = bounded(finite_float, lambda v: 0 <= v <= 1, "expected a fraction in [0, 1]",
                   "A number in [0, 1] (a share of examples).")


def _nonempty(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a path, got ''")
    return Path(text)


def output_dir(text: str) -> str:
    """A directory that is written into: it exists as a directory or can be made, and is
    writable (``cict_jax.io.files.check_output_dir``)."""
    try:
        files.check_output_dir(_nonempty(text), "")
    except OSError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


def existing_dir(text: str) -> str:
    """A directory that is read (a trained workdir): it must exist and be a directory."""
    path = _nonempty(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text}: no such directory")
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a directory")
    return text


def data_dir(text: str) -> str:
    """A tfds data directory: read where the dataset is built, written where it is not (the
    build checks writability then), so here it only must not be a file."""
    path = _nonempty(text)
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        where = "exists and" if existing == path else f"has {existing} in its path, which"
        raise argparse.ArgumentTypeError(f"{text}: {where} is not a directory")
    return text


def input_file(text: str) -> str:
    """A file that is read: it must exist and not be a directory."""
    path = _nonempty(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a directory, expected a file")
    return text


def output_file(text: str) -> str:
    """A file that is written (a PNG): not a directory, in a writable directory."""
    path = _nonempty(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a directory, expected a file name")
    try:
        files.check_output_dir(path.parent, "folder")
    except OSError as err:
        raise argparse.ArgumentTypeError(f"{text}: {err}") from None
    return text


# The split names of every builder of the project (a config may have fewer).
SPLITS = ("train", "validation", "test")


def dataset_name(text: str) -> str:
    """``NAME`` or ``NAME/CONFIG`` of one of the project's datasets, with a known config."""
    from data_pipelines import build

    try:
        name, config = build.split_name(text)
        configs = [c.name for c in getattr(build.builder_class(name), "BUILDER_CONFIGS", [])]
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    if config is not None and configs and config not in configs:
        raise argparse.ArgumentTypeError(
            f"{text}: unknown config {config!r} of {name}; expected one of {configs}"
        )
    return text


def split_index(text: str) -> str:
    """``SPLIT:INDEX`` of a dataset example, e.g. ``test:0``."""
    split, sep, index = text.partition(":")
    if not sep or split not in SPLITS or not index.isdigit():
        raise argparse.ArgumentTypeError(
            f"expected SPLIT:INDEX with SPLIT one of {', '.join(SPLITS)}, e.g. test:0; got {text!r}"
        )
    return text


def preset_of(presets: dict) -> type:
    """An argument type accepting the keys of ``presets`` (their names in the message)."""

    def check(text: str) -> str:
        if text not in presets:
            raise argparse.ArgumentTypeError(
                f"unknown preset {text!r}; expected one of {', '.join(sorted(presets))}"
            )
        return text

    check.__name__ = "preset"
    return check
