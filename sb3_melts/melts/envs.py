"""Putting the task-inference window into the observation of the envs a MELTS algorithm is given."""

from __future__ import annotations

import gymnasium as gym
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from sb3_melts.common.wrappers import ContextObservation, check_context_compatible


def add_context(env: GymEnv | str | None, context_size: int) -> GymEnv | None:
    """
    Put a :class:`ContextObservation` under an env if it has none.

    :param env: an env id, a ``gym.Env``, a ``DummyVecEnv`` of plain envs, or a VecEnv whose sub-envs already have
        the wrapper
    :param context_size: number of transitions in the window
    :return: the env with the wrapper (VecEnvs other than a plain ``DummyVecEnv`` are returned as they are)
    :raises TypeError: for unsupported spaces; ValueError for a VecEnv without the wrapper that cannot be re-wrapped
        or a wrapper with another ``context_size``
    """
    if env is None:
        return None
    if isinstance(env, str):
        try:
            env = gym.make(env, render_mode="rgb_array")
        except TypeError:
            env = gym.make(env)
    if isinstance(env, VecEnv):
        wrapped = env.env_is_wrapped(ContextObservation)
        if all(wrapped):
            sizes = set(env.get_attr("context_size"))
            if sizes != {context_size}:
                raise ValueError(f"The env's ContextObservation has context_size {sorted(sizes)}, the model {context_size}")
            return env
        check_context_compatible(env.observation_space, env.action_space)
        if type(env) is DummyVecEnv and not any(wrapped):
            envs = [ContextObservation(e, context_size) for e in env.envs]
            rewrapped = DummyVecEnv([lambda e=e: e for e in envs])  # type: ignore[misc]
            # keep the seeds and options the caller set for the next reset (make_vec_env(seed=...) sets them)
            rewrapped._seeds, rewrapped._options = env._seeds, env._options
            return rewrapped
        why = "a VecEnvWrapper such as VecNormalize" if isinstance(env, VecEnvWrapper) else "its envs live elsewhere"
        raise ValueError(
            "SACMelts needs the task-inference context in the observation of every sub-env, and cannot add it to this "
            f"{type(env).__name__} ({why}). "
            "Build it with the wrapper inside, e.g. make_vec_env(env_id, n_envs, wrapper_class=ContextObservation, "
            f"wrapper_kwargs=dict(context_size={context_size})), then wrap VecNormalize around that."
        )
    if not isinstance(env, gym.Env):
        raise TypeError(f"env must be an env id, a gymnasium.Env or a VecEnv, got {type(env).__name__}")
    if is_wrapped(env, ContextObservation):
        size = env.get_wrapper_attr("context_size")
        if size != context_size:
            raise ValueError(f"The env's ContextObservation has context_size {size}, the model {context_size}")
        return env
    return ContextObservation(env, context_size)
