"""The off-policy algorithms' hyper-parameters (Stable-Baselines3's SAC defaults) and their
checks; :mod:`seqpgm.rl.algos.off_policy` is the loop that reads them."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from seqpgm._util.keys import check_known_keys
from seqpgm.errors import ConfigError
from seqpgm.rl.algos.base import ACTIVATIONS, TIME_LIMITS, check_choice

__all__ = ["OffPolicyConfig"]


@dataclass
class OffPolicyConfig:
    """Hyper-parameters of the soft actor-critics (Stable-Baselines3's SAC defaults).

    ``learning_starts`` steps act uniformly before the first gradient step (RL Zoo uses
    10 000 for MuJoCo); ``gradient_steps`` gradient steps follow every vector-env step;
    ``log_every`` vector-env steps make one logged iteration (a progress.csv row, a callback
    and so the unit of ``checkpoint_every``); ``target_entropy`` None means −dim(A);
    ``max_grad_norm`` None means no clipping.
    """

    learning_rate: float = 3e-4
    adam_eps: float = 1e-8
    buffer_size: int = 1_000_000
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    learning_starts: int = 100
    gradient_steps: int = 1
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    init_alpha: float = 1.0
    target_entropy: float | None = None
    max_grad_norm: float | None = None
    log_every: int = 1000
    num_threads: int = 1
    time_limit: str = "bootstrap"

    def validate(self) -> None:
        """Raise ConfigError naming the field of a value outside its valid range."""
        for name in ["learning_rate", "adam_eps", "init_alpha"]:
            _check_number(self, name, low=0.0, strict=True)
        for name in ["gamma", "tau"]:
            _check_number(self, name, low=0.0, high=1.0)
        for name in ["buffer_size", "batch_size", "gradient_steps", "log_every", "num_threads"]:
            _check_int(self, name, 1)
        _check_int(self, "learning_starts", 0)
        if self.target_entropy is not None:
            _check_number(self, "target_entropy")
        if self.max_grad_norm is not None:
            _check_number(self, "max_grad_norm", low=0.0, strict=True)
        if not self.hidden or any(
            isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in self.hidden
        ):
            raise ConfigError(f"hidden must be positive layer widths, got {self.hidden!r}")
        check_choice(self, "activation", ACTIVATIONS)
        check_choice(self, "time_limit", TIME_LIMITS)

    @classmethod
    def from_dict(cls, values: dict[str, Any], where: str = "config") -> OffPolicyConfig:
        """Build from a mapping; unknown keys are an error that lists the valid ones."""
        fields = {f.name for f in dataclasses.fields(cls)}
        check_known_keys(values, fields, f"{where} ({cls.__name__})")
        values = dict(values)
        if "hidden" in values:
            hidden = values["hidden"]
            if not isinstance(hidden, list | tuple):
                raise ConfigError(f"hidden must be a list of layer widths, got {hidden!r}")
            values["hidden"] = tuple(hidden)
        config = cls(**values)
        config.validate()
        return config

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists for tuples), for JSON and checkpoints."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }


def _check_number(
    config: object,
    name: str,
    low: float | None = None,
    high: float | None = None,
    strict: bool = False,
) -> None:
    value = getattr(config, name)
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if strict else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        bounds = {
            (True, False): f"a number > {low}" if strict else f"a number ≥ {low}",
            (True, True): f"in [{low}, {high}]",
            (False, False): "a finite number",
        }[(low is not None, high is not None)]
        raise ConfigError(f"{name} must be {bounds}, got {value!r}")


def _check_int(config: object, name: str, low: int) -> None:
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{name} must be an integer ≥ {low}, got {value!r}")
