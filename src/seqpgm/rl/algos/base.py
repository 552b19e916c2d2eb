"""The shared on-policy loop: rollout collection, bootstrapping, minibatches, checkpoints.

An algorithm subclasses :class:`OnPolicyAlgorithm` (a hierarchical one
:class:`~seqpgm.rl.algos.options.HierarchicalAlgorithm`, which carries the previous option) and
supplies its networks (:meth:`_build`), what it stores per step (:meth:`_rollout_fields`,
:meth:`_act`), the noise a rollout draws (:meth:`_noise_streams`), the values that bootstrap
truncated episodes and rollout ends (:meth:`_state_value`), and its update (:meth:`_update`),
which hands its per-minibatch loss to the shared epochs × minibatches loop
(:meth:`_train_epochs`). Everything else — vector environments, observation normalisation,
episode bookkeeping, RNG handling, frozen parameters, saving and resuming — lives here once.

Determinism: network initialisation uses ``torch.manual_seed(seed)``; every later random draw
of training (the named noise streams of each rollout, drawn at its start in a fixed order, and
the minibatch orders) comes from one ``torch.Generator`` (``generator``) that is part of the
checkpoint. :meth:`OnPolicyAlgorithm.predict` samples from
a generator of its own (``predict_generator``, seeded with ``seed + 2**32``), so that calls to
it never change training. Where the environments' state can be captured (gymnasium MuJoCo envs,
dm_control tasks) it is part of the checkpoint too, and a resumed run continues
bit-identically; for any other task a restored agent starts fresh episodes, seeded from the
run's seed and step count.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm._util.keys import check_known_keys
from seqpgm._util.threads import torch_threads
from seqpgm.errors import ConfigError, DataError, InputError
from seqpgm.rl._progress import ProgressBar
from seqpgm.rl.algos._epochs import run_epochs
from seqpgm.rl.algos._noise import NoiseStream, RolloutNoise
from seqpgm.rl.algos._params import FlatParameters
from seqpgm.rl.losses import discounted_returns, gae, normalize_advantages
from seqpgm.rl.normalize import RunningNormalizer

__all__ = ["OnPolicyAlgorithm", "OnPolicyConfig", "RolloutLogger", "check_choice"]

CHECKPOINT_FORMAT = 2
"""2: hierarchical agents save their option state as ``extra["options"]`` (1: SA's
``prev_skill`` / ``skill_t``)."""
ACTIVATIONS = ("tanh", "relu")
"""Hidden-layer activations of the networks: tanh as DAC ran MuJoCo, ReLU as it ran dm_control
(and as the thesis' SA networks, §3.5)."""
TIME_LIMITS = ("bootstrap", "terminal")
"""``time_limit``: how a truncated step (an episode cut by the time limit, not terminated)
enters every return and advantage. "bootstrap" (this project's default): its reward gets
γ·V of the final observation, as a time limit is no end of the task; "terminal": no bootstrap,
exactly as a termination, as the author's SA code and DAC's repository did."""
VALUE_TARGETS = ("lambda_return", "discounted_return")
"""``value_target``: the critic's regression target. "lambda_return" (default): GAE's
λ-return, advantage + value; "discounted_return": the bootstrapped discounted return
``R_t = r_t + γ (1 − d_t) R_{t+1}`` (R_T the last value), as DAC's repository's PPO-family
agents."""
ITERATION_STATS = ("rollout_steps", "steps_per_second", "rollout_seconds", "update_seconds")
"""What :meth:`OnPolicyAlgorithm._iterate` adds to every update's statistics."""
PREDICT_SEED_OFFSET = 2**32
"""``predict_generator`` is seeded with ``seed + PREDICT_SEED_OFFSET``: above every training seed
(seeds lie below 2**32), so it never repeats the training stream of any run."""


@dataclass
class OnPolicyConfig:
    """Hyper-parameters shared by the PPO-style algorithms (DAC's settings, thesis §3.5).

    ``num_threads`` is torch's CPU thread count while :meth:`OnPolicyAlgorithm.learn` runs
    (the caller's count is restored after it); ``activation`` is that of every hidden layer
    (one of :data:`ACTIVATIONS`);
    ``time_limit`` one of :data:`TIME_LIMITS`, ``value_target`` one of :data:`VALUE_TARGETS`
    (the upstream codes' settings, docs/deviations.md).
    """

    learning_rate: float = 3e-4
    adam_eps: float = 1e-5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    max_grad_norm: float = 0.5
    rollout_length: int = 2048
    epochs: int = 10
    minibatch_size: int = 64
    clip_range: float = 0.2
    value_coef: float = 0.5
    entropy_coef: float = 0.0
    obs_clip: float = 10.0
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    num_threads: int = 1
    time_limit: str = "bootstrap"
    value_target: str = "lambda_return"

    def validate(self) -> None:
        """Raise ConfigError for values outside their valid range."""
        positive = ["learning_rate", "adam_eps", "max_grad_norm", "clip_range", "obs_clip"]
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not np.isfinite(value) or value <= 0:
                raise ConfigError(f"{name} must be a positive number, got {value!r}")
        for name in ["gamma", "gae_lambda"]:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not 0 <= value <= 1:
                raise ConfigError(f"{name} must be in [0, 1], got {value!r}")
        for name in ["rollout_length", "epochs", "minibatch_size", "num_threads"]:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        for name in ["value_coef", "entropy_coef"]:
            value = getattr(self, name)
            if not isinstance(value, int | float) or not np.isfinite(value) or value < 0:
                raise ConfigError(f"{name} must be a number ≥ 0, got {value!r}")
        if not self.hidden or any(not isinstance(w, int) or w < 1 for w in self.hidden):
            raise ConfigError(f"hidden must be positive layer widths, got {self.hidden!r}")
        for name, choices in (
            ("activation", ACTIVATIONS),
            ("time_limit", TIME_LIMITS),
            ("value_target", VALUE_TARGETS),
        ):
            check_choice(self, name, choices)

    @classmethod
    def from_dict(cls, values: dict[str, Any], where: str = "config") -> OnPolicyConfig:
        """Build from a mapping; unknown keys are an error that lists the valid ones."""
        fields = {f.name for f in dataclasses.fields(cls)}
        check_known_keys(values, fields, f"{where} ({cls.__name__})")
        values = dict(values)
        if "hidden" in values:
            values["hidden"] = tuple(values["hidden"])
        config = cls(**values)
        config.validate()
        return config

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists for tuples), for JSON and checkpoints."""
        return {
            k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()
        }


def check_choice(config: object, name: str, choices: tuple[str, ...]) -> None:
    """Raise ConfigError unless the field ``name`` of ``config`` is one of ``choices``."""
    value = getattr(config, name)
    if not isinstance(value, str) or value not in choices:
        valid = " or ".join(repr(choice) for choice in choices)
        raise ConfigError(f"{name} must be {valid}, got {value!r}")


class RolloutLogger(Protocol):
    """Receives what a training run reports; :mod:`seqpgm.rl.training` writes it to files."""

    def episode(self, step: int, env_index: int, episode_return: float, length: int) -> None: ...

    def update(self, step: int, stats: dict[str, float]) -> None: ...

    def skills(
        self,
        env_index: NDArray,
        episode: NDArray,
        t: NDArray,
        skill: NDArray,
        termination: NDArray | None = None,
    ) -> None: ...


Callback = Callable[["OnPolicyAlgorithm", dict[str, float]], bool | None]
MinibatchLoss = Callable[[dict[str, torch.Tensor]], tuple[torch.Tensor | None, torch.Tensor]]


class OnPolicyAlgorithm:
    """Base class of PPO, SkillAction and the option baselines.

    Parameters
    ----------
    env : str
        A gymnasium id with a Box action space or ``dmc:domain/task``.
    seed : int
        Seeds the networks, the sampling generator and the environments (sub-env i: seed + i).
    num_envs : int
        Parallel environments (async when > 1); each collects ``rollout_length`` steps per
        update.
    **hparams
        Fields of the algorithm's config class (e.g. :class:`OnPolicyConfig`).

    Attributes
    ----------
    num_timesteps, num_updates : int
        Environment steps (all envs) and updates so far.
    generator : torch.Generator
        Every random draw of training; part of the checkpoint.
    predict_generator : torch.Generator
        The draws of :meth:`predict` (seeded with ``seed + 2**32``); reseed it with
        ``manual_seed`` for a reproducible evaluation.
    exact_env_state : bool
        Whether checkpoints hold the environments' exact state (gymnasium MuJoCo envs and
        dm_control tasks); else ``env_state_note`` says why not, and a restored agent starts
        fresh episodes.
    recent_returns : list of float
        Returns of the last (up to) 20 finished training episodes.
    """

    config_class: ClassVar[type[OnPolicyConfig]] = OnPolicyConfig
    algo_name: ClassVar[str] = "base"
    update_stats: ClassVar[tuple[str, ...]] = ()
    """Every statistic an update returns besides :data:`ITERATION_STATS`, in the order
    ``progress.csv`` gives them columns (:meth:`progress_stats`)."""

    def __init__(self, env: str, seed: int = 0, num_envs: int = 1, **hparams: Any) -> None:
        from seqpgm.rl.envs import env_state_support, make_env

        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise InputError(f"seed must be a non-negative integer, got {seed!r}")
        self.config = self.config_class.from_dict(hparams, where=f"{self.algo_name} config")
        self.env_id = env
        self.seed = int(seed)
        self.num_envs = num_envs
        self.envs = make_env(env, self.seed, num_envs)
        self.env_state_note: str | None = env_state_support(self.envs)
        self.obs_dim = int(np.prod(self.envs.single_observation_space.shape))
        self.action_dim = int(np.prod(self.envs.single_action_space.shape))
        torch.manual_seed(self.seed)
        # the networks' initialisation (orthogonal: a QR decomposition) depends on the thread
        # count, so it runs with the run's, as learn() does: a run is a function of its config
        with torch_threads(self.config.num_threads):
            self.net = self._build()
        # one flat parameter buffer for fused Adam, clipping and zeroing, with a frozen mask
        self._params = FlatParameters(self.net)
        self._params.groups.update(self._extra_parameter_groups(self._params.groups))
        self.optimizer = torch.optim.Adam(
            [self._params.flat],
            lr=self.config.learning_rate,
            eps=self.config.adam_eps,
            fused=True,
        )
        self.generator = torch.Generator().manual_seed(self.seed)
        self.predict_generator = torch.Generator().manual_seed(self.seed + PREDICT_SEED_OFFSET)
        self.normalizer = RunningNormalizer((self.obs_dim,), clip=self.config.obs_clip)
        self.num_timesteps = 0
        self.num_updates = 0
        self._obs: NDArray[np.float64] | None = None
        self._reset_seed: int | None = self.seed  # of the next envs.reset (None: continue)
        self._episode_start = np.ones(num_envs, dtype=bool)
        self._episode_return = np.zeros(num_envs)
        self._episode_length = np.zeros(num_envs, dtype=np.int64)
        self._episodes_done = np.zeros(num_envs, dtype=np.int64)
        self.recent_returns: list[float] = []
        self._logger: RolloutLogger | None = None

    @classmethod
    def progress_stats(cls) -> tuple[str, ...]:
        """The names of every statistic an update of this algorithm returns: the columns
        ``progress.csv`` gives them."""
        return (*ITERATION_STATS, *cls.update_stats)

    # -- hooks for subclasses -------------------------------------------------------------------
    def _build(self) -> torch.nn.Module:
        raise NotImplementedError  # pragma: no cover - abstract

    def _rollout_fields(self) -> dict[str, tuple[tuple[int, ...], type[np.generic]]]:
        """Per-step arrays the algorithm stores: name → (shape per env, numpy dtype)."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _noise_streams(self) -> dict[str, NoiseStream]:
        """The noise a rollout draws up front, by name, in the order of the draws (default:
        ``"action"`` standard normals, one per action dimension)."""
        return {"action": NoiseStream("normal", (self.action_dim,))}

    def _start_rollout(self, length: int) -> None:
        """Prepare a rollout of ``length`` steps (e.g. a sampler for the fixed parameters);
        runs after its noise is drawn."""

    def _act(
        self, obs: NDArray[np.float32], noise: dict[str, NDArray[np.float32]]
    ) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        """Sample actions (N, action_dim) for normalised observations (N, obs_dim) with this
        step's rows of the :meth:`_noise_streams` (name → (N, *shape)); return them and the
        per-step fields to store. Acting runs once per environment step, so it works on
        numpy arrays: a tensor operation costs several times as much there."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _complete_rollout(self, store: dict[str, torch.Tensor]) -> None:
        """Fill in the fields that need no sampling (log-probabilities, values) for the whole
        rollout in one batched pass, rather than at every step; the parameters do not change
        during a rollout, so the values are the same."""

    def _state_value(self, obs: torch.Tensor, env_index: NDArray[np.int64]) -> torch.Tensor:
        """Value of states reached by the given envs, continuing their current episode (used
        for truncated episodes and at the end of a rollout)."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One PPO-style update on a full rollout (tensors (T, N, …)); returns statistics."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _on_episode_start(self, env_index: NDArray[np.int64]) -> None:
        """Reset per-episode agent state (e.g. the previous skill) of these envs."""

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    # -- acting ---------------------------------------------------------------------------------
    def _normalized_array(self, obs: NDArray[np.float64], update: bool) -> NDArray[np.float32]:
        """Flattened, normalised observations (N, obs_dim); ``update`` first merges them into
        the running statistics."""
        flat = np.asarray(obs, dtype=np.float64).reshape(obs.shape[0], -1)
        if update:
            self.normalizer.update(flat)
        return self.normalizer.normalize(flat)

    def _normalized(self, obs: NDArray[np.float64], update: bool) -> torch.Tensor:
        return torch.from_numpy(self._normalized_array(obs, update))

    # predict()'s draws, from a generator of their own: they never shift the training stream
    def _normal_sample(self, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
        noise = torch.randn(mean.shape, generator=self.predict_generator, dtype=mean.dtype)
        return mean + std * noise

    def _categorical_sample(self, logits: torch.Tensor) -> torch.Tensor:
        probs = logits.softmax(-1)
        return torch.multinomial(probs, 1, generator=self.predict_generator).squeeze(-1)

    def _gae_batch(
        self, batch: dict[str, torch.Tensor], fields: dict[str, str]
    ) -> dict[str, torch.Tensor]:
        """The flat batch of a one-critic PPO update: GAE on ``batch["value"]`` (bootstrapped
        with ``batch["last_value"]``), the rollout ``fields`` flattened to (T·N, …) under their
        batch names (batch name → rollout field), ``"advantage"`` normalised over the batch and
        ``"return"`` (advantage + value, the critic's target)."""
        c = self.config
        advantages, returns = gae(
            batch["reward"],
            batch["value"],
            batch["done"],
            batch["last_value"],
            c.gamma,
            c.gae_lambda,
        )
        size = advantages.numel()
        flat = {
            name: batch[field].reshape(size, *batch[field].shape[2:])
            for name, field in fields.items()
        }
        flat["advantage"] = normalize_advantages(advantages.reshape(size))
        flat["return"] = self._critic_targets(batch, returns).reshape(size)
        return flat

    def _critic_targets(
        self, batch: dict[str, torch.Tensor], lambda_returns: torch.Tensor
    ) -> torch.Tensor:
        """The critic's regression targets (T, N): GAE's λ-returns ``lambda_returns``
        themselves, or (``value_target = "discounted_return"``) the rollout's bootstrapped
        discounted returns, which are the same for every value stream (SA's, DAC's two)."""
        if self.config.value_target == "lambda_return":
            return lambda_returns
        return discounted_returns(
            batch["reward"], batch["done"], batch["last_value"], self.config.gamma
        )

    def _train_epochs(
        self,
        batch: dict[str, torch.Tensor],
        minibatch_loss: MinibatchLoss,
        stat_names: tuple[str, ...],
        epochs: int | None = None,
    ) -> dict[str, float]:
        """The update's epochs × minibatches loop (:func:`~seqpgm.rl.algos._epochs.run_epochs`)
        with one clipped Adam step per minibatch.

        Parameters
        ----------
        batch : dict of str to Tensor, each (B, …)
            The flat batch; each minibatch gets every field at its rows.
        minibatch_loss : callable
            ``minibatch_loss(minibatch) -> (loss, stats)``: a scalar loss to back-propagate,
            or None where it wrote dLoss/dθ into the parameters' gradients itself (SA's
            hand-written path); ``stats`` (S,) are averaged over the minibatches.
        stat_names : tuple of str
            The S names of the statistics.
        epochs : int, optional
            ``config.epochs`` when None (DAC: 5 per augmented MDP, two calls per update).

        Returns
        -------
        dict of str to float
            The mean statistics by name.
        """

        def step(minibatch: dict[str, torch.Tensor]) -> torch.Tensor:
            loss, stats = minibatch_loss(minibatch)
            self._optimizer_step(loss)
            return stats

        c = self.config
        count = c.epochs if epochs is None else epochs
        means = run_epochs(batch, count, c.minibatch_size, self.generator, step)
        return dict(zip(stat_names, means.tolist(), strict=True))

    # -- the loop -------------------------------------------------------------------------------
    def learn(
        self,
        total_timesteps: int,
        callback: Callback | None = None,
        logger: RolloutLogger | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> OnPolicyAlgorithm:
        """Train for ``total_timesteps`` environment steps (all envs), as Stable-Baselines3.

        Parameters
        ----------
        total_timesteps : int
            Steps to take, ≥ 1. The last rollout is shortened so that exactly this many are
            taken (when ``num_envs`` divides it).
        callback : callable, optional
            ``callback(agent, stats)`` runs after every update; returning False stops.
        logger : RolloutLogger, optional
            Receives episodes, update statistics and (SA) skills.
        reset_num_timesteps : bool
            True (default): ``num_timesteps`` starts again from 0, with fresh episodes and an
            empty episode record, and ``total_timesteps`` more steps are taken. False:
            continue where the last ``learn`` stopped (same episodes, same counters) for
            ``total_timesteps`` more steps; ``learn(a)`` then ``learn(b, False)`` is
            bit-identical to ``learn(a + b)`` when ``a`` is a multiple of
            ``rollout_length × num_envs``.
        progress_bar : bool
            Show a tqdm bar of the steps on stderr, with steps/s and the mean return of the
            last 20 episodes, as Stable-Baselines3's ``learn(..., progress_bar=True)``.

        Returns
        -------
        self
        """
        if (
            isinstance(total_timesteps, bool)
            or not isinstance(total_timesteps, int | np.integer)
            or total_timesteps <= 0
        ):
            raise InputError(f"total_timesteps must be a positive integer, got {total_timesteps!r}")
        if not isinstance(progress_bar, bool):
            raise InputError(f"progress_bar must be True or False, got {progress_bar!r}")
        if reset_num_timesteps:
            self.num_timesteps = 0
            self.recent_returns = []
            self._episodes_done[:] = 0
            self._obs = None  # fresh episodes
        target = self.num_timesteps + int(total_timesteps)
        if self._obs is None:
            self._start_episodes()
        self._logger = logger
        bar = ProgressBar(int(total_timesteps), self.num_timesteps) if progress_bar else None
        # the run's thread count for training only: the caller's count is restored after
        with torch_threads(self.config.num_threads), bar or contextlib.nullcontext():
            while self.num_timesteps < target:
                remaining = -(-(target - self.num_timesteps) // self.num_envs)
                stats = self._iterate(remaining, logger)
                self.num_updates += 1
                if logger is not None:
                    logger.update(self.num_timesteps, stats)
                if bar is not None:
                    bar.update(self, stats)
                if callback is not None and callback(self, stats) is False:
                    break
        return self

    def _iterate(self, remaining: int, logger: RolloutLogger | None) -> dict[str, float]:
        """One iteration of :meth:`learn` (one logged "update"): collect a rollout of at most
        ``remaining`` steps per env and update once; the statistics with the step count and
        timings. Option-Critic overrides it to run many short A2C rollouts per iteration."""
        started = time.perf_counter()
        batch = self._collect(min(self.config.rollout_length, remaining), logger)
        collected = time.perf_counter()
        stats = self._update(batch)
        steps = batch["reward"].numel()
        stats.update(
            rollout_steps=steps,
            steps_per_second=steps / (time.perf_counter() - started),
            rollout_seconds=collected - started,
            update_seconds=time.perf_counter() - collected,
        )
        return stats

    def _start_episodes(self) -> None:
        """Reset every env (seeded with ``_reset_seed`` if one is pending) and the episode
        bookkeeping: the agent acts on the first observations of new episodes."""
        self._obs, _ = self.envs.reset(seed=self._reset_seed)
        self._reset_seed = None
        self._episode_start = np.ones(self.num_envs, dtype=bool)
        self._episode_return = np.zeros(self.num_envs)
        self._episode_length = np.zeros(self.num_envs, dtype=np.int64)

    def _collect(self, length: int, logger: RolloutLogger | None) -> dict[str, torch.Tensor]:
        n = self.num_envs
        fields = self._rollout_fields()
        buffers = {
            name: np.zeros((length, n, *shape), dtype=dtype)
            for name, (shape, dtype) in fields.items()
        }
        rewards = np.zeros((length, n))
        dones = np.zeros((length, n), dtype=bool)
        space = self.envs.single_action_space
        low, high, action_shape = space.low, space.high, (n, *space.shape)
        assert self._obs is not None
        obs_raw = self._obs
        # one draw per rollout from the generator instead of one per step
        noise = RolloutNoise(self._noise_streams(), length, n, self.generator)
        bootstrap_cuts = self.config.time_limit == "bootstrap"
        self._start_rollout(length)
        with torch.no_grad():
            for t in range(length):
                starting = np.flatnonzero(self._episode_start)
                if starting.size:
                    self._on_episode_start(starting)
                obs = self._normalized_array(obs_raw, update=True)
                action, step_fields = self._act(obs, noise.step(t))
                for name, value in step_fields.items():
                    buffers[name][t] = value
                env_action = np.clip(action.astype(np.float64).reshape(action_shape), low, high)
                obs_raw, reward, terminated, truncated, infos = self.envs.step(env_action)
                done = np.logical_or(terminated, truncated)
                rewards[t] = reward
                self._track_episodes(rewards[t], done, logger, self.num_timesteps + (t + 1) * n)
                # A time-limit end is not an end of the task: bootstrap it from the value of the
                # final observation, which SAME_STEP autoreset delivers in infos["final_obs"]
                # (time_limit = "terminal": no bootstrap, as a termination).
                cut = np.flatnonzero(np.logical_and(truncated, np.logical_not(terminated)))
                if cut.size and bootstrap_cuts:
                    final = np.stack([infos["final_obs"][i] for i in cut])
                    bootstrap = self._state_value(self._normalized(final, update=False), cut)
                    rewards[t, cut] += self.config.gamma * bootstrap.numpy()
                dones[t] = done
                self._episode_start = done
            self._obs = obs_raw
            self.num_timesteps += length * n
            last_values = self._state_value(self._normalized(obs_raw, update=False), np.arange(n))
            store = {name: torch.from_numpy(array) for name, array in buffers.items()}
            self._complete_rollout(store)
        store["reward"] = torch.from_numpy(rewards.astype(np.float32))
        store["done"] = torch.from_numpy(dones.astype(np.float32))
        store["last_value"] = last_values
        # envs whose episode ends at the last step restart: their bootstrap is masked by done
        return store

    def _track_episodes(
        self,
        reward: NDArray[np.float64],
        done: NDArray[np.bool_],
        logger: RolloutLogger | None,
        step: int,
    ) -> None:
        self._episode_return += reward
        self._episode_length += 1
        for i in np.flatnonzero(done):
            ret, length = float(self._episode_return[i]), int(self._episode_length[i])
            self.recent_returns = [*self.recent_returns, ret][-20:]
            if logger is not None:
                logger.episode(step, int(i), ret, length)
            self._episodes_done[i] += 1
        self._episode_return[done] = 0.0
        self._episode_length[done] = 0

    def _optimizer_step(self, loss: torch.Tensor | None) -> None:
        """One clipped Adam step: on ``loss`` through autograd, or, where ``loss`` is None, on
        the gradient a hand-written path has already written."""
        if loss is None:
            self._clip_and_step_gradients()
        else:
            self._clip_and_step(loss)

    def _clip_and_step(self, loss: torch.Tensor) -> float:
        """Backward, clip the global gradient norm (as ``clip_grad_norm_``), one Adam step."""
        self._params.grads.zero_()
        loss.backward()  # accumulates in place into the parameters' views of the flat gradient
        return self._clip_and_step_gradients()

    def _clip_and_step_gradients(self) -> float:
        """Clip the gradient already in the flat buffer and take one Adam step (frozen entries
        and their Adam moments stay as they are)."""
        return self._params.clip_and_step(self.optimizer, self.config.max_grad_norm)

    # -- frozen parameters ----------------------------------------------------------------------
    def _extra_parameter_groups(self, groups: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Names for parts of parameters that :meth:`freeze` accepts, given the indices of each
        parameter in the flat buffer (SA: ``skills``)."""
        return {}

    def freeze(self, names: str | Iterable[str]) -> OnPolicyAlgorithm:
        """Keep these parameters exactly as they are through later updates.

        A frozen entry of the flat parameter buffer gets no gradient, takes no part in the
        gradient-norm clipping, and neither it nor its Adam moments change in an update (on
        the autograd path and on SA's hand-written gradient path alike); the other
        parameters train as before. Frozen names are saved with the agent.

        Parameters
        ----------
        names : str or iterable of str
            Parameter names of ``net.named_parameters()`` (e.g. ``"contexts"``), module
            prefixes (``"critic_body"``), or an algorithm's named parts (SkillAction:
            ``"skills"`` for W_S, the rows 0 … M−1 of ``contexts``, and ``"start_context"``).

        Returns
        -------
        self

        Raises
        ------
        InputError
            For a name that is none of these (the valid ones are listed).
        """
        self._params.freeze(names, self.algo_name)
        return self

    def unfreeze(self, names: str | Iterable[str] | None = None) -> OnPolicyAlgorithm:
        """Train these frozen names again (all when ``names`` is None); their Adam moments
        continue from where they were frozen. Returns self."""
        self._params.unfreeze(names, self.algo_name)
        return self

    @property
    def frozen(self) -> tuple[str, ...]:
        """Names passed to :meth:`freeze` and not released since, in that order."""
        return tuple(self._params.frozen_names)

    # -- prediction -----------------------------------------------------------------------------
    def predict(
        self,
        obs: NDArray[np.floating],
        state: Any = None,
        episode_start: NDArray[np.bool_] | None = None,
        deterministic: bool = False,
        deterministic_skills: bool | None = None,
    ) -> tuple[NDArray[np.float64], Any]:
        """Actions for raw observations (normalised with the frozen training statistics).

        Parameters
        ----------
        obs : ndarray, shape (obs_dim,) or (B, obs_dim)
            (or the observation space's own shape, with or without a batch axis)
        state : algorithm-specific recurrent state (the previous skill for SkillAction), or
            None at an episode's first step.
        episode_start : ndarray of bool, shape (B,), optional
            Marks rows whose episode just began (their state is reset).
        deterministic : bool
            Take the mean action (and the most likely skill) instead of sampling. Samples come
            from ``predict_generator``, never from the training generator.
        deterministic_skills : bool, optional
            For a hierarchical agent, whether its skills (options and their terminations)
            are the most likely ones; None: as ``deterministic``. ``deterministic=True,
            deterministic_skills=False`` takes sampled skills with mean actions.

        Returns
        -------
        action : ndarray, shape (action_dim,) or (B, action_dim), clipped to the action bounds
            (the action space's own shape where that has several axes)
        state : the state to pass with the next observation
        """
        array = np.asarray(obs, dtype=np.float64)
        space_shape = tuple(self.envs.single_observation_space.shape)
        one = {space_shape, (self.obs_dim,)}
        single = array.shape in one
        if not single and (array.ndim < 2 or array.shape[1:] not in one):
            raise InputError(
                f"obs must have {self.obs_dim} values per row for {self.env_id} (shape "
                f"{space_shape} or (B, *{space_shape})), got shape {array.shape}"
            )
        batch = array.reshape(1 if single else array.shape[0], -1)
        with torch.no_grad():
            action, state = self._predict(
                torch.from_numpy(self.normalizer.normalize(batch)),
                state,
                episode_start,
                deterministic,
                deterministic if deterministic_skills is None else deterministic_skills,
            )
        space = self.envs.single_action_space
        shape = (batch.shape[0], *space.shape)
        result = np.clip(action.numpy().astype(np.float64).reshape(shape), space.low, space.high)
        return (result[0] if single else result), state

    def _predict(
        self,
        obs: torch.Tensor,
        state: Any,
        episode_start: NDArray[np.bool_] | None,
        deterministic: bool,
        deterministic_skills: bool,
    ) -> tuple[torch.Tensor, Any]:
        raise NotImplementedError  # pragma: no cover - abstract

    # -- saving ---------------------------------------------------------------------------------
    @property
    def exact_env_state(self) -> bool:
        """Whether :meth:`checkpoint` captures the environments' exact state."""
        return self.env_state_note is None

    def checkpoint(self) -> dict[str, Any]:
        """The agent's whole state; loads with ``torch.load(..., weights_only=True)``.

        Weights, optimiser, normaliser, both generators, counters, frozen names and, where
        :attr:`exact_env_state`, the environments' state and the observations in hand: then
        :meth:`restore` continues bit-identically. Otherwise ``reset_seed`` is the seed of the
        fresh episodes a restored agent starts with.
        """
        from seqpgm.rl.envs import get_env_state

        capture = self.exact_env_state and self._obs is not None
        obs = torch.from_numpy(np.asarray(self._obs).copy()) if capture else None
        if self._obs is None or capture:
            reset_seed = self._reset_seed
        else:  # fresh episodes on resume, seeded by where the run stopped
            reset_seed = _fresh_episode_seed(self.seed, self.num_timesteps, self.num_envs)
        return {
            "format": CHECKPOINT_FORMAT,
            "algo": self.algo_name,
            "env_id": self.env_id,
            "seed": self.seed,
            "num_envs": self.num_envs,
            "config": self.config.to_dict(),
            "model": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "normalizer": self.normalizer.state_dict(),
            "generator": self.generator.get_state(),
            "predict_generator": self.predict_generator.get_state(),
            "exact_env_state": self.exact_env_state,
            "envs": get_env_state(self.envs) if capture else None,
            "obs": obs,
            "reset_seed": reset_seed,
            "num_timesteps": self.num_timesteps,
            "num_updates": self.num_updates,
            "frozen": list(self.frozen),
            "episode_start": torch.from_numpy(self._episode_start.copy()),
            "episode_return": torch.from_numpy(self._episode_return.copy()),
            "episode_length": torch.from_numpy(self._episode_length.copy()),
            "episodes_done": torch.from_numpy(self._episodes_done.copy()),
            "recent_returns": list(self.recent_returns),
            "extra": self._extra_state(),
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Load a :meth:`checkpoint` into this agent (same algorithm, env and sizes).

        With the environments' state in it, the agent continues exactly where the checkpoint
        was taken; without, it starts fresh episodes at its next :meth:`learn` (the counters,
        weights, normaliser and generators continue). A checkpoint whose contents do not fit
        this agent (another network size, or one written by an incompatible version of
        seqpgm) raises :class:`DataError`.
        """
        try:
            self._restore(state)
        except (KeyError, ValueError, RuntimeError, TypeError, AttributeError) as exc:
            if isinstance(exc, DataError):
                raise
            reason = (str(exc).strip().splitlines() or [""])[0][:200]
            raise DataError(
                f"the checkpoint does not fit this {self.algo_name} agent on {self.env_id} "
                f"({type(exc).__name__}: {reason}); it may come from another configuration "
                f"or an incompatible version of seqpgm"
            ) from None

    def _restore(self, state: dict[str, Any]) -> None:
        from seqpgm.rl.envs import set_env_state

        self.net.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.normalizer.load_state_dict(state["normalizer"])
        self.generator.set_state(state["generator"])
        if "predict_generator" in state:
            self.predict_generator.set_state(state["predict_generator"])
        self.unfreeze()
        if state.get("frozen"):
            self.freeze(state["frozen"])
        self.num_timesteps = int(state["num_timesteps"])
        self.num_updates = int(state["num_updates"])
        self._episodes_done = state["episodes_done"].numpy().copy()
        self.recent_returns = [float(r) for r in state["recent_returns"]]
        self._load_extra_state(state["extra"])
        if state["envs"] is not None:
            set_env_state(self.envs, state["envs"])
            self._obs = state["obs"].numpy().copy()
            self._episode_start = state["episode_start"].numpy().copy()
            self._episode_return = state["episode_return"].numpy().copy()
            self._episode_length = state["episode_length"].numpy().copy()
        else:  # the next learn() starts fresh episodes
            self._obs = None
        default_seed = None if state["envs"] is not None else self.seed  # older checkpoints
        self._reset_seed = state.get("reset_seed", default_seed)

    def save(self, path: str | Path) -> Path:
        """Write :meth:`checkpoint` atomically to ``path``."""
        from seqpgm._util.io import atomic_write

        data = self.checkpoint()
        return atomic_write(path, lambda tmp: torch.save(data, tmp))

    @classmethod
    def load(cls, path: str | Path) -> OnPolicyAlgorithm:
        """Rebuild an agent from :meth:`save`'s file (its env is created anew and restored)."""
        state = read_checkpoint(path)
        if cls is not OnPolicyAlgorithm and state["algo"] != cls.algo_name:
            raise DataError(
                f"{path} holds a {state['algo']!r} agent, not {cls.algo_name!r}; load it with "
                f"the matching class"
            )
        from seqpgm.rl.algos import ALGORITHMS

        agent_cls = ALGORITHMS[state["algo"]]
        agent = agent_cls(state["env_id"], state["seed"], state["num_envs"], **state["config"])
        agent.restore(state)
        return agent

    # -- transfer -------------------------------------------------------------------------------
    def switch_task(self, env_id: str) -> OnPolicyAlgorithm:
        """Go on training on another task (thesis §3.2): the networks, optimiser, observation
        normaliser, generators and step counters are kept; the environments are replaced by
        ``env_id``'s, whose observation and action shapes must be this agent's, and every env
        starts a fresh episode there (the episodes in progress are dropped, unlogged; the
        recent returns start again). The new envs are seeded from the run's seed and step
        count, so a resumed run switches exactly as an uninterrupted one. Then
        :meth:`_on_task_switch` (SA: freeze W_S). Returns self.
        """
        from seqpgm.rl.envs import env_state_support, make_env

        seed = _fresh_episode_seed(self.seed, self.num_timesteps, self.num_envs)
        envs = make_env(env_id, seed, self.num_envs)
        shapes = {
            "observation": (
                self.envs.single_observation_space.shape,
                envs.single_observation_space.shape,
            ),
            "action": (self.envs.single_action_space.shape, envs.single_action_space.shape),
        }
        for what, (old, new) in shapes.items():
            if old != new:
                envs.close()
                raise InputError(
                    f"cannot switch from {self.env_id!r} to {env_id!r}: their {what} shapes "
                    f"differ ({old} and {new}); a transfer keeps the networks, so both tasks "
                    "need the same spaces"
                )
        self.envs.close()
        self.envs, self.env_id = envs, env_id
        self.env_state_note = env_state_support(envs)
        self._obs, self._reset_seed = None, seed
        self._episode_start[:] = True
        self._episode_return[:] = 0.0
        self._episode_length[:] = 0
        self.recent_returns = []
        self._on_task_switch()
        return self

    def _on_task_switch(self) -> None:
        """What an algorithm does when :meth:`switch_task` changes its task (nothing here)."""

    def close(self) -> None:
        """Close the environments."""
        self.envs.close()


def _fresh_episode_seed(seed: int, num_timesteps: int, num_envs: int) -> int:
    """Seed of the fresh episodes of an agent restored without its environments' state: a
    function of the run's seed and step count, below the limit of :func:`make_env` seeds."""
    from seqpgm.rl.envs import SEED_LIMIT

    value = np.random.SeedSequence([seed, num_timesteps]).generate_state(1, np.uint64)[0]
    return int(value) % (SEED_LIMIT - num_envs + 1)


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; a missing or corrupt file is a DataError."""
    source = Path(path)
    if not source.is_file():
        raise DataError(f"checkpoint {source} does not exist")
    try:
        state = torch.load(source, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        reason = (str(exc).strip().splitlines() or [""])[0][:200]
        raise DataError(
            f"checkpoint {source} cannot be read ({type(exc).__name__}: {reason})"
        ) from None
    if not isinstance(state, dict) or "format" not in state:
        raise DataError(f"{source} is not a seqpgm agent checkpoint (format {CHECKPOINT_FORMAT})")
    if state["format"] != CHECKPOINT_FORMAT:
        raise DataError(
            f"{source} is a seqpgm agent checkpoint of format {state['format']!r}; this version "
            f"of seqpgm reads format {CHECKPOINT_FORMAT} only (train the agent again, or load "
            f"it with the seqpgm that wrote it)"
        )
    return state
