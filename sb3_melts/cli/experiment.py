"""
What one training run is: the ``--algo`` names and the classes behind them, the keys an experiment YAML may hold,
and :class:`Experiment`, the fully resolved run that ``config.yml`` records.
"""

from __future__ import annotations

import copy
import importlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_melts.cli.config import ConfigError
from sb3_melts.common.checkpoint import KEEP_CHECKPOINTS


@dataclass(frozen=True)
class AlgoSpec:
    """
    One ``--algo`` name.

    :param module: the module holding the model class
    :param class_name: the model class
    :param prior: the task prior of a MELTS algorithm (``"dpmm"`` / ``"gauss"``); None for a plain SB3 baseline
    :param oracle: append the true task to the observation (``TaskInObservation``)
    :param melts_class: for a baseline, the MELTS class of the same backbone: the kwargs only it knows (a preset's
        ``context_size``, ...) are set aside, so that one config serves every algorithm
    """

    module: str
    class_name: str
    prior: str | None = None
    oracle: bool = False
    melts_class: str | None = None

    @property
    def is_melts(self) -> bool:
        return self.prior is not None


ALGO_SPECS: dict[str, AlgoSpec] = {
    "melts_dpmm": AlgoSpec("sb3_melts", "SACMelts", prior="dpmm"),
    "melts_gauss": AlgoSpec("sb3_melts", "SACMelts", prior="gauss"),
    "sac": AlgoSpec("stable_baselines3", "SAC", melts_class="SACMelts"),
    "sac_oracle": AlgoSpec("stable_baselines3", "SAC", oracle=True, melts_class="SACMelts"),
    "melts_tqc_dpmm": AlgoSpec("sb3_melts", "TQCMelts", prior="dpmm"),
    "melts_tqc_gauss": AlgoSpec("sb3_melts", "TQCMelts", prior="gauss"),
    "tqc": AlgoSpec("sb3_contrib", "TQC", melts_class="TQCMelts"),
    "tqc_oracle": AlgoSpec("sb3_contrib", "TQC", oracle=True, melts_class="TQCMelts"),
    "melts_crossq_dpmm": AlgoSpec("sb3_melts", "CrossQMelts", prior="dpmm"),
    "melts_crossq_gauss": AlgoSpec("sb3_melts", "CrossQMelts", prior="gauss"),
    "crossq": AlgoSpec("sb3_contrib", "CrossQ", melts_class="CrossQMelts"),
    "crossq_oracle": AlgoSpec("sb3_contrib", "CrossQ", oracle=True, melts_class="CrossQMelts"),
}
ALGOS = tuple(ALGO_SPECS)
#: the presets of sb3_melts.melts.presets by their lower-case names; cpu_sized is the former name of scaled_reference
PRESETS = ("none", "reference", "scaled_reference", "cpu_sized")
VEC_ENVS = ("dummy", "subproc")

# keys an experiment YAML may hold at top level (besides these, everything is an error with a suggestion)
CONFIG_KEYS = {
    "algo": str,
    "env": str,
    "n_timesteps": int,
    "seed": int,
    "seeds": list,
    "eval_freq": int,
    "eval_episodes": int,
    "few_shot": int,
    "save_freq": int,
    "keep_checkpoints": int,
    "n_envs": int,
    "vec_env": str,
    "device": str,
    "preset": str,
    "hyperparams": dict,
    "env_kwargs": dict,
    "eval_env_kwargs": dict,
    "log_folder": str,
    "tensorboard_log": str,
    "video": int,
    "latent_points": int,
    "latent_skip": int,
    "log_interval": int,
    "num_threads": int,
    "verbose": int,
    "description": str,
}


def _import(module: str, name: str, algo: str) -> type:
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"--algo {algo} needs {module}.{name}, which cannot be imported here: {err}") from None


def algo_class(algo: str) -> type:
    """The model class behind an ``--algo`` name (imported lazily: SACMelts pulls in the task-inference code)."""
    spec = ALGO_SPECS[algo]
    return _import(spec.module, spec.class_name, algo)


def melts_counterpart(algo: str) -> type | None:
    """For a baseline, the MELTS class on the same backbone (whose extra kwargs the baseline sets aside)."""
    spec = ALGO_SPECS[algo]
    return None if spec.melts_class is None else _import("sb3_melts", spec.melts_class, algo)


@dataclass
class Experiment:
    """A fully resolved training run (what ``config.yml`` records)."""

    algo: str
    env: str
    n_timesteps: int
    seed: int
    hyperparams: dict[str, Any]
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_freq: int = 10_000
    eval_episodes: int = 1
    few_shot: int = 0
    save_freq: int = -1
    keep_checkpoints: int = KEEP_CHECKPOINTS
    n_envs: int = 1
    vec_env: str = "dummy"
    device: str = "auto"
    preset: str = "none"
    log_folder: str = "logs"
    tensorboard_log: str = ""
    video: int = 0
    latent_points: int = 800
    latent_skip: int = -1
    log_interval: int = -1
    num_threads: int = -1
    verbose: int = 1
    progress: bool = False
    ignored: dict[str, Any] = field(default_factory=dict)

    @property
    def spec(self) -> AlgoSpec:
        return ALGO_SPECS[self.algo]

    def as_dict(self) -> dict[str, Any]:
        """A YAML-safe copy (tuples become lists): what ``config.yml`` holds."""
        out = {k: copy.deepcopy(v) for k, v in self.__dict__.items()}
        return _plain(out)


def _plain(value: Any) -> Any:
    """YAML-safe copy (tuples -> lists, numpy scalars -> python)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value
