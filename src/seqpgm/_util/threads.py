"""One policy for torch's CPU thread count, for every command and entry point that runs torch.

The default is :data:`DEFAULT_THREADS` = 1 thread per process, chosen by measurement on a
2-core machine whose cores were busy with other runs (load ≈ 4): ``market train`` of DARNN on
a synthetic market (2 sectors × 3 stocks × 6 days) trained 1,602 and 1,713 samples/s with one
thread, 132 and 148 with two; a PPO run of 8,192 Hopper-v5 steps took 5.0 s with one thread
and 10.5 s with two. A second thread only helps a market model alone on an idle machine (DARNN
1,466 → 1,938 samples/s); an RL run's small networks gain nothing from one. Parallel work is
better spent on processes (``--workers``, ``--num-envs``) than on threads inside one.

Library code never changes the process' thread count for good: :func:`torch_threads` sets it
for a block and restores it after. Command-line entry points call :func:`use_threads` once,
since the process ends with the command. torch is imported only when a count is set, so
``seqpgm --help`` stays fast; the ``--threads`` option itself is
:data:`seqpgm._util.options.Threads`.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from seqpgm.errors import InputError

__all__ = ["DEFAULT_THREADS", "check_threads", "torch_threads", "use_threads"]

DEFAULT_THREADS = 1
"""torch CPU threads of a command unless ``--threads`` says otherwise (see the module doc)."""


def check_threads(threads: object, name: str = "threads") -> int:
    """Return ``threads`` as an int, or raise InputError unless it is an integer ≥ 1."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise InputError(f"{name} must be a positive integer (torch CPU threads), got {threads!r}")
    return int(threads)


def use_threads(threads: int) -> None:
    """Set the process' torch CPU thread count: for command-line entry points only, whose
    process ends with the command (library code uses :func:`torch_threads`)."""
    import torch

    torch.set_num_threads(check_threads(threads))


@contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Run the block with ``threads`` torch CPU threads and restore the count after it.

    Parameters
    ----------
    threads : int or None
        Threads for the block (≥ 1); None leaves the count as it is.

    Examples
    --------
    >>> import seqpgm
    >>> with seqpgm.torch_threads(1):  # doctest: +SKIP
    ...     agent.learn(100_000)
    """
    if threads is None:
        yield
        return
    count = check_threads(threads)
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)
