"""The six DeepMind Control transfer pairs of DAC and thesis §3.2 (table 3.3, fig. 3.7).

A transfer id ``dmc-transfer:NAME`` is a run, not an environment: ``seqpgm rl train --env
dmc-transfer:cheetah --steps N`` trains N // 2 steps on the pair's first task, then switches
the same agent (networks, optimiser, observation normaliser) to the second task for the rest
(:meth:`~seqpgm.rl.algos.base.OnPolicyAlgorithm.switch_task`). SA freezes W_S at the switch
unless ``freeze_skills_on_transfer = false``; the option baselines keep training all their
networks, as DAC did.
"""

from __future__ import annotations

import difflib
from typing import NamedTuple

from seqpgm.errors import InputError

__all__ = [
    "TRANSFER_PAIRS",
    "TRANSFER_PREFIX",
    "TransferPair",
    "is_transfer_id",
    "switch_step",
    "transfer_pair",
]

TRANSFER_PREFIX = "dmc-transfer:"
"""Prefix of the transfer ids: ``dmc-transfer:cartpole``, …"""


class TransferPair(NamedTuple):
    """The two tasks of a pair, as ``dmc:`` ids."""

    first: str
    second: str

    def task_at(self, step: int, total_steps: int) -> str:
        """The task a run of ``total_steps`` trains on at ``step`` (before the step is taken)."""
        return self.first if step < switch_step(total_steps) else self.second


TRANSFER_PAIRS: dict[str, TransferPair] = {
    "cartpole": TransferPair("dmc:cartpole/balance", "dmc:cartpole/balance_sparse"),
    "reacher": TransferPair("dmc:reacher/easy", "dmc:reacher/hard"),
    "cheetah": TransferPair("dmc:cheetah/run", "dmc:cheetah/backward"),
    "fish": TransferPair("dmc:fish/upright", "dmc:fish/downleft"),
    "walker1": TransferPair("dmc:walker/squat", "dmc:walker/stand"),
    "walker2": TransferPair("dmc:walker/walk", "dmc:walker/backward"),
}
"""The pairs by name (REFERENCE.md, "Environments and protocol")."""


def is_transfer_id(env_id: object) -> bool:
    return isinstance(env_id, str) and env_id.startswith(TRANSFER_PREFIX)


def switch_step(total_steps: int) -> int:
    """The step at which a transfer run of ``total_steps`` changes task: half of them."""
    return total_steps // 2


def transfer_pair(env_id: str) -> TransferPair:
    """The pair of ``dmc-transfer:NAME``; an unknown name is an InputError listing the pairs."""
    name = env_id[len(TRANSFER_PREFIX) :]
    if name not in TRANSFER_PAIRS:
        close = difflib.get_close_matches(name, list(TRANSFER_PAIRS), n=1)
        hint = f"did you mean {TRANSFER_PREFIX + close[0]!r}? " if close else ""
        raise InputError(
            f"unknown transfer pair {env_id!r}; {hint}valid: "
            + ", ".join(TRANSFER_PREFIX + n for n in TRANSFER_PAIRS)
        )
    return TRANSFER_PAIRS[name]
