"""The gymnasium ids of seqpgm, registered by ``import seqpgm.rl`` without importing gymnasium.

``seqpgm.rl`` imports gymnasium only when something needs it (so that ``seqpgm --help`` stays
fast), yet ``import seqpgm.rl`` followed by ``gym.make("seqpgm/Turkey-v0")`` must work, as must
gymnasium 1.x's ``gym.register_envs(seqpgm.rl)`` (ale-py's convention: importing the module
registers its ids). So :func:`register_on_import` registers the ids at once when gymnasium is
loaded already, and otherwise as soon as gymnasium's own import has finished, by a one-shot
finder on ``sys.meta_path``. Registration only records entry-point strings: the environments'
module (:mod:`seqpgm.rl.envs.turkey`) is imported by the first ``gym.make``.
``gym.make("seqpgm.rl.envs:seqpgm/Turkey-v0")`` works with no import at all, since gymnasium
imports the module named before the colon.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import Any

__all__ = ["TURKEY_CONTINUOUS_ID", "TURKEY_ID", "register_ids", "register_on_import"]

TURKEY_ID = "seqpgm/Turkey-v0"
"""The turkey task of thesis §3.4.1 with ``Discrete(2)`` actions."""
TURKEY_CONTINUOUS_ID = "seqpgm/TurkeyContinuous-v0"
"""The same task with a ``Box(-1, 1, (1,))`` action, for the Box-action agents."""
_ENTRY_POINT = "seqpgm.rl.envs.turkey:TurkeyEnv"


def register_ids(gym: ModuleType) -> None:
    """Register seqpgm's ids in ``gym``'s registry (gymnasium), once."""
    if TURKEY_ID in gym.registry:  # a second call (importlib.reload) must not re-register
        return
    gym.register(TURKEY_ID, entry_point=_ENTRY_POINT)
    gym.register(TURKEY_CONTINUOUS_ID, entry_point=_ENTRY_POINT, kwargs={"continuous": True})


class _AfterGymnasiumImport(importlib.abc.MetaPathFinder):
    """Finds gymnasium as the other finders do and registers the ids once it has executed."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one shot; and find_spec below must not come back here
        spec = importlib.util.find_spec(fullname)
        loader: Any = spec.loader if spec is not None else None
        if loader is None or not hasattr(loader, "exec_module"):
            return spec  # not a loadable package: gymnasium's own import reports it
        execute = loader.exec_module

        def exec_module(module: ModuleType) -> None:
            execute(module)
            register_ids(module)

        # an attribute of this one loader instance: its type (and so importlib.resources and
        # pkgutil, which look at it) stays that of a plain gymnasium import
        loader.exec_module = exec_module
        return spec


def register_on_import() -> None:
    """Register the ids now if gymnasium is loaded, else right after it is first imported."""
    gym = sys.modules.get("gymnasium")
    if gym is not None and hasattr(gym, "register"):
        register_ids(gym)
    elif not any(isinstance(finder, _AfterGymnasiumImport) for finder in sys.meta_path):
        sys.meta_path.insert(0, _AfterGymnasiumImport())
