"""The exploratory prefix: the probe's actions replace the policy's in the first steps of every episode."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from sb3_melts.common.probes import Probe, env_probe_actions, probe_actions
from sb3_melts.common.wrappers import ContextLayout


class ProbePrefix:
    """
    Where an observation is still in its episode's probe, the probe's action instead of the policy's.

    The step inside the probe is read from the observation alone (the number of the probe's rows of the window that
    are filled), so acting stays stateless: ``model.predict(obs)``, ``evaluate_policy`` and the collection of
    rollouts all run the probe, with no episode counter to keep.

    :param layout: the window layout (``probe_steps`` > 0)
    :param probe: the open-loop probe
    :param action_space: the env's action space (the probe's actions are in ``[-1, 1]``, scaled to its bounds)
    """

    def __init__(self, layout: ContextLayout, probe: Probe, action_space: spaces.Box) -> None:
        self.layout = layout
        self.scaled = probe_actions(probe, layout.probe_steps, layout.action_dim)
        self.unscaled = env_probe_actions(probe, layout.probe_steps, action_space)
        start = layout.mask_slice.start
        self._mask = slice(start, start + layout.probe_steps)

    def steps(self, observations: np.ndarray) -> np.ndarray:
        """:return: (n,) the step of each observation inside the probe (``probe_steps`` once it is over)"""
        flat = np.asarray(observations).reshape(-1, self.layout.flat_dim)
        return np.rint(flat[:, self._mask].sum(axis=1)).astype(np.int64)

    def apply(self, observations: np.ndarray, actions: np.ndarray, scaled: bool = False) -> np.ndarray:
        """
        :param observations: ContextObservation vectors, one or a batch
        :param actions: the policy's actions for them (same batch shape)
        :param scaled: the actions are in ``[-1, 1]`` (SB3's buffer actions), not in the env's bounds
        :return: the actions, with the probe's where an observation is inside the probe
        """
        steps = self.steps(observations)
        inside = steps < self.layout.probe_steps
        if not inside.any():
            return actions
        table = self.scaled if scaled else self.unscaled
        out = np.array(actions, copy=True).reshape(len(steps), self.layout.action_dim)
        out[inside] = table[steps[inside]]
        return out.reshape(np.shape(actions)).astype(np.asarray(actions).dtype, copy=False)
