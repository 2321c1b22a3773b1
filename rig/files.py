"""Output files of the commands, written so that nothing is lost: a file is written beside its
target and renamed onto it only when complete, so a failure leaves the old file (or none),
never a half-written one (`rig export`, `rig recover`, the sweep's CSV/JSON/PNG)."""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from pathlib import Path
from typing import BinaryIO, Iterator

from rig.errors import RunLogError


def new_file_mode(out_path: str | os.PathLike) -> int:
    """The mode of the file being replaced, else 0o666 less the umask (``mkstemp`` makes 0o600)."""
    try:
        return stat.S_IMODE(os.stat(out_path).st_mode)
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


@contextlib.contextmanager
def atomic_output(out_path: str | os.PathLike, what: str) -> Iterator[BinaryIO]:
    """A binary file to write ``out_path``'s new content into.

    On success it is flushed, fsynced, given :func:`new_file_mode` and renamed onto
    ``out_path``; on any failure it is deleted and ``out_path`` is left as it was.

    Parameters
    ----------
    out_path : path-like
        The file to write; its folder must exist.
    what : str
        What is written, for the error message (e.g. ``"the export"``).

    Raises
    ------
    RunLogError
        ``<out_path>: cannot write <what>: <reason>`` for an OSError (the folder missing, a full
        disk, no permission, a folder in the way); other errors propagate unchanged.
    """
    out_path = Path(out_path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{out_path.name}.", suffix=".tmp", dir=out_path.parent)
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, new_file_mode(out_path))
        os.replace(tmp, out_path)
        tmp = None
    except OSError as e:
        reason = e.strerror or str(e)
        if isinstance(e, IsADirectoryError) or out_path.is_dir():
            reason = "a folder is in the way"
        raise RunLogError(f"{out_path}: cannot write {what}: {reason}") from e
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def make_folder(path: str | os.PathLike, what: str) -> Path:
    """Create the folder ``path`` (and its parents) if missing.

    Raises
    ------
    RunLogError
        ``<path>: cannot create <what>: <reason>`` (a file in the way, no permission).
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        reason = "a file is in the way" if isinstance(e, (FileExistsError, NotADirectoryError)) else e.strerror or str(e)
        raise RunLogError(f"{path}: cannot create {what}: {reason}") from e
    return path
