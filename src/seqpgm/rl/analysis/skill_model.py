"""Skill tools that run a trained agent: activation sequences (thesis fig. 3.3), the skill
context matrix W_S (fig. 3.4) and the perturbation of a skill context vector decoded by the
action policy (figs. 3.5-3.6, after Sabour et al. 2017).

The agent is a run's ``final.pt`` (else its ``checkpoint.pt``). Fresh episodes are run as
:func:`seqpgm.rl.evaluate` runs them: one environment and the agent's ``predict_generator``
seeded with the training seed + ``seed_offset``, skills and actions sampled unless
``deterministic`` (then the most likely skill and the mean action).
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from seqpgm.errors import DataError, InputError

if TYPE_CHECKING:
    from seqpgm.rl.algos import HierarchicalAlgorithm, SkillAction

__all__ = [
    "PERTURBATION_STEPS",
    "STATE_CHOICES",
    "perturb_skill_context",
    "perturbations",
    "skill_context_matrix",
    "skill_sequences",
]

PERTURBATION_STEPS = np.arange(-10, 10)
"""Multiples of the perturbation step added to a context dimension: with the thesis' step
0.01, the 20 values −0.1, −0.09, …, 0.09 of §3.1.3."""

_UNPERTURBED = int(np.flatnonzero(PERTURBATION_STEPS == 0)[0])

STATE_CHOICES = ("active", "all")
"""Which recorded states :func:`perturb_skill_context` decodes on: those where the perturbed
skill was active, or every state of the recorded episodes."""


def perturbations(step: float = 0.01) -> NDArray[np.float64]:
    """The values added to one context dimension: ``PERTURBATION_STEPS · step`` (20 values)."""
    if isinstance(step, bool) or not isinstance(step, int | float) or not np.isfinite(step):
        raise InputError(f"step must be a positive number, got {step!r}")
    if step <= 0:
        raise InputError(f"step must be a positive number, got {step!r}")
    return np.round(PERTURBATION_STEPS * float(step), 12)


@dataclass(frozen=True)
class Recording:
    """Fresh episodes of a trained agent: one row per step.

    ``steps`` has columns ``episode``, ``t``, ``skill`` and ``reward``; ``states`` (steps,
    obs_dim) holds the normalised observations the networks saw (float32).
    """

    steps: pd.DataFrame
    states: NDArray[np.float32]


def load_hierarchical_agent(run_dir: str | os.PathLike[str]) -> HierarchicalAlgorithm:
    """A hierarchical run's trained agent (``final.pt``, else ``checkpoint.pt``).

    Raises
    ------
    InputError
        When ``run_dir`` is not a run of SA or an option baseline (e.g. PPO).
    DataError
        When the run holds no model file, the file cannot be read, or it holds an agent of
        another algorithm than config.json's.
    """
    from seqpgm.rl.algos import HierarchicalAlgorithm, OnPolicyAlgorithm
    from seqpgm.rl.analysis.skills import hierarchical_config
    from seqpgm.rl.training import _latest_agent_file

    config, _ = hierarchical_config(run_dir)
    agent_file = _latest_agent_file(Path(run_dir))
    agent = OnPolicyAlgorithm.load(agent_file)
    if not isinstance(agent, HierarchicalAlgorithm) or agent.algo_name != config["algo"]:
        agent.close()
        raise DataError(
            f"{agent_file} holds a {agent.algo_name} agent, but {run_dir}/config.json says "
            f"{config['algo']}: the run directory is mixed up"
        )
    return agent


def record_episodes(
    agent: HierarchicalAlgorithm,
    episodes: int,
    deterministic: bool = False,
    seed_offset: int = 10_000,
    max_steps: int | None = None,
) -> Recording:
    """Run ``episodes`` fresh episodes with ``agent`` and record skills and states.

    Parameters
    ----------
    agent : HierarchicalAlgorithm
        A trained agent (its ``predict`` state is the skill / option).
    episodes : int
        Episodes to run, ≥ 1.
    deterministic : bool
        The most likely skill and the mean action instead of samples.
    seed_offset : int
        Added to the training seed to seed the environment and ``predict_generator``.
    max_steps : int, optional
        End each episode after this many steps (the thesis plotted 512); None: run each to
        its natural end.
    """
    from seqpgm.rl.envs import make_env
    from seqpgm.rl.training import _check_episodes

    _check_episodes(episodes)
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1
    ):
        raise InputError(f"max_steps must be a positive integer or None, got {max_steps!r}")
    agent.predict_generator.manual_seed(agent.seed + seed_offset)
    env = make_env(agent.env_id, agent.seed + seed_offset, 1)
    columns: dict[str, list[Any]] = {"episode": [], "t": [], "skill": [], "reward": []}
    states: list[NDArray[np.float32]] = []
    try:
        obs, _ = env.reset(seed=agent.seed + seed_offset)
        state, t, episode = None, 0, 0
        while episode < episodes:
            states.append(agent.normalizer.normalize(obs)[0])  # what predict feeds the nets
            action, state = agent.predict(obs, state, deterministic=deterministic)
            obs, reward, terminated, truncated, _ = env.step(action)
            for name, value in zip(
                columns, (episode, t, int(state[0]), float(reward[0])), strict=True
            ):
                columns[name].append(value)
            t += 1
            cut = max_steps is not None and t >= max_steps
            if terminated[0] or truncated[0] or cut:
                if cut and not (terminated[0] or truncated[0]):
                    obs, _ = env.reset()  # the vector env resets itself only at a real end
                episode, t, state = episode + 1, 0, None
    finally:
        env.close()
    return Recording(pd.DataFrame(columns), np.stack(states).astype(np.float32))


def skill_sequences(
    run_dir: str | os.PathLike[str],
    episodes: int = 4,
    deterministic: bool = False,
    seed_offset: int = 10_000,
    max_steps: int | None = None,
) -> pd.DataFrame:
    """Skill activation sequences of a run's trained agent on fresh episodes (fig. 3.3).

    Parameters
    ----------
    run_dir : path-like
        A run of SA or an option baseline with a model file.
    episodes, deterministic, seed_offset, max_steps
        As :func:`record_episodes`.

    Returns
    -------
    pandas.DataFrame
        One row per step: ``episode`` (0 … episodes − 1), ``t``, ``skill`` (the skill or
        option chosen at t) and ``reward``.

    Raises
    ------
    InputError
        When the run is not hierarchical (PPO), or for bad arguments.
    DataError
        When the run has no readable model file.
    """
    agent = load_hierarchical_agent(run_dir)
    try:
        return record_episodes(agent, episodes, deterministic, seed_offset, max_steps).steps
    finally:
        agent.close()


def load_skill_action_agent(run_dir: str | os.PathLike[str]) -> SkillAction:
    """A run's trained SA agent (SA and its variants: those with a skill context matrix).

    Raises
    ------
    InputError
        For a run without skills (PPO), and for an option baseline, whose options are
        separate networks with no context vectors: the message points to what exists for it
        (``option_usage`` / ``--usage``, and the durations).
    DataError
        When the run has no readable model file.
    """
    from seqpgm.rl._registry import resolve_algorithm
    from seqpgm.rl.algos import SkillAction
    from seqpgm.rl.analysis.skills import hierarchical_config

    config, _ = hierarchical_config(run_dir)
    if not issubclass(resolve_algorithm(config["algo"]), SkillAction):
        algo = config["algo"]
        raise InputError(
            f"{run_dir} is a {algo} run: {algo}'s options are separate networks, with no "
            "skill context matrix W_S (only SA's skills are context vectors) — for its "
            f"options see `seqpgm rl skills heatmap {run_dir} --usage --out F.png` (how often "
            f"each is active and terminates) and `seqpgm rl skills duration {run_dir} --out "
            "F.png` (their durations over training)"
        )
    agent = load_hierarchical_agent(run_dir)
    assert isinstance(agent, SkillAction)  # its algo is config.json's, an SA one
    return agent


def skill_context_matrix(run_dir: str | os.PathLike[str]) -> pd.DataFrame:
    """The skill context matrix W_S of a run's trained SA agent (fig. 3.4).

    Returns
    -------
    pandas.DataFrame, shape (M, E)
        Row o is skill o's context vector ô = W_Sᵀ o (index ``skill``, columns ``dim``
        0 … E − 1). The learned start context (the ô_{t−1} of an episode's first step) is not
        a skill and is left out.

    Raises
    ------
    InputError, DataError
        As :func:`load_skill_action_agent`.
    """
    agent = load_skill_action_agent(run_dir)
    try:
        values = agent.net.skills.detach().double().numpy().copy()
    finally:
        agent.close()
    return pd.DataFrame(
        values,
        index=pd.Index(range(values.shape[0]), name="skill"),
        columns=pd.Index(range(values.shape[1]), name="dim"),
    )


def perturb_skill_context(
    run_dir: str | os.PathLike[str],
    skill: int,
    dims: list[int],
    step: float = 0.01,
    states: str = "active",
    episodes: int = 4,
    deterministic: bool = False,
    seed_offset: int = 10_000,
) -> pd.DataFrame:
    """Decode perturbed copies of one skill's context vector into primary actions
    (figs. 3.5-3.6).

    For each dimension d in ``dims`` and each value δ of :func:`perturbations` (−0.1 … 0.09
    with the thesis' step), skill ``skill``'s context vector gets δ added to dimension d, the
    other dimensions and skills unchanged, and the agent's own action decoder
    P(a_t | s_t, ô_t) (``net.action_of`` with the perturbed matrix) gives its mean action on
    every chosen state.

    Parameters
    ----------
    run_dir : path-like
        A run of SA (or a variant with W_S) with a model file.
    skill : int
        The skill whose context vector is perturbed, 0 … M − 1.
    dims : list of int
        Context dimensions to perturb, one at a time, each in 0 … E − 1.
    step : float
        The perturbation step (thesis: 0.01).
    states : {"active", "all"}
        The states decoded on: from ``episodes`` fresh episodes of the trained agent, those
        where it chose ``skill`` ("active"), or all of them.
    episodes, deterministic, seed_offset
        How the states are recorded (as :func:`record_episodes`).

    Returns
    -------
    pandas.DataFrame
        One row per (dim, perturbation, action dimension): ``skill``, ``dim``,
        ``perturbation`` (δ), ``context_value`` (the perturbed entry, W_S[skill, dim] + δ),
        ``action_dim``, ``action_name`` (the MuJoCo actuator, else ``action i``),
        ``mean_action`` and ``std_action`` (mean and std over the states of the decoder's
        Gaussian mean, before clipping to the action bounds), ``change`` (the mean over the
        states of that action minus the unperturbed one, δ = 0) and ``states`` (how many).

    Raises
    ------
    InputError
        For a run without W_S (PPO, option baselines), a ``skill`` or dimension out of
        range, an empty or repeated ``dims``, a bad ``step`` or ``states``, or when
        ``states="active"`` and the agent never chose ``skill`` in the recorded episodes.
    DataError
        When the run has no readable model file.
    """
    import torch

    deltas = perturbations(step)
    if states not in STATE_CHOICES:
        raise InputError(f"states must be one of {', '.join(STATE_CHOICES)}, got {states!r}")
    agent = load_skill_action_agent(run_dir)
    try:
        num_skills, embed_dim = agent.net.skills.shape
        _check_index("skill", skill, num_skills, "skills")
        dims = list(dims)
        if not dims:
            raise InputError("dims is empty: give at least one context dimension to perturb")
        for dim in dims:
            _check_index("dim", dim, embed_dim, "context dimensions")
        if len(set(dims)) < len(dims):
            raise InputError(f"dims repeats a dimension: {dims}")
        recording = record_episodes(agent, episodes, deterministic, seed_offset)
        names = action_names(agent.env_id, agent.action_dim)
        chosen = recording.steps["skill"].to_numpy() == skill
        if states == "active" and not chosen.any():
            used = sorted(set(recording.steps["skill"]))
            raise InputError(
                f"the agent never chose skill {skill} in {episodes} fresh episodes "
                f"({len(chosen)} steps; it chose {used}); decode on all their states "
                "(states='all', --states all) or record more episodes"
            )
        obs = torch.from_numpy(recording.states[chosen] if states == "active" else recording.states)
        decoded = _decode(agent, obs, skill, dims, deltas)  # (dims, deltas, states, actions)
    finally:
        agent.close()
    base = agent.net.skills[skill].detach().double().numpy()
    n_dims, n_deltas, n_states, n_actions = decoded.shape
    shape = (n_dims, n_deltas, n_actions)
    dim_of = np.broadcast_to(np.asarray(dims)[:, None, None], shape)
    delta_of = np.broadcast_to(deltas[None, :, None], shape)
    action_of = np.broadcast_to(np.arange(n_actions)[None, None, :], shape)
    return pd.DataFrame(
        {
            "skill": skill,
            "dim": dim_of.ravel(),
            "perturbation": delta_of.ravel(),
            "context_value": (base[dim_of] + delta_of).ravel(),
            "action_dim": action_of.ravel(),
            "action_name": np.asarray(names)[action_of.ravel()],
            "mean_action": decoded.mean(axis=2).ravel(),
            # δ = 0 is PERTURBATION_STEPS' entry 10: the unperturbed context
            "change": (decoded - decoded[:, [_UNPERTURBED]]).mean(axis=2).ravel(),
            "std_action": decoded.std(axis=2).ravel(),
            "states": n_states,
        }
    )


def _check_index(name: str, value: int, size: int, what: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InputError(f"{name} must be an integer, got {value!r}")
    if not 0 <= value < size:
        raise InputError(
            f"{name} {value} is out of range: the agent has {size} {what}, 0 … {size - 1}"
        )


def _decode(
    agent: SkillAction, obs: Any, skill: int, dims: list[int], deltas: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The decoder's mean action for each perturbed context: shape (dims, deltas, states,
    action_dim).

    A copy of the agent's network has the one entry W_S[skill, dim] set to its value + δ,
    then its own ``action_of`` decodes; the agent's network is never changed.
    """
    import torch

    net = copy.deepcopy(agent.net)
    contexts = net.contexts  # rows 0 … M − 1 are W_S
    skills = torch.full((obs.shape[0],), skill, dtype=torch.long)
    out = np.empty((len(dims), deltas.size, obs.shape[0], agent.action_dim))
    with torch.no_grad():
        original = contexts[skill].clone()
        for i, dim in enumerate(dims):
            for j, delta in enumerate(deltas):
                contexts[skill] = original
                contexts[skill, dim] = original[dim] + float(delta)
                mean, _ = net.action_of(obs, skills)
                out[i, j] = mean.double().numpy()
        contexts[skill] = original
    return out


def action_names(env_id: str, action_dim: int) -> list[str]:
    """The actuator names of a gymnasium MuJoCo task (e.g. HalfCheetah's ``bthigh`` …
    ``ffoot``), else ``action 0`` … ``action n − 1``."""
    generic = [f"action {i}" for i in range(action_dim)]
    if env_id.startswith("dmc:"):
        return generic
    import gymnasium as gym
    from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

    env = gym.make(env_id)
    try:
        task = env.unwrapped
        if not isinstance(task, MujocoEnv) or task.model.nu != action_dim:
            return generic
        return [task.model.actuator(i).name or generic[i] for i in range(action_dim)]
    finally:
        env.close()
