"""Atomic file output and output directories."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from seqpgm.errors import InputError

__all__ = ["atomic_write", "output_dir", "write_json"]


def output_dir(
    path: str | os.PathLike[str],
    name: str = "--out",
    owns: tuple[str, ...] = (),
    overwrite: bool = True,
) -> Path:
    """Create (if needed) and return an output directory; a file in the way is an error.

    With ``overwrite=False``, a directory that already holds any of the files named in ``owns``
    (the outputs of an earlier run) is refused, so nothing saved is lost.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"{name} {out} exists and is not a directory")
    taken = [f for f in owns if (out / f).exists()]
    if taken and not overwrite:
        raise InputError(
            f"{name} {out} already holds {', '.join(taken)} from an earlier run; choose another "
            "directory or pass --overwrite"
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{name} {out} cannot be created: {exc.strerror}") from None
    return out


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], None]) -> Path:
    """Write a file through ``write(tmp_path)`` into a temporary sibling, then rename it.

    A crash mid-write leaves the previous file (if any) untouched.
    """
    target = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
        # mkstemp makes the file private (0600); give it the mode a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    return target


def write_json(path: str | os.PathLike[str], data: Any) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    text = json.dumps(data, indent=2, sort_keys=False) + "\n"
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
