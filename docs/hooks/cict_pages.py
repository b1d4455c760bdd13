"""MkDocs hook: the pages of the site that are generated from the code, so they cannot go stale.

* ``cli/<command>.md``: one page per ``cict`` command, from the argparse parser that
  ``cict_jax.cli.make_parser`` builds (usage, description, every option with its default).
* ``datasets/<name>.md``: one page per dataset builder of ``data_pipelines.build.BUILDERS``,
  from the builder module's docstring (the download, build and load recipe) and its configs.
* ``api/<module>.md``: one mkdocstrings page per module of ``API_MODULES``.
* ``notebooks/*.ipynb``: the notebooks of ``experiments/notebooks`` (rendered by mkdocs-jupyter
  with the outputs stored in them).
* ``<!-- readme: SECTION -->`` in a page is replaced by that ``## SECTION`` of README.md, so the
  set-up commands and the performance table are the README's own.

The nav entries ``cli/``, ``datasets/`` and ``api/`` of ``mkdocs.yml`` are expanded into the
generated pages. Anything that does not resolve (a README section, a module) fails the build.
"""

from __future__ import annotations

import argparse
import ast
import logging
import re
import sys
from pathlib import Path

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.exceptions import PluginError
from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files
from mkdocs.structure.pages import Page

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # `mkdocs build` from a checkout that is not installed
    sys.path.insert(0, str(ROOT))

NOTEBOOK_DIR = ROOT / "experiments" / "notebooks"

# The public modules of the API reference: what notebooks and scripts import.
API_MODULES = (
    "cict_jax",
    "cict_jax.config",
    "cict_jax.datatypes",
    "cict_jax.models.trajectory_api",
    "cict_jax.models.inputs",
    "cict_jax.models.branches",
    "cict_jax.models.encoders",
    "cict_jax.pipeline.planner",
    "cict_jax.pipeline.predict",
    "cict_jax.pipeline.checkpoint",
    "cict_jax.potential_map",
    "cict_jax.geometry",
    "cict_jax.route_map",
    "cict_jax.intention",
    "cict_jax.labels",
    "cict_jax.relabel",
    "cict_jax.kinematics",
    "cict_jax.losses",
    "cict_jax.metrics",
    "cict_jax.evaluate",
    "cict_jax.baselines.kinematic",
    "cict_jax.baselines.dwa",
    "cict_jax.viz",
    "cict_jax.train.loop",
    "cict_jax.train.averaging",
    "cict_jax.io.writers",
    "data_pipelines.build",
    "data_pipelines.features",
)

GENERATED_SECTIONS = ("cli/", "datasets/", "api/")


class _NotebookImageAltFilter(logging.Filter):
    """Drops nbconvert's "Alternative text is missing" warning: its HTML template has no way
    to take alt text from a notebook output, and it fills in a generic one itself. Every other
    warning still fails the strict build."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Alternative text is missing on")


logging.getLogger("traitlets").addFilter(_NotebookImageAltFilter())


# --- text helpers -----------------------------------------------------------------------------

_MARKDOWN_SPECIAL = re.compile(r"([\\*_\[\]<>|])")


def escape_markdown(text: str) -> str:
    """``text`` with Markdown's special characters escaped outside its `code spans` (argparse
    help is plain text, but our help strings mark names with backticks)."""
    parts = text.split("`")
    for i in range(0, len(parts), 2):  # even parts are outside code spans
        parts[i] = _MARKDOWN_SPECIAL.sub(r"\\\1", parts[i])
    if len(parts) % 2 == 0:  # an unmatched backtick: treat it as text
        return "\\`".join(["`".join(parts[:-1]), parts[-1]])
    return "`".join(parts)


def rst_to_markdown(doc: str) -> str:
    """The reST-flavoured docstrings of the builders as Markdown: ``x`` -> `x`, and a
    paragraph ending in ``::`` introduces an indented code block (already one in Markdown)."""
    doc = doc.replace("``", "`")
    doc = re.sub(r"(\S)::$", r"\1:", doc, flags=re.MULTILINE)
    doc = re.sub(r"^::$", "", doc, flags=re.MULTILINE)
    # Markdown starts a list only after a blank line (reST lists often follow their line).
    doc = re.sub(r"^([^\n*\s-][^\n]*)\n( {0,3}[*-] )", r"\1\n\n\2", doc, flags=re.MULTILINE)
    return doc


def readme_section(title: str, readme: Path = ROOT / "README.md") -> str:
    """The body of README.md's ``## title`` section (up to the next ``## `` heading), links into
    ``docs/`` made relative to the documentation root."""
    text = readme.read_text()
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.MULTILINE | re.DOTALL)
    if match is None:
        raise PluginError(f"README.md has no section '## {title}' (asked for by a docs page)")
    return match.group(1).replace("](docs/", "](").strip() + "\n"


# --- commands ---------------------------------------------------------------------------------


def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, str, argparse.ArgumentParser]]:
    """(name, one-line help, parser) of each subcommand of ``parser``, in declaration order."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            return [(name, helps.get(name, ""), sub) for name, sub in action.choices.items()]
    return []


def _option_rows(parser: argparse.ArgumentParser) -> list[str]:
    formatter = parser._get_formatter()
    rows = []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
            continue
        if action.option_strings:
            value = f" {action.metavar or action.dest.upper()}" if action.nargs != 0 else ""
            names = ", ".join(f"`{o}{value}`" for o in action.option_strings)
        else:
            names = f"`{action.metavar or action.dest}`"
        facts = []
        if action.required:
            facts.append("required")
        if action.choices is not None:
            facts.append("one of " + ", ".join(f"`{c}`" for c in action.choices))
        if (action.nargs != 0 and action.default not in (None, argparse.SUPPRESS)
                and action.option_strings):
            facts.append(f"default `{action.default}`")
        help_text = formatter._expand_help(action) if action.help else ""
        meaning = escape_markdown(" ".join(help_text.split()))
        rows.append(f"| {names} | {'; '.join(facts)} | {meaning} |")
    return rows


def _command_section(path: str, help_line: str, parser: argparse.ArgumentParser,
                     level: int) -> str:
    lines = [f"{'#' * level} `{path}`", ""]
    description = " ".join((parser.description or "").split())
    if help_line and help_line.rstrip(".").lower() != description.rstrip(".").lower():
        lines += [escape_markdown(help_line[0].upper() + help_line[1:]) + ".", ""]
    if description:
        lines += [escape_markdown(description), ""]
    usage = " ".join(parser.format_usage().removeprefix("usage: ").split())
    lines += ["```text", usage, "```", ""]
    rows = _option_rows(parser)
    if rows:
        lines += ["| argument | | meaning |", "| --- | --- | --- |", *rows, ""]
    for name, sub_help, sub in _subcommands(parser):
        lines.append(_command_section(f"{path} {name}", sub_help, sub, level + 1))
    return "\n".join(lines)


def command_pages() -> dict[str, tuple[str, str]]:
    """page path -> (nav title, Markdown) of the ``cict`` command and each subcommand."""
    from cict_jax.cli import make_parser

    parser = make_parser()
    commands = _subcommands(parser)
    index = [
        "# The `cict` command", "",
        escape_markdown(" ".join(parser.description.split())), "",
        "Every command explains itself with `--help`; these pages are generated from the same "
        "parser. A mistake in the input ends in one line naming it and exit status 2 "
        "(`CICT_DEBUG=1` shows the traceback instead). `cict --version` prints the version.", "",
        "| command | what it does |", "| --- | --- |",
        *[f"| [`cict {name}`]({name}.md) | {escape_markdown(help_line)} |"
          for name, help_line, _ in commands],
        "",
    ]
    pages = {"cli/index.md": ("Overview", "\n".join(index))}
    for name, help_line, sub in commands:
        pages[f"cli/{name}.md"] = (f"cict {name}", _command_section(f"cict {name}", help_line,
                                                                    sub, 1))
    return pages


# --- datasets ---------------------------------------------------------------------------------


def _module_docstring(module: str) -> str:
    path = ROOT / Path(*module.split(".")).with_suffix(".py")
    doc = ast.get_docstring(ast.parse(path.read_text()))
    if not doc:
        raise PluginError(f"{path}: the builder module has no docstring (its recipe page)")
    return doc


def dataset_pages() -> dict[str, tuple[str, str]]:
    """page path -> (nav title, Markdown) of every dataset builder."""
    from data_pipelines import build

    index = ["# Datasets", "",
             "Every dataset is a tensorflow-datasets builder writing array_record files (no "
             "TensorFlow needed) and provides the same trajectory features "
             "(`data_pipelines.features`), so every model, command and metric works on all of "
             "them. Build one with [`cict build-dataset`](../cli/build-dataset.md); real-data "
             "builders read a folder you download yourself (`--manual-dir`).", "",
             "| dataset | configs |", "| --- | --- |"]
    pages = {}
    for name, module in build.BUILDERS.items():
        builder = build.builder_class(name)
        configs = builder.BUILDER_CONFIGS
        index.append(f"| [`{name}`]({name}.md) | "
                     + ", ".join(f"`{c.name}`" for c in configs) + " |")
        lines = [
            f"# `{name}`", "",
            f"Builder `{module}`, version {builder.VERSION}. "
            f"Build: `cict build-dataset {name} --config CONFIG --data-dir DIR`; load: "
            f"`data_pipelines.build.data_source(\"{name}/CONFIG\", split, data_dir)`.", "",
            "| config | description |", "| --- | --- |",
            *[f"| `{c.name}` | {escape_markdown(' '.join((c.description or '').split()))} |"
              for c in configs],
            "", "## Recipe", "",
            rst_to_markdown(_module_docstring(module)), "",
        ]
        pages[f"datasets/{name}.md"] = (name, "\n".join(lines))
    pages = {"datasets/index.md": ("Overview", "\n".join(index) + "\n"), **pages}
    return pages


# --- API reference ----------------------------------------------------------------------------


def api_pages() -> dict[str, tuple[str, str]]:
    pages = {}
    for module in API_MODULES:
        pages[f"api/{module}.md"] = (module, f"# `{module}`\n\n::: {module}\n")
    return pages


# --- MkDocs events ----------------------------------------------------------------------------

_PAGES: dict[str, tuple[str, str]] = {}


def _generated_pages() -> dict[str, tuple[str, str]]:
    if not _PAGES:
        _PAGES.update(command_pages())
        _PAGES.update(dataset_pages())
        _PAGES.update(api_pages())
    return _PAGES


def on_config(config: MkDocsConfig) -> MkDocsConfig:
    """Expands the nav entries ``cli/``, ``datasets/`` and ``api/`` into the generated pages."""
    _PAGES.clear()  # `mkdocs serve` rebuilds: read the parser and the builders again
    pages = _generated_pages()

    def expand(entries):
        out = []
        for entry in entries:
            if isinstance(entry, dict):
                (title, value), = entry.items()
                if isinstance(value, str) and value in GENERATED_SECTIONS:
                    value = [{t: path} for path, (t, _) in pages.items()
                             if path.startswith(value)]
                elif isinstance(value, list):
                    value = expand(value)
                out.append({title: value})
            else:
                out.append(entry)
        return out

    config["nav"] = expand(config["nav"])
    return config


@event_priority(100)  # before mkdocs-jupyter's on_files, which picks up the notebooks
def on_files(files: Files, config: MkDocsConfig) -> Files:
    for path, (_, content) in _generated_pages().items():
        files.append(File.generated(config, path, content=content))
    for notebook in sorted(NOTEBOOK_DIR.glob("*.ipynb")):
        # A File rooted at experiments/ (not File.generated: mkdocs-jupyter's wrapper of it
        # computes the source path from src_dir and src_uri).
        files.append(File(f"{NOTEBOOK_DIR.name}/{notebook.name}", src_dir=str(NOTEBOOK_DIR.parent),
                          dest_dir=config.site_dir, use_directory_urls=config.use_directory_urls))
    return files


def on_page_markdown(markdown: str, page: Page, config: MkDocsConfig, files: Files) -> str:
    return re.sub(r"^<!-- readme: (.+?) -->$", lambda m: readme_section(m.group(1)), markdown,
                  flags=re.MULTILINE)
