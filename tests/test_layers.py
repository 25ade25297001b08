"""Imports run one way (io/geometry → model → sim → app); heavy optional modules load lazily."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "metacut"
LAYER = {"io": 0, "geometry": 0, "errors": 0, "version": 0, "model": 1, "sim": 2}
APP_LAYER = 3


def layer_of(module: str) -> int:
    parts = module.split(".")
    if parts[0] != "metacut" or len(parts) == 1:
        return APP_LAYER
    return LAYER.get(parts[1], APP_LAYER)


def imported_modules(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return [name for name in names if name.startswith("metacut")]


def test_no_import_runs_back_up_the_layers():
    violations = []
    for path in PACKAGE.rglob("*.py"):
        module = "metacut." + ".".join(path.relative_to(PACKAGE).with_suffix("").parts)
        own = layer_of(module)
        for target in imported_modules(path):
            if target != "metacut" and layer_of(target) > own:
                violations.append(f"{module} imports {target}")
            if target == "metacut" and own < APP_LAYER:
                violations.append(f"{module} imports the top-level package")
    assert violations == []


def test_import_metacut_does_not_load_heavy_optional_modules():
    code = "import sys, metacut; print(sorted(m for m in ('igl', 'polyscope', 'pythoncdt') if m in sys.modules))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"
