"""Helpers of the YAML schemas: reading a small YAML file, and messages that name the file and the field."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from gta_core.errors import SchemaError

MAX_FILE_BYTES = 1 << 20


class Ctx:
    """Where we are in the file, for messages: ``<file>: <path>: <problem>``."""

    def __init__(self, file: str) -> None:
        self.file = file

    def err(self, path: str, msg: str) -> SchemaError:
        return SchemaError(f"{self.file}: {path}: {msg}" if path else f"{self.file}: {msg}")

    def mapping(self, v: Any, path: str, what: str = "a mapping") -> dict[str, Any]:
        if not isinstance(v, dict):
            raise self.err(path, f"expected {what}, got {kind_of(v)}")
        for k in v:
            if not isinstance(k, str):
                raise self.err(path, f"keys must be strings, got {k!r}")
        return v

    def keys(self, d: dict[str, Any], path: str, required: tuple[str, ...], optional: tuple[str, ...]) -> None:
        for k in required:
            if k not in d:
                raise self.err(path, f"missing field '{k}'" + (f" (fields: {', '.join(required)})" if required else ""))
        for k in d:
            if k not in required and k not in optional:
                raise self.err(
                    f"{path}.{k}" if path else k, f"unknown field '{k}'; expected one of {one_of(required + optional)}"
                )

    def string(self, v: Any, path: str) -> str:
        if not isinstance(v, str) or not v.strip():
            raise self.err(path, f"expected a non-empty string, got {kind_of(v)}")
        return v

    def number(self, v: Any, path: str, positive: bool = False, unit: str = "") -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise self.err(path, f"expected a number{f' ({unit})' if unit else ''}, got {kind_of(v)}")
        if positive and v <= 0:
            raise self.err(path, f"expected a positive number{f' ({unit})' if unit else ''}, got {v}")
        return float(v)

    def choice(self, v: Any, path: str, options: tuple[str, ...]) -> str:
        if v not in options:
            raise self.err(path, f"got {v!r}; expected one of {one_of(options)}")
        return str(v)


def kind_of(v: Any) -> str:
    if v is None:
        return "nothing (null)"
    if isinstance(v, (dict, list)):
        return f"a {type(v).__name__}"
    return f"{type(v).__name__} {v!r}"


def one_of(options: Any) -> str:
    return ", ".join(str(o) for o in options)


def read_yaml(path: Path) -> Any:
    if not path.is_file():
        raise SchemaError(f"{path}: no such file")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise SchemaError(f"{path}: larger than {MAX_FILE_BYTES} bytes; a task file is small text")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SchemaError(f"{path}: cannot read as UTF-8 text ({e})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e)
        raise SchemaError(f"{path}: not valid YAML{where}: {problem}") from None
