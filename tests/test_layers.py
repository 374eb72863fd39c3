"""The layering of DESIGN.md: imports point downward, planning and learning never meet."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "forkctl"
ORDER = [
    "types",
    "interface",
    "kinematics",
    "world",
    "sim",
    "planning",
    "data",
    "learning",
    "bench",
    "cli",
]
ALLOWED = {
    "types": set(),
    "interface": {"types", "world"},  # world only for type hints (TYPE_CHECKING)
    "kinematics": {"types"},
    "world": {"types", "kinematics"},
    "sim": {"types", "interface", "kinematics", "world"},
    "planning": {"types", "interface", "kinematics", "world"},
    "data": {"types", "interface", "kinematics", "world", "sim"},
    "learning": {
        "types",
        "interface",
        "kinematics",
        "world",
        "sim",
        "data",
    },  # sim: the camera's geometry
    "bench": {"types", "interface", "kinematics", "world", "sim"},  # policies by name only
    "cli": set(ORDER),
}


def layer_of(path: Path) -> str:
    relative = path.relative_to(PACKAGE)
    return relative.parts[0].removesuffix(".py") if relative.parts[0] != "__init__.py" else "root"


def imported_layers(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    layers = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "forkctl" and len(parts) > 1:
                layers.add(parts[1])
    return layers


@pytest.mark.parametrize(
    "path",
    sorted(p for p in PACKAGE.rglob("*.py") if layer_of(p) != "root"),
    ids=lambda p: str(p.relative_to(PACKAGE)),
)
def test_imports_point_downward(path):
    layer = layer_of(path)
    forbidden = imported_layers(path) - ALLOWED[layer] - {layer}
    assert not forbidden, f"{path.relative_to(PACKAGE)} ({layer}) imports {sorted(forbidden)}"
