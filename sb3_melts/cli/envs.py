"""The envs of an experiment, wrapped as its algorithm needs them (training VecEnv, test env, resumed counters)."""

from __future__ import annotations

import copy
import inspect
import os
from typing import Any

import gymnasium as gym

from sb3_melts.cli.experiment import Experiment, algo_class
from sb3_melts.cli.config import constructor_parameters


def melts_context_size(exp: Experiment) -> int | None:
    """The context window of a MELTS experiment (its kwarg or the constructor's default); None for a baseline."""
    if not exp.spec.is_melts:
        return None
    if "context_size" in exp.hyperparams:
        return int(exp.hyperparams["context_size"])
    return int(constructor_parameters(algo_class(exp.algo))["context_size"].default)


def melts_probe_steps(exp: Experiment) -> int:
    """The exploratory prefix of a MELTS experiment (``task_inference_kwargs['probe_steps']``, 0 without one)."""
    if not exp.spec.is_melts:
        return 0
    return int((exp.hyperparams.get("task_inference_kwargs") or {}).get("probe_steps", 0))


def baseline_probe(exp: Experiment) -> tuple[int, str]:
    """
    The exploratory prefix a baseline runs inside ``reset()`` (:class:`~sb3_melts.common.probes.ProbeInReset`): the
    ``probe_steps`` and ``probe`` of the config's ``task_inference_kwargs``, so that the baselines of a MELTS config
    with a prefix run on the same settings. ``(0, ...)`` for a MELTS algorithm (its own policy runs the probe) or a
    config without a prefix.

    :raises ValueError: for a ``probe_steps`` or ``probe`` the MELTS settings would refuse too
    """
    from sb3_melts.checks import check_choice, check_probe_steps
    from sb3_melts.common.probes import DEFAULT_PROBE, PROBES

    kwargs = {} if exp.spec.is_melts else (exp.ignored.get("task_inference_kwargs") or {})
    steps = check_probe_steps(kwargs.get("probe_steps", 0), "task_inference_kwargs['probe_steps']")
    return steps, check_choice("task_inference_kwargs['probe']", kwargs.get("probe", DEFAULT_PROBE), PROBES)


def make_env(
    exp: Experiment,
    split: str = "train",
    render_mode: str | None = None,
    context_size: int | None = None,
    probe_steps: int = 0,
) -> gym.Env:
    """
    One env of the experiment, wrapped as the algorithm needs it: a baseline's exploratory prefix
    (:func:`baseline_probe`), the oracle's task features for ``sac_oracle``, the context window
    (``ContextObservation``) for SACMelts when ``context_size`` is given.
    """
    kwargs = dict(exp.env_kwargs)
    if split == "test":
        kwargs = {**kwargs, **exp.eval_env_kwargs, "split": "test"}
    env = gym.make(f"melts_envs:{exp.env}", render_mode=render_mode, **kwargs)
    baseline_steps, probe = baseline_probe(exp)
    if baseline_steps:
        from sb3_melts.common.probes import ProbeInReset

        env = ProbeInReset(env, probe_steps=baseline_steps, probe=probe)  # type: ignore[arg-type]
    if exp.spec.oracle:
        from sb3_melts.common.oracle import TaskInObservation

        env = TaskInObservation(env)
    if context_size is not None:
        from sb3_melts.common.wrappers import ContextObservation

        env = ContextObservation(env, context_size=context_size, probe_steps=probe_steps)
    return env


def make_train_env(exp: Experiment, monitor_dir: str | None = None, append: bool = False) -> Any:
    """
    The training VecEnv.

    :param monitor_dir: write SB3's ``<i>.monitor.csv`` (one line per episode) there, as rl-zoo3 does
    :param append: continue existing monitor files (a resumed run) instead of starting them anew
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    return make_vec_env(
        EnvFactory(exp),
        n_envs=exp.n_envs,
        seed=exp.seed,
        vec_env_cls=SubprocVecEnv if exp.vec_env == "subproc" else DummyVecEnv,
        monitor_dir=monitor_dir,
        monitor_kwargs={"override_existing": not append} if monitor_dir is not None else None,
    )


def zoo_env_wrapper(exp: Experiment) -> Any:
    """
    The wrappers of the experiment's envs as rl-zoo3's ``env_wrapper`` hyperparameter names them (written into
    ``config.yml``, so that ``rl_zoo3.enjoy`` rebuilds the env the model acts in).
    """
    baseline_steps, probe = baseline_probe(exp)
    prefix = [{"sb3_melts.common.probes.ProbeInReset": {"probe_steps": baseline_steps, "probe": probe}}]
    if exp.spec.oracle:
        oracle = "sb3_melts.common.oracle.TaskInObservation"
        return [*prefix, oracle] if baseline_steps else oracle
    if baseline_steps:
        return prefix
    context_size = melts_context_size(exp)
    if context_size is None:
        return None
    window = {"context_size": context_size}
    if melts_probe_steps(exp):
        window["probe_steps"] = melts_probe_steps(exp)
    return [{"sb3_melts.common.wrappers.ContextObservation": window}]


class EnvFactory:
    """Picklable env constructor (SubprocVecEnv sends it to its workers)."""

    def __init__(self, exp: Experiment) -> None:
        self.exp = exp

    def __call__(self) -> gym.Env:
        return make_env(self.exp, context_size=melts_context_size(self.exp), probe_steps=melts_probe_steps(self.exp))


def continued_counters(exp: Experiment, num_timesteps: int) -> Experiment:
    """
    For envs driven by their own step counter (``start_step`` kwarg: the sequential stream's phases), start the
    resumed envs where the killed ones were: each of the ``n_envs`` envs took ``num_timesteps / n_envs`` steps.
    """
    from gymnasium.envs.registration import load_env_creator

    import melts_envs  # noqa: F401  (registers the ids)

    spec = gym.spec(exp.env)
    creator = load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
    if "start_step" not in inspect.signature(creator).parameters:
        return exp
    resumed = copy.deepcopy(exp)
    start = int(exp.env_kwargs.get("start_step", spec.kwargs.get("start_step", 0)))
    resumed.env_kwargs = {**exp.env_kwargs, "start_step": start + num_timesteps // exp.n_envs}
    return resumed


def _monitor_files(run_dir: str) -> list[str]:
    names = [n for n in os.listdir(run_dir) if n.endswith(".monitor.csv") and n.partition(".")[0].isdigit()]
    return sorted(names)


def monitor_rows(run_dir: str) -> dict[str, int]:
    """:return: the episodes logged so far in each of SB3's ``<i>.monitor.csv`` files (stored with a checkpoint)"""
    rows = {}
    for name in _monitor_files(run_dir):
        with open(os.path.join(run_dir, name)) as file:
            rows[name] = max(sum(1 for _ in file) - 2, 0)  # a JSON header line and "r,l,t"
    return rows


def trim_monitor_files(run_dir: str, steps_per_env: int, rows: dict[str, int] | None = None) -> list[str]:
    """
    Drop the episodes of SB3's ``<i>.monitor.csv`` files that a killed or interrupted leg logged after the checkpoint
    a resumed run continues from (the resumed leg logs its own). The JSON header and the ``r,l,t`` lines are kept;
    files are rewritten atomically.

    :param run_dir: the run directory
    :param steps_per_env: the checkpoint's ``num_timesteps / n_envs``: without ``rows``, episodes are kept while
        their lengths add up to at most this (exact for a run that was not resumed before)
    :param rows: the episodes each file held at the checkpoint (:func:`monitor_rows`), when it recorded them
    :return: the files that were trimmed
    """
    trimmed = []
    for name in _monitor_files(run_dir):
        path = os.path.join(run_dir, name)
        with open(path) as file:
            lines = file.read().splitlines(keepends=True)
        if len(lines) < 2:
            continue
        if rows is not None and name in rows:
            kept = lines[: 2 + int(rows[name])]
        else:
            kept, total = lines[:2], 0
            for line in lines[2:]:
                try:
                    total += int(float(line.split(",")[1]))
                except (IndexError, ValueError):
                    break  # a line cut by a kill mid-write: it and what follows belong to the killed leg
                if total > steps_per_env:
                    break
                kept.append(line)
        if len(kept) < len(lines):
            tmp = f"{path}.tmp"
            with open(tmp, "w") as file:
                file.writelines(kept)
            os.replace(tmp, path)
            trimmed.append(path)
    return trimmed
