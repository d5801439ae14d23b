"""Reading the CLI's input files: points from CSV, request documents from JSON."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

COORDINATE_NAMES = ("x", "y", "z")
_SPLIT = re.compile(r"[\s;]+")


class InputFileError(Exception):
    """An input file that cannot be read (the CLI exits with status 2)."""


def read_json(path: str | Path) -> dict[str, Any]:
    """A request document: a JSON object."""
    text = _read(path)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputFileError(f"{path}:{exc.lineno}:{exc.colno}: invalid JSON: {exc.msg}") \
            from None
    if not isinstance(doc, dict):
        raise InputFileError(f"{path}: a request document is a JSON object, got "
                             f"{type(doc).__name__}")
    return doc


def _read(path: str | Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputFileError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"{path}: cannot read: {exc}") from None


def _fields(line: str) -> list[str]:
    line = line.strip()
    if "," in line:
        return [f.strip() for f in line.split(",")]
    return [f for f in _SPLIT.split(line) if f]


def _float(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value


def read_points(path: str | Path, dim: int, sigmas_column: str | None = None
                ) -> tuple[list[list[float]], list[float] | None]:
    """Points (``dim`` coordinates each) and, with ``sigmas_column`` (0-based index or header
    name), one standard deviation per point. Comma-, semicolon-, tab- or space-separated;
    ``#`` starts a comment; an optional header names the columns (``x, y[, z]`` are taken by
    name when present)."""
    header: list[str] | None = None
    rows: list[tuple[int, list[float]]] = []
    for number, raw in enumerate(_read(path).splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = _fields(line)
        values = [_float(f) for f in fields]
        if any(v is None for v in values):
            if header is None and not rows:
                header = [f.strip().strip('"').lower() for f in fields]
                continue
            bad = fields[values.index(None)]
            raise InputFileError(f"{path}:{number}: not a number: {bad!r}")
        if any(not math.isfinite(v) for v in values):
            raise InputFileError(f"{path}:{number}: coordinates must be finite")
        rows.append((number, values))
    if not rows:
        raise InputFileError(f"{path}: no points")
    width = len(rows[0][1])
    for number, values in rows:
        if len(values) != width:
            raise InputFileError(f"{path}:{number}: {len(values)} columns, the first row has "
                                 f"{width}")
    if header is not None and len(header) != width:
        raise InputFileError(f"{path}: the header has {len(header)} columns, the rows {width}")
    sigma_col = _column(sigmas_column, header, width, path)
    coords = _coordinate_columns(header, width, dim, sigma_col, path)
    points = [[values[c] for c in coords] for _, values in rows]
    sigmas = None if sigma_col is None else [values[sigma_col] for _, values in rows]
    return points, sigmas


def _column(spec: str | None, header: list[str] | None, width: int, path) -> int | None:
    if spec is None:
        return None
    if spec.isdigit():
        col = int(spec)
    elif header is not None and spec.lower() in header:
        col = header.index(spec.lower())
    else:
        where = f" (columns: {', '.join(header)})" if header else " (the file has no header)"
        raise InputFileError(f"{path}: no column {spec!r}{where}")
    if col >= width:
        raise InputFileError(f"{path}: column {col} does not exist ({width} columns, "
                             f"counted from 0)")
    return col


def _coordinate_columns(header, width, dim, sigma_col, path) -> list[int]:
    names = COORDINATE_NAMES[:dim]
    if header is not None and all(n in header for n in names):
        return [header.index(n) for n in names]
    rest = [c for c in range(width) if c != sigma_col]
    if len(rest) != dim:
        raise InputFileError(f"{path}: expected {dim} coordinate columns ({', '.join(names)})"
                             f"{' besides the sigma column' if sigma_col is not None else ''}"
                             f", got {len(rest)}")
    return rest
