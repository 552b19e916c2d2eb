"""The options every ``… sweep`` command shares (``seqpgm rl sweep``, ``seqpgm market sweep``),
as typer annotations; importing this loads typer only, so ``seqpgm --help`` stays fast."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

import typer

__all__ = ["Address", "Backend", "SweepBackend", "Workers"]


class SweepBackend(StrEnum):
    """Where a sweep trains its runs."""

    local = "local"
    ray = "ray"


Backend = Annotated[
    SweepBackend,
    typer.Option(help="local: a process per run on this machine; ray: a Ray task per run."),
]
Workers = Annotated[
    int | None,
    typer.Option(
        help="Runs at once (default: local, one per core; ray, as many as the cluster's CPUs take)."
    ),
]
Address = Annotated[
    str | None,
    typer.Option(
        help="--backend ray: the cluster, ray://HEAD:10001 (Ray Client), or HEAD:6379 or auto "
        "from one of its nodes (default: a Ray instance on this machine)."
    ),
]
