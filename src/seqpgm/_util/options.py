"""Typer annotations of options that several commands share; importing this loads typer only,
so ``seqpgm --help`` stays fast."""

from __future__ import annotations

from typing import Annotated

import typer

__all__ = ["Threads"]

Threads = Annotated[
    int,
    typer.Option(
        min=1,
        help="torch CPU threads of this command. 1 (the default) was the fastest measured "
        "with other processes on the cores; more can help one large market model alone on a "
        "machine (README, 'Threads').",
    ),
]
"""The ``--threads`` option of every command that runs torch (default
:data:`seqpgm._util.threads.DEFAULT_THREADS`)."""
