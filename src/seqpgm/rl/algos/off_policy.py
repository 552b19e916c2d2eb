"""The shared off-policy loop: a replay buffer, target networks, one gradient step per env step.

An algorithm subclasses :class:`OffPolicyAlgorithm` and supplies its networks (:meth:`_build`),
which of them have Polyak-averaged target copies (:meth:`_target_names`), what a transition
stores beyond (obs, action, reward, next obs, bootstrap) (:meth:`_replay_fields`), how it acts
(:meth:`_act`, :meth:`_predict`) and its loss on a sampled batch (:meth:`_loss`). The loop
here collects one vector-env step at a time, adds it to the buffer, and after
``learning_starts`` steps takes ``gradient_steps`` gradient steps on uniform minibatches, each
followed by the Polyak update of the targets (Stable-Baselines3's ``OffPolicyAlgorithm`` with
``train_freq = 1``). Before ``learning_starts`` steps the actions are uniform on the action
space, as Stable-Baselines3.

Conventions, as Stable-Baselines3's SAC: observations are not normalised; the policy acts in
[−1, 1]ᴬ and its actions are mapped affinely onto the action space's bounds (the buffer keeps
the [−1, 1] ones); no gradient clipping by default. Time-limit ends are bootstrapped as
everywhere in the project: a truncated transition stores the episode's final observation as
its next observation and a bootstrap flag of 1 (``time_limit = "terminal"``: 0, as a
termination).

Every loss of one gradient step is computed at the same parameters and the step is one fused
Adam step on the agent's flat parameter buffer (:class:`~seqpgm.rl.algos._params.FlatParameters`):
the losses touch disjoint parameters (an actor's loss reads the critics with their weights
detached), so this is the same as one Adam per network, as the SAC paper's simultaneous
updates; Stable-Baselines3 instead steps the critics before it evaluates the actor's loss.

Determinism: as the on-policy core, ``torch.manual_seed(seed)`` initialises the networks and
every later draw of training (exploration, minibatch indices, the actions the losses sample)
comes from one ``torch.Generator`` (``generator``), drawn step by step in a fixed order, so
``learn(a)`` then ``learn(b, reset_num_timesteps=False)`` is bit-identical to ``learn(a + b)``
for any ``a``. The checkpoint holds the replay buffer, the target networks and, where it can
be captured, the environments' state.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm._util.threads import torch_threads
from seqpgm.errors import DataError, InputError
from seqpgm.rl.algos._params import FlatParameters
from seqpgm.rl.algos.base import (
    CHECKPOINT_FORMAT,
    PREDICT_SEED_OFFSET,
    RolloutLogger,
    _fresh_episode_seed,
    read_checkpoint,
)
from seqpgm.rl.algos.off_policy_config import OffPolicyConfig
from seqpgm.rl.algos.replay_buffer import ReplayBuffer

__all__ = ["OffPolicyAlgorithm", "OffPolicyConfig", "ReplayBuffer"]

ITERATION_STATS = (
    "rollout_steps",
    "steps_per_second",
    "rollout_seconds",
    "update_seconds",
    "gradient_steps",
)
"""What every logged iteration of :meth:`OffPolicyAlgorithm.learn` reports; the algorithm's
loss statistics (means over the iteration's gradient steps) follow."""


class _Targets(torch.nn.Module):
    """Polyak-averaged copies of some of the trained network's modules and parameters."""

    def __init__(self, net: torch.nn.Module, names: tuple[str, ...]) -> None:
        super().__init__()
        self.pairs: list[tuple[torch.Tensor, torch.nn.Parameter]] = []
        for name in names:
            online = getattr(net, name)
            setattr(self, name, copy.deepcopy(online))
        self.requires_grad_(False)
        for name in names:
            online, target = getattr(net, name), getattr(self, name)
            if isinstance(online, torch.nn.Module):
                self.pairs += list(zip(target.parameters(), online.parameters(), strict=True))
            else:
                self.pairs.append((target, online))

    @torch.no_grad()
    def polyak(self, tau: float) -> None:
        """θ' ← (1 − τ) θ' + τ θ for every copy (eq. S.9)."""
        for target, online in self.pairs:
            target.lerp_(online.detach(), tau)


Callback = Callable[["OffPolicyAlgorithm", dict[str, float]], bool | None]


class OffPolicyAlgorithm:
    """Base class of the soft actor-critics (:class:`~seqpgm.rl.algos.sac.SAC`,
    :class:`~seqpgm.rl.algos.sa_sac.SkillActionSAC`).

    Parameters
    ----------
    env : str
        A gymnasium id with a bounded Box action space, or ``dmc:domain/task``.
    seed : int
        Seeds the networks, the generators and the environments (sub-env i: seed + i).
    num_envs : int
        Parallel environments; each vector step adds ``num_envs`` transitions.
    **hparams
        Fields of the algorithm's config class (:class:`OffPolicyConfig`).

    Attributes
    ----------
    num_timesteps, num_updates : int
        Environment steps (all envs) and logged iterations so far.
    num_gradient_steps : int
        Gradient steps so far.
    replay : ReplayBuffer
    target : torch.nn.Module
        The Polyak-averaged copies of :meth:`_target_names`.
    generator, predict_generator : torch.Generator
        Every draw of training; the draws of :meth:`predict` (seeded with ``seed + 2**32``).
    recent_returns : list of float
        Returns of the last (up to) 20 finished training episodes.
    """

    config_class: ClassVar[type[OffPolicyConfig]] = OffPolicyConfig
    algo_name: ClassVar[str] = "off-policy"
    update_stats: ClassVar[tuple[str, ...]] = ()
    """The loss statistics :meth:`_loss` returns, in progress.csv's column order."""
    config: OffPolicyConfig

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
        self._set_action_bounds()
        self.obs_dim = int(np.prod(self.envs.single_observation_space.shape))
        self.action_dim = int(np.prod(self.envs.single_action_space.shape))
        torch.manual_seed(self.seed)
        # built and trained with the run's thread count (the initialisation depends on it);
        # the caller's count is restored after each
        with torch_threads(self.config.num_threads):
            self.net = self._build()
        self.target = _Targets(self.net, self._target_names())  # before the flattening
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
        fields = {
            "obs": ((self.obs_dim,), np.float32),
            "action": ((self.action_dim,), np.float32),
            "reward": ((), np.float32),
            "next_obs": ((self.obs_dim,), np.float32),
            "bootstrap": ((), np.float32),
            **self._replay_fields(),
        }
        self.replay = ReplayBuffer(self.config.buffer_size, fields)
        self.num_timesteps = 0
        self.num_updates = 0
        self.num_gradient_steps = 0
        self._obs: NDArray[np.float64] | None = None
        self._reset_seed: int | None = self.seed
        self._episode_start = np.ones(num_envs, dtype=bool)
        self._episode_return = np.zeros(num_envs)
        self._episode_length = np.zeros(num_envs, dtype=np.int64)
        self._episodes_done = np.zeros(num_envs, dtype=np.int64)
        self.recent_returns: list[float] = []
        self._logger: RolloutLogger | None = None

    def _set_action_bounds(self) -> None:
        space = self.envs.single_action_space
        low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            self.envs.close()
            raise InputError(
                f"{self.env_id}: a soft actor-critic squashes its actions into the action "
                f"space's bounds, which must be finite (got low {low}, high {high})"
            )
        self._action_low, self._action_scale = low, (high - low) / 2.0

    @classmethod
    def progress_stats(cls) -> tuple[str, ...]:
        """The columns progress.csv gives an iteration's statistics."""
        return (*ITERATION_STATS, *cls.update_stats)

    @property
    def target_entropy(self) -> float:
        """H̄ of the action policy: ``config.target_entropy``, or −dim(A) (SAC's heuristic)."""
        given = self.config.target_entropy
        return -float(self.action_dim) if given is None else float(given)

    # -- hooks for subclasses -------------------------------------------------------------------
    def _build(self) -> torch.nn.Module:
        raise NotImplementedError  # pragma: no cover - abstract

    def _target_names(self) -> tuple[str, ...]:
        """Attributes of the net (modules or parameters) that get target copies."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _replay_fields(self) -> dict[str, tuple[tuple[int, ...], type[np.generic]]]:
        """Fields a transition stores besides obs, action, reward, next_obs and bootstrap."""
        return {}

    def _act(
        self, obs: torch.Tensor, explore: bool
    ) -> tuple[NDArray[np.float32], dict[str, NDArray]]:
        """Actions in [−1, 1]ᴬ (N, A) for observations (N, D), and this step's extra replay
        fields; ``explore``: before ``learning_starts``, uniform actions. Every draw from
        :attr:`generator`."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The scalar loss of one gradient step on a sampled batch, and its
        :attr:`update_stats` (S,)."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _predict(
        self,
        obs: torch.Tensor,
        state: Any,
        episode_start: NDArray[np.bool_] | None,
        det: bool,
        det_skills: bool,
    ) -> tuple[torch.Tensor, Any]:
        """Actions in [−1, 1]ᴬ (B, A) and the state to pass back, from ``predict_generator``:
        mean actions where ``det``, the most likely skills where ``det_skills``."""
        raise NotImplementedError  # pragma: no cover - abstract

    def _on_episode_start(self, env_index: NDArray[np.int64]) -> None:
        """Reset per-episode agent state (the previous skill) of these envs."""

    def _after_iteration(self, logger: RolloutLogger | None) -> None:
        """Runs at the end of every logged iteration (SA-SAC writes its skills.csv rows)."""

    def _extra_parameter_groups(self, groups: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Names for parts of parameters that :meth:`freeze` accepts."""
        return {}

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    def _on_task_switch(self) -> None:
        """What an algorithm does when :meth:`switch_task` changes its task."""

    # -- the loop -------------------------------------------------------------------------------
    def learn(
        self,
        total_timesteps: int,
        callback: Callback | None = None,
        logger: RolloutLogger | None = None,
        reset_num_timesteps: bool = True,
    ) -> OffPolicyAlgorithm:
        """Train for ``total_timesteps`` environment steps (all envs).

        Parameters
        ----------
        total_timesteps : int
            Steps to take, ≥ 1 (rounded up to a multiple of ``num_envs``).
        callback : callable, optional
            ``callback(agent, stats)`` after every iteration of ``log_every`` vector steps;
            returning False stops.
        logger : RolloutLogger, optional
            Receives episodes, iteration statistics and (SA-SAC) skills.
        reset_num_timesteps : bool
            True: the step count starts again from 0 with fresh episodes (the replay buffer
            is kept, as Stable-Baselines3). False: continue where the last ``learn`` stopped;
            ``learn(a)`` then ``learn(b, False)`` is bit-identical to ``learn(a + b)``.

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
        if reset_num_timesteps:
            self.num_timesteps = 0
            self.recent_returns = []
            self._episodes_done[:] = 0
            self._obs = None
        target = self.num_timesteps + int(total_timesteps)
        if self._obs is None:
            self._start_episodes()
        self._logger = logger
        with torch_threads(self.config.num_threads):
            while self.num_timesteps < target:
                remaining = -(-(target - self.num_timesteps) // self.num_envs)
                stats = self._iterate(min(self.config.log_every, remaining), logger)
                self.num_updates += 1
                if logger is not None:
                    logger.update(self.num_timesteps, stats)
                if callback is not None and callback(self, stats) is False:
                    break
        return self

    def _start_episodes(self) -> None:
        self._obs, _ = self.envs.reset(seed=self._reset_seed)
        self._reset_seed = None
        self._episode_start = np.ones(self.num_envs, dtype=bool)
        self._episode_return = np.zeros(self.num_envs)
        self._episode_length = np.zeros(self.num_envs, dtype=np.int64)

    def _iterate(self, length: int, logger: RolloutLogger | None) -> dict[str, float]:
        """``length`` vector steps, each followed by its gradient steps; the statistics."""
        c = self.config
        n = self.num_envs
        bootstrap_cuts = c.time_limit == "bootstrap"
        sums = torch.zeros(len(self.update_stats), dtype=torch.float64)
        steps = 0
        acting = training = 0.0
        assert self._obs is not None
        for _ in range(length):
            started = time.perf_counter()
            starting = np.flatnonzero(self._episode_start)
            if starting.size:
                self._on_episode_start(starting)
            obs = self._obs_array(self._obs)
            with torch.no_grad():
                action, fields = self._act(
                    torch.from_numpy(obs), explore=self.num_timesteps < c.learning_starts
                )
            env_action = self._action_low + (action.astype(np.float64) + 1.0) * self._action_scale
            shape = (n, *self.envs.single_action_space.shape)
            next_raw, reward, terminated, truncated, infos = self.envs.step(
                env_action.reshape(shape)
            )
            done = np.logical_or(terminated, truncated)
            next_obs = self._obs_array(next_raw)
            for i in np.flatnonzero(done):  # SAME_STEP autoreset: the episode's last obs
                next_obs[i] = np.asarray(infos["final_obs"][i], np.float32).reshape(-1)
            ended = terminated if bootstrap_cuts else done
            self.replay.add(
                {
                    "obs": obs,
                    "action": action,
                    "reward": np.asarray(reward, np.float32),
                    "next_obs": next_obs,
                    "bootstrap": 1.0 - np.asarray(ended, np.float32),
                    **fields,
                }
            )
            self.num_timesteps += n
            self._track_episodes(np.asarray(reward, np.float64), done, logger)
            self._episode_start = done
            self._obs = next_raw
            stepped = time.perf_counter()
            acting += stepped - started
            if self.num_timesteps > c.learning_starts:
                for _ in range(c.gradient_steps):
                    sums += self._gradient_step()
                    steps += 1
                training += time.perf_counter() - stepped
        self._after_iteration(logger)
        stats: dict[str, float] = {
            "rollout_steps": float(length * n),
            "steps_per_second": length * n / max(acting + training, 1e-12),
            "rollout_seconds": acting,
            "update_seconds": training,
            "gradient_steps": float(steps),
        }
        if steps:  # columns stay blank in iterations before the first gradient step
            stats.update(zip(self.update_stats, (sums / steps).tolist(), strict=True))
        return stats

    def _obs_array(self, obs: NDArray[np.floating]) -> NDArray[np.float32]:
        return np.asarray(obs, dtype=np.float32).reshape(obs.shape[0], -1)

    def _gradient_step(self) -> torch.Tensor:
        """One minibatch, one fused Adam step on every loss, one Polyak update; the stats."""
        batch = self.replay.sample(self.config.batch_size, self.generator)
        loss, stats = self._loss(batch)
        self._params.grads.zero_()
        loss.backward()
        max_norm = self.config.max_grad_norm
        self._params.clip_and_step(self.optimizer, math.inf if max_norm is None else max_norm)
        self.target.polyak(self.config.tau)
        self.num_gradient_steps += 1
        return stats.detach().double()

    def _track_episodes(
        self, reward: NDArray[np.float64], done: NDArray[np.bool_], logger: RolloutLogger | None
    ) -> None:
        self._episode_return += reward
        self._episode_length += 1
        for i in np.flatnonzero(done):
            ret, length = float(self._episode_return[i]), int(self._episode_length[i])
            self.recent_returns = [*self.recent_returns, ret][-20:]
            if logger is not None:
                logger.episode(self.num_timesteps, int(i), ret, length)
            self._episodes_done[i] += 1
        self._episode_return[done] = 0.0
        self._episode_length[done] = 0

    # -- frozen parameters ----------------------------------------------------------------------
    def freeze(self, names: str | Iterable[str]) -> OffPolicyAlgorithm:
        """Keep these parameters (names of ``net.named_parameters()``, module prefixes, or the
        algorithm's named parts, e.g. SA-SAC's ``"skills"``) exactly as they are through later
        gradient steps; their target copies still average towards them. Returns self."""
        self._params.freeze(names, self.algo_name)
        return self

    def unfreeze(self, names: str | Iterable[str] | None = None) -> OffPolicyAlgorithm:
        """Train these frozen names again (all when None). Returns self."""
        self._params.unfreeze(names, self.algo_name)
        return self

    @property
    def frozen(self) -> tuple[str, ...]:
        """Names passed to :meth:`freeze` and not released since."""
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
        """Actions for raw observations, as :meth:`OnPolicyAlgorithm.predict
        <seqpgm.rl.algos.base.OnPolicyAlgorithm.predict>`.

        Parameters
        ----------
        obs : ndarray, shape (obs_dim,) or (B, obs_dim)
        state : the previous skill for SA-SAC (None at an episode's first step); unused by SAC.
        episode_start : ndarray of bool, shape (B,), optional
        deterministic : bool
            tanh of the Gaussian's mean (and the most likely skill) instead of a draw from
            ``predict_generator``.
        deterministic_skills : bool, optional
            For SA-SAC, whether the skill is the most likely one; None: as ``deterministic``.

        Returns
        -------
        action : ndarray, shape (action_dim,) or (B, action_dim), within the action bounds
        state : to pass with the next observation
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
        batch = array.reshape(1 if single else array.shape[0], -1).astype(np.float32)
        with torch.no_grad():
            likely_skills = deterministic if deterministic_skills is None else deterministic_skills
            action, state = self._predict(
                torch.from_numpy(batch), state, episode_start, deterministic, likely_skills
            )
        space = self.envs.single_action_space
        scaled = self._action_low + (action.numpy().astype(np.float64) + 1.0) * self._action_scale
        result = np.clip(scaled.reshape(batch.shape[0], *space.shape), space.low, space.high)
        return (result[0] if single else result), state

    # -- saving ---------------------------------------------------------------------------------
    @property
    def exact_env_state(self) -> bool:
        """Whether :meth:`checkpoint` captures the environments' exact state."""
        return self.env_state_note is None

    def checkpoint(self) -> dict[str, Any]:
        """The agent's whole state, replay buffer and target networks included; loads with
        ``torch.load(..., weights_only=True)``; :meth:`restore` continues bit-identically
        where :attr:`exact_env_state` (as the on-policy core's checkpoint)."""
        from seqpgm.rl.envs import get_env_state

        capture = self.exact_env_state and self._obs is not None
        if self._obs is None or capture:
            reset_seed = self._reset_seed
        else:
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
            "generator": self.generator.get_state(),
            "predict_generator": self.predict_generator.get_state(),
            "exact_env_state": self.exact_env_state,
            "envs": get_env_state(self.envs) if capture else None,
            "obs": torch.from_numpy(np.asarray(self._obs).copy()) if capture else None,
            "reset_seed": reset_seed,
            "num_timesteps": self.num_timesteps,
            "num_updates": self.num_updates,
            "frozen": list(self.frozen),
            "episode_start": torch.from_numpy(self._episode_start.copy()),
            "episode_return": torch.from_numpy(self._episode_return.copy()),
            "episode_length": torch.from_numpy(self._episode_length.copy()),
            "episodes_done": torch.from_numpy(self._episodes_done.copy()),
            "recent_returns": list(self.recent_returns),
            "extra": {
                "target": self.target.state_dict(),
                "replay": self.replay.state_dict(),
                "num_gradient_steps": self.num_gradient_steps,
                **self._extra_state(),
            },
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Load a :meth:`checkpoint` into this agent (same algorithm, env and sizes); one
        that does not fit raises :class:`DataError`."""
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
        self.generator.set_state(state["generator"])
        self.predict_generator.set_state(state["predict_generator"])
        self.unfreeze()
        if state.get("frozen"):
            self.freeze(state["frozen"])
        self.num_timesteps = int(state["num_timesteps"])
        self.num_updates = int(state["num_updates"])
        self._episodes_done = state["episodes_done"].numpy().copy()
        self.recent_returns = [float(r) for r in state["recent_returns"]]
        extra = state["extra"]
        self.target.load_state_dict(extra["target"])
        self.replay.load_state_dict(extra["replay"])
        self.num_gradient_steps = int(extra["num_gradient_steps"])
        self._load_extra_state(extra)
        if state["envs"] is not None:
            set_env_state(self.envs, state["envs"])
            self._obs = state["obs"].numpy().copy()
            self._episode_start = state["episode_start"].numpy().copy()
            self._episode_return = state["episode_return"].numpy().copy()
            self._episode_length = state["episode_length"].numpy().copy()
        else:
            self._obs = None
        self._reset_seed = state.get("reset_seed")

    def save(self, path: str | Path) -> Path:
        """Write :meth:`checkpoint` atomically to ``path``."""
        from seqpgm._util.io import atomic_write

        data = self.checkpoint()
        return atomic_write(path, lambda tmp: torch.save(data, tmp))

    @classmethod
    def load(cls, path: str | Path) -> OffPolicyAlgorithm:
        """Rebuild an agent from :meth:`save`'s file (its env is created anew and restored)."""
        from seqpgm.rl.algos import ALGORITHMS

        state = read_checkpoint(path)
        if cls is not OffPolicyAlgorithm and state["algo"] != cls.algo_name:
            raise DataError(
                f"{path} holds a {state['algo']!r} agent, not {cls.algo_name!r}; load it with "
                f"the matching class"
            )
        agent_cls = ALGORITHMS[state["algo"]]
        agent = agent_cls(state["env_id"], state["seed"], state["num_envs"], **state["config"])
        agent.restore(state)
        return agent  # type: ignore[return-value]

    # -- transfer -------------------------------------------------------------------------------
    def switch_task(self, env_id: str) -> OffPolicyAlgorithm:
        """Go on training on another task of the same observation and action shapes (thesis
        §3.2), as the on-policy core's ``switch_task``; the replay buffer is emptied, since
        its rewards are the old task's. Then :meth:`_on_task_switch` (SA-SAC: freeze W_S).
        Returns self."""
        from seqpgm.rl.envs import env_state_support, make_env

        seed = _fresh_episode_seed(self.seed, self.num_timesteps, self.num_envs)
        envs = make_env(env_id, seed, self.num_envs)
        for what, old, new in (
            ("observation", self.envs.single_observation_space, envs.single_observation_space),
            ("action", self.envs.single_action_space, envs.single_action_space),
        ):
            if old.shape != new.shape:
                envs.close()
                raise InputError(
                    f"cannot switch from {self.env_id!r} to {env_id!r}: their {what} shapes "
                    f"differ ({old.shape} and {new.shape}); a transfer keeps the networks, so "
                    "both tasks need the same spaces"
                )
        self.envs.close()
        self.envs, self.env_id = envs, env_id
        self.env_state_note = env_state_support(envs)
        self._set_action_bounds()
        self._obs, self._reset_seed = None, seed
        self._episode_start[:] = True
        self._episode_return[:] = 0.0
        self._episode_length[:] = 0
        self.recent_returns = []
        self.replay.clear()
        self._on_task_switch()
        return self

    def close(self) -> None:
        """Close the environments."""
        self.envs.close()
