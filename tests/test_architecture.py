"""The import rules of docs/architecture.md: a module may import its own layer and the layers
below it, never one above; the world simulator and the dataset builders stand beside the stack.
Imports are read with ``ast`` (also those inside functions), so nothing is executed."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cict_jax", "data_pipelines", "experiments")

# Layers, lowest first; a module may import modules of its own layer or a lower one.
CORE, MODELS, PIPELINE, EVALUATION, TRAIN, COMMANDS = range(6)
LAYER_NAMES = ("core", "models", "pipeline", "evaluation", "train", "commands")
# Beside the stack: what each may import (besides itself).
SIM, DATA = "sim", "data_pipelines"
BESIDE_MAY_IMPORT = {SIM: {CORE}, DATA: {CORE, SIM}}
# The stack layers that may read datasets through the builders (the training loop, commands).
MAY_IMPORT_DATA = {TRAIN, COMMANDS}


def layer_of(module: str):
    """The layer (int) or the side package (str) of a module name."""
    parts = module.split(".")
    if module == "cict_jax":  # the package root re-exports the loader: cict_jax.load
        return PIPELINE
    if parts[0] == "experiments":
        return COMMANDS
    if parts[0] == "data_pipelines":
        return DATA
    sub = parts[1] if len(parts) > 1 else ""
    if sub == "sim":
        return SIM
    if sub == "models":
        return MODELS
    if sub == "pipeline":
        return PIPELINE
    if sub in ("evaluate", "plots", "closed_loop"):
        return EVALUATION
    if sub == "train":
        return TRAIN
    if sub in ("commands", "cli", "benchmarks"):
        return COMMANDS
    return CORE  # config, datatypes, geometry, potential_map, losses, metrics, io, control, ...


def allowed(importer, imported) -> bool:
    if importer == imported:
        return True
    if isinstance(importer, str):
        return imported in BESIDE_MAY_IMPORT[importer]
    if imported == DATA:
        return importer in MAY_IMPORT_DATA
    if imported == SIM:  # the world is driven in closed loop (evaluation) and by commands
        return importer in (EVALUATION, COMMANDS)
    return imported <= importer


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def known_modules() -> set[str]:
    return {module_name(p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def imports_of(source: str, known: set[str]) -> list[tuple[int, str]]:
    """(line, module) of every import of a project module in ``source``."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in known
                     else node.module for a in node.names]
        else:
            continue
        out += [(node.lineno, n) for n in names if n.split(".")[0] in PACKAGES]
    return out


def violations(module: str, source: str, known: set[str]) -> list[str]:
    importer = layer_of(module)
    out = []
    for line, imported in imports_of(source, known):
        target = layer_of(imported)
        if not allowed(importer, target):
            name = lambda layer: layer if isinstance(layer, str) else LAYER_NAMES[layer]
            out.append(f"{module}:{line} ({name(importer)}) imports {imported} ({name(target)})")
    return out


def test_no_module_imports_a_higher_layer():
    known = known_modules()
    found = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            found += violations(module_name(path), path.read_text(), known)
    assert not found, "\n".join(found)


@pytest.mark.parametrize("module, source, bad", [
    ("cict_jax.pipeline.planner", "from cict_jax.train import combined", True),
    ("cict_jax.pipeline.planner", "def f():\n    from cict_jax.train.gan import x", True),
    ("cict_jax.models.unet", "from cict_jax.pipeline import models", True),
    ("cict_jax.potential_map", "import cict_jax.models.trajectory", True),
    ("cict_jax.evaluate", "from cict_jax.train import steps", True),
    ("cict_jax.sim.world", "from cict_jax.pipeline import planner", True),
    ("cict_jax.pipeline.predict", "from data_pipelines import build", True),
    ("cict_jax.geometry", "from cict_jax.sim import world", True),
    ("cict_jax.train.loop", "from cict_jax.evaluate import evaluate", False),
    ("cict_jax.train.loop", "from data_pipelines import build", False),
    ("cict_jax.pipeline.planner", "from cict_jax.models import trajectory_api", False),
    ("cict_jax", "def load():\n    from cict_jax.pipeline.checkpoint import x", False),
    ("cict_jax", "from cict_jax.train import loop", True),
    ("cict_jax.geometry", "import cict_jax", True),
    ("data_pipelines.build", "from cict_jax.sim import drive", False),
    ("cict_jax.commands.plan", "from cict_jax.pipeline import planner", False),
])
def test_the_rule_flags_exactly_the_upward_imports(module, source, bad):
    assert bool(violations(module, source, known_modules())) == bad
