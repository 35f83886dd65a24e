"""Config loading for the composition layer: JSON or TOML files into plain dicts."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any


class ConfigFileError(ValueError):
    """A config file is missing, unreadable or malformed."""


def load_config(path: str | Path) -> dict[str, Any]:
    """Read a ``.toml`` or ``.json`` config file; raise :class:`ConfigFileError` on any problem."""
    p = Path(path)
    if not p.is_file():
        raise ConfigFileError(f"{p}: no such config file")
    try:
        text = p.read_text(encoding="utf-8")
        if p.suffix == ".json":
            data = json.loads(text)
        else:
            data = tomllib.loads(text)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigFileError(f"{p}: cannot parse config: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigFileError(f"{p}: config must be a table/object at top level")
    return data
