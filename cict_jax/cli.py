"""The ``cict`` command. Each subcommand lives in ``cict_jax/commands/<name>.py`` and exposes
``register(subparsers)``; this module only assembles them, so parsing stays thin and every
subcommand's work is library code that a notebook can call too.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from cict_jax.io.torch_files import TorchNotInstalledError

# Modules under cict_jax.commands, in the order `cict --help` lists them.
COMMAND_MODULES = (
    "demo",
    "demo_pipeline",
    "build_dataset",
    "train_trajectory",
    "train",
    "config",
    "import_torch",
    "export_torch",
    "average_checkpoints",
    "compose",
    "eval",
    "experiment",
    "plan",
    "drive",
    "collect_takeovers",
    "dagger",
    "bench",
    "show_sample",
)


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``cict train: error: argument --steps: expected an
    integer >= 1, got '0'`` and exit status 2 (the usage is one ``--help`` away). Subcommand
    parsers inherit the class."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def make_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="cict",
        description=(
            "CICT in JAX: continuous intention to continuous trajectory. Build datasets, train "
            "and evaluate the hierarchical driving model, and benchmark its hot paths."
        ),
    )
    from cict_jax import __version__

    parser.add_argument("--version", action="version", version=f"cict_jax {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"cict_jax.commands.{name}").register(subparsers)
    return parser


def enable_compilation_cache() -> None:
    """Persists compiled XLA programs across runs (``$CICT_JAX_CACHE``, default
    ``~/.cache/cict_jax/xla``): the second run of a command skips most compilation."""
    import os

    import jax

    path = os.environ.get("CICT_JAX_CACHE", os.path.expanduser("~/.cache/cict_jax/xla"))
    if path:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# What a user's input can cause (bad values, files, directories, permissions): one line and
# exit status 2. CICT_DEBUG=1 shows the traceback instead.
# So is a missing optional dependency (PyTorch, for the .pth commands).
USER_ERRORS = (ValueError, OSError, TorchNotInstalledError)


def main(argv: list[str] | None = None) -> int:
    import os

    parser = make_parser()
    enable_compilation_cache()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # a bad argument (argparse printed why), or --help / --version
        if exit_.code in (0, None):
            raise
        return int(exit_.code) if isinstance(exit_.code, int) else 2
    try:
        result = args.func(args)
    except USER_ERRORS as err:
        if os.environ.get("CICT_DEBUG"):
            raise
        print(f"cict {args.command}: error: {err}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
