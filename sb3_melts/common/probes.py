"""Open-loop probes: fixed action sequences that an agent runs at the start of each episode to reveal its task.

A probe is a table of ``probe_steps`` actions in ``[-1, 1]`` (the scaled action space SB3's replay buffer stores),
the same in every episode, in training and in evaluation, so the transitions it produces are a fixed experiment whose
outcome (the rewards, the states reached) depends only on the task.
"""

from __future__ import annotations

from typing import Any, Literal, SupportsFloat, get_args

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_melts.checks import check_choice, check_int, check_probe_steps

Probe = Literal["sine", "random"]
PROBES: tuple[str, ...] = get_args(Probe)
#: the probe of a prefix that names none (``TaskInferenceSettings.probe``, :class:`ProbeInReset`)
DEFAULT_PROBE: Probe = "sine"

#: period of the ``"sine"`` probe in env steps (on MuJoCo's Half-Cheetah, 0.5 s: a gait that moves the body)
SINE_PERIOD = 10
#: seed of the ``"random"`` probe's table: part of the probe's definition, so every run uses the same experiment
RANDOM_PROBE_SEED = 0


def probe_actions(probe: Probe, probe_steps: int, action_dim: int) -> np.ndarray:
    """
    The probe's actions.

    ``"sine"``: ``a_j(t) = sin(2 pi t / SINE_PERIOD + 2 pi j / action_dim)``, a travelling wave over the actuators
    at full amplitude. ``"random"``: i.i.d. uniform actions in ``[-1, 1]`` from a fixed seed.

    :param probe: ``"sine"`` or ``"random"``
    :param probe_steps: number of steps the probe runs (>= 0)
    :param action_dim: dimension of the action
    :return: (probe_steps, action_dim) float32 actions in ``[-1, 1]``
    """
    check_choice("probe", probe, PROBES)
    steps = check_probe_steps(probe_steps)
    dim = check_int("action_dim", action_dim)
    if probe == "sine":
        t = np.arange(steps)[:, None]
        j = np.arange(dim)[None, :]
        return np.sin(2 * np.pi * t / SINE_PERIOD + 2 * np.pi * j / dim).astype(np.float32)
    return np.random.default_rng(RANDOM_PROBE_SEED).uniform(-1.0, 1.0, (steps, dim)).astype(np.float32)


def env_probe_actions(probe: Probe, probe_steps: int, action_space: spaces.Box) -> np.ndarray:
    """
    The probe's actions in the env's own bounds (the table of :func:`probe_actions` mapped from ``[-1, 1]`` as SB3
    unscales its buffer actions; an unbounded space takes the table as it is, as SB3 does not rescale it either).

    :param probe: ``"sine"`` or ``"random"``
    :param probe_steps: number of steps the probe runs (>= 0)
    :param action_space: the env's flat ``Box`` action space
    :return: (probe_steps, action_dim) float64 actions
    """
    if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
        raise TypeError(f"a probe needs a flat Box action space, got {action_space}")
    scaled = probe_actions(probe, probe_steps, int(action_space.shape[0]))
    low, high = action_space.low.astype(np.float64), action_space.high.astype(np.float64)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        return scaled.astype(np.float64)
    return low + 0.5 * (scaled.astype(np.float64) + 1.0) * (high - low)


class ProbeInReset(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    Run the probe inside ``reset()``: the baselines' form of the exploratory prefix, for comparisons on the same
    settings as a MELTS run with ``probe_steps``.

    ``reset()`` resets the env, steps it with the probe's ``probe_steps`` actions and returns the observation (and the
    ``info``, with ``"task"`` as the env reported it last) after them, so the agent's first decision is the one after
    the probe, as in MELTS, whose probe overrides the policy's first actions. The probe's rewards are paid with the
    agent's first step (``info["probe_return"]`` there), so an episode's return counts every step, the probe's
    included; its length counts the agent's steps only. An episode that ends inside the probe is refused.

    :param env: an env with a flat ``Box`` action space
    :param probe_steps: number of probe steps run at each reset (>= 1)
    :param probe: the open-loop probe (:data:`PROBES`)
    """

    def __init__(self, env: gym.Env, probe_steps: int, probe: Probe = DEFAULT_PROBE) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, probe_steps=probe_steps, probe=probe)
        gym.Wrapper.__init__(self, env)
        self.probe_steps = check_int("ProbeInReset's probe_steps", probe_steps)
        self.probe = probe
        self._actions = env_probe_actions(probe, self.probe_steps, env.action_space).astype(env.action_space.dtype)
        self._pending: float | None = None  # the probe's return, paid with the agent's first step

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        total = 0.0
        for step, action in enumerate(self._actions):
            obs, reward, terminated, truncated, step_info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                raise RuntimeError(
                    f"ProbeInReset: the episode ended inside the probe (step {step + 1} of {self.probe_steps}); "
                    "use fewer probe_steps than the episode's shortest length"
                )
            info = {**info, **step_info}
        self._pending = total
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._pending is not None:
            reward, info = float(reward) + self._pending, {**info, "probe_return": self._pending}
            self._pending = None
        return obs, reward, terminated, truncated, info
