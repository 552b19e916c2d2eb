"""Turning SIGINT / SIGTERM into a request that a training loop honours at a safe point.

A training loop asks :attr:`StopRequest.signal_number` between updates (or batches); when it
is set, the loop saves a checkpoint and raises :class:`seqpgm.errors.InterruptedRunError`.
Stopping at a safe point, not inside the signal handler, keeps a checkpoint consistent. A
second signal while the first is pending stops at once (``KeyboardInterrupt``), for a loop
that is stuck.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@dataclass
class StopRequest:
    """What :func:`stop_requests` hands to a loop: the first signal received, if any."""

    signal_number: int | None = None

    @property
    def signal_name(self) -> str:
        """``"SIGINT"`` or ``"SIGTERM"`` (empty while no signal has arrived)."""
        return signal.Signals(self.signal_number).name if self.signal_number else ""


@contextmanager
def stop_requests() -> Iterator[StopRequest]:
    """Catch SIGINT and SIGTERM for the duration of the block.

    Outside the main thread (where Python cannot install handlers) the block runs with the
    handlers as they are and the request is never set.
    """
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return

    def handle(signal_number: int, frame: FrameType | None) -> None:
        if request.signal_number is not None:
            raise KeyboardInterrupt
        request.signal_number = signal_number

    previous = {sig: signal.signal(sig, handle) for sig in _SIGNALS}
    try:
        yield request
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
