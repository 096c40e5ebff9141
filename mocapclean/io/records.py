"""Small files of a batch: JSON records written atomically, and a per-process cache of asset files.

A worker of a batch cleans many chunks with the same asset; :func:`cached_bytes` reads each
asset file once per process (keyed on its path, modification time and size, so a file prepared
again is read again).
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

from mocapclean.errors import InputError
from mocapclean.io import checks
from mocapclean.io.atomic import atomic_output

__all__ = ["cached_bytes", "read_json", "write_json"]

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


def write_json(path: str | os.PathLike, data) -> None:
    """Write ``data`` as indented JSON, atomically (the file appears complete or not at all)."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text)


def read_json(path: str | os.PathLike):
    """The JSON value in ``path``, or None when it is missing or not valid JSON (a record to redo)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
