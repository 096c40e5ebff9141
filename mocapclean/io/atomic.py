"""Atomic file output: a file appears complete under its name, or not at all.

Temporary files are named ``.STEM.mocapclean-PID-RANDOM.tmpSUFFIX`` (RANDOM from :mod:`tempfile`)
next to their target, so that one left behind by a killed run is recognisable: the next output into the same directory
removes those whose process is gone. :func:`transaction` makes several outputs one unit (all
renamed into place, or none).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import signal
import tempfile
from collections.abc import Iterator
from pathlib import Path

from mocapclean.errors import OutputError

__all__ = [
    "atomic_output",
    "remove_live_temporaries",
    "remove_stale_temporaries",
    "require_space",
    "transaction",
    "write_error",
]

#: Marks the temporary files of this tool; the PID after it says which run owns the file.
TEMP_MARK = ".mocapclean-"
_TEMP_NAME = re.compile(r"^\..*\.mocapclean-(\d+)-[^.]*\.(tmp|bak)")
#: Signals that cancel a run: while a transaction renames its files, they wait.
CANCEL_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: Temporary files of this process not yet renamed into place (removed on a signal).
_LIVE: set[Path] = set()
#: The open transaction's staged outputs, (temporary, target), or None outside one.
_STAGED: list[tuple[Path, Path]] | None = None


def write_error(target: str | os.PathLike, error: OSError) -> OutputError:
    """The one-line :class:`OutputError` of a failed write to ``target`` (full disk, permissions)."""
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        return OutputError(f"{target}: no space left on the device; nothing was written")
    return OutputError(f"{target}: cannot be written: {error.strerror or error}")


def require_space(target: str | os.PathLike, nbytes: int) -> None:
    """Raise :class:`OutputError` when ``target``'s device has less than ``nbytes`` free.

    For writers that cannot fail cleanly on a full disk (Alembic's aborts the process), with
    ``nbytes`` an upper estimate of the file's size.
    """
    target = Path(target)
    free = shutil.disk_usage(target.parent).free
    if free < nbytes:
        raise OutputError(
            f"{target}: no space left on the device (about {_mib(nbytes)} needed, {_mib(free)} free); "
            "nothing was written"
        )


def _mib(nbytes: int) -> str:
    return f"{nbytes / 2**20:.2f} MiB"


def remove_stale_temporaries(directory: str | os.PathLike[str]) -> None:
    """Remove from ``directory`` the temporary files of runs that no longer exist.

    A file is stale when its name has the pattern of :data:`TEMP_MARK` and the PID in it is not
    a running process (a run killed by SIGKILL, or a machine that went down).
    """
    with contextlib.suppress(OSError), os.scandir(directory) as entries:
        for entry in entries:
            match = _TEMP_NAME.match(entry.name)
            if match is not None and not _alive(int(match.group(1))):
                with contextlib.suppress(OSError):
                    os.unlink(entry.path)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # a process of another user
    return True


def remove_live_temporaries() -> None:
    """Remove every temporary file of this process (what a cancelled run must not leave)."""
    for path in list(_LIVE):
        with contextlib.suppress(OSError):
            path.unlink()
        _LIVE.discard(path)


def _reserve(target: Path, kind: str = "tmp") -> Path:
    """A free temporary name next to ``target`` (registered as live; the file does not exist)."""
    remove_stale_temporaries(target.parent)
    suffix = "".join(target.suffixes[-2:])
    try:
        fd, name = tempfile.mkstemp(
            prefix=f".{target.stem}{TEMP_MARK}{os.getpid()}-", suffix=f".{kind}{suffix}", dir=target.parent
        )
    except OSError as error:
        raise OutputError(f"{target}: cannot create a file in {target.parent}: {error.strerror}") from None
    tmp = Path(name)
    _LIVE.add(tmp)
    os.close(fd)
    # Writers such as Sdf.Layer.CreateNew refuse an existing file, so hand over a free name;
    # mkstemp only served to reserve it safely.
    tmp.unlink()
    return tmp


def _discard(tmp: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    _LIVE.discard(tmp)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it over ``path`` when the block succeeds.

    The temporary file lies in the output's directory, so the final :func:`os.replace` is
    atomic (same file system) and a reader never sees a half-written file. It keeps the
    output's suffixes (``.usdc``, ``.json``), because some writers choose the format by
    extension. When the block raises, the temporary file is removed and the exception
    propagates; an existing file at ``path`` is left as it was. Inside :func:`transaction`
    the rename waits for the transaction's end. An :class:`OSError` of the block (a full
    disk) becomes an :class:`OutputError`.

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
        When no file can be created in the output's directory, or the block fails to write.
    """
    target = Path(path)
    tmp = _reserve(target)
    try:
        yield tmp
        if _STAGED is not None:
            _STAGED.append((tmp, target))
            return
        os.replace(tmp, target)
        _LIVE.discard(tmp)
    except OSError as error:
        _discard(tmp)
        raise write_error(target, error) from None
    except BaseException:
        _discard(tmp)
        raise


@contextlib.contextmanager
def transaction() -> Iterator[None]:
    """Make the :func:`atomic_output` blocks inside one unit: all renamed into place, or none.

    The outputs are written to temporary files; when the block succeeds they are renamed in
    order. If a rename fails, those already done are rolled back (a file they replaced is
    restored). SIGINT and SIGTERM wait while the files are renamed; one that arrived meanwhile
    rolls everything back before it is handled, so a cancelled run leaves no output.

    Raises
    ------
    OutputError
        A rename failed (nothing is left in place).
    """
    global _STAGED
    if _STAGED is not None:
        raise RuntimeError("transactions do not nest")
    _STAGED = []
    try:
        yield
        staged = list(_STAGED)
    except BaseException:
        for tmp, _ in _STAGED:
            _discard(tmp)
        raise
    finally:
        _STAGED = None
    _commit(staged)


def _commit(staged: list[tuple[Path, Path]]) -> None:
    """Rename each staged temporary over its target, or roll back and raise (see :func:`transaction`)."""
    done: list[tuple[Path, Path | None]] = []  # (target, backup of what it replaced)
    failure = None
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, CANCEL_SIGNALS)
    try:
        for tmp, target in staged:
            backup = None
            try:
                if target.is_dir():
                    raise IsADirectoryError(errno.EISDIR, "is a directory")
                if target.exists():
                    backup = _reserve(target, "bak")
                    os.replace(target, backup)
                os.replace(tmp, target)
                _LIVE.discard(tmp)
            except (OSError, OutputError) as error:
                if backup is not None and backup.exists():
                    os.replace(backup, target)
                    _LIVE.discard(backup)
                failure = error if isinstance(error, OutputError) else write_error(target, error)
                break
            done.append((target, backup))
        if failure is None and set(signal.sigpending()) & set(CANCEL_SIGNALS):
            failure = OutputError(
                f"{staged[0][1]}: cancelled by a signal while the outputs were renamed; nothing was written"
            )
        for target, backup in reversed(done) if failure is not None else ():
            if backup is not None:
                os.replace(backup, target)
            else:
                target.unlink()
        for tmp, _ in staged:
            _discard(tmp)
        for _, backup in done:
            if backup is not None:
                _discard(backup)
    finally:
        # A pending cancel is handled here, after the rollback (the CLI's handler exits).
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    if failure is not None:
        raise failure
