"""Packaged data: the object catalogue, robot descriptions (``robots/``) and scenarios
(``scenarios/``), and the one reader that finds a data file by packaged name or by path."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from tiltd.errors import ConfigError


def read_toml(name_or_path: str | Path, folder: str, what: str) -> tuple[dict[str, Any], str]:
    """Parse a TOML data file: a path (ends in ``.toml`` or exists), or the packaged
    ``tiltd/data/<folder>/<name>.toml``. Returns ``(data, source)``, source naming the file
    for error messages.

    Raises:
        ConfigError: unknown name, unreadable file or invalid TOML (naming the file).
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        source = str(p)
        try:
            text = p.read_text("utf-8")
        except OSError as exc:
            raise ConfigError(source, "<file>", f"cannot read: {exc}") from exc
    else:
        source = f"tiltd/data/{folder}/{name_or_path}.toml"
        res = resources.files("tiltd.data").joinpath(folder, f"{name_or_path}.toml")
        if not res.is_file():
            raise ConfigError(source, "<file>", f"no packaged {what} named {name_or_path!r}")
        text = res.read_text("utf-8")
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "<toml>", f"invalid TOML: {exc}") from exc
