"""Atomic file output: a file appears complete under its name, or not at all."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from mocapclean.errors import OutputError


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it over ``path`` when the block succeeds.

    The temporary file lies in the output's directory, so the final :func:`os.replace` is
    atomic (same file system) and a reader never sees a half-written file. It keeps the
    output's suffixes (``.usdc``, ``.json``), because some writers choose the format by
    extension. When the block raises, the temporary file is removed and the exception
    propagates; an existing file at ``path`` is left as it was.

    Parameters
    ----------
    path : str or os.PathLike
        The final output file. Its directory must exist.

    Yields
    ------
    pathlib.Path
        Where to write. It does not exist yet (the writer creates it).

    Raises
    ------
    OutputError
        When no file can be created in the output's directory.
    """
    target = Path(path)
    suffix = "".join(target.suffixes[-2:])
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=f".tmp{suffix}", dir=target.parent)
    except OSError as error:
        raise OutputError(f"{target}: cannot create a file in {target.parent}: {error.strerror}") from None
    os.close(fd)
    tmp = Path(tmp_name)
    # Writers such as Sdf.Layer.CreateNew refuse an existing file, so hand over a free name;
    # mkstemp only served to reserve it safely.
    tmp.unlink()
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
