"""The progress bar of ``agent.learn(n, progress_bar=True)`` (Stable-Baselines3's option)."""

from __future__ import annotations

import sys
from types import TracebackType
from typing import Any

import numpy as np

from seqpgm.errors import DependencyError


class ProgressBar:
    """A tqdm bar over the steps of one ``learn`` call, moved on after every update.

    Parameters
    ----------
    total : int
        The steps ``learn`` takes.
    start : int
        ``num_timesteps`` when ``learn`` begins (the bar counts from it).
    """

    def __init__(self, total: int, start: int) -> None:
        try:
            from tqdm import tqdm
        except ImportError:  # pragma: no cover - tqdm comes with the rl extra
            raise DependencyError(
                "progress_bar=True needs tqdm: pip install 'seqpgm[rl]'"
            ) from None
        self.bar = tqdm(total=total, unit="step", dynamic_ncols=True, file=sys.stderr)
        self._last = start

    def update(self, agent: Any, stats: dict[str, float]) -> None:
        """Advance to ``agent.num_timesteps``; show steps/s and the last 20 episodes' mean."""
        self.bar.update(agent.num_timesteps - self._last)
        self._last = agent.num_timesteps
        postfix = {"steps/s": f"{stats['steps_per_second']:.0f}"}
        if agent.recent_returns:
            postfix["return(20)"] = f"{np.mean(agent.recent_returns):.1f}"
        self.bar.set_postfix(postfix)

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.bar.close()
