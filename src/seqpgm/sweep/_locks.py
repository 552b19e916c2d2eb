"""Waiting for an exclusive ``flock``: how a sweep's processes take turns on a run directory
or a shared synthetic market."""

from __future__ import annotations

import errno
import fcntl
import time
from typing import IO

from seqpgm.errors import SeqpgmError

__all__ = ["wait_for_lock"]


def wait_for_lock(target: int | IO[str], wait_s: float, held_by: str, poll_s: float = 0.5) -> None:
    """Take an exclusive ``flock`` on ``target`` (a descriptor or an open file), retrying every
    ``poll_s`` seconds; after ``wait_s`` seconds a SeqpgmError saying that ``held_by`` (what
    holds it, e.g. "… is held by another process") has held it for that long."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(target, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            if time.monotonic() > deadline:
                raise SeqpgmError(f"{held_by} for over {wait_s:.0f} s") from None
            time.sleep(poll_s)
