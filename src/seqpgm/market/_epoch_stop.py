"""The exception that ends a training epoch at a safe point after a stop request."""

from __future__ import annotations

from typing import Any

__all__ = ["EpochStopError"]


class EpochStopError(Exception):
    """Raised inside an epoch between two batches after SIGINT / SIGTERM was requested.

    Attributes
    ----------
    partial : dict, optional
        The progress of the epoch so far, for the checkpoint (None before its first batch).
    signal_number : int
    """

    def __init__(self, partial: dict[str, Any] | None, signal_number: int):
        super().__init__(signal_number)
        self.partial = partial
        self.signal_number = signal_number
