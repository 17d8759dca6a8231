"""Output folders and files: checked before long work starts, written atomically.

The CLIs call :func:`check_out_dir` on ``--out`` before the first flight or episode, so a path
that cannot hold results fails in a second with a message naming it, not after minutes of
work with a traceback. :func:`atomic_write` writes through a temporary file in the same folder
and renames it over the target, so a reader never sees half a file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_out_dir(path: str | Path, what: str = "--out") -> Path:
    """Create the output folder ``path`` (and its parents) and check that files can be written
    in it. ValueError naming ``what`` and the path: an existing file, a path below a file, or
    a folder that cannot be created or written."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{what} {str(out)!r} is an existing file, not a folder")
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{what} {str(out)!r} lies below the file {str(parent)!r}")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-check.", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ValueError(f"{what} {str(out)!r} cannot be written: {exc.strerror or exc}") from None
    return out


def atomic_write(path: str | Path, write: Callable[[Any], None], mode: str = "w") -> None:
    """Call ``write(fh)`` on a temporary file beside ``path``, then rename it over ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if "b" not in mode else {})) as fh:
            write(fh)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; results are for sharing
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` with the same suffix, for writers that need a file name
    (video encoders); renamed over ``path`` when the block ends without an exception."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def read_text(path: str | Path, what: str) -> str:
    """The UTF-8 text of the input file ``path``; ValueError naming ``what`` and the path when it
    is missing, a folder, unreadable or not UTF-8."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{what} {str(p)!r} is a folder, not a file")
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{what} {str(p)!r} does not exist") from None
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{what} {str(p)!r} is not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from None
    except OSError as exc:
        raise ValueError(f"{what} {str(p)!r} cannot be read: {exc.strerror or exc}") from None


__all__ = ["atomic_path", "atomic_write", "check_out_dir", "read_text"]
