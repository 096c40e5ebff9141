"""Small files of a batch: JSON records and flat TOML configs written atomically, and a
per-process cache of asset files.

A worker of a batch cleans many chunks with the same asset; :func:`cached_bytes` reads each
asset file once per process (keyed on its path, modification time and size, so a file prepared
again is read again).
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

from mocapclean.errors import InputError, OutputError
from mocapclean.io import checks
from mocapclean.io.atomic import atomic_output

__all__ = ["cached_bytes", "make_parent", "read_json", "write_json", "write_text", "write_toml"]

#: Asset files kept per process: a worker serves the shots of a few assets at a time.
_CACHE_SIZE = 4
_CACHE: dict[tuple[str, int, int], bytes] = {}


def cached_bytes(path: str | os.PathLike) -> tuple[io.BytesIO, bool]:
    """The bytes of ``path`` as a fresh file object, and whether they came from this process's cache.

    Raises
    ------
    InputError
        A missing or unreadable file.
    """
    file = checks.require_input_file(path)
    stat = file.stat()
    key = (str(file.resolve()), stat.st_mtime_ns, stat.st_size)
    hit = key in _CACHE
    if not hit:
        try:
            data = file.read_bytes()
        except OSError as error:
            raise InputError(f"{file}: cannot be read: {error.strerror}") from None
        while len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = data
    return io.BytesIO(_CACHE[key]), hit


def make_parent(path: str | os.PathLike) -> None:
    """Create the directory ``path`` goes into (and its parents) if missing.

    Raises
    ------
    OutputError
        When it cannot be created.
    """
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(f"{Path(path).parent}: cannot create the directory: {error.strerror}") from None


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` atomically (the file appears complete or not at all)."""
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text)


def write_json(path: str | os.PathLike, data) -> None:
    """Write ``data`` as indented JSON, atomically."""
    write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def read_json(path: str | os.PathLike):
    """The JSON value in ``path``, or None when it is missing or not valid JSON (a record to redo)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def write_toml(path: str | os.PathLike, values: dict, *, header: str = "") -> None:
    """Write a flat TOML file (numbers, booleans, strings, lists of them), atomically; None values are left out.

    Parameters
    ----------
    path : path-like
    values : dict
    header : str
        Comment lines written first (without the ``#``).
    """
    lines = [f"# {line}" for line in header.splitlines()]
    for key, value in values.items():
        if value is not None:
            lines.append(f"{key} = {_toml_value(value)}")
    write_text(path, "\n".join(lines) + "\n")


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(item) for item in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")
