"""The documentation site builds in strict mode (a broken link, a missing page or a page left
out of the nav fails), with a page per command, per dataset builder and per API module, the
notebooks rendered with their outputs, and the README's set-up commands on the start page."""

from __future__ import annotations

import html
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS_PACKAGES = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python",
                 "mkdocs_jupyter")


def _missing_docs_packages() -> list[str]:
    missing = []
    for name in DOCS_PACKAGES:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            missing.append(name)
    return missing


needs_mkdocs = pytest.mark.skipif(
    bool(_missing_docs_packages()),
    reason=f"documentation packages not installed ({', '.join(_missing_docs_packages())}); "
    "pip install -e '.[docs]'",
)


def _hook():
    spec = importlib.util.spec_from_file_location("cict_pages", ROOT / "docs/hooks/cict_pages.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    site_dir = tmp_path_factory.mktemp("site")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu",
           "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
         str(ROOT / "mkdocs.yml"), "--site-dir", str(site_dir)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, f"mkdocs build --strict failed:\n{result.stderr[-6000:]}"
    return site_dir


def _page(site_dir: Path, path: str) -> str:
    page = site_dir / path / "index.html" if path else site_dir / "index.html"
    assert page.is_file(), f"missing page {page}"
    return page.read_text()


@needs_mkdocs
def test_every_command_has_a_page_with_its_options(site):
    from cict_jax.cli import make_parser

    parser = make_parser()
    (subparsers,) = [a for a in parser._actions if a.dest == "command"]
    for name, sub in subparsers.choices.items():
        page = _page(site, f"cli/{name}")
        for action in sub._actions:
            if action.dest == "help":
                continue
            for option in action.option_strings:
                assert option in page, f"cli/{name}: option {option} missing"
    overview = _page(site, "cli")
    assert all(f"cli/{n}" in overview or f"{n}/" in overview for n in subparsers.choices)
    assert "cict config show" in _page(site, "cli/config")  # nested subcommands too


@needs_mkdocs
def test_every_dataset_builder_has_its_recipe_page(site):
    from data_pipelines import build

    for name in build.BUILDERS:
        page = _page(site, f"datasets/{name}")
        for config in build.builder_class(name).BUILDER_CONFIGS:
            assert f"<code>{config.name}</code>" in page
    assert "cvlibs.net" in _page(site, "datasets/kitti_raw")  # the download recipe


@needs_mkdocs
def test_api_pages_are_generated_from_the_docstrings(site):
    page = _page(site, "api/cict_jax.models.trajectory_api")
    # The docstrings of the module's functions, rendered.
    assert "batch_kinematics" in page and "Position and its exact time derivatives" in page
    for module in _hook().API_MODULES:
        _page(site, f"api/{module}")


@needs_mkdocs
def test_notebooks_render_with_their_outputs(site):
    for name in ("quickstart", "trajectory_queries"):
        page = _page(site, f"notebooks/{name}")
        assert "data:image/png;base64" in page, f"{name}: no figure in the rendered notebook"
    assert "max |v - finite difference of y|" in _page(site, "notebooks/trajectory_queries")


@needs_mkdocs
def test_start_page_has_the_readme_setup_commands_and_the_performance_table(site):
    readme = (ROOT / "README.md").read_text()
    setup = readme.split("## Set up and run", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"```bash\n(.*?)\n```", setup, re.DOTALL)
    assert len(commands) == 2
    text = html.unescape(re.sub(r"<[^>]+>", "", _page(site, "")))
    for command in commands:
        assert command in text
    performance = _page(site, "performance")
    assert "trajectory train step, B = 32" in performance and "cict bench --json" in performance


def test_the_notebooks_are_stored_executed_without_errors():
    nbformat = pytest.importorskip("nbformat")
    notebooks = sorted((ROOT / "experiments" / "notebooks").glob("*.ipynb"))
    assert len(notebooks) >= 2
    for path in notebooks:
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            if cell.cell_type != "code":
                continue
            assert cell.get("execution_count"), f"{path.name}: a cell was not executed"
            errors = [o for o in cell.outputs if o.get("output_type") == "error"]
            assert not errors, f"{path.name}: stored error output {errors[0].get('ename')}"


@needs_mkdocs
def test_a_missing_readme_section_is_an_error_naming_it(tmp_path):
    from mkdocs.exceptions import PluginError

    readme = tmp_path / "README.md"
    readme.write_text("# x\n\n## Set up and run\n\nrun it\n\n## Other\n\ntext\n")
    hook = _hook()
    assert hook.readme_section("Set up and run", readme) == "run it\n"
    with pytest.raises(PluginError, match="no section '## Performance'"):
        hook.readme_section("Performance", readme)


@needs_mkdocs
def test_help_text_is_escaped_outside_code_spans():
    hook = _hook()
    assert hook.escape_markdown("a|b <c> `x_y|z` I_gt") == "a\\|b \\<c\\> `x_y|z` I\\_gt"


@needs_mkdocs
def test_a_broken_link_fails_the_build(tmp_path):
    # The same configuration over a copy of docs/ whose start page links to a missing page.
    import shutil

    docs = tmp_path / "docs"
    shutil.copytree(ROOT / "docs", docs, ignore=shutil.ignore_patterns("hooks", "images"))
    shutil.copytree(ROOT / "docs" / "images", docs / "images")
    with open(docs / "index.md", "a") as f:
        f.write("\nSee [the missing page](no_such_page.md).\n")
    config = tmp_path / "mkdocs.yml"
    config.write_text(f"INHERIT: {ROOT / 'mkdocs.yml'}\ndocs_dir: {docs}\n"
                      f"hooks:\n  - {ROOT / 'docs' / 'hooks' / 'cict_pages.py'}\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config),
         "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600,
    )
    assert result.returncode != 0
    assert "no_such_page.md" in result.stderr
