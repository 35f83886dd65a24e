"""The allowed imports between layers (docs/architecture.md), checked on the source AST."""

from __future__ import annotations

import ast
import sys
from collections.abc import Mapping, Set
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> top-level modules it may import (besides the standard library and itself)
ALLOWED: dict[str, set[str]] = {
    "hil_base": set(),  # the bottom layer: standard library only
    "slam": {"hil_base", "numpy", "scipy", "filterpy"},
    "perception": {"hil_base", "numpy", "cv2", "slam"},
    "drivers": {"hil_base", "can", "serial", "cantools", "cv2", "numpy", "simplejpeg"},
    "logs": {"hil_base", "mcap", "mcap_protobuf", "foxglove_schemas_protobuf", "google",
             "zstandard"},
    "hil_mocks": {"hil_base", "drivers", "logs", "can", "serial", "numpy", "cantools", "cv2",
                  "foxglove_schemas_protobuf", "google"},  # dataset importers write foxglove.*
}
FORBIDDEN_EVERYWHERE_BUT_HIL = {"hil"}


def _imports(path: Path) -> set[str]:
    """Top-level names of the absolute imports in ``path`` (function-level imports included)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _third_party(names: Set[str]) -> set[str]:
    return {n for n in names if n not in sys.stdlib_module_names and n != "__future__"}


def layer_violations(root: Path, allowed: Mapping[str, Set[str]]) -> list[str]:
    """``"<file> imports <name>"`` for every import outside a package's allowed set."""
    bad: list[str] = []
    for package in sorted(allowed):
        files = sorted((root / package).rglob("*.py"))
        if not files:
            bad.append(f"{package}: no sources")
        for f in files:
            for name in sorted(_third_party(_imports(f)) - {package}):
                if name not in allowed[package] or name in FORBIDDEN_EVERYWHERE_BUT_HIL:
                    bad.append(f"{f.relative_to(root)} imports {name}")
    return bad


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_layer_imports(package: str) -> None:
    bad = layer_violations(ROOT, {package: ALLOWED[package]})
    assert not bad, "layer violations:\n" + "\n".join(bad)


def test_every_package_is_in_the_layer_map() -> None:
    packages = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()}
    assert packages == set(ALLOWED) | {"hil"}, packages


def test_import_parser() -> None:
    tree = ROOT / "hil_base" / "clock.py"
    assert _imports(tree) >= {"threading", "time", "typing"}


def _package(root: Path, name: str, source: str) -> None:
    (root / name).mkdir()
    (root / name / "__init__.py").write_text("")
    (root / name / "mod.py").write_text(source)


def test_checker_reports_violations(tmp_path: Path) -> None:
    """A tree with forbidden imports is reported, file by file; a clean tree is not."""
    _package(tmp_path, "hil_base", "import json\nimport numpy\n")
    _package(tmp_path, "logs", "from drivers.transport import open_can\nimport hil_base\n")
    _package(tmp_path, "drivers", "def f():\n    from hil.runtime import RecordSession\n")
    _package(tmp_path, "slam", "import numpy as np\nfrom hil_base.clock import Clock\n")
    bad = layer_violations(tmp_path, {k: ALLOWED[k] for k in ("hil_base", "logs", "drivers",
                                                              "slam")})
    assert bad == [
        "drivers/mod.py imports hil",
        "hil_base/mod.py imports numpy",
        "logs/mod.py imports drivers",
    ]
    # hil is forbidden even where a map would allow it
    assert layer_violations(tmp_path, {"drivers": {"hil"}}) == ["drivers/mod.py imports hil"]
    (tmp_path / "logs" / "mod.py").write_text("import mcap\nfrom hil_base.taps import Tap\n")
    assert layer_violations(tmp_path, {"logs": ALLOWED["logs"]}) == []
    assert layer_violations(tmp_path, {"perception": ALLOWED["perception"]}) == [
        "perception: no sources"]
