"""Exact state of the vector envs of :func:`~seqpgm.rl.envs.make_env`, for bit-identical resume.

Possible for gymnasium MuJoCo envs and dm_control tasks, whose whole state seqpgm knows how to
capture (:func:`env_state_support` says which; other tasks train, save and resume with fresh
episodes). Every sub-env is wrapped in :class:`StateWrapper`, which captures and loads its
state inside the process that owns it (an async worker or this one).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import VectorEnv, VectorWrapper
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

from seqpgm.errors import InputError
from seqpgm.rl.envs._wrappers import ClipAction
from seqpgm.rl.envs.dmc import DMC_PREFIX, DMCEnv

__all__ = ["TAG", "StateWrapper", "env_state_support", "get_env_state", "set_env_state"]

TAG = "seqpgm"
"""Key of make_env's record in a vector env's metadata."""
_STATE_FORMAT = 1

# --------------------------------------------------------------------------------------------
# Exact state of one sub-env
# --------------------------------------------------------------------------------------------

# Wrappers whose whole state is these attributes. Exact types only: a subclass may keep more.
# PassiveEnvChecker keeps flags and the first observations only to warn during the first calls;
# its results never depend on them, so after a restore its checks simply count as done.
_WRAPPER_FIELDS: dict[type, tuple[str, ...]] = {
    TimeLimit: ("_elapsed_steps",),
    OrderEnforcing: ("_has_reset",),
    PassiveEnvChecker: (),
    ClipAction: (),
}
# Holds pointers to plugin instances; plugin state itself travels in mjSTATE_PLUGIN.
_POINTER_FIELDS = frozenset({"plugin_data"})
# Model fields never compared or saved: textures are only drawn, never simulated, and dm_control
# models carry ~12 MB of them (skybox), which would cost a copy per env and milliseconds a save.
_VISUAL_MODEL_PREFIX = "tex_"
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "SFC64", "Philox", "MT19937")


class _StateMismatchError(Exception):
    """A saved state does not fit a sub-env (raised in the worker, reported by the main process)."""


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise _StateMismatchError(message)


def _require_type(value: Any, kind: type, where: str) -> None:
    # Exact types: a bool is not an int here, and a float is not an int.
    _require(type(value) is kind, f"{where} must be a {kind.__name__}, got {type(value).__name__}")


def _require_keys(value: Any, keys: set[str], where: str, optional: set[str] = frozenset()) -> None:
    _require(isinstance(value, dict), f"{where} must be a dict, got {type(value).__name__}")
    missing, extra = keys - value.keys(), value.keys() - keys - optional
    _require(not missing, f"{where} lacks {sorted(missing)}")
    _require(not extra, f"{where} has unexpected keys {sorted(extra)}")


def _require_array_like(value: Any, like: np.ndarray, where: str) -> None:
    _require(isinstance(value, np.ndarray), f"{where} must be an array")
    _require(
        value.shape == like.shape and value.dtype == like.dtype,
        f"{where} has shape {value.shape} and dtype {value.dtype}, these envs need "
        f"{like.shape} and {like.dtype}",
    )


def _wrapper_chain(env: gym.Env) -> tuple[list[gym.Wrapper], gym.Env]:
    chain = []
    while isinstance(env, gym.Wrapper):
        chain.append(env)
        env = env.env
    return chain, env


def _state_support(env: gym.Env) -> str | None:
    """None when the exact state of ``env`` can be captured, else why not."""
    chain, base = _wrapper_chain(env)
    for wrapper in chain:
        if type(wrapper) not in _WRAPPER_FIELDS:
            return f"its wrapper {type(wrapper).__name__} keeps state that seqpgm cannot capture"
    if isinstance(base, DMCEnv):
        return None
    try:
        from gymnasium.envs.mujoco import MujocoEnv
    except ImportError:  # pragma: no cover - gymnasium[mujoco] is part of the rl extra
        MujocoEnv = None
    if MujocoEnv is not None and isinstance(base, MujocoEnv):
        return None
    return f"{type(base).__name__} is neither a gymnasium MuJoCo env nor a {DMC_PREFIX} task"


def _simple_attrs(obj: Any) -> dict[str, Any]:
    """The instance attributes of ``obj`` that are numbers, strings or arrays (copied).

    Tasks keep per-episode values this way (e.g. a goal or a target height); objects, spaces
    and random generators are left to dedicated code. NumPy scalars become 0-d arrays.
    """
    attrs: dict[str, Any] = {}
    for name, value in vars(obj).items():
        if name.startswith("_np_random"):
            continue  # gymnasium's generator and seed, handled with presence semantics
        if type(value) in (bool, int, float, str):
            attrs[name] = value
        elif isinstance(value, np.ndarray | np.generic) and value.dtype.kind in "biuf":
            attrs[name] = np.array(value, copy=True)
    return attrs


def _check_simple_attrs(obj: Any, saved: Any, where: str) -> Callable[[], None]:
    _require(isinstance(saved, dict), f"{where} must be a dict")
    for name, value in saved.items():
        at = f"{where}.{name}"
        _require(isinstance(name, str) and name.isidentifier(), f"{where} has a bad name {name!r}")
        # Only instance attributes (or ones the target has not created yet, e.g. before its
        # first reset); never methods, properties or class attributes.
        _require(name in vars(obj) or not hasattr(obj, name), f"{at} is not an instance attribute")
        current = vars(obj).get(name)
        if isinstance(current, np.ndarray | np.generic):
            _require_array_like(value, np.asarray(current), at)
        elif current is not None:
            _require_type(value, type(current), at)
        else:
            ok = type(value) in (bool, int, float, str) or isinstance(value, np.ndarray)
            _require(ok, f"{at} must be a number, str or array")

    def apply() -> None:
        for name, value in saved.items():
            current = vars(obj).get(name)
            if isinstance(current, np.generic):
                setattr(obj, name, value[()])
            elif isinstance(current, np.ndarray) and current.flags.writeable:
                current[...] = value  # in place: other objects may share this array
            elif isinstance(value, np.ndarray):
                setattr(obj, name, value.copy())
            else:
                setattr(obj, name, value)

    return apply


def _rng_state(generator: np.random.Generator | None) -> dict[str, Any] | None:
    return None if generator is None else generator.bit_generator.state


def _rng_from_state(state: Any, where: str) -> np.random.Generator:
    _require(isinstance(state, dict), f"{where} must be a dict")
    name = state.get("bit_generator")
    _require(name in _BIT_GENERATORS, f"{where}.bit_generator must be one of {_BIT_GENERATORS}")
    bit_generator = getattr(np.random, name)()
    try:
        bit_generator.state = state
    except (TypeError, ValueError, KeyError) as exc:
        raise _StateMismatchError(f"{where} is not a {name} state: {exc}") from None
    return np.random.Generator(bit_generator)


class _MjSnapshot:
    """All of a MuJoCo (model, data) pair that the next step can depend on.

    * ``mj_getState`` with ``mjSTATE_INTEGRATION``: time, qpos, qvel, act, history, warm-start
      accelerations, controls, applied forces, mocap, user data, plugin state, ...
    * every model-sized array of mjData. Derived quantities are not all recomputed before a
      task reads them: after ``mj_step`` e.g. ``xpos`` still describes the position before the
      last sub-step, and Ant / Humanoid / Reacher read it as "position before" in their next
      step. The variable-size arena (contacts, constraint rows) is rebuilt by every step.
    * the sleep counters and lazy-evaluation flags of mjData (scalars);
    * the model arrays that differ from the model as it was when this snapshot was made, which
      must be before the first reset (dm_control tasks move targets by editing the model, e.g.
      reacher and fish), textures aside, and all of ``model.opt``.

    ``resync`` (dm_control): dm_control's legacy stepping ends each step with ``mj_step1`` and
    starts the next with ``mj_step2``, which uses the arena of that ``mj_step1``; so after a
    restore ``mj_step1`` runs once more, recomputing exactly what it computed before.
    """

    def __init__(self, model: Any, data: Any, resync: bool) -> None:
        import mujoco

        self._mujoco = mujoco
        self._model, self._data, self._resync = model, data, resync
        self._sig = int(mujoco.mjtState.mjSTATE_INTEGRATION)
        self._size = int(mujoco.mj_stateSize(model, self._sig))
        fresh = mujoco.MjData(model)  # arena arrays are empty here: what remains is model-sized
        self._data_fields = tuple(
            name
            for name in _array_fields(fresh)
            if getattr(fresh, name).size and name not in _POINTER_FIELDS
        )
        self._flag_fields = tuple(
            name
            for name in dir(data)
            if (name.startswith("flg_") or name.endswith("_awake"))
            and type(getattr(data, name)) in (bool, int)
        )
        self._pristine = {
            name: getattr(model, name).copy()
            for name in _array_fields(model)
            if not name.startswith(_VISUAL_MODEL_PREFIX)
        }
        self._opt_fields = tuple(
            name
            for name in dir(model.opt)
            if not name.startswith("_")
            and isinstance(getattr(model.opt, name), bool | int | float | np.ndarray)
        )

    def _changed_model_fields(self) -> list[str]:
        changed = []
        for name, pristine in self._pristine.items():
            current = getattr(self._model, name)
            if not np.array_equal(current.view(np.uint8), pristine.view(np.uint8)):
                changed.append(name)  # compared bitwise: −0.0 and 0.0 are not the same here
        return changed

    def capture(self) -> dict[str, Any]:
        model, data, opt = self._model, self._data, self._model.opt
        integration = np.empty(self._size, dtype=np.float64)
        self._mujoco.mj_getState(model, data, integration, self._sig)
        return {
            "integration": integration,
            "data": {name: getattr(data, name).copy() for name in self._data_fields},
            "flags": {name: getattr(data, name) for name in self._flag_fields},
            "model": {name: getattr(model, name).copy() for name in self._changed_model_fields()},
            "opt": {name: _copy_value(getattr(opt, name)) for name in self._opt_fields},
        }

    def check(self, saved: Any) -> None:
        _require_keys(saved, {"integration", "data", "flags", "model", "opt"}, "sim")
        _require_array_like(saved["integration"], np.empty(self._size), "sim.integration")
        _require_keys(saved["data"], set(self._data_fields), "sim.data")
        for name, value in saved["data"].items():
            _require_array_like(value, getattr(self._data, name), f"sim.data.{name}")
        _require_keys(saved["flags"], set(self._flag_fields), "sim.flags")
        for name, value in saved["flags"].items():
            _require_type(value, type(getattr(self._data, name)), f"sim.flags.{name}")
        _require_keys(saved["model"], set(), "sim.model", optional=set(self._pristine))
        for name, value in saved["model"].items():
            _require_array_like(value, self._pristine[name], f"sim.model.{name}")
        _require_keys(saved["opt"], set(self._opt_fields), "sim.opt")
        for name, value in saved["opt"].items():
            current = getattr(self._model.opt, name)
            if isinstance(current, np.ndarray):
                _require_array_like(value, current, f"sim.opt.{name}")
            else:
                _require_type(value, type(current), f"sim.opt.{name}")

    def restore(self, saved: dict[str, Any]) -> None:
        model, data, opt = self._model, self._data, self._model.opt
        for name in set(saved["model"]) | set(self._changed_model_fields()):
            getattr(model, name)[...] = saved["model"].get(name, self._pristine[name])
        for name, value in saved["opt"].items():
            if isinstance(value, np.ndarray):
                getattr(opt, name)[...] = value
            else:
                setattr(opt, name, value)
        for name, value in saved["data"].items():
            getattr(data, name)[...] = value
        for name, value in saved["flags"].items():
            setattr(data, name, value)
        self._mujoco.mj_setState(model, data, saved["integration"], self._sig)
        if self._resync:
            self._mujoco.mj_step1(model, data)


def _array_fields(struct: Any) -> list[str]:
    return [
        name
        for name in dir(struct)
        if not name.startswith("_") and isinstance(getattr(struct, name), np.ndarray)
    ]


def _copy_value(value: Any) -> Any:
    return value.copy() if isinstance(value, np.ndarray) else value


def _dmc_state(env: DMCEnv) -> dict[str, Any]:
    """Task random state, the task's simple attributes and the episode step counter."""
    # dm_control keeps the step counter (which decides the time-limit end) privately.
    return {
        "task_random": env.dm_env.task.random.get_state(legacy=False),
        "task_attrs": _simple_attrs(env.dm_env.task),
        "step_count": env.dm_env._step_count,
        "reset_next_step": env.dm_env._reset_next_step,
    }


def _check_dmc_state(env: DMCEnv, saved: Any) -> Callable[[], None]:
    """Check ``saved`` against this env and return the function that applies it."""
    _require_keys(saved, {"task_random", "task_attrs", "step_count", "reset_next_step"}, "dmc")
    _require_type(saved["step_count"], int, "dmc.step_count")
    _require_type(saved["reset_next_step"], bool, "dmc.reset_next_step")
    random = saved["task_random"]
    probe = np.random.RandomState()
    try:
        probe.set_state(random)
    except (TypeError, ValueError, KeyError) as exc:
        raise _StateMismatchError(f"dmc.task_random is not a RandomState state: {exc}") from None
    apply_attrs = _check_simple_attrs(env.dm_env.task, saved["task_attrs"], "dmc.task_attrs")

    def apply() -> None:
        env.dm_env.task.random.set_state(random)
        apply_attrs()
        env.dm_env._step_count = saved["step_count"]
        env.dm_env._reset_next_step = saved["reset_next_step"]

    return apply


class StateWrapper(gym.Wrapper):
    """Outermost wrapper of every sub-env: seeding of the first reset, and exact state.

    ``get_state`` returns NumPy arrays and plain values (torch stays out of worker processes);
    the main process converts. A state is loaded in two calls because a vector env's ``call``
    passes the same arguments to every sub-env: ``set_attr("pending_state", states)`` hands each
    sub-env its own, then ``call("load_pending_state", apply)`` checks (``apply=False``) or
    checks and applies it. Mismatches come back as messages, since an exception in an async
    worker would shut the worker down.
    """

    def __init__(self, env: gym.Env, env_id: str, seed: int) -> None:
        super().__init__(env)
        self.env_id = env_id
        self._seed = seed
        self._first_reset_done = False
        self._last_obs: Any = None  # what the vector env last returned for this sub-env
        self.pending_state: dict[str, Any] | None = None
        self.state_support = _state_support(env)
        # Built now, before any reset, as it keeps the model as built (see _MjSnapshot).
        self._snapshot = self._make_snapshot() if self.state_support is None else None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if seed is None and not self._first_reset_done:
            seed = self._seed
        self._first_reset_done = True
        obs, info = self.env.reset(seed=seed, options=options)
        self._last_obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._last_obs = obs
        return obs, reward, terminated, truncated, info

    def _make_snapshot(self) -> _MjSnapshot:
        base = self.env.unwrapped
        if isinstance(base, DMCEnv):
            physics = base.dm_env.physics
            return _MjSnapshot(physics.model.ptr, physics.data.ptr, resync=True)
        return _MjSnapshot(base.model, base.data, resync=False)

    def _sim(self) -> _MjSnapshot:
        if self._snapshot is None:  # only get_env_state / set_env_state call this, after a check
            raise _StateMismatchError(f"exact state is not supported here: {self.state_support}")
        return self._snapshot

    def get_state(self) -> dict[str, Any]:
        """Everything that decides this sub-env's next steps, as arrays and plain values."""
        chain, base = _wrapper_chain(self.env)
        state: dict[str, Any] = {
            "env_id": self.env_id,
            "seed": self._seed,
            "first_reset_done": self._first_reset_done,
            "wrappers": [_wrapper_state(wrapper) for wrapper in chain],
            "env_attrs": _simple_attrs(base),
            "sim": self._sim().capture(),
        }
        optional = {
            "obs": None if self._last_obs is None else np.array(self._last_obs, copy=True),
            "np_random": _rng_state(base._np_random),
            "np_random_seed": base._np_random_seed,
            "action_space_rng": _rng_state(self.action_space._np_random),
            "dmc": _dmc_state(base) if isinstance(base, DMCEnv) else None,
        }
        state.update({key: value for key, value in optional.items() if value is not None})
        return state

    def set_state(self, state: Any) -> None:
        """Load a state from :meth:`get_state`; raises ``_StateMismatchError`` before touching
        anything if it does not fit."""
        self._check_state(state)()

    def load_pending_state(self, apply: bool) -> str:
        """Check (and with ``apply``, load) ``pending_state``; an error message, or ''."""
        try:
            loader = self._check_state(self.pending_state)
        except _StateMismatchError as exc:
            self.pending_state = None
            return str(exc)
        if apply:
            loader()
            self.pending_state = None
        return ""

    def _check_state(self, state: Any) -> Callable[[], None]:
        required = {"env_id", "seed", "first_reset_done", "wrappers", "env_attrs", "sim"}
        optional = {"obs", "np_random", "np_random_seed", "action_space_rng", "dmc"}
        _require_keys(state, required, "state", optional)
        _require(
            state["env_id"] == self.env_id,
            f"state is of {state['env_id']!r}, these envs are {self.env_id!r}",
        )
        _require_type(state["seed"], int, "seed")
        _require_type(state["first_reset_done"], bool, "first_reset_done")
        chain, base = _wrapper_chain(self.env)
        apply_wrappers = _check_wrappers(chain, state["wrappers"])
        apply_attrs = _check_simple_attrs(base, state["env_attrs"], "env_attrs")
        self._sim().check(state["sim"])
        if "obs" in state:
            like = np.empty(self.observation_space.shape, self.observation_space.dtype)
            _require_array_like(state["obs"], like, "obs")
        if "np_random_seed" in state:
            _require_type(state["np_random_seed"], int, "np_random_seed")
        np_random = _optional_rng(state, "np_random")
        space_rng = _optional_rng(state, "action_space_rng")
        is_dmc = isinstance(base, DMCEnv)
        _require(("dmc" in state) == is_dmc, "state and envs disagree on being a dmc: task")
        apply_dmc = _check_dmc_state(base, state["dmc"]) if is_dmc else None

        def apply() -> None:
            apply_wrappers()
            apply_attrs()
            base._np_random, base._np_random_seed = np_random, state.get("np_random_seed")
            self.action_space._np_random = space_rng
            if apply_dmc is not None:
                apply_dmc()
            self._sim().restore(state["sim"])
            self._seed, self._first_reset_done = state["seed"], state["first_reset_done"]
            self._last_obs = state["obs"].copy() if "obs" in state else None

        return apply


def _wrapper_state(wrapper: gym.Wrapper) -> dict[str, Any]:
    state: dict[str, Any] = {"class": type(wrapper).__name__}
    for field in _WRAPPER_FIELDS[type(wrapper)]:
        value = getattr(wrapper, field, None)
        if value is not None:  # e.g. TimeLimit's counter before the first reset
            state[field] = value
    return state


def _check_wrappers(chain: list[gym.Wrapper], saved: Any) -> Callable[[], None]:
    _require(
        isinstance(saved, list) and len(saved) == len(chain),
        f"wrappers must be a list of {len(chain)} wrapper states",
    )
    for i, (wrapper, state) in enumerate(zip(chain, saved, strict=True)):
        fields = set(_WRAPPER_FIELDS[type(wrapper)])
        _require_keys(state, {"class"}, f"wrappers[{i}]", optional=fields)
        _require(
            state["class"] == type(wrapper).__name__,
            f"wrappers[{i}] is a {state['class']}, these envs have a {type(wrapper).__name__}",
        )
        for field in fields & state.keys():
            _require(type(state[field]) in (bool, int), f"wrappers[{i}].{field} must be an int")

    def apply() -> None:
        for wrapper, state in zip(chain, saved, strict=True):
            for field in _WRAPPER_FIELDS[type(wrapper)]:
                if hasattr(wrapper, field):
                    setattr(wrapper, field, state.get(field))
            if type(wrapper) is PassiveEnvChecker:
                _mark_checked(wrapper)

    return apply


def _mark_checked(checker: PassiveEnvChecker) -> None:
    # Left unchecked, its first step would compare against observations it never saw.
    for flag in ("checked_reset", "checked_step", "checked_render", "checked_data_reuse"):
        if hasattr(checker, flag):
            setattr(checker, flag, True)
    if hasattr(checker, "_previous_data"):
        checker._previous_data = None


def _optional_rng(state: dict[str, Any], key: str) -> np.random.Generator | None:
    return _rng_from_state(state[key], key) if key in state else None


# --------------------------------------------------------------------------------------------
# Exact state of a vector env
# --------------------------------------------------------------------------------------------


def get_env_state(envs: VectorEnv) -> dict[str, Any]:
    """Capture everything that decides the next steps of a vector env from :func:`make_env`.

    Per sub-env: the full MuJoCo simulation state (physics state via ``mj_getState``, the
    model-sized derived arrays of mjData, model edits), the wrappers' counters (time limit,
    order enforcing, env checker), the env's and its action space's random generators, the
    first-reset seed and, for dm_control tasks, the task's random state, simple attributes and
    step counter. Plus the random generators of the vector env's action spaces. The vector
    env's own autoreset bookkeeping needs nothing in ``SAME_STEP`` mode: it resets a sub-env
    within the step that ends it, so no step depends on the one before.

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        A vector env returned by :func:`make_env` (sync or async) with no call pending.

    Returns
    -------
    dict
        Only torch tensors, Python ints / floats / strs / bools, and lists and dicts of these,
        so that it survives ``torch.save`` and ``torch.load(..., weights_only=True)``. Keys:
        ``"format"``, ``"env_id"``, ``"num_envs"``, ``"envs"`` (one dict per sub-env), the
        action-space generators, ``"max_episode_steps"`` when one was given, and ``"obs"``:
        tensor of shape (num_envs, obs_dim), the observations the vector env returned last
        (what the agent acts on next), present once every sub-env has been reset.

    Raises
    ------
    InputError
        If ``envs`` was not made by :func:`make_env`, or its task is not a gymnasium MuJoCo
        env or a dm_control task (whose state seqpgm knows how to capture).
    """
    tag = _checked_tag(envs)
    sub_states = list(envs.call("get_state"))
    state: dict[str, Any] = {
        "format": _STATE_FORMAT,
        "env_id": tag["env_id"],
        "num_envs": int(envs.num_envs),
        "envs": sub_states,
    }
    if tag["max_episode_steps"] is not None:
        state["max_episode_steps"] = tag["max_episode_steps"]
    for key, space in (
        ("action_space_rng", envs.action_space),
        ("single_action_space_rng", envs.single_action_space),
    ):
        if space._np_random is not None:
            state[key] = _rng_state(space._np_random)
    if all("obs" in sub for sub in sub_states):
        state["obs"] = np.stack([sub["obs"] for sub in sub_states])
    return _to_torch(state)


def set_env_state(envs: VectorEnv, state: Mapping[str, Any]) -> None:
    """Load a state from :func:`get_env_state` into a vector env from :func:`make_env`.

    The envs need not have been reset: a freshly made vector env of the same id, num_envs and
    max_episode_steps, after ``set_env_state``, steps bit-identically to the env the state was
    taken from (across episode ends and time limits too). Its observation to act on next is
    ``state["obs"]``. Every sub-env checks its part before any is changed.

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        A vector env returned by :func:`make_env`, with no call pending.
    state : dict
        As returned by :func:`get_env_state`, possibly through ``torch.save`` / ``torch.load``.

    Raises
    ------
    InputError
        If ``envs`` was not made by :func:`make_env` or its task is not supported, or if
        ``state`` is not such a state or belongs to another id, num_envs or max_episode_steps.
    """
    tag = _checked_tag(envs)
    _check_top_state(state, tag, int(envs.num_envs))
    plain = _to_numpy(state, "state")
    vector_rngs = []
    for key, space in (
        ("action_space_rng", envs.action_space),
        ("single_action_space_rng", envs.single_action_space),
    ):
        try:
            generator = _rng_from_state(plain[key], key) if key in plain else None
        except _StateMismatchError as exc:
            raise InputError(f"state[{key!r}] is invalid: {exc}") from None
        vector_rngs.append((space, generator))
    envs.set_attr("pending_state", plain["envs"])
    for apply in (False, True):
        errors = envs.call("load_pending_state", apply)
        bad = [f"sub-env {i}: {error}" for i, error in enumerate(errors) if error]
        if bad:
            raise InputError("state does not fit these envs: " + "; ".join(bad))
    for space, generator in vector_rngs:
        space._np_random = generator


def env_state_support(envs: VectorEnv) -> str | None:
    """Whether :func:`get_env_state` can capture ``envs``: None if it can, else why not.

    Parameters
    ----------
    envs : gymnasium.vector.VectorEnv
        A vector env returned by :func:`make_env`.

    Returns
    -------
    str or None
        None for gymnasium MuJoCo envs and dm_control tasks; otherwise one sentence naming
        the env id and what keeps its state from being captured (e.g. ``"'Pendulum-v1':
        PendulumEnv is neither a gymnasium MuJoCo env nor a dmc: task"``).

    Raises
    ------
    InputError
        If ``envs`` was not made by :func:`make_env` or is wrapped.
    """
    tag = _made_tag(envs)
    if tag["state_support"] is None:
        return None
    return f"{tag['env_id']!r}: {tag['state_support']}"


def _made_tag(envs: Any) -> dict[str, Any]:
    tag = envs.metadata.get(TAG) if isinstance(envs, VectorEnv) else None
    if tag is None:
        raise InputError(
            f"envs must be a vector env made by seqpgm.rl.envs.make_env, got {type(envs).__name__}"
        )
    if isinstance(envs, VectorWrapper):
        raise InputError(
            f"envs is wrapped in {type(envs).__name__}, whose own state would not be saved; pass "
            "the vector env that make_env returned (envs.unwrapped if the wrappers keep no state)"
        )
    return tag


def _checked_tag(envs: Any) -> dict[str, Any]:
    tag = _made_tag(envs)
    if tag["state_support"] is not None:
        raise InputError(
            f"exact env state is not supported for {tag['env_id']!r}: {tag['state_support']} "
            f"(supported: gymnasium MuJoCo envs and {DMC_PREFIX} tasks)"
        )
    return tag


def _check_top_state(state: Any, tag: dict[str, Any], num_envs: int) -> None:
    if not isinstance(state, Mapping):
        raise InputError(f"state must be a dict from get_env_state, got {type(state).__name__}")
    required = {"format", "env_id", "num_envs", "envs"}
    if not required <= state.keys():
        raise InputError(
            f"state lacks {sorted(required - state.keys())}; is it from get_env_state?"
        )
    if state["format"] != _STATE_FORMAT:
        raise InputError(
            f"state has format {state['format']!r}, this seqpgm reads format {_STATE_FORMAT}"
        )
    checks = (
        ("env_id", state["env_id"], tag["env_id"]),
        ("num_envs", state["num_envs"], num_envs),
        ("max_episode_steps", state.get("max_episode_steps"), tag["max_episode_steps"]),
    )
    for name, saved, current in checks:
        if saved != current:
            raise InputError(f"state has {name}={saved!r}, these envs have {name}={current!r}")
    if not isinstance(state["envs"], list | tuple) or len(state["envs"]) != num_envs:
        raise InputError(f"state['envs'] must be a list of {num_envs} sub-env states")


def _to_torch(value: Any) -> Any:
    """NumPy arrays → torch tensors (copies), recursively through dicts, lists and tuples."""
    if isinstance(value, dict):
        return {key: _to_torch(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_to_torch(item) for item in value]
    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.array(value, copy=True))
    if isinstance(value, np.generic):
        return value.item()
    return value


def _to_numpy(value: Any, where: str) -> Any:
    """Torch tensors → NumPy arrays, recursively; anything get_env_state never makes is refused."""
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    if isinstance(value, Mapping):
        if not all(isinstance(key, str) for key in value):
            raise InputError(f"{where} has a non-str key; get_env_state only makes str keys")
        return {key: _to_numpy(item, f"{where}[{key!r}]") for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_to_numpy(item, f"{where}[{i}]") for i, item in enumerate(value)]
    if type(value) in (bool, int, float, str):
        return value
    raise InputError(
        f"{where} is a {type(value).__name__}; an env state holds only tensors, numbers, strs, "
        "lists and dicts"
    )
