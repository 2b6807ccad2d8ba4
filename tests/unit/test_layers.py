"""The package layers: ``shared`` <- ``services`` <- ``hcbf``.

``shared/`` (wire format, bus, robot model, config loader, utilities) imports neither
``services`` nor ``hcbf``; ``services/`` (the processes of a cell) does not import ``hcbf``
(the command line, simulation, evaluation and tools). Every import statement counts, also one
inside a function or an ``if TYPE_CHECKING:`` block, and so does ``importlib.import_module`` /
``__import__`` with a literal module name.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

#: Package -> the top-level packages it must not import.
FORBIDDEN: dict[str, frozenset[str]] = {
    "shared": frozenset({"services", "hcbf"}),
    "services": frozenset({"hcbf"}),
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(module: str | None, level: int, importer: str, is_package: bool) -> str:
    """Absolute name of ``from <level dots><module> import ...`` written in ``importer``."""
    if level == 0:
        return module or ""
    base = importer.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (level - 1)] if level > 1 else base
    return ".".join(base + ([module] if module else []))


def imported_modules(source: str, importer: str = "", is_package: bool = False) -> list[tuple[int, str]]:
    """``(line, absolute module name)`` of every import in ``source``, wherever it stands."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            found.append((node.lineno, _resolve(node.module, node.level, importer, is_package)))
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            first = node.args[0]
            if name in ("import_module", "__import__") and isinstance(first, ast.Constant) \
                    and isinstance(first.value, str):
                found.append((node.lineno, first.value))
    return found


def violations(package: str) -> list[str]:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        importer = _module_name(path)
        for line, module in imported_modules(path.read_text(), importer, path.name == "__init__.py"):
            if module.split(".")[0] in FORBIDDEN[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line}: imports {module}")
    return bad


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layer_imports_nothing_from_the_layers_above(package):
    assert len(list((ROOT / package).rglob("*.py"))) > 5, f"{package}/ not found under {ROOT}"
    bad = violations(package)
    assert not bad, (
        f"{package}/ must not import {', '.join(sorted(FORBIDDEN[package]))} (layers: shared <- services <- hcbf); "
        "move the code to the layer it belongs to:\n" + "\n".join(bad)
    )


def test_the_check_sees_hidden_imports():
    source = (
        "import numpy, hcbf.cli as cli\n"
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n"
        "    from services.safety import filter\n"
        "def f():\n"
        "    from hcbf.summary import sample_summary\n"
        "    import importlib\n"
        "    return importlib.import_module('hcbf.observe')\n"
        "from . import sibling\n"
        "from ..wire import Keys\n"
    )
    assert sorted(imported_modules(source, "shared.robot.model")) == sorted([
        (1, "numpy"), (1, "hcbf.cli"), (2, "typing"), (4, "services.safety"), (6, "hcbf.summary"),
        (7, "importlib"), (8, "hcbf.observe"), (9, "shared.robot"), (10, "shared.wire"),
    ])
    assert imported_modules("from . import x\n", "shared.wire", is_package=True) == [(1, "shared.wire")]
