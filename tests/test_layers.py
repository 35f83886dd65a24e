"""The allowed imports between layers (docs/architecture.md), checked on the source AST."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package -> top-level modules it may import (besides the standard library and itself)
ALLOWED: dict[str, set[str]] = {
    "slam": {"numpy", "scipy", "filterpy"},
    "perception": {"numpy", "cv2", "slam"},
    "drivers": {"can", "serial", "cantools", "cv2", "numpy"},
    "logs": {"mcap", "mcap_protobuf", "foxglove_schemas_protobuf", "google", "zstandard"},
    "hil_mocks": {"drivers", "logs", "can", "serial", "numpy", "cantools", "cv2"},
}
FORBIDDEN_EVERYWHERE_BUT_HIL = {"hil"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _third_party(names: set[str]) -> set[str]:
    import sys

    return {n for n in names if n not in sys.stdlib_module_names and n != "__future__"}


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_layer_imports(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources in {package}"
    bad: list[str] = []
    for f in files:
        for name in _third_party(_imports(f)) - {package}:
            if name not in ALLOWED[package] or name in FORBIDDEN_EVERYWHERE_BUT_HIL:
                bad.append(f"{f.relative_to(ROOT)} imports {name}")
    assert not bad, "layer violations:\n" + "\n".join(bad)


def test_checker_catches_violation(tmp_path: Path) -> None:
    f = tmp_path / "x.py"
    f.write_text("import cv2\nfrom slam.ekf import EkfSlam\n")
    assert _third_party(_imports(f)) == {"cv2", "slam"}
