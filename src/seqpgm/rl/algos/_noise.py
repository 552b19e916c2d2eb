"""Named streams of pre-drawn noise for one rollout.

Acting runs once per environment step, where a call into the generator costs more than the
arithmetic; so every random number a rollout needs is drawn once, at its start, from the
agent's training generator. An algorithm names its streams — e.g. ``"skill"`` Gumbel draws
(eq. 2.37), ``"termination"`` or ``"epsilon"`` uniforms, ``"action"`` normals — with
:class:`NoiseStream`, and the streams are drawn in the order they are named. Each step's
:meth:`RolloutNoise.step` hands the algorithm its row of every stream by name: nothing is read
by a shared index, so no stream can be read after another has advanced it. The generator's
state between rollouts is part of the checkpoint, so the draws resume exactly.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

__all__ = ["NOISE_KINDS", "NoiseStream", "RolloutNoise"]

NOISE_KINDS = ("normal", "uniform", "gumbel")
"""``normal``: standard normal; ``uniform``: on [0, 1); ``gumbel``: standard Gumbel
−log(−log u) of a uniform u (its argmax over logits + g is a draw from softmax(logits))."""


@dataclass(frozen=True)
class NoiseStream:
    """One stream: its distribution (one of :data:`NOISE_KINDS`) and its shape per env."""

    kind: str
    shape: tuple[int, ...]

    def __post_init__(self) -> None:
        if self.kind not in NOISE_KINDS:
            raise ValueError(f"noise kind must be one of {NOISE_KINDS}, got {self.kind!r}")


def _draw(kind: str, shape: tuple[int, ...], generator: torch.Generator) -> NDArray[np.float32]:
    if kind == "normal":
        return torch.randn(shape, generator=generator).numpy()
    uniform = torch.rand(shape, generator=generator)
    if kind == "uniform":
        return uniform.numpy()
    tiny = torch.finfo(uniform.dtype).tiny  # log(0) would give an infinite Gumbel draw
    return (-(-uniform.clamp(min=tiny).log()).log()).numpy()


class RolloutNoise:
    """Every stream of one rollout, drawn at once, in the order of ``streams``.

    Parameters
    ----------
    streams : mapping of str to NoiseStream
        Names and kinds; dicts keep their order, which is the order of the draws.
    length, num_envs : int
        Steps T of the rollout and parallel envs N.
    generator : torch.Generator
        The agent's training generator; it advances by exactly these draws.

    Attributes
    ----------
    arrays : dict of str to ndarray, shape (T, N, *stream.shape), float32
    """

    def __init__(
        self,
        streams: Mapping[str, NoiseStream],
        length: int,
        num_envs: int,
        generator: torch.Generator,
    ) -> None:
        self.arrays = {
            name: _draw(stream.kind, (length, num_envs, *stream.shape), generator)
            for name, stream in streams.items()
        }

    def step(self, t: int) -> dict[str, NDArray[np.float32]]:
        """Step ``t``'s rows of every stream by name, each (N, *stream.shape)."""
        return {name: array[t] for name, array in self.arrays.items()}
