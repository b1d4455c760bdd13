"""Subcommands of the ``cict`` CLI: each module parses its arguments and calls library code."""
