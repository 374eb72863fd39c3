"""The layering of docs/design.md: imports point downward, planning and learning never meet."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "forkctl"
ORDER = [
    "types",
    "lazy",
    "seeding",
    "files",
    "signals",
    "registry",
    "imaging",
    "interface",
    "kinematics",
    "world",
    "pool",
    "rollout",
    "sim",
    "envs",
    "planning",
    "data",
    "learning",
    "zoo",
    "bench",
    "experiments",
    "testing",
    "cli",
    "__main__",
]
BASE = {"types", "lazy", "seeding", "files", "signals", "registry", "imaging", "interface"}
ALLOWED = {
    "types": set(),
    "lazy": set(),
    "seeding": set(),  # numpy only
    "files": {"types"},  # UserError
    "signals": set(),  # Ctrl-C and SIGTERM: the standard library only, imported first
    "registry": {"types"},  # UserError
    "imaging": set(),
    "interface": {"types", "world"},  # world only for type hints (TYPE_CHECKING)
    "kinematics": {"types", "lazy"},
    "world": {"types", "lazy", "seeding", "kinematics"},  # seeding: the start poses of a batch
    "pool": set(),  # executors: the standard library's concurrency
    "rollout": BASE | {"world", "pool"},
    "sim": BASE | {"kinematics", "world"},
    "envs": BASE | {"kinematics", "world", "sim"},
    "planning": BASE | {"kinematics", "world"},
    "data": BASE | {"kinematics", "world", "pool", "rollout", "sim"},
    # sim: the camera, the batch; envs: the vector environment PPO trains on
    "learning": BASE | {"kinematics", "world", "pool", "rollout", "sim", "envs", "data"},
    "zoo": {"types", "files"},  # the shipped files, the rebuild's plan and its replay
    "bench": BASE | {"kinematics", "world", "pool", "rollout", "sim", "zoo"},  # policies by name
    # studies over the public protocols; learners and teachers by name only
    "experiments": BASE | {"kinematics", "world", "pool", "rollout", "sim"},
    "testing": BASE | {"kinematics", "world", "pool", "rollout", "sim"},
    "cli": set(ORDER) - {"__main__"},
    "__main__": {"cli"},  # python -m forkctl
}


def layer_of(path: Path) -> str:
    relative = path.relative_to(PACKAGE)
    return relative.parts[0].removesuffix(".py") if relative.parts[0] != "__init__.py" else "root"


def imported_layers(path: Path) -> set[str]:
    """The layers ``path`` imports, absolute (``forkctl.x``) and relative (``.x``, ``..x``)."""
    tree = ast.parse(path.read_text())
    package = list(path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1])
    layers = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this file's package
                base = package[: len(package) - node.level + 1]
                module = [*base, *(node.module.split(".") if node.module else [])]
                names = [".".join(module + [alias.name]) for alias in node.names]
            elif node.module:
                names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "forkctl" and len(parts) > 1:
                layers.add(parts[1])
    return layers


def test_relative_imports_are_resolved():
    """A relative import is no way around the layering."""
    source = PACKAGE / "sim" / "kinematic.py"
    assert "kinematics" in imported_layers(source)
    fake = PACKAGE / "world" / "__probe__.py"
    try:
        fake.write_text("from ..learning import channels\nfrom . import pallet\n")
        assert imported_layers(fake) == {"learning", "world"}
    finally:
        fake.unlink()


def test_every_layer_is_known():
    found = {layer_of(p) for p in PACKAGE.rglob("*.py")} - {"root"}
    assert found <= set(ALLOWED), f"layers without rules: {sorted(found - set(ALLOWED))}"


@pytest.mark.parametrize(
    "path",
    sorted(p for p in PACKAGE.rglob("*.py") if layer_of(p) != "root"),
    ids=lambda p: str(p.relative_to(PACKAGE)),
)
def test_imports_point_downward(path):
    layer = layer_of(path)
    forbidden = imported_layers(path) - ALLOWED[layer] - {layer}
    assert not forbidden, f"{path.relative_to(PACKAGE)} ({layer}) imports {sorted(forbidden)}"


def test_optional_capabilities_are_read_through_one_helper():
    """Attribute probes (``getattr``/``hasattr``) stand only where a comment says why: the
    capability helper, lazy namespaces, duck typing over message classes, a user's object."""
    unexplained = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for number, line in enumerate(path.read_text().splitlines(), 1):
            code, _, comment = line.partition("#")
            if ("getattr(" in code or "hasattr(" in code or "__getattr__" in code) and not comment:
                if path.name != "lazy.py":
                    unexplained.append(f"{path.relative_to(PACKAGE)}:{number}: {line.strip()}")
    assert not unexplained, "\n".join(unexplained)


def test_no_function_is_longer_than_a_screenful_or_two():
    """A function that reads top to bottom: at most 120 lines, docstring included."""
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > 120:
                    long.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name}: {lines}")
    assert not long, "\n".join(long)


def test_a_package_name_that_is_also_a_module_is_the_exported_object():
    import forkctl.bench.suite  # noqa: F401  (imports the module forkctl.bench.evaluate)
    from forkctl.bench import evaluate

    assert callable(evaluate) and evaluate.__module__ == "forkctl.bench.evaluate"
