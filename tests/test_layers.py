"""The package layers: imports go one way, drivers <- calib <- sessions <- recon <- capture.

Every module's AST is walked, imports inside functions included (a function-local import is
still an edge: hiding one there does not remove the cycle, it only delays it). A package may
import itself and the packages to its left. ``importlib.import_module("pkg.mod")`` with a
literal name counts as an import too. docs/architecture.md explains the layers.
"""
from __future__ import annotations

import ast
from pathlib import Path

from helpers import REPO

LAYERS = ("drivers", "calib", "sessions", "recon", "capture")


def _imported_names(tree: ast.AST, package_parts: tuple[str, ...]):
    """(line, dotted name) of every import in ``tree``, relative ones resolved."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package_parts[:len(package_parts) - (node.level - 1)]
                yield node.lineno, ".".join(base + ((node.module,) if node.module else ()))
            else:
                yield node.lineno, node.module or ""
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if (name in ("import_module", "__import__") and node.args
                    and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
                yield node.lineno, node.args[0].value


def layer_violations(root: Path) -> list[str]:
    """Backward imports under ``root`` as 'path:line: pkg imports other.module' lines."""
    out = []
    for pkg in LAYERS:
        rank = LAYERS.index(pkg)
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root)
            package_parts = rel.parent.parts     # a module's relative imports start here
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(rel))
            for line, name in _imported_names(tree, package_parts):
                top = name.split(".")[0]
                if top in LAYERS and LAYERS.index(top) > rank:
                    out.append(f"{rel}:{line}: {pkg} imports {name} "
                               f"({top} is above {pkg}: {' <- '.join(LAYERS)})")
    return out


def test_no_backward_imports_in_the_project():
    bad = layer_violations(REPO)
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def _write(root: Path, rel: str, text: str) -> None:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text, encoding="utf-8")


def test_the_check_fails_on_a_backward_import(tmp_path):
    """A synthetic tree: forward imports pass; a function-local backward one, a relative one
    climbing out of its package, and a literal import_module are each reported with file:line."""
    for pkg in LAYERS:
        _write(tmp_path, f"{pkg}/__init__.py", "")
    _write(tmp_path, "sessions/ok.py", "import drivers.glove\nfrom calib import tare\nfrom . import ok\n")
    assert layer_violations(tmp_path) == []

    _write(tmp_path, "calib/sneaky.py",
           "import numpy\n\n\ndef read(path):\n    from sessions.reader import Session\n"
           "    return Session(path)\n")
    _write(tmp_path, "drivers/sub/deep.py", "from ...recon import hand\n")
    _write(tmp_path, "sessions/dyn.py",
           "import importlib\nm = importlib.import_module('capture.cli')\n")
    bad = layer_violations(tmp_path)
    assert any(b.startswith("calib/sneaky.py:5: calib imports sessions.reader") for b in bad), bad
    assert any(b.startswith("drivers/sub/deep.py:1: drivers imports recon") for b in bad), bad
    assert any(b.startswith("sessions/dyn.py:2: sessions imports capture.cli") for b in bad), bad
    assert len(bad) == 3, bad
